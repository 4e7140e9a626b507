"""Python references of the generated observer.

* :func:`run_fixed` -- the bit-exact integer model of the generated C
  (arithmetic contract: ``fixedpoint.py`` / ``c_runtime/pd_fixed.h``).
  numpy int64 is used only because no accumulation can exceed int64
  (``fixedpoint.acc_bound``: every int32 operand, every state in range;
  chosen so by ``quantize.py``, re-proved by ``emit``).
* :func:`run_float` -- float64 of the same discrete observer with the
  unquantized matrices, to measure the quantization error.
* :func:`run_real` -- the bit-exact model of the float32 backend
  (``pydesign generate --backend float32``): numpy float32 in the C code's
  operation order (also float64, for the bench's double implementation).

Sensor offset (``[sensor] offset``, ``q.y_offset`` in Q(f_T)): every
reading, ``init``'s ``y0`` included, enters as ``sat32(y - y_offset)``
(a saturation is counted); 0 leaves the reading as it is.

Trajectory convention (the same as the C trajectory harness): after
``init(y0)``, for k = 0..N-1 the estimate *before* step k is recorded
(``est[k]`` is the estimate of the temperature at time ``t_k`` from data up
to ``t_{k-1}``), then ``step(mode[k], u[k], y[k])`` runs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fixedpoint import INT32_MAX, INT32_MIN, innovation, requantize, round_shift, saturate, saturate_array
from .quantize import Quantized

ERR_MODE = -1


@dataclass(frozen=True)
class FixedTrace:
    """Result of :func:`run_fixed`.

    est : (N,) int64, estimates in Q(f_T) before each step.
    x : (N + 1, n) int64, state before each step and after the last.
    sat_count : int, saturations (all narrowings, init included).
    status : (N,) int, step return codes (0 or ERR_MODE).
    """

    est: np.ndarray
    x: np.ndarray
    sat_count: int
    status: np.ndarray


def corrected(q: Quantized, y: int) -> tuple[int, int]:
    """The observer's input ``sat32(y - y_offset)`` of a reading ``y``
    (Q(f_T)); returns (value, saturations). C: ``pd_sat((int64_t)y -
    OFFSET, 32u, &count)``, only when the offset is not 0."""
    off = int(getattr(q, "y_offset", 0))
    if off == 0:
        return int(y), 0
    v, c = saturate(int(y) - off, 32)
    return v, int(c)


def init_state(q: Quantized, y0: int) -> tuple[np.ndarray, int]:
    """All states at the (offset-corrected) sensor reading ``y0`` (Q(f_T));
    returns (x, sat)."""
    x = np.zeros(q.n_states, dtype=np.int64)
    y0, sat = corrected(q, y0)
    for j in range(q.n_states):
        x[j], c = requantize(int(y0), q.f_T, int(q.f_x[j]), q.state_width)
        sat += int(c)
    return x, sat


def estimate(q: Quantized, x: np.ndarray) -> int:
    """Estimated temperature in Q(f_T) (int32, saturated, not counted)."""
    e = q.estimate_index
    return requantize(int(x[e]), int(q.f_x[e]), q.f_T, 32)[0]


def run_fixed(q: Quantized, y0: int, modes: np.ndarray, u: np.ndarray,
              y: np.ndarray) -> FixedTrace:
    """Bit-exact model of ``init`` + N calls of ``step``.

    modes : (N,) ints (any value; invalid ones return ERR_MODE, no change).
    u : (N, q.n_api_inputs) int32 inputs in declared order (heaters, then
        ambient when it is a runtime input), in their Q formats.
    y : (N,) int32 sensor readings in Q(f_T).

    ``scaling = "split"`` (``q.nu_state >= 0``, quantize.py): the operand
    after the heaters is the innovation ``nu = sat32(y - x_s 2**(f_T -
    f_x[s]))`` (``fixedpoint.innovation``, a clamp counted) and the rows use
    ``split_coef << split_exp``; otherwise the same contract.
    """
    modes = np.asarray(modes, dtype=np.int64)
    u = np.asarray(u, dtype=np.int64).reshape(len(modes), q.n_api_inputs)
    y = np.asarray(y, dtype=np.int64)
    for arr in (u, y):
        if arr.size and (arr.min() < INT32_MIN or arr.max() > INT32_MAX):
            raise ValueError("inputs must be int32")
    N, n, m = len(modes), q.n_states, q.n_heaters
    x, sat = init_state(q, int(y0))
    xs = np.empty((N + 1, n), dtype=np.int64)
    est = np.empty(N, dtype=np.int64)
    status = np.zeros(N, dtype=np.int64)
    v = np.empty(n + m + 2, dtype=np.int64)
    bias = (np.int64(1) << (q.shift - 1)).astype(np.int64)
    split = getattr(q, "nu_state", -1) >= 0
    if split:   # innovation form (quantize "split"): v[n + m] = nu = sat32(y - x_s 2^(f_T - f_x[s]))
        from .quantize import split_effective

        coef = split_effective(q.split_coef, q.split_exp)
        s_y = int(q.nu_state)
        nu_d = q.f_T - int(q.f_x[s_y])
    else:
        coef = q.coef.astype(np.int64)
    shift = q.shift.astype(np.int64)
    amb_const = np.int64(q.ambient_const)
    delta = q.realization == "delta"
    off = int(getattr(q, "y_offset", 0))
    if off:   # sat32(y - offset), as the C code does before using y
        yc = y - off
        sat_y = (yc < INT32_MIN) | (yc > INT32_MAX)
        y = np.clip(yc, INT32_MIN, INT32_MAX)
    for k in range(N):
        xs[k] = x
        est[k] = estimate(q, x)
        mk = int(modes[k])
        if mk < 0 or mk >= q.n_modes:
            status[k] = ERR_MODE
            continue
        v[:n] = x
        v[n:n + m] = u[k, :m]
        v[n + m] = y[k]
        if off and sat_y[k]:
            sat += 1
        if split:
            v[n + m], c = innovation(int(y[k]), int(x[s_y]), nu_d)
            sat += int(c)
        v[n + m + 1] = u[k, m] if q.ambient_runtime else amb_const
        acc = coef[mk] @ v
        inc = (acc + bias[mk]) >> shift[mk]
        x, c = saturate_array(x + inc if delta else inc, q.state_width)
        sat += c
    xs[N] = x
    return FixedTrace(est=est, x=xs, sat_count=sat, status=status)


def run_float(q: Quantized, y0: float, modes: np.ndarray, u: np.ndarray,
              y: np.ndarray, a: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """float64 observer with the unquantized ``F_k``, ``G_k``.

    Physical units: u (N, m) heater powers, y (N,) [degC], a (N,) or a
    scalar ambient [degC]. Returns ``(est (N,), x (N + 1, n))`` with the
    same before-step convention as :func:`run_fixed`; the sensor offset
    (``q.y_offset``) is subtracted from ``y0`` and ``y`` (no saturation)."""
    modes = np.asarray(modes, dtype=np.int64)
    N, n = len(modes), q.n_states
    u = np.asarray(u, dtype=float).reshape(N, q.n_heaters)
    off = int(getattr(q, "y_offset", 0)) * 2.0 ** -q.f_T
    y = np.asarray(y, dtype=float) - off
    y0 = float(y0) - off
    a = np.broadcast_to(np.asarray(a, dtype=float), (N,))
    x = np.full(n, float(y0))
    xs = np.empty((N + 1, n))
    w = np.empty(q.n_heaters + 2)
    for k in range(N):
        xs[k] = x
        w[:-2] = u[k]
        w[-2] = y[k]
        w[-1] = a[k]
        x = q.F[modes[k]] @ x + q.G[modes[k]] @ w
    xs[N] = x
    return xs[:N, q.estimate_index], xs


# ----------------------------------------------------------- float32
@dataclass(frozen=True)
class RealTrace:
    """Result of :func:`run_real` (float32 / float64 backends).

    est : (N,) estimates before each step;  x : (N + 1, n) states;
    status : (N,) step return codes (0 or ERR_MODE)."""

    est: np.ndarray
    x: np.ndarray
    status: np.ndarray


def real_tables(F: np.ndarray, G: np.ndarray, dtype=np.float32) -> np.ndarray:
    """Coefficient tables of the float backends, (M, n, nv) in ``dtype``:
    ``[F_k - I, G_k]`` (delta form: ``x += (F - I) x + G w``), each entry the
    float64 design value rounded once to ``dtype`` (round to nearest even).
    ``emit.py`` writes exactly these values as hexadecimal C literals."""
    F, G = np.asarray(F, np.float64), np.asarray(G, np.float64)
    n = F.shape[1]
    return np.concatenate([F - np.eye(n), G], axis=2).astype(dtype)


def run_real(coef: np.ndarray, estimate_index: int, y0, modes: np.ndarray, u: np.ndarray,
             y: np.ndarray, ambient=None, y_offset=None) -> RealTrace:
    """Bit-exact model of the float32 (or float64) C observer, in the
    C code's operation order, every operation rounded to ``coef.dtype``::

        v = [x_0..x_{n-1}, u_0..u_{m-1}, y, a]
        acc_i = 0;  for j = 0..nv-1: acc_i = acc_i + c[i][j] * v[j]
        x_i  <- x_i + acc_i            (all rows from the old state)

    numpy elementwise multiply and add of float32 arrays are single
    IEEE-754 operations (no fused multiply-add), as the C code compiled
    with ``-ffp-contract=off`` and FLT_EVAL_METHOD 0 (SSE, ARM FPv4-SP).

    coef : (M, n, nv) from :func:`real_tables`.  u : (N, nu) inputs in
    the C API order (heaters, then the ambient when it is a runtime
    input); ``ambient`` : the constant ambient [degC] when it is not;
    ``y_offset`` : the sensor offset [degC] (None: none), subtracted from
    ``y0`` and every ``y`` in ``coef.dtype`` (one rounded operation, as the
    C code's ``y - OFFSET``).
    Invalid modes return ERR_MODE and leave the state untouched."""
    dt = coef.dtype.type
    M, n, nv = coef.shape
    modes = np.asarray(modes, dtype=np.int64)
    N = len(modes)
    u = np.asarray(u, dtype=dt).reshape(N, -1)
    y = np.asarray(y, dtype=dt)
    cols = [np.ascontiguousarray(coef[:, :, j]) for j in range(nv)]   # (M, n) per operand
    if y_offset is not None:
        off = dt(y_offset)
        y0 = dt(dt(y0) - off)
        y = (y - off).astype(dt)
    x = np.full(n, dt(y0), dtype=dt)
    xs = np.empty((N + 1, n), dtype=dt)
    status = np.zeros(N, dtype=np.int64)
    m = nv - n - 2
    amb = None if ambient is None else dt(ambient)
    v = np.empty(nv, dtype=dt)
    with np.errstate(over="ignore", invalid="ignore"):     # inf/NaN propagate as in C
        for k in range(N):
            xs[k] = x
            mk = int(modes[k])
            if mk < 0 or mk >= M:
                status[k] = ERR_MODE
                continue
            v[:n] = x
            v[n:n + m] = u[k, :m]
            v[n + m] = y[k]
            v[n + m + 1] = u[k, m] if amb is None else amb
            acc = np.zeros(n, dtype=dt)
            for j in range(nv):
                acc = acc + cols[j][mk] * v[j]
            x = x + acc
    xs[N] = x
    return RealTrace(est=xs[:N, estimate_index].copy(), x=xs, status=status)


# round_shift is re-exported for callers that mirror single operations.
__all__ = ["FixedTrace", "ERR_MODE", "corrected", "init_state", "estimate", "run_fixed", "run_float", "round_shift",
           "RealTrace", "real_tables", "run_real"]
