"""Quantization sweep throughput (issue 4), printed as Markdown tables.

Run:  .venv/bin/python bench/bench_sweep.py [--workers N] [--quick]   (about 1 min on 2 cores)

1. End to end: ``sweep.run_sweep`` on examples/fuser.toml, 10^4 steps per
   simulated data set, 3 data sets per (noise, ADC) condition: points/s
   (point = speed x realization x coef bits x state bits, each evaluated under
   every condition, i.e. on 3 x 4 = 12 trajectories of 10^4 steps), rows/s
   (point x condition) and the split design / points phase.
2. Simulation engine alone, one chunk of 16 points x 12 trajectories x 10^4
   steps: the vectorized bit-exact integer model (``sweep.simulate_batch``) vs
   the Python per-step reference (``reference.run_fixed``) vs the generated C
   (one cffi call per trajectory), in trajectory-steps/s, all bit-identical.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pydesign.verify import check
from pydesign.codegen import emit
from pydesign.core import reference
from pydesign.studies import sweep  # noqa: E402
from pydesign.core import spec as _spec  # noqa: E402

CFG = ROOT / "examples" / "fuser.toml"


def end_to_end(workers: int, quick: bool) -> None:
    grid = sweep.Grid(coef_bits=(8, 10, 12, 14, 16, 20, 24, 32), state_bits=(16, 24, 32),
                      speeds=(0.25, 0.5, 1.0, 2.0) if not quick else (0.5, 1.0),
                      noise=(0.1, 0.5), adc_bits=(10, 12), datasets=3, steps=10_000)
    res = sweep.run_sweep(CFG, grid, workers=workers, progress=False, verify=False)
    m = res.meta
    t_design = max(m["design_seconds"].values())
    wall = m["wall_seconds_sweep"]
    print("## End to end: `sweep.run_sweep`, examples/fuser.toml, 10^4 steps per data set\n")
    print("| figure | value |\n|---|---|")
    print(f"| executor | {m['executor']} |")
    print(f"| grid | {len(grid.speeds)} speeds x 2 realizations x {len(grid.coef_bits)} coef bits x "
          f"{len(grid.state_bits)} state bits = {m['points']} points; x {len(grid.conditions())} (noise, ADC) = "
          f"{m['rows']} rows |")
    print(f"| trajectories per point | {m['trajectories']} x {grid.steps} steps |")
    print(f"| wall time | {wall:.1f} s (slowest design {t_design:.1f} s; designs run in parallel) |")
    print(f"| **points/s** | **{m['points'] / wall:.1f}** |")
    print(f"| rows/s | {m['rows'] / wall:.1f} |")
    print(f"| simulated trajectory-steps | {m['sim_steps']:,} ({m['sim_steps'] / wall / 1e6:.2f} M/s over the wall "
          f"time) |")
    print(f"| task CPU time (sum over tasks) | {m['task_seconds']:.1f} s |\n")


def engine() -> None:
    spec, _ = _spec.load(CFG)
    group = sweep.design_group(CFG.read_text(), CFG.name, 1.0)
    grid = sweep.Grid(noise=(0.1, 0.5), adc_bits=(10, 12), datasets=3, steps=10_000)
    traj = sweep.make_trajectories(group.sampled.model, grid)
    results = []
    for real in ("shift", "delta"):
        for cb in (12, 16, 24, 32):
            for sb in (24, 32):
                r, _ = sweep.quantize_point(spec, group, real, cb, sb)
                results.append(r)
    qs = [r.quantized for r in results]
    w, y0 = sweep.int_inputs(qs[0], traj)
    t = time.perf_counter()
    run = sweep.simulate_batch(qs, traj.modes, w, y0)
    t_batch = time.perf_counter() - t
    steps_batch = len(qs) * traj.B * traj.K
    q = qs[-1]
    m = q.n_heaters
    u_api = np.concatenate([w[:, :, :m], w[:, :, -1:]], axis=2) if q.ambient_runtime else w[:, :, :m]
    t = time.perf_counter()
    ref = reference.run_fixed(q, int(y0[0]), traj.modes[0], u_api[0], w[0, :, m])
    t_ref = time.perf_counter() - t
    assert np.array_equal(ref.est, run.est[-1, 0])
    with tempfile.TemporaryDirectory() as tmp:
        emit.write(results[-1], Path(tmp) / "obs")
        host = check.HostObserver(Path(tmp) / "obs")
        t = time.perf_counter()
        est_c = [host.run(int(y0[b]), traj.modes[b], u_api[b], w[b, :, m])[0] for b in range(traj.B)]
        t_c = time.perf_counter() - t
    assert all(np.array_equal(e, run.est[-1, b]) for b, e in enumerate(est_c))
    rb, rr, rc = steps_batch / t_batch, traj.K / t_ref, traj.B * traj.K / t_c
    print(f"## Simulation engine: {len(qs)} points x {traj.B} trajectories x {traj.K} steps (one chunk), "
          "bit-identical results\n")
    print("| implementation | trajectory-steps/s | vs Python loop |\n|---|---|---|")
    print(f"| `simulate_batch` (numpy, vectorized over points and trajectories) | {rb:,.0f} | {rb / rr:,.0f}x |")
    print(f"| `reference.run_fixed` (Python loop per step, one point) | {rr:,.0f} | 1x |")
    print(f"| generated C via cffi (one call per trajectory, one point; plus ~1 s gcc per point) | {rc:,.0f} | "
          f"{rc / rr:,.0f}x |")
    print(f"\nbatch engine: {t_batch:.2f} s for the chunk = {t_batch / len(qs) * 1e3:.0f} ms per point "
          f"({traj.B} x {traj.K} steps), float64 references excluded")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="two speeds only")
    a = ap.parse_args()
    end_to_end(a.workers or 2, a.quick)
    engine()


if __name__ == "__main__":
    main()
