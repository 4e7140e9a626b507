"""Run a built observer on an operation log (``pydesign simulate``, the
demo and the Python API's :func:`pydesign.simulate`).

Three backends compute the same estimate: ``float`` (float64, unquantized
gains), ``fixed`` (the bit-exact integer model, ``core.reference``) and
``c`` (the generated C compiled on the host, which needs a C compiler).
Before it runs, the log is checked against the design: mode ids must exist
and every sample must lie in the declared ranges (heaters, sensor, runtime
ambient), because the certificate's state bounds hold only there.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DesignError
from . import data

BACKENDS = ("float", "fixed", "c")


@dataclass(frozen=True)
class Replay:
    """An observer run on one log.

    Attributes
    ----------
    log : data.Log
        The log (arrays (N,); ``u`` (N, m)).
    backend : str
        ``"float"``, ``"fixed"`` or ``"c"``.
    estimate : numpy.ndarray
        (N,) estimated temperature [degC] before each step's update (the
        ``<prefix>_estimate`` convention).
    sat_count : int or None
        Saturations counted by the fixed-point backends (None for float).
    """

    log: data.Log
    backend: str
    estimate: np.ndarray
    sat_count: int | None

    def rms_error(self) -> float | None:
        """RMS of estimate - thermocouple [degC], or None without truth."""
        t = self.log.theta_true
        return None if t is None else float(np.sqrt(np.mean((self.estimate - t) ** 2)))


def check_log(mdl, log: data.Log) -> None:
    """Refuse a log the model ``mdl`` (:class:`~pydesign.core.model.SwitchedModel`,
    available before the design is built) does not cover: unknown mode ids,
    samples outside the declared ranges (counted per signal, first line named).

    Raises
    ------
    DesignError
        One line naming the signal, the count, the first offending line and
        the design-file key to widen.
    """
    bad = np.unique(log.mode[log.mode >= mdl.n_modes])
    if bad.size:
        raise DesignError(f"{log.name}: mode ids {bad.tolist()} not in the model "
                          f"(0..{mdl.n_modes - 1}: {', '.join(mdl.mode_names)})")
    checks = [(f"input {s.name}", log.u[:, i], s, "the input's min/max") for i, s in enumerate(mdl.inputs)]
    checks.append(("sensor", log.y, mdl.sensor, "[sensor] min/max"))
    if mdl.ambient_runtime:
        checks.append(("ambient", log.ambient, mdl.ambient, "[ambient] min/max"))
    found = []
    for what, x, sig, key in checks:
        out = np.flatnonzero((x < sig.lo) | (x > sig.hi))
        if out.size:
            i = int(out[0])
            found.append(f"{what}: {out.size} of {len(x)} samples outside [{sig.lo:g}, {sig.hi:g}] {sig.unit} "
                         f"(first {x[i]:.6g} at line {i + 2}; widen {key} if real)")
    if found:
        raise DesignError(f"{log.name}: {'; '.join(found)}; the certificate covers only the declared ranges")


def run(result, log: data.Log, backend: str = "fixed") -> Replay:
    """Run the observer of ``result`` on ``log`` (after :func:`check_log`).

    Parameters
    ----------
    result : PipelineResult
        From :func:`pydesign.build`.
    log : data.Log
        From :func:`pydesign.load_log`.
    backend : {"fixed", "float", "c"}
        ``c`` compiles the generated C on the host (a C compiler is needed).

    Returns
    -------
    Replay

    Raises
    ------
    DesignError
        Unknown backend, a log outside the design (see :func:`check_log`), no
        C compiler for ``backend="c"``.
    """
    if backend not in BACKENDS:
        raise DesignError(f"backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    check_log(result.model, log)
    est, info = estimate(result, log, backend)
    return Replay(log=log, backend=backend, estimate=est, sat_count=info.get("sat_count"))


def estimate(result, log: data.Log, backend: str) -> tuple[np.ndarray, dict]:
    """The estimate [degC] (N,) and ``{"sat_count": int}`` for the
    fixed-point backends (``{}`` for float); no log checks."""
    from ..core import reference

    q = result.quantized
    if backend == "float":
        est, _ = reference.run_float(q, float(log.y[0]), log.mode, log.u, log.y, log.ambient)
        return est, {}
    u, y = data.api_inputs(q, log)
    y0i = int(y[0])
    if backend == "fixed":
        tr = reference.run_fixed(q, y0i, log.mode, u, y)
        return np.ldexp(tr.est.astype(float), -q.f_T), {"sat_count": tr.sat_count}
    from ..codegen import emit
    from ..verify import check

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "obs"
        emit.write(result, out, allow_uncertified=True)
        obs = check.HostObserver(out)
        est, _, sat, _ = obs.run(y0i, log.mode, u, y)
    return np.ldexp(est.astype(float), -q.f_T), {"sat_count": sat}


def columns(result, rep: Replay) -> dict:
    """The output table of ``pydesign simulate``: column name -> (N,) array."""
    log, inputs = rep.log, result.model.inputs
    cols = {"t_s": log.t, "mode": log.mode}
    for i, s in enumerate(inputs):
        cols["u_w" if len(inputs) == 1 else f"u_{s.name}"] = log.u[:, i]
    cols["y_sensor_c"] = log.y
    if log.theta_true is not None:
        cols["theta_true_c"] = log.theta_true
    cols["ambient_c"] = log.ambient
    cols["theta_est_c"] = rep.estimate
    return cols
