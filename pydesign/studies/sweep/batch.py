"""The bit-exact integer model of the generated C, vectorized across the
points of a chunk and all trajectories (:func:`simulate_batch`); the Python
loop runs over time steps only. numpy int64 is exact here because
``quantize.py`` proves for every row that ``sum |c_j| max|v_j| + 2^(s-1)``
stays below 2**63 (the run checks each accumulator against that bound and
counts violations as ``overflow_count``, which must be 0). A float64 run
with the *quantized* coefficients isolates the roundoff noise; a float64
run with the unquantized coefficients gives the fixed-vs-float error.
(One trajectory, one point: ``core/reference.py``, which the tests hold
this to bit for bit.)"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.fixedpoint import INT32_MAX, INT32_MIN

@dataclass(frozen=True)
class BatchRun:
    """Result of :func:`simulate_batch` for P points x B trajectories.

    est : (P, B, K) int64, estimates in Q(f_T) before each step (bit-exact
        with ``reference.run_fixed`` / the generated C).
    est_q : (P, B, K) float64 [degC], float64 run of the quantized
        coefficients on the same integer inputs (no rounding of states).
    est_f : (B, K) float64 [degC] or None, float64 run of the unquantized
        observer ``(F, G)`` on the physical inputs (``reference.run_float``).
    sat : (P, B) int, state saturations (init included) = the C sat_count.
    overflow : (P, B) int, accumulators above their proven bound (0).
    x_final : (P, B, n) int64, state after the last step.
    """

    est: np.ndarray
    est_q: np.ndarray
    est_f: np.ndarray | None
    sat: np.ndarray
    overflow: np.ndarray
    x_final: np.ndarray


def simulate_batch(qs, modes: np.ndarray, w: np.ndarray, y0: np.ndarray, F=None, G=None,
                   w_phys: np.ndarray | None = None, y0_phys: np.ndarray | None = None,
                   block: int = 128) -> BatchRun:
    """Bit-exact integer model of ``init`` + K ``step`` calls for every
    point ``qs[p]`` (``quantize.Quantized``, same model and input formats)
    and every trajectory ``b``, vectorized across both; the Python loop is
    over time steps only.

    modes (B, K) valid mode ids;  w (B, K, m + 2) int64 operand inputs
    ``[u, y, a]`` (:func:`int_inputs`), or (P, B, K, m + 2) when the points'
    heater formats differ;  y0 (B,) int64 first reading.
    F (M, n, n), G (M, n, m + 2), w_phys (B, K, m + 2), y0_phys (B,):
    optional unquantized float reference (physical inputs).

    Exactness: every partial sum is bounded by ``acc_bound`` < 2**63
    (``quantize.py``), so int64 products and sums equal the C's."""
    from ...core.reference import init_state

    q0 = qs[0]
    P = len(qs)
    B, K = modes.shape
    n, M = q0.n_states, q0.n_modes
    per_point = w.ndim == 4
    for q in qs:
        fu, fu0 = (() if per_point else tuple(q.f_u)), (() if per_point else tuple(q0.f_u))
        if (q.n_states, q.n_modes, q.f_T, fu, q.ambient_runtime, q.ambient_const,
                q.estimate_index) != (n, M, q0.f_T, fu0, q0.ambient_runtime, q0.ambient_const,
                                      q0.estimate_index):
            raise ValueError("simulate_batch: points must share the model and input formats")
    off = int(getattr(q0, "y_offset", 0))
    if any(int(getattr(q, "y_offset", 0)) != off for q in qs):
        raise ValueError("simulate_batch: points must share the sensor offset")
    if off:   # the step's input is sat32(y - offset) (reference.run_fixed); init_state does y0
        m_y = w.shape[-1] - 2
        w = np.array(w, dtype=np.int64, copy=True)
        w[..., m_y] -= off
        if w[..., m_y].min() < INT32_MIN or w[..., m_y].max() > INT32_MAX:
            raise ValueError("simulate_batch: a reading minus the sensor offset leaves int32")
        if w_phys is not None:
            w_phys = np.array(w_phys, dtype=float, copy=True)
            w_phys[..., m_y] -= off * 2.0 ** -q0.f_T
        if y0_phys is not None:
            y0_phys = np.asarray(y0_phys, float) - off * 2.0 ** -q0.f_T
    W4 = w if per_point else w[None]                                   # (P or 1, B, K, nw)
    if modes.size and (modes.min() < 0 or modes.max() >= M):
        raise ValueError("simulate_batch: invalid mode ids")
    coef = np.stack([q.coef for q in qs]).astype(np.int64)              # (P, M, n, nv)
    Cx, Cu = coef[..., :n], coef[..., n:]
    shift = np.stack([q.shift for q in qs]).astype(np.int64)            # (P, M, n)
    bias = np.left_shift(np.int64(1), shift - 1)
    accb = np.array([[[int(v) for v in row] for row in q.acc_bound] for q in qs], dtype=np.int64)
    dm = np.array([q.realization == "delta" for q in qs], dtype=np.int64)[:, None, None]
    dmf = dm.astype(float)
    ws = np.array([q.state_width for q in qs], dtype=np.int64)
    lo = (-(np.int64(1) << (ws - 1)))[:, None, None]
    hi = ((np.int64(1) << (ws - 1)) - 1)[:, None, None]
    # exact dyadic coefficient values (the state columns hold F - I for delta)
    Wq = np.stack([np.ldexp(q.coef.astype(float), (q.fv[None, None, :] - q.f_x[None, :, None]
                                                    - q.shift[:, :, None]).astype(np.int64)) for q in qs])
    Wqx, Wqu = Wq[..., :n], Wq[..., n:]
    fv_in = np.stack([q.fv[n:] for q in qs]) if per_point else q0.fv[n:][None]   # (P or 1, nw)
    wq = np.ldexp(W4.astype(float), -fv_in[:, None, None, :].astype(np.int64))    # exact
    nw = W4.shape[3]
    e = q0.estimate_index
    fe = np.array([int(q.f_x[e]) for q in qs], dtype=np.int64)
    dd = fe - q0.f_T
    dpos, dneg = np.maximum(dd, 0)[:, None, None], np.maximum(-dd, 0)[:, None, None]
    rb = np.where(dpos > 0, np.left_shift(np.int64(1), np.maximum(dpos - 1, 0)), 0)
    lim = np.left_shift(np.int64(1), 62 - np.minimum(dneg, 62))

    def readout(xe):                                   # requantize(x_e, f_x[e], f_T, 32)
        r = (xe + rb) >> dpos
        r = np.clip(r, -lim, lim - 1) << dneg
        return np.clip(r, INT32_MIN, INT32_MAX)

    X = np.empty((P, B, n), dtype=np.int64)
    sat0 = np.zeros((P, B), dtype=np.int64)
    for p, q in enumerate(qs):
        for b in range(B):
            X[p, b], sat0[p, b] = init_state(q, int(y0[b]))
    fx = np.stack([q.f_x for q in qs]).astype(np.int64)[:, None, :]
    Xq = np.ldexp(X.astype(float), -fx)
    xe = np.empty((K, P, B), dtype=np.int64)          # x_e before each step
    est_q = np.empty((K, P, B))
    sat = np.zeros((P, B, n), dtype=np.int64)
    ovf = np.zeros((P, B, n), dtype=np.int64)
    any_delta = bool(dm.any())
    use_f = F is not None
    if use_f:
        Xf = np.repeat(np.asarray(y0_phys, float)[:, None], n, axis=1)
        est_f = np.empty((K, B))
        F = np.asarray(F, float)
        G = np.asarray(G, float)
    # Block layout (Kb, P, B, ...): the per-step slices are contiguous.
    for k0 in range(0, K, block):
        k1 = min(K, k0 + block)
        mb = modes[:, k0:k1].T                                          # (Kb, B)
        Ax = np.ascontiguousarray(Cx.transpose(1, 0, 2, 3)[mb])          # (Kb, B, P, n, n)
        Ax = np.ascontiguousarray(Ax.transpose(0, 2, 1, 3, 4))           # (Kb, P, B, n, n)
        tp = lambda a: np.ascontiguousarray(a.transpose(1, 0, 2)[mb].transpose(0, 2, 1, 3))  # noqa: E731
        Ub = tp(bias)                                                   # (Kb, P, B, n)
        Uq = np.zeros(Ub.shape)
        wk = W4[:, :, k0:k1].transpose(2, 0, 1, 3)                      # (Kb, P or 1, B, nw)
        wqk = wq[:, :, k0:k1].transpose(2, 0, 1, 3)
        for j in range(nw):
            Ub += tp(Cu[..., j]) * wk[..., j, None]
            Uq += tp(Wqu[..., j]) * wqk[..., j, None]
        Sb = tp(shift)
        ABb = tp(accb)
        Aq = np.ascontiguousarray(Wqx.transpose(1, 0, 2, 3)[mb].transpose(0, 2, 1, 3, 4))
        if use_f:
            Af = F[mb]                                                  # (Kb, B, n, n)
            Uf = np.zeros((k1 - k0, B, n))
            wpk = w_phys[:, k0:k1].transpose(1, 0, 2)
            for j in range(nw):
                Uf += G[..., j][mb] * wpk[:, :, None, j]
        for kk in range(k1 - k0):
            k = k0 + kk
            xe[k] = X[:, :, e]
            est_q[k] = Xq[:, :, e]
            acc = np.matmul(Ax[kk], X[..., None])[..., 0]
            acc += Ub[kk]
            ovf += np.abs(acc) > ABb[kk]
            Xn = acc >> Sb[kk]
            if any_delta:
                Xn += X * dm
            X = np.minimum(np.maximum(Xn, lo), hi)
            sat += X != Xn
            Xqn = np.einsum("pbij,pbj->pbi", Aq[kk], Xq) + Uq[kk]
            if any_delta:
                Xqn += Xq * dmf
            Xq = Xqn
            if use_f:
                est_f[k] = Xf[:, e]
                Xf = np.einsum("bij,bj->bi", Af[kk], Xf) + Uf[kk]
    est = readout(xe.transpose(1, 2, 0))
    return BatchRun(est=est, est_q=est_q.transpose(1, 2, 0), est_f=est_f.T if use_f else None,
                    sat=sat0 + sat.sum(-1), overflow=ovf.sum(-1), x_final=X)


