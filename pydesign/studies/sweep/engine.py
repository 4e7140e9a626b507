"""Quantization sweep (issue 4): the paper's gain / quantization trade-off,
measured and certified.

``pydesign sweep CONFIG --out DIR`` evaluates one model over a grid of

* observer speed: the configured s-plane region scaled by a factor
  (``--speeds 0.5,1,2``: every pole of the region multiplied by it; slow =
  small gains, fast = large gains),
* realization ``shift`` / ``delta`` (``quantize.py``),
* coefficient and state word lengths,
* sensor noise level [degC] and ADC resolution [bits over the sensor range].

A *point* is one (speed, realization, coef_bits, state_bits); a *row* of
the results is a point under one (noise, ADC) condition. Per point the
observer is designed (once per speed), quantized and certified exactly
(``certify.py``); per row it is run on simulated data sets (and on the
CSV logs given with ``--data``) and measured.

Simulation is the bit-exact integer model of the generated C, vectorized
across the points of a chunk and all trajectories (:func:`.batch.simulate_batch`);
the Python loop runs over time steps only. numpy int64 is exact here because
``quantize.py`` proves for every row that ``sum |c_j| max|v_j| + 2^(s-1)``
stays below 2**63 (the run checks each accumulator against that bound and
counts violations as ``overflow_count``, which must be 0). A float64 run
with the *quantized* coefficients isolates the roundoff noise (measured
``roundoff_meas_c``); a float64 run with the unquantized coefficients gives
the fixed-vs-float error.

Predicted roundoff noise (Mullis & Roberts 1976, :func:`.points.roundoff_per_mode`): every narrowing rounds
state ``i`` to its LSB ``q_i = 2^-f_x[i]``, modelled as white noise of
variance ``q_i^2/12`` injected into the error recursion ``e+ = F_k e + r``
(the same for both realizations: delta rounds the increment). The estimate's
variance in mode ``k`` is ``sum_i q_i^2/12 W_k[i, i]`` with the observability
Gramian ``W_k = F_k' W_k F_k + c' c`` of the *quantized* ``F_hat_k`` (``c``
selects the estimated state), plus ``q_T^2/12`` for the read-out
requantization to Q(f_T) when ``f_x[e] > f_T``. For the switched observer
the per-mode Gramians are **averaged with the fraction of time spent in each
mode** over the measurement window (dwell-weighted per-mode Gramians; valid
when dwells are long against the observer time constant, as here); the
worst single mode is reported too.

Points run on a ``concurrent.futures`` executor (processes by default, a
Dask ``distributed`` cluster with ``--scheduler``). A failing point
(infeasible region, coefficient overflow, uncertified) is a result row.
This module is the orchestration (:func:`run_sweep`); the grid is in
:mod:`.grid`, the data sets in :mod:`.datasets`, the batch simulation in
:mod:`.batch` and the per-point work (the worker tasks) in :mod:`.points`.
"""
from __future__ import annotations

import contextlib
import os
import time
from concurrent.futures import Future, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ...errors import DesignError
from .datasets import Trajectories, log_trajectories, make_trajectories
from .grid import Grid
from .points import check_cpu, design_group, run_chunk, speed_spec

#: seconds to wait for a Dask scheduler (--scheduler)
SCHEDULER_TIMEOUT = 10


# ========================================================= orchestration
class SerialExecutor:
    """A ``concurrent.futures``-style executor that runs each task at
    submission, in this process (``--workers 1``)."""

    def submit(self, fn, *args, **kw):
        f = Future()
        try:
            f.set_result(fn(*args, **kw))
        except BaseException as e:  # noqa: BLE001 - delivered through the future
            f.set_exception(e)
        return f

    def shutdown(self, wait=True):
        pass


@contextlib.contextmanager
def executor_for(scheduler: str | None, workers: int | None):
    """Yield ``(executor, kind, put)``: a Dask client executor for
    ``tcp://HOST:PORT``, else a process pool (``workers`` processes, default
    the CPU count), or a serial in-process executor for ``workers == 1``.
    ``put(obj)`` ships a large argument once (Dask: scatter)."""
    if scheduler:
        if not scheduler.startswith(("tcp://", "tls://")):
            raise DesignError(f"--scheduler: expected tcp://HOST:PORT, got {scheduler!r}")
        try:
            from dask.distributed import Client
        except ImportError:
            raise DesignError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT, set_as_default=False)
        except Exception as e:  # OSError / TimeoutError from the comm layer
            raise DesignError(f"cannot connect to the Dask scheduler at {scheduler}: "
                              f"{type(e).__name__}: {e}") from None
        try:
            ex = client.get_executor(pure=False)
            yield ex, f"dask {scheduler} ({len(client.scheduler_info()['workers'])} workers)", \
                lambda obj: obj if obj is None else client.scatter(obj, broadcast=True)
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    if n <= 1:
        yield SerialExecutor(), "serial (in process)", lambda obj: obj
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    ex = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context(method))
    try:
        yield ex, f"{n} local processes", lambda obj: obj
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


@dataclass
class SweepResult:
    """Everything the report needs. ``rows`` and ``points`` are plain dicts
    (JSON-ready); ``groups`` maps speed -> Group."""

    config: str
    spec_text: str
    spec_name: str
    grid: Grid
    rows: list
    points: list
    groups: dict
    traj: Trajectories | None
    model: object
    log_traj: Trajectories | None = None
    meta: dict = field(default_factory=dict)
    recommendation: dict | None = None
    verification: dict | None = None


def _chunks(grid: Grid, load: int) -> list:
    """Deterministic split of the points into tasks (one speed per task):
    at most ``grid.chunk`` points and ~200 MB of traces each (``load`` =
    trajectory-steps per point); independent of the executor, so every
    executor computes the very same batches."""
    mem = max(1, int(2e8 // max(1, load * 24)))
    size = max(1, min(grid.chunk, mem))
    pts = list(enumerate(grid.points()))
    out = []
    for s in grid.speeds:
        sel = [(i, p) for i, p in pts if p[0] == s]
        for a in range(0, len(sel), size):
            out.append((s, sel[a:a + size]))
    return out


def run_sweep(config, grid: Grid, data=(), scheduler: str | None = None, workers: int | None = None,
              progress: bool = True, verify: bool = True, console=None) -> SweepResult:
    """Run the whole sweep (see the module docstring); returns a
    :class:`SweepResult` (nothing is written)."""
    from .. import data as _data
    from ...core import model as _model
    from ...core import spec as _spec

    grid.validate()
    if grid.cpu:
        grid = replace(grid, cpu=check_cpu(grid.cpu))
    t_all = time.perf_counter()
    spec, h = _spec.load(config)
    spec_text = Path(config).read_text(encoding="utf-8")
    name = Path(config).name
    mdl = _model.build(spec)
    for r in grid.realizations:  # the spec options must accept every grid value
        speed_spec(spec, 1.0, realization=r)
    logs = []
    for p in data:
        lg = _data.load_log(p, [s.name for s in mdl.inputs], mdl.ambient_value)
        bad = np.unique(lg.mode[lg.mode >= mdl.n_modes])
        if bad.size:
            raise DesignError(f"{lg.name}: mode ids {bad.tolist()} not in the model "
                              f"(0..{mdl.n_modes - 1}: {', '.join(mdl.mode_names)})")
        logs.append(lg)
    if grid.datasets == 0:
        if not logs:
            raise DesignError("nothing to simulate: --datasets 0 and no --data logs")
        grid = replace(grid, noise=(0.0,), adc_bits=(0,))   # logs carry their own noise and ADC
    traj = make_trajectories(mdl, grid)
    log_traj = log_trajectories(logs)
    load = sum(t.B * t.K for t in (traj, log_traj) if t is not None)
    n_pts = len(grid.points())
    n_rows = n_pts * len(grid.conditions())
    groups, rows, points = {}, [], []
    sim_steps, t_tasks = 0, 0.0
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = console or Console(stderr=True)
    with executor_for(scheduler, workers) as (ex, kind, put):
        tasks = _chunks(grid, load)
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, disable=not progress, transient=False) as bar:
            t_design = bar.add_task("design (one per speed)", total=len(grid.speeds))
            futs = {ex.submit(design_group, spec_text, name, s): s for s in grid.speeds}
            for f in as_completed(futs):
                g = f.result()
                groups[g.speed] = g
                bar.advance(t_design)
            t_pts = bar.add_task("points x conditions", total=n_rows)
            traj_ref, log_ref = put(traj), put(log_traj)
            futs = {ex.submit(run_chunk, spec_text, name, groups[s], pts, traj_ref, log_ref, grid): i
                    for i, (s, pts) in enumerate(tasks)}
            for f in as_completed(futs):
                out = f.result()
                rows.extend(out["rows"])
                points.extend(out["points"])
                sim_steps += out["sim_steps"]
                t_tasks += out["seconds"]
                bar.advance(t_pts, len(out["rows"]))
    rows.sort(key=lambda r: (r["point"], grid.conditions().index((r["noise_c"], r["adc_bits"]))))
    points.sort(key=lambda p: p["point"])
    wall = time.perf_counter() - t_all
    res = SweepResult(config=str(config), spec_text=spec_text, spec_name=name, grid=grid, rows=rows,
                      points=points, groups=groups, traj=traj, log_traj=log_traj, model=mdl)
    res.meta = {
        "executor": kind, "points": n_pts, "rows": n_rows,
        "trajectories": sum(t.B for t in (traj, log_traj) if t is not None),
        "steps_per_set": grid.steps, "logs": [lg.name for lg in logs], "spec_hash": h,
        "design_seconds": {str(s): groups[s].seconds for s in grid.speeds},
        "wall_seconds_sweep": wall, "task_seconds": t_tasks, "sim_steps": sim_steps,
        "gramian": "dwell-weighted per-mode observability Gramians of the quantized F_hat_k "
                   "(plus the read-out requantization)",
        "cpu": grid.cpu,
    }
    from .recommend import recommend, verify_recommendation  # noqa: the recommendation reads SweepResult

    res.recommendation = recommend(rows, grid)
    if verify and res.recommendation and res.recommendation.get("config"):
        res.verification = verify_recommendation(res)
    res.meta["wall_seconds"] = time.perf_counter() - t_all
    return res


def _nominal(res: SweepResult) -> dict:
    g = res.grid
    rec = (res.recommendation or {}).get("config") or {}
    return {"speed": rec.get("speed", 1.0 if 1.0 in g.speeds else g.speeds[len(g.speeds) // 2]),
            "state_bits": rec.get("state_bits", max(g.state_bits)),
            "adc_bits": rec.get("adc_bits", g.adc_bits[-1]),
            "noise_c": max(g.noise)}


def _rows(res, **kw):
    return [r for r in res.rows if all(r[k] == v for k, v in kw.items())]
