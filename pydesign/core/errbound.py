"""The fixed-vs-float error of the quantized observer: its error system,
certified bounds and an adversarial search (used by ``certify.py``).

With the float observer ``x+ = F_k x + G_k w`` and the fixed-point one
``xh+ = F_hat_k xh + G_hat_k w + r`` (``r``: the rounding of each row, in
``[-LSB/2, LSB/2)`` of its state), the error ``e = xh - x`` obeys::

    z = [x; e],   z+ = A_k z + B_k [w; r]
    A_k = [[F_k, 0], [F_hat_k - F_k, F_hat_k]],   B_k = [[G_k, 0], [G_hat_k - G_k, I]]

started at ``x0 = y0 1`` and ``e0`` within the init requantization (half an
LSB of the states narrower than Q(f_T)). The coefficient error is driven by
the float state itself, so bounding it through a box on ``|x|`` (the old
``quantize.fixed_float_error``) multiplies the state bound by the
coefficient error at every step; here the whole error system is bounded
instead:

* :func:`mode_l1` -- per mode, the exact worst-case peak of ``e_i`` (the
  l1 norm of the error system's impulse response over the input box, the
  start and the rounding), with a certified tail: the smallest valid bound
  when that mode is held, and THE bound of a one-mode observer.
* :func:`switched_bound` -- any switching: a verified invariant ellipsoid
  of the error system common to all modes (S-procedure over the input box,
  ``quantize._EllipsoidSDP`` generalised to a start segment and output
  directions), checked with ``eigvalsh``.
* :func:`adversarial` -- a lower bound: the worst mode sequence and
  bang-bang inputs for ``+-e_est`` by the maximum principle on the error
  system (the rounding left out: the firmware, not an adversary, chooses
  it), replayed through the bit-exact integer model against the float
  observer. The true supremum lies between it and the certified bound.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


_BLAS = []


def _one_blas_thread(fn):
    """Run ``fn`` with single-threaded BLAS (as ``sdp`` does): its products
    are small to mid-size (2n <= 80 rows), and multi-threaded OpenBLAS is
    5-40x slower on them when the cores are shared (measured 2026-12-17).
    The results do not depend on it."""
    import functools

    @functools.wraps(fn)
    def run(*args, **kwargs):
        if not _BLAS:                      # the library scan once per process
            from threadpoolctl import ThreadpoolController

            _BLAS.append(ThreadpoolController())
        with _BLAS[0].limit(limits=1, user_api="blas"):
            return fn(*args, **kwargs)
    return run


@dataclass(frozen=True)
class ErrorSystem:
    """Augmented error system (module docstring).

    A : (M, 2n, 2n);  B : (M, 2n, d + n) with ``d = m + 2``;
    lo, hi : (d + n,) box of ``[w; r]``;  y_lo, y_hi : start range [degC];
    s0 : (2n,) start direction ``[1; 0]``;  e0 : (n,) bound on ``|e0|``;
    n : states."""

    A: np.ndarray
    B: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    y_lo: float
    y_hi: float
    s0: np.ndarray
    e0: np.ndarray
    n: int


def error_system(q, lo: np.ndarray, hi: np.ndarray, y_lo: float, y_hi: float) -> ErrorSystem:
    """The error system of ``q`` (``quantize.Quantized``) for the declared
    input box ``(lo, hi)`` (m + 2,) and sensor range."""
    M, n = q.n_modes, q.n_states
    d = q.G.shape[2]
    lsb = np.ldexp(1.0, -np.asarray(q.f_x, dtype=int))
    A = np.zeros((M, 2 * n, 2 * n))
    B = np.zeros((M, 2 * n, d + n))
    for k in range(M):
        A[k, :n, :n] = q.F[k]
        A[k, n:, :n] = q.F_hat[k] - q.F[k]
        A[k, n:, n:] = q.F_hat[k]
        B[k, :n, :d] = q.G[k]
        B[k, n:, :d] = q.G_hat[k] - q.G[k]
        B[k, n:, d:] = np.eye(n)
    blo = np.concatenate([lo, -0.5 * lsb])
    bhi = np.concatenate([hi, 0.5 * lsb])
    e0 = np.where(np.asarray(q.f_x) < q.f_T, 0.5 * lsb, 0.0)
    s0 = np.concatenate([np.ones(n), np.zeros(n)])
    return ErrorSystem(A, B, blo, bhi, float(y_lo), float(y_hi), s0, e0, n)


def _contraction(A: np.ndarray) -> tuple[np.ndarray, float] | None:
    """A verified quadratic contraction ``||A z||_Q <= rho ||z||_Q`` of one
    mode. ``Q`` solves the discrete Lyapunov equation of ``A / r`` for an
    ``r`` between the spectral radius ``r0`` and 1, so ``A' Q A = r^2 (Q -
    I) < r^2 Q`` and the tail decays at about the true rate (``Q`` from
    ``A`` itself gives ``rho = sqrt(1 - 1 / lambda_max(Q))``, within 1e-13
    of 1 when the mode is badly conditioned); of a few such ``r``, the one
    with the smallest ``sqrt(cond Q) / (1 - rho)`` (what the tail bound of
    :func:`mode_l1` scales with). ``Q > 0`` by ``eigvalsh``, ``rho`` by
    ``eigh`` (the generalized problem ``A' Q A v = rho^2 Q v``)."""
    from scipy.linalg import eigh, solve_discrete_lyapunov

    n2 = A.shape[0]
    try:
        r0 = float(np.max(np.abs(np.linalg.eigvals(A))))
    except np.linalg.LinAlgError:
        return None
    if not r0 < 1:
        return None
    best = None
    for f in (0.2, 0.5, 0.8, None):      # None: Q from A itself (the former choice)
        try:
            Ar = A if f is None else A / (r0 + (1.0 - r0) * f)
            Q = solve_discrete_lyapunov(Ar.T, np.eye(n2))
            Q = (Q + Q.T) / 2
            ev = np.linalg.eigvalsh(Q)
            if not ev[0] > 0:
                continue
            rho = float(np.sqrt(max(0.0, eigh(A.T @ Q @ A, Q, eigvals_only=True)[-1])))
        except (np.linalg.LinAlgError, ValueError):
            continue
        if not rho < 1:
            continue
        cost = float(np.sqrt(ev[-1] / ev[0])) / (1.0 - rho)
        if best is None or cost < best[0]:
            best = (cost, Q, rho)
    return None if best is None else (best[1], best[2])


@_one_blas_thread
def mode_l1(es: ErrorSystem, k: int, rows: np.ndarray, rel_tol: float = 1e-6,
            max_steps: int = 400_000) -> np.ndarray | None:
    """Exact worst case of ``|r' z|`` for the output rows ``rows`` (K, 2n)
    when mode ``k`` is held: ``sup_N [h0(c_N) + sum_t hW(B' c_t)]`` with
    ``c_t = (A')^t r``, partial sums evaluated exactly (up to a ``1e-6``
    relative margin) and the tail after K steps bounded by the verified
    contraction of :func:`_contraction`. Returns (K,) or None."""
    A, B = es.A[k], es.B[k]
    con = _contraction(A)
    if con is None:
        return None
    Q, rho = con
    Qi = np.linalg.inv(Q)
    Rc = np.linalg.cholesky(Q).T
    wc, half = (es.lo + es.hi) / 2, (es.hi - es.lo) / 2
    beta = float(np.linalg.norm(Rc @ (B @ wc))) + float(np.sqrt(half @ np.abs(B.T @ Q @ B) @ half))
    z0 = max(np.linalg.norm(Rc @ (y * es.s0)) for y in (es.y_lo, es.y_hi)) + \
        float(np.sqrt(es.e0 @ np.abs(Q[es.n:, es.n:]) @ es.e0))
    tail_gain = beta / (1 - rho) + z0
    n2 = A.shape[0]
    # Block length: 64 steps, or up to 1024 when the mode decays slowly
    # (the steps needed grow like 1 / (1 - rho); one GEMM per block).
    # (a few MB of stacked products at most)
    d = B.shape[1]
    cap = max(64, 2 ** int(np.log2(max(1, 2 ** 22 // (n2 * max(n2, d))))))
    Bk = int(min(1024, cap, max(64, 2 ** np.ceil(np.log2(max(1.0, 0.02 / max(1.0 - rho, 1e-300)))))))
    pows = [np.eye(n2)]
    for _ in range(Bk - 1):
        pows.append(pows[-1] @ A)
    pows, AB = np.array(pows), pows[-1] @ A
    # per block, for the costates c (K, 2n) at its start: c' A^b B (the
    # inputs), c' A^b s0 (the start) and c' A^b on the init-error columns,
    # each one GEMM of c with the stacked products
    PB = np.transpose(pows @ B, (1, 0, 2)).reshape(n2, Bk * d)
    PS = (pows @ es.s0).T                                          # (2n, Bk)
    nz = np.flatnonzero(es.e0 > 0)
    PE = np.transpose(pows[:, :, es.n + nz], (1, 0, 2)).reshape(n2, Bk * len(nz))
    R = np.asarray(rows, float)
    K = len(R)
    best = np.full((2, K), -np.inf)               # [+r, -r]
    cum = np.zeros((2, K))
    Ct, steps = R.copy(), 0
    while True:
        V = (Ct @ PB).reshape(K, Bk, d)
        # both signs from one evaluation: negating the costate negates these
        # products and sums exactly, and |.| does not see the sign
        Vw, Va = V @ wc, np.abs(V) @ half                          # (K, Bk)
        s0 = Ct @ PS
        E0 = np.abs((Ct @ PE).reshape(K, Bk, len(nz))) @ es.e0[nz] if len(nz) else 0.0
        for j, (h, s) in enumerate(((Vw + Va, s0), (Va - Vw, -s0))):
            H0 = np.maximum(s * es.y_lo, s * es.y_hi) + E0
            cs = np.cumsum(h, axis=1)
            # value with the horizon at step t of the block: sum of h before t, plus h0 at t
            pre = np.concatenate([np.zeros((K, 1)), cs[:, :-1]], axis=1)
            best[j] = np.maximum(best[j], cum[j] + np.max(pre + H0, axis=1))
            cum[j] = cum[j] + cs[:, -1]
        Ct = Ct @ AB
        steps += Bk
        if not np.all(np.isfinite(Ct)):
            return None
        tail = np.sqrt(np.einsum("in,nm,im->i", Ct, Qi, Ct)) * tail_gain
        out = np.maximum(np.maximum(best[0], cum[0] + tail), np.maximum(best[1], cum[1] + tail))
        if np.all(tail <= rel_tol * np.maximum(np.abs(out), 1e-300)) or steps >= max_steps:
            break
    return out * (1 + 1e-6) + 1e-15


class _AugEllipsoid:
    """Invariant ellipsoid ``{z : z' Q z <= 1}`` (coordinates ``z / s``) of
    the error system common to all modes, S-procedure over the box
    ``w = wc + D d``: ``lam + sum(mu_k) <= 1`` and
    ``[[A'QA - lam Q, A'QH], [H'QA, H'QH - diag(mu)]] <= 0`` with
    ``H = [B D, B wc]`` (the centre as one more unit input). The start
    vertices ``y0 s0 + [0; +-e0]`` must lie inside. Minimises the
    weighted ``r' Q^-1 r`` of the output rows; verified by ``eigvalsh``."""

    def __init__(self, es: ErrorSystem, rows: np.ndarray, s: np.ndarray, solver: str = "CLARABEL",
                 zc: np.ndarray | None = None):
        import cvxpy as cp

        M, n2 = es.A.shape[0], es.A.shape[1]
        wc, half = (es.lo + es.hi) / 2, (es.hi - es.lo) / 2
        keep = half > 0
        # centred on zc: z - zc obeys the same dynamics with the offset
        # (A_k - I) zc + B_k wc as the unit input
        zc = np.zeros(n2) if zc is None else np.asarray(zc, float)
        self.M, self.s, self.solver, self.zc = M, s, solver, zc
        self.At = np.array([es.A[k] * (s[None, :] / s[:, None]) for k in range(M)])
        self.H = [np.column_stack([es.B[k][:, keep] * half[keep], (es.A[k] - np.eye(n2)) @ zc + es.B[k] @ wc])
                  / s[:, None] for k in range(M)]
        d = self.H[0].shape[1]
        nz = np.flatnonzero(es.e0 > 0)
        starts = []
        for y in (es.y_lo, es.y_hi):
            for bits in range(1 << len(nz)):
                z = y * es.s0
                for t, i in enumerate(nz):
                    z = z.copy()
                    z[es.n + i] = es.e0[i] * (1 if (bits >> t) & 1 else -1)
                starts.append((z - zc) / s)
        self.z0 = starts
        self.R = np.asarray(rows, float) * s[None, :]          # r' z = (r s)' (z / s)
        self.rc = np.asarray(rows, float) @ zc                 # r' zc
        K = len(self.R)
        from .quantize import STRUCTURED_ELLIPSOID_MIN_STATES

        # the threshold counts the observer's states, as for the state
        # bound (its cvxpy KKT is what grows too large): the error system of
        # a 5-state observer (2n = 10) solved by the structured solver gave
        # 1.86 degC where cvxpy + CLARABEL gives 0.41 at the same ``lam``
        # (its shape is optimised only roughly; 2026-12-17)
        self.structured = es.n >= STRUCTURED_ELLIPSOID_MIN_STATES
        if self.structured:     # quantize.structured_ellipsoid: no GB-sized cvxpy KKT
            return
        Q = cp.Variable((n2, n2), symmetric=True)
        mu = cp.Variable((M, d), nonneg=True)
        t = cp.Variable(K)
        self.om = cp.Parameter(nonneg=True)
        cons = [Q >> 0] + [cp.quad_form(z, Q) <= 1 for z in self.z0]
        for k in range(M):
            Dk, Ak, Hk = self.At[k] - np.eye(n2), self.At[k], self.H[k]
            cons.append(cp.sum(mu[k]) <= self.om * (1 - 1e-5))
            blk = cp.bmat([[Dk.T @ Q + Q @ Dk + Dk.T @ Q @ Dk + self.om * Q, Ak.T @ Q @ Hk],
                           [Hk.T @ Q @ Ak, Hk.T @ Q @ Hk - cp.diag(mu[k])]])
            cons.append((blk + blk.T) / 2 + 1e-7 * self.om * np.eye(n2 + d) << 0)
        for i in range(K):
            r = self.R[i].reshape(n2, 1)
            cons.append(cp.bmat([[cp.reshape(t[i], (1, 1), order="C"), r.T], [r, Q]]) >> 0)
        self.Q, self.mu = Q, mu
        self.prob = cp.Problem(cp.Minimize(cp.sum(t)), cons)

    def solve(self, lam: float) -> np.ndarray | None:
        """Minimise at ``lam``; the verified bound (:meth:`verify`) or None."""
        from .quantize import solve_unverified

        if self.structured:
            from .quantize import structured_ellipsoid

            out = structured_ellipsoid(self.At, self.H, self.z0, lam, self.R.T @ self.R)
            return None if out is None else self.verify(lam, *out)
        self.om.value = 1.0 - lam
        got = solve_unverified(self.prob, self.solver, 200, self.Q, self.mu)
        return None if got is None else self.verify(lam, *got)

    def verify(self, lam: float, Q: np.ndarray, mu: np.ndarray) -> np.ndarray | None:
        """Independent ``eigvalsh`` check (the A'QA form); the bound on
        ``|r' z|`` per output row, or None."""
        from .quantize import checked_invariant_ellipsoid

        Qv = checked_invariant_ellipsoid(self.At, self.H, self.z0, lam, Q, mu, mu_floor=1e-14)
        if Qv is None:
            Qv = self._repaired(lam, Q, mu)
        if Qv is None:
            return None
        Qi = np.linalg.inv(Qv)
        r = np.sqrt(np.einsum("in,nm,im->i", self.R, Qi, self.R)) * (1 + 1e-9)
        r = np.abs(self.rc) * (1 + 1e-12) + r
        return r if np.all(np.isfinite(r)) else None


    def _repaired(self, lam: float, Q: np.ndarray, mu: np.ndarray) -> np.ndarray | None:
        """A solution that misses the check by the solver's tolerance (a
        largest eigenvalue ``eps > 0`` of some mode's block): with ``Q >=
        q_min I``, raising ``lam`` by ``eps / q_min`` and every ``mu`` by
        ``eps`` subtracts at least ``eps I`` from each block; the checker
        then scales ``(Q, mu)`` so that ``lam + sum(mu) <= 1`` (a slightly
        larger ellipsoid). Re-checked from scratch; None if it still fails."""
        Qs = (Q + Q.T) / 2
        muv = np.maximum(mu, 0)
        if not (np.all(np.isfinite(Qs)) and np.all(np.isfinite(muv))):
            return None
        q_min = float(np.linalg.eigvalsh(Qs)[0])
        if not q_min > 0:
            return None
        eps = 0.0
        for k in range(len(self.At)):
            Ak, Hk = self.At[k], self.H[k]
            blk = np.block([[Ak.T @ Qs @ Ak - lam * Qs, Ak.T @ Qs @ Hk],
                            [Hk.T @ Qs @ Ak, Hk.T @ Qs @ Hk - np.diag(muv[k])]])
            eps = max(eps, float(np.linalg.eigvalsh((blk + blk.T) / 2)[-1]))
        eps = 2 * eps + 1e-15 * max(1.0, float(np.abs(Qs).max()))
        lam2 = lam + eps / q_min
        if not lam2 < 1:
            return None
        from .quantize import checked_invariant_ellipsoid

        return checked_invariant_ellipsoid(self.At, self.H, self.z0, lam2, Qs, muv + eps, mu_floor=1e-14)


#: the switched ellipsoid must contain every start vertex ``y0 s0 + [0; +-e0]``:
#: ``2^k`` of them for ``k`` states with a start error, so it is not tried above this
MAX_START_ERRORS = 6


def switched_applies(es: ErrorSystem) -> bool:
    """Whether :func:`switched_bound` tries an ellipsoid for ``es`` (at most
    :data:`MAX_START_ERRORS` states with a start error ``e0 > 0``)."""
    return int(np.count_nonzero(es.e0)) <= MAX_START_ERRORS


def switched_bound(es: ErrorSystem, rows: np.ndarray, scale: np.ndarray, rho: float,
                   solver: str = "CLARABEL") -> np.ndarray | None:
    """Bound on ``|r' z|`` (K,) under ANY switching: the best verified
    common invariant ellipsoid over a few ``lam`` (None if none verifies).
    ``scale`` (2n,) a rough size per coordinate (conditioning only).
    None without solving when :func:`switched_applies` is False."""
    if not switched_applies(es):
        return None
    s = np.maximum(np.asarray(scale, float), 1e-300)
    s = 2.0 ** np.round(np.log2(s))
    best = None
    zc0 = equilibrium_centre(es)
    # the centred ellipsoid, then the zero-centred one (once: it is also the
    # fallback when there is no finite centre)
    centres = ([zc0] if zc0 is not None and np.all(np.isfinite(zc0)) else []) + [None]
    for zc in centres:
        sdp = _AugEllipsoid(es, rows, s, solver, zc=zc)
        # large models: one decay rate (each structured solve costs seconds);
        # small ones: two, then outwards from the better one
        got = {}
        for f in ((0.5, 0.3) if not sdp.structured else (0.4,)):
            got[f] = sdp.solve(1.0 - (1.0 - rho ** 2) * f)
        val = {f: (float(np.sum(b)) if b is not None else np.inf) for f, b in got.items()}
        if len(got) > 1:      # walk beyond the better end while it improves (both ways if neither verified)
            for walk, better in (((0.2, 0.12), val[0.3] <= val[0.5]), ((0.65, 0.8), val[0.5] <= val[0.3])):
                prev = 0.3 if walk[0] < 0.3 else 0.5
                for f in walk if better else ():
                    got[f] = b = sdp.solve(1.0 - (1.0 - rho ** 2) * f)
                    val[f] = float(np.sum(b)) if b is not None else np.inf
                    if not val[f] < val[prev]:
                        break
                    prev = f
        for b in got.values():
            if b is not None:
                best = b if best is None else np.minimum(best, b)
        if best is not None and CENTRED_ONLY:
            break
    return best


#: the zero-centred ellipsoid is tried only when the centred one fails
CENTRED_ONLY = True


def equilibrium_centre(es: ErrorSystem) -> np.ndarray | None:
    """Mean over the modes of the error system's equilibria at the centre
    of the input box (2n,): the reachable set sits around the operating
    temperatures, not around 0 (as ``quantize.ellipsoid_bound``'s centre)."""
    wc = (es.lo + es.hi) / 2
    n2 = es.A.shape[1]
    try:
        return np.mean([np.linalg.solve(np.eye(n2) - es.A[k], es.B[k] @ wc) for k in range(len(es.A))], axis=0)
    except np.linalg.LinAlgError:
        return None


@dataclass(frozen=True)
class Adversarial:
    """Worst case found for ``sign * e_est``: the reached value [degC]
    through the integer model (``reference.run_fixed``) against the float
    observer on the same integer inputs, and the linear model's value."""

    value: float
    model_value: float
    sign: int
    modes: np.ndarray
    y0: float
    w: np.ndarray


def _costates(AT, sig, c_end):
    """Costates ``C[t] = A_{sig_t}' C[t + 1]`` (N + 1, 2n) backwards from
    ``C[N] = c_end``. Along a run of one mode they go up to 64 steps at a
    time (one product of ``C[t + 1]`` with the stacked powers of ``A_k'``;
    the same values up to rounding); short runs step by step."""
    N = len(sig)
    C = np.empty((N + 1, len(c_end)))
    C[N] = c_end
    sig = np.asarray(sig, dtype=np.int64)
    L, n2 = 64, len(c_end)
    ATk = [AT[k] for k in range(len(AT))]       # the same (transposed) views, indexed once
    pows = {}
    cut = np.concatenate([[0], np.flatnonzero(np.diff(sig)) + 1, [N]]).tolist()
    c = C[N]
    for a, b in zip(cut[-2::-1], cut[:0:-1]):   # runs [a, b) of one mode, last first
        k = int(sig[a])
        t = b
        if b - a >= 8:
            if k not in pows:
                P = [ATk[k]]
                for _ in range(L - 1):
                    P.append(P[-1] @ ATk[k])
                pows[k] = np.array(P).reshape(L * n2, n2)     # (A_k')^j, j = 1..L
            while t - a >= 8:
                s = min(L, t - a)
                C[t - s:t] = (pows[k][:s * n2] @ C[t]).reshape(s, n2)[::-1]
                t -= s
            c = C[t]
        Ak = ATk[k]
        for tt in range(t - 1, a - 1, -1):
            c = Ak @ c
            C[tt] = c
    return C


def _greedy_sweep(A, B, BT, C, z, wc, half) -> np.ndarray:
    """One Hamiltonian sweep of :func:`worst_sequence`: at each step the mode
    maximising ``(A_k z)' c + max_w (B_k' c)' w`` for the costate
    ``c = C[t + 1]``, then ``z <- A_k z + B_k w``. Everything that does not
    depend on ``z`` (``A_k' c``, ``B_k' c``, its support over the box, the
    bang-bang input's ``B_k w``) is evaluated for all steps at once; only
    the state stays sequential (``z' (A_k' c)`` for the mode's value, one
    product with the chosen ``A_k``)."""
    GC = BT[None] @ C[1:, None, :, None]                      # (N, M, d, 1): B_k' c_t
    GC = GC[..., 0]
    g = GC @ wc + np.abs(GC) @ half                              # (N, M)
    Bw = (B[None] @ (wc + np.where(GC > 0, half, -half))[..., None])[..., 0]   # (N, M, 2n)
    AT = np.transpose(A, (0, 2, 1))
    D = (AT[None] @ C[1:, None, :, None])[..., 0]               # (N, M, 2n): A_k' c_t
    Ak = list(A)
    new = []
    for Dt, gt, bw in zip(D, g, Bw):            # row views: the same operands, less indexing
        k = int((Dt @ z + gt).argmax())
        new.append(k)
        z = Ak[k] @ z + bw[k]
    return np.array(new, dtype=np.int64)


def worst_sequence(es: ErrorSystem, c_end: np.ndarray, N: int, iters: int = 8, rounding: bool = False,
                   starts: int = 1, memo: dict | None = None):
    """Mode sequence, start and inputs maximising ``c_end' z[N]`` by the
    maximum principle (every constant mode, then greedy Hamiltonian sweeps
    until no gain, from the best constant mode; see ``starts``).
    ``rounding`` False: w only (rounding at 0); True: the
    rounding as a free input in its box too (the bound's model; the
    returned ``w`` (N, d + n) then ends with the rounding wanted).
    ``memo``: a dict kept between calls on the same ``es`` (the constant
    modes and each start's sweeps are then evaluated once: a call with more
    ``starts`` repeats the first ones exactly). Returns (value, sig, y0, w)."""
    M = es.A.shape[0]
    d = es.B.shape[2] - (0 if rounding else es.n)
    B = es.B[:, :, :d]
    wc, half = ((es.lo + es.hi) / 2)[:d], ((es.hi - es.lo) / 2)[:d]
    AT = np.transpose(es.A, (0, 2, 1))
    BT = np.transpose(B, (0, 2, 1))

    def value(sig):
        C = _costates(AT, sig, c_end)
        V = np.einsum("tnd,tn->td", B[sig], C[1:])
        s = float(C[0] @ es.s0)
        y0 = es.y_hi if s > 0 else es.y_lo
        return float((V @ wc + np.abs(V) @ half).sum()) + s * y0, C, y0

    memo = {} if memo is None else memo
    mkey = (rounding, N, iters, np.asarray(c_end, float).tobytes())
    if (mkey, "const") not in memo:
        memo[mkey, "const"] = sorted(((value(np.full(N, k))[0], k) for k in range(M)), reverse=True)
    const = memo[mkey, "const"]
    best = (const[0][0], np.full(N, const[0][1]))
    # the sweeps stop in local optima: ``starts > 1`` also from the next
    # best constant modes and one seeded random sequence of 50-step blocks
    # (fuser: ~10 % more, at ~3x the cost)
    n_starts, starts = starts, [np.full(N, k) for _, k in const[:starts]]
    if M > 1 and n_starts > 1:
        rng = np.random.default_rng(len(starts))
        starts.append(np.repeat(rng.integers(0, M, N // 50 + 1), 50)[:N])
    for i, sig in enumerate(starts):
        skey = (mkey, "start", i, sig.tobytes())
        if skey not in memo:             # every (value, sequence) the sweeps from this start evaluate
            seen, cur = [], -np.inf
            for _ in range(iters):
                v, C, y0 = value(sig)
                seen.append((v, sig.copy()))
                if v <= cur + 1e-12 * abs(cur):
                    break
                cur = v
                sig = _greedy_sweep(es.A, B, BT, C, y0 * es.s0, wc, half)
            memo[skey] = seen
        for v, sg in memo[skey]:
            if v > best[0]:
                best = (v, sg.copy())
    v, sig = best
    _, C, y0 = value(sig)
    V = np.einsum("tnd,tn->td", B[sig], C[1:])
    w = wc + np.where(V > 0, half, -half)
    return v, sig, y0, w


def horizon(A: np.ndarray, tol: float = 1e-4, cap: int = 20000) -> int:
    r = max(float(np.max(np.abs(np.linalg.eigvals(a)))) for a in A)
    if not r < 1:
        return cap
    return int(min(cap, max(200, np.ceil(np.log(tol) / np.log(r)))))


def _replay(q, sig, y0i: int, u: np.ndarray, y: np.ndarray) -> float:
    """``max_t |estimate_fixed - estimate_float|`` [degC] of the integer
    inputs ``u`` (N, n_api_inputs), ``y`` (N,) and start ``y0i`` (Q(f_T)):
    ``reference.run_fixed`` against ``run_float`` on the same values."""
    from .reference import run_fixed, run_float

    m = q.n_heaters
    tr = run_fixed(q, y0i, sig, u, y)
    uf = u[:, :m] * np.ldexp(1.0, -q.f_u.astype(int))
    af = (u[:, m] * 2.0 ** -q.f_T) if q.ambient_runtime else q.ambient_const * 2.0 ** -q.f_T
    _, xf = run_float(q, y0i * 2.0 ** -q.f_T, sig, uf, y * 2.0 ** -q.f_T, af)
    i = q.estimate_index
    lsb = 2.0 ** -int(q.f_x[i])
    return float(np.abs(tr.x[:, i] * lsb - xf[:, i]).max())


def _api_inputs(q, es: ErrorSystem):
    """The inputs the firmware passes, as ``(v_cols, w_cols, frac, ilo,
    ihi)``: their operand columns in the tables, their columns in ``w``,
    their formats and the integer range of the declared box."""
    n, m = q.n_states, q.n_heaters
    v_cols = list(range(n, n + m + 1)) + ([n + m + 1] if q.ambient_runtime else [])
    w_cols = list(range(m + 1)) + ([m + 1] if q.ambient_runtime else [])
    frac = np.array([int(f) for f in q.f_u] + [q.f_T] * (len(w_cols) - m), dtype=np.int64)
    lo, hi = es.lo[w_cols], es.hi[w_cols]
    ilo = np.ceil(np.ldexp(lo, frac)).astype(np.int64)
    ihi = np.floor(np.ldexp(hi, frac)).astype(np.int64)
    return v_cols, w_cols, frac, ilo, ihi


def steer_rounding(q, es: ErrorSystem, sig: np.ndarray, y0i: int, w: np.ndarray, C: np.ndarray,
                   n_cand: int = 1024, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Integer inputs that make the roundings of the fixed-point observer
    follow the worst case. The rounding residue of each row is set by the
    low bits of its operands, which the inputs reach: at every step, along
    the mode sequence ``sig`` (N,) and near the bang-bang inputs ``w``
    (N, >= d), a fixed set of ``n_cand`` offset vectors of the API inputs
    (log-uniform up to the size that sweeps every row's residue through its
    whole range, pointing into the declared box) is evaluated exactly on
    the integer step (the contract of ``fixedpoint``; the same values as
    ``reference.run_fixed``) and the one maximising the costate's value
    ``C[t+1]' (B_k [w; r])`` taken, greedily (``C`` (N + 1, 2n): the
    costates of the target ``c_end' z[N]`` along ``sig``). ``y0i``: the
    start in Q(f_T). Returns ``(u, y)`` as ``run_fixed`` takes them; only a
    candidate: the caller measures it through ``run_fixed``/``run_float``."""
    from .fixedpoint import int_range, to_fixed_array
    from .reference import init_state

    n, m = q.n_states, q.n_heaters
    N = len(sig)
    v_cols, w_cols, frac, ilo, ihi = _api_inputs(q, es)
    p = len(v_cols)
    base = np.clip(np.stack([to_fixed_array(w[:, c], int(f)) for c, f in zip(w_cols, frac)], axis=1), ilo, ihi)
    coef, shift = q.coef.astype(np.int64), q.shift.astype(np.int64)
    # offsets large enough that every row's residue sweeps its whole range
    # (a coefficient c moves it by c per input LSB, modulo 2^s)
    span = ihi - ilo + 1
    R = np.ones(p, dtype=np.int64)
    for j, c in enumerate(v_cols):
        a = np.abs(coef[:, :, c])
        nz = a > 0
        if nz.any():
            need = float(np.max(np.ldexp(1.0, shift[nz]) / a[nz])) * 2 + 16
            R[j] = int(min(float(span[j]), need, 2.0 ** 30))
    R = np.maximum(1, np.minimum(R, span))
    rng = np.random.default_rng(seed)
    offs = np.floor(np.exp(rng.random((n_cand, p)) * np.log(R + 1.0))).astype(np.int64) - 1
    offs = np.clip(offs, 0, R - 1)
    offs[0] = 0
    # per step: offsets point into the box from the bang-bang value
    fwd = base + (R - 1) <= ihi
    bwd = base - (R - 1) >= ilo
    base = np.where(fwd | bwd, base, ilo)
    dirs = np.where(fwd | ~bwd, 1, -1).astype(np.int64)
    bias = np.left_shift(np.int64(1), shift - 1)
    mask = np.left_shift(np.int64(1), shift) - 1
    scale = np.ldexp(1.0, -(q.f_x.astype(np.int64)[None, :] + shift))        # (M, n): residue -> degC
    wlsb = np.ldexp(1.0, -frac)
    BwT = np.transpose(es.B[:, :, w_cols], (0, 2, 1))                        # (M, p, 2n)
    delta = q.realization == "delta"
    smin, smax = int_range(q.state_width)
    x, _ = init_state(q, int(y0i) + int(getattr(q, "y_offset", 0)))   # init takes the reading
    # The step's accumulator splits (exact int64, any grouping) into the
    # state part coef[k][:, :n] x and the input part, which does not depend
    # on the state: the latter (and the rounding bias) for all steps at once.
    vin = np.zeros((N, coef.shape[2] - n), dtype=np.int64)
    vin[:, [c - n for c in v_cols]] = base
    if not q.ambient_runtime:
        vin[:, m + 1] = int(q.ambient_const)
    sig_a = np.asarray(sig, dtype=np.int64)
    a_in = bias[sig_a]                                                          # (N, n)
    for k in np.unique(sig_a).tolist():
        at = sig_a == k
        a_in[at] += vin[at] @ coef[k][:, n:].T
    coef_x = np.ascontiguousarray(coef[:, :, :n])
    # one candidate set per (mode, directions): ids per step
    keys, kid = np.unique(np.column_stack([sig_a, dirs]), axis=0, return_inverse=True)
    kid = np.asarray(kid).reshape(-1)
    cand = []
    for row in keys:          # candidates along the last axis (long inner loops)
        k, so = int(row[0]), offs * row[1:]
        cand.append((so, np.ascontiguousarray((so @ coef[k][:, v_cols].T).T), so * wlsb))   # (P, p), (n, P), (P, p)
    # (bias - rem) * scale @ c == (bias - rem) @ (scale c): scale is a power of two
    sc = scale[sig_a] * C[1:, n:]                                               # (N, n)
    bias_c, mask_c = bias[:, :, None], mask[:, :, None]
    lo_x, hi_x = np.int64(smin), np.int64(smax)
    buf = np.empty((n, n_cand), dtype=np.int64)
    pick = np.empty(N, dtype=np.int64)
    sig_l, kid_l = sig_a.tolist(), kid.tolist()
    for t in range(N):
        k = sig_l[t]
        so, dacc, dw = cand[kid_l[t]]
        a0 = coef_x[k] @ x + a_in[t]                                      # (n,) exact int64
        np.add(dacc, a0[:, None], out=buf)                                # acc + bias, (n, P)
        np.bitwise_and(buf, mask_c[k], out=buf)
        np.subtract(bias_c[k], buf, out=buf)                              # rounded - exact [row LSB]
        c = C[t + 1]
        score = sc[t] @ buf + dw @ (BwT[k] @ c)
        b = int(np.argmax(score))
        pick[t] = b
        inc = (dacc[:, b] + a0) >> shift[k]
        x = np.maximum(np.minimum(x + inc if delta else inc, hi_x), lo_x)
    out = base + np.array([cand[i][0][b] for i, b in zip(kid_l, pick.tolist())], dtype=np.int64).reshape(N, p)
    u = out[:, [j for j in range(p) if j != m]] if p > m else out[:, :m]
    return u, out[:, m]


def worst_start(q, es: ErrorSystem, c0: np.ndarray, y0i: int) -> int:
    """The start reading (Q(f_T)) maximising ``c0' z0`` exactly, ``z0 =
    [x0; xh0 - x0]`` with the float start ``x0 = y0 1`` and the integer
    ``init`` (``reference.init_state``): the init requantization of a state
    coarser than Q(f_T) errs by up to half its LSB, depending on the low
    bits of ``y0``. Candidates: ``y0i`` (the linear model's end of the
    sensor range), both ends, and, for every such state, the readings at
    and just below each half-LSB point of its grid in the range."""
    from .fixedpoint import requantize

    n = q.n_states
    ilo = int(np.ceil(es.y_lo * 2.0 ** q.f_T))
    ihi = int(np.floor(es.y_hi * 2.0 ** q.f_T))
    cand = {int(min(max(y0i, ilo), ihi)), ilo, ihi}
    for f in sorted({int(f) for f in q.f_x if f < q.f_T}):
        step = 1 << (q.f_T - f)                  # the state's LSB in Q(f_T) units
        k0, k1 = (ilo - step // 2) // step, (ihi - step // 2) // step + 1
        if k1 - k0 > 2048:                       # a fine grid: its rounding is negligible
            continue
        for k in range(k0, k1 + 1):
            for y in (k * step + step // 2, k * step + step // 2 - 1):
                if ilo <= y <= ihi:
                    cand.add(y)

    def value(y):
        xh = np.array([requantize(y, q.f_T, int(f), q.state_width)[0] * 2.0 ** -int(f) for f in q.f_x])
        x0 = y * 2.0 ** -q.f_T
        return float(c0[:n] @ np.full(n, x0) + c0[n:] @ (xh - x0))
    return max(sorted(cand), key=value)


@_one_blas_thread
def adversarial(q, model, es: ErrorSystem, N: int | None = None, starts: int = 1,
                n_cand: int = 1024, memo: dict | None = None) -> Adversarial:
    """Largest ``|estimate_fixed - estimate_float|`` [degC] found, through
    ``reference.run_fixed`` and ``run_float`` on the same integer inputs,
    for ``+-e_est``: the worst sequence of the error system with the
    rounding as a free input in its box (:func:`worst_sequence`) and
    integer inputs near its bang-bang ones whose low bits steer every row's
    rounding towards it (:func:`steer_rounding`): the firmware rounds, but
    the inputs choose what it rounds. (Rounding the bang-bang inputs to
    nearest, the former search, reached 7-15x less at 32-bit coefficients.)
    ``memo``: a dict kept between calls on the same ``q`` and ``es`` (a
    call with more ``starts`` then skips what the former one evaluated; the
    same results)."""
    from .fixedpoint import to_fixed

    n, m = q.n_states, q.n_heaters
    N = N or horizon(es.A)
    AT = np.transpose(es.A, (0, 2, 1))
    best = None
    for sign in (1, -1):
        c = np.zeros(2 * n)
        c[n + q.estimate_index] = sign
        v, sig, y0, w = worst_sequence(es, c, N, rounding=True, starts=starts, memo=memo)
        rkey = ("replay", sign, N, n_cand, sig.tobytes(), float(y0), w.tobytes())
        if memo is None or rkey not in memo:
            C = _costates(AT, sig, c)
            y0i = worst_start(q, es, C[0], to_fixed(y0, q.f_T))
            u, y = steer_rounding(q, es, sig, y0i, w, C, n_cand=n_cand)
            # the search runs on the observer's input y - offset; the readings add it back
            off = int(getattr(q, "y_offset", 0))
            got = _replay(q, sig, y0i + off, u, y + off)
            if memo is not None:
                memo[rkey] = got
        got = memo[rkey] if memo is not None else got
        if best is None or got > best.value:
            best = Adversarial(got, float(v), sign, sig, y0, w[:, :m + 2])
    return best
