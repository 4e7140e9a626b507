"""Stage 5 -- quantize: integer coefficient tables and state formats.

The fixed-point observer (arithmetic contract: ``fixedpoint.py`` /
``c_runtime/pd_fixed.h``) works on the *absolute* temperature state
``xa = x + ambient * 1`` so that ``init`` and ``estimate`` need no ambient
arithmetic::

    xa[k+1] = F_k xa[k] + Gamma_k u[k] + L_k y[k] + g_k a[k]
    F_k = Phi_k - L_k C,   g_k = (I - Phi_k) 1 + L_k (C 1 - 1)

With the operand vector ``v = [xa_0..xa_{n-1}, u_0..u_{m-1}, y, a]``
(length ``nv = n + m + 2``) each row ``i`` of mode ``k`` is::

    acc = sum_j coef[k, i, j] * v[j]                   (int64, exact)
    xa_i <- sat_{state_width}(round_shift(acc, shift[k, i]))            ("shift")
    xa_i <- sat_{state_width}(xa_i + round_shift(acc, shift[k, i]))     ("delta")

In the delta realization the state columns of the table hold ``F_k - I``:
its entries are small when the poles sit near ``z = 1`` (``Ts`` small
against the thermal time constants), so the same coefficient word length
resolves them much more finely.

where ``v[j]`` is in Q(fv[j]) and the coefficient ``coef[k,i,j]`` stands
for ``coef * 2**(fv[j] - f_x[i] - shift[k,i])``. All rows use the old state.

``scaling = "split"`` (innovation form, :func:`split_tables`; C side:
``pd_fixed.h`` "Innovation form", ``emit``): with a sensor that reads one state
(``C = e_s``, ``f_x[s] <= f_T``) the operand ``y`` is replaced by the
innovation ``nu = sat32(y - x_s 2**(f_T - f_x[s]))`` (Q(f_T), exact, a clamp
counted) and the state columns hold ``Phi_k`` (``Phi_k - I``, delta) instead
of ``F_k = Phi_k - L_k C``: the model part and the gain part of a row are
quantized separately. The row's shift is set by its model entries alone;
the gain coefficient is a ``coef_bits`` mantissa times ``2**split_exp[i, j]``
(one exponent per row, all modes), so small model entries keep their
significant bits next to a large gain. ``coef`` then holds the EQUIVALENT
integer table on ``[xa, u, y, a]`` (exact while ``nu`` does not clamp;
``F_hat``, ``G_hat``, the certificate and the error system are computed
from it); ``split_coef`` / ``split_exp`` are what the generated step
stores and multiplies, and ``reference.run_fixed`` runs them bit-exactly,
clamp of ``nu`` included.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from . import memo
from .fixedpoint import INT64_MAX, acc_bound, form_a_bound, operand_max, to_fixed


@dataclass(frozen=True)
class Quantized:
    """Integer realization of the observer.

    Attributes
    ----------
    state_width : int, bits of each state (saturation width; stored int32).
    coef_width : int, bits of each coefficient (stored int16 if <= 16).
    scaling : "row", "matrix" or "split" (module docstring).
    realization : "shift" or "delta" (see the module docstring).
    f_x : (n,) int, fraction bits of each (absolute) state [degC].
    f_u : (m,) int, fraction bits of each heater input [input unit].
    f_T : int, fraction bits of y, ambient and the estimate [degC].
    fv : (nv,) int, fraction bits of the operand vector v.
    coef : (M, n, nv) int64, coefficient tables per mode.
    shift : (M, n) int, right shift per row (1..62).
    F_hat : (M, n, n) float, exact dyadic value of the quantized F_k.
    G_hat : (M, n, m + 2) float, exact dyadic value of the quantized
        ``[Gamma_k, L_k, g_k]``.
    F : (M, n, n) float, unquantized F_k;  G : (M, n, m + 2) unquantized.
    state_bound : (n,) float [degC], guaranteed bound on |xa_i| of the
        float observer for the declared input ranges, any switching.
    acc_bound : (M, n) int, worst-case |acc| + rounding bias (proved
        < 2**63 for every int32 input and every state in range).
    ambient_runtime : bool; ambient_const : int, Q(f_T) ambient if constant.
    estimate_index : int.
    y_offset : int, Q(f_T) sensor offset subtracted (saturated to int32)
        from every reading, ``init``'s included, before it enters ``v``
        (``[sensor] offset``; 0: none).
    rounding : "nearest" (every coefficient rounded to nearest) or "dc"
        (:func:`dc_preserving`: integers chosen so the DC gain matches the
        float design's; same shifts, same zero pattern).
    split_coef : (M, n, nv) int64 or None, ``scaling = "split"``: the
        mantissas of the innovation-form table (column ``n + m`` multiplies
        the innovation ``nu``), each within ``coef_width`` bits.
    split_exp : (n, nv) int64 or None, their exponents (>= 0, all modes):
        coefficient = ``split_coef << split_exp``.
    nu_state : int, the state the sensor reads (``C = e_s``) for
        ``scaling = "split"``, else -1.
    """

    state_width: int
    coef_width: int
    scaling: str
    f_x: np.ndarray
    f_u: np.ndarray
    f_T: int
    fv: np.ndarray
    coef: np.ndarray
    shift: np.ndarray
    F_hat: np.ndarray
    G_hat: np.ndarray
    F: np.ndarray
    G: np.ndarray
    state_bound: np.ndarray
    acc_bound: np.ndarray
    ambient_runtime: bool
    ambient_const: int
    estimate_index: int
    realization: str = "shift"
    y_offset: int = 0
    rounding: str = "nearest"
    split_coef: np.ndarray | None = None
    split_exp: np.ndarray | None = None
    nu_state: int = -1

    @property
    def n_modes(self) -> int:
        return self.coef.shape[0]

    def exact_F(self, k: int) -> list:
        """Quantized ``F_hat_k`` as exact Fractions (n x n lists), computed
        from the integer table (float64 may not hold ``1 + tiny`` exactly)."""
        from fractions import Fraction

        n = self.n_states
        out = []
        for i in range(n):
            row = []
            for j in range(n):
                e = int(self.fv[j]) - int(self.f_x[i]) - int(self.shift[k, i])
                v = Fraction(int(self.coef[k, i, j])) * (Fraction(2) ** e)
                if self.realization == "delta" and i == j:
                    v += 1
                row.append(v)
            out.append(row)
        return out

    @property
    def n_states(self) -> int:
        return self.coef.shape[1]

    @property
    def n_heaters(self) -> int:
        return len(self.f_u)

    @property
    def n_api_inputs(self) -> int:
        """Length of the C API's ``u`` array (heaters, then ambient)."""
        return self.n_heaters + (1 if self.ambient_runtime else 0)


def _vertices(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """All corners of the box [lo, hi] (k, d); the max of a convex function
    over the box is attained at one of them."""
    d = len(lo)
    bits = (np.arange(2 ** d)[:, None] >> np.arange(d)) & 1
    return np.where(bits == 1, hi, lo)


def y_range(model) -> tuple[float, float]:
    """Range [degC] of the observer's sensor input ``y - offset`` for a
    reading in the declared sensor range (the offset is on the Q(f_T)
    grid, so the subtraction is exact)."""
    off = float(getattr(model, "sensor_offset", 0.0))
    return model.sensor.lo - off, model.sensor.hi - off


def input_box(model) -> tuple[np.ndarray, np.ndarray]:
    """Declared ranges of ``w = [u, y, a]`` (m + 2,): ``(lo, hi)``. A
    constant ambient is the configured value (the firmware cannot see any
    other), a runtime ambient its declared range; ``y`` is the observer's
    input, the reading minus the sensor offset (:func:`y_range`)."""
    a_lo, a_hi = (model.ambient.lo, model.ambient.hi) if model.ambient_runtime else \
        (model.ambient_value, model.ambient_value)
    y_lo, y_hi = y_range(model)
    lo = [s.lo for s in model.inputs] + [y_lo, a_lo]
    hi = [s.hi for s in model.inputs] + [y_hi, a_hi]
    return np.array(lo, float), np.array(hi, float)


def observer_matrices(sampled, design) -> tuple[np.ndarray, np.ndarray]:
    """Absolute-temperature observer ``xa+ = F xa + G [u; y; a]``.

    Returns F (M, n, n) and G (M, n, m + 2) = [Gamma, L, g] with
    ``g = (I - Phi) 1 + L (C 1 - 1)`` (ambient enters through the losses)."""
    M, n = sampled.Phi.shape[:2]
    one = np.ones(n)
    c1 = float((sampled.C @ one)[0])
    G = []
    for k in range(M):
        Lk = design.L[k][:, 0]
        g = (np.eye(n) - sampled.Phi[k]) @ one + Lk * (c1 - 1.0)
        G.append(np.column_stack([sampled.Gamma[k], Lk, g]))
    return design.F.copy(), np.array(G)


def state_bound(F: np.ndarray, G: np.ndarray, P: np.ndarray, rho: float,
                lo: np.ndarray, hi: np.ndarray, y_lo: float, y_hi: float) -> np.ndarray:
    """Guaranteed bound on ``|xa_i|`` [degC] for any switching sequence.

    ``||F_k x||_P <= rho ||x||_P`` for all modes, so with
    ``beta = max_k max_w ||G_k w||_P`` over the input box,
    ``||x[k]||_P <= max(||x[0]||_P, beta / (1 - rho))``; the start
    ``x[0] = y0 * 1`` with ``y0`` in the sensor range. ``|x_i| <=
    sqrt((P^-1)_ii) ||x||_P``. Returns (n,)."""
    beta, x0 = _pnorm_terms(G, P, lo, hi, y_lo, y_hi)
    R = max(x0, beta / (1.0 - rho))
    return np.sqrt(np.diag(np.linalg.inv(P))) * R


def _pnorm_terms(G: np.ndarray, P: np.ndarray, lo, hi, y_lo: float, y_hi: float) -> tuple[float, float]:
    """``(beta, x0)``: the largest ``||G_k w||_P`` over the modes of ``G``
    (M, n, m + 2) and the corners of the input box, and the largest
    ``||y0 1||_P`` over the sensor range."""
    V = _vertices(lo, hi)
    Rchol = np.linalg.cholesky(P).T  # ||x||_P = ||R x||_2
    beta = max(np.max(np.linalg.norm(Rchol @ (G[k] @ V.T), axis=0)) for k in range(len(G)))
    x0 = max(abs(y_lo), abs(y_hi)) * np.linalg.norm(Rchol @ np.ones(P.shape[0]))
    return float(beta), float(x0)


def _power_block(Fk: np.ndarray, B: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``(F^0 .. F^(B-1))`` as (B, n, n) and ``F^B``: the impulse response
    is summed B steps at a time."""
    pows = [np.eye(Fk.shape[0])]
    for _ in range(B - 1):
        pows.append(pows[-1] @ Fk)
    return np.array(pows), pows[-1] @ Fk


def checked_invariant_ellipsoid(A: np.ndarray, H: np.ndarray, z0, lam: float, Q: np.ndarray,
                                mu: np.ndarray, mu_floor: float) -> np.ndarray | None:
    """Independent ``eigvalsh`` check that ``{z : z' Q z <= 1}`` is invariant
    for ``z+ = A_k z + H_k w`` under every mode ``k`` and every ``w`` with
    ``|w_j| <= 1`` (S-procedure multipliers ``mu[k]``, decay ``lam``) and
    holds the start points ``z0``; one owner for the state bounds here and
    the error-system bound (``errbound``).

    A (M, n, n), H (M, n, d), z0 iterable of (n,), Q (n, n), mu (M, d): the
    solver's answer, never trusted: a hair of slack is removed by shrinking
    Q (a larger, still checked ellipsoid) and inflating mu by ``mu_floor``.
    Returns the checked Q (n, n), or None if the check fails."""
    Qv = (Q + Q.T) / 2 * (1 - 1e-7)
    muv = np.maximum(mu, 0) * (1 + 1e-6) + mu_floor
    if not (np.all(np.isfinite(Qv)) and np.all(np.isfinite(muv))
            and np.linalg.eigvalsh(Qv).min() > 0):
        return None
    # The LMIs are homogeneous in (Q, mu): scaling both by t < 1 keeps
    # them and turns a solver-tolerance excess of lam + sum(mu) over 1
    # into a slightly larger ellipsoid (the start stays inside).
    total = float(np.max(muv.sum(axis=1)))
    if lam + total > 1:
        t = (1 - lam) / total * (1 - 1e-9)
        if not t > 0.5:
            return None
        Qv, muv = Qv * t, muv * t
    if any(float(z @ Qv @ z) > 1 for z in z0):
        return None
    for k in range(len(A)):
        Ak, Hk = A[k], H[k]
        if lam + muv[k].sum() > 1:
            return None
        blk = np.block([[Ak.T @ Qv @ Ak - lam * Qv, Ak.T @ Qv @ Hk],
                        [Hk.T @ Qv @ Ak, Hk.T @ Qv @ Hk - np.diag(muv[k])]])
        if np.linalg.eigvalsh((blk + blk.T) / 2).max() > 0:
            return None
    return Qv


def solve_unverified(prob, solver: str, max_iter: int, *variables) -> tuple | None:
    """Solve the compiled cvxpy problem ``prob`` with ``solver`` (CLARABEL:
    at most ``max_iter`` iterations) and return the values of
    ``variables``, or None when the solver fails or leaves one unset. The
    status is ignored ("inaccurate" is fine): the caller verifies the values
    independently. One owner for the invariant-ellipsoid SDPs here and in
    ``errbound``."""
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prob.solve(solver=solver, **({"max_iter": max_iter} if solver == "CLARABEL" else {}))
    except (cp.error.SolverError, ValueError, ArithmeticError):
        return None
    vals = tuple(v.value for v in variables)
    return None if any(x is None for x in vals) else vals


class _EllipsoidSDP:
    """Invariant-ellipsoid SDP for one centre ``xc``, compiled once (cvxpy
    parameters ``1 - lam`` and the objective weights); every solution is
    verified independently (:meth:`solve`).

    ``E = {x : (x - xc)' Q (x - xc) <= 1}`` is invariant under mode ``k`` if,
    with the input ``w = wc + D d`` (``|d_j| <= 1``), the offset
    ``r_k = (F_k - I) xc + G_k wc`` as one more input bounded by 1,
    ``H_k = [G_k D, r_k]`` and multipliers ``mu_k >= 0`` (one set per mode),
    ``lam + sum(mu_k) <= 1`` and::

        [F_k' Q F_k - lam Q,  F_k' Q H_k          ]
        [H_k' Q F_k,          H_k' Q H_k - diag(mu_k)]  <= 0

    (S-procedure). ``E`` must hold both ends of the start ``x0 = y0 1``,
    ``y0`` in ``[y_lo, y_hi]`` (convex in ``y0``). The SDP is posed in the
    coordinates ``x / s`` (``s``: a rough per-state size), the state block
    in the form ``D'Q + Q D + D'Q D + (1 - lam) Q`` (``D = F - I``: no
    cancellation near ``z = 1``) and with a small margin, so that the
    solver's tolerance does not eat the certificate."""

    def __init__(self, F, G, lo, hi, y_lo, y_hi, xc, s, solver):
        import cvxpy as cp

        M, n, _ = F.shape
        wc, half = (lo + hi) / 2, (hi - lo) / 2
        keep = half > 0
        self.M, self.n, self.xc, self.s, self.solver = M, n, xc, s, solver
        self.Ft = np.array([F[k] * (s[None, :] / s[:, None]) for k in range(M)])
        self.H = [np.column_stack([G[k][:, keep] * half[keep], (F[k] - np.eye(n)) @ xc + G[k] @ wc])
                  / s[:, None] for k in range(M)]
        d = self.H[0].shape[1]
        self.z0 = [(y * np.ones(n) - xc) / s for y in (y_lo, y_hi)]
        self.structured = n >= STRUCTURED_ELLIPSOID_MIN_STATES
        if self.structured:      # no cvxpy problem (its KKT needs GBs at n = 40)
            return
        Q = cp.Variable((n, n), symmetric=True)
        mu = cp.Variable((M, d), nonneg=True)
        t = cp.Variable(n)
        self.om = cp.Parameter(nonneg=True)           # 1 - lam
        self.wts = cp.Parameter(n, nonneg=True)
        cons = [Q >> 0] + [cp.quad_form(z, Q) <= 1 for z in self.z0]
        for k in range(M):
            Dk, Fk, Hk = self.Ft[k] - np.eye(n), self.Ft[k], self.H[k]
            cons.append(cp.sum(mu[k]) <= self.om * (1 - 1e-5))   # room for the verification
            blk = cp.bmat([[Dk.T @ Q + Q @ Dk + Dk.T @ Q @ Dk + self.om * Q, Fk.T @ Q @ Hk],
                           [Hk.T @ Q @ Fk, Hk.T @ Q @ Hk - cp.diag(mu[k])]])
            cons.append((blk + blk.T) / 2 + 1e-6 * self.om * np.eye(n + d) << 0)
        for i in range(n):
            e = np.zeros((n, 1))
            e[i] = 1
            cons.append(cp.bmat([[cp.reshape(t[i], (1, 1), order="C"), e.T], [e, Q]]) >> 0)
        self.Q, self.mu = Q, mu
        self.prob = cp.Problem(cp.Minimize(self.wts @ t), cons)

    def solve(self, lam: float, weights: np.ndarray) -> np.ndarray | None:
        """Minimise ``weights . diag(Q^-1)`` at ``lam``; the verified bound
        on ``|xa_i|`` (n,), or None if the solution does not verify."""
        if self.structured:
            out = structured_ellipsoid(self.Ft, self.H, self.z0, lam,
                                       np.diag(np.asarray(weights, float)))
            return None if out is None else self.verify(lam, *out)
        self.om.value, self.wts.value = 1.0 - lam, np.asarray(weights, float)
        # a capped iteration count: an inaccurate answer is fine (verified)
        got = solve_unverified(self.prob, self.solver, 100, self.Q, self.mu)
        return None if got is None else self.verify(lam, *got)

    def verify(self, lam: float, Q: np.ndarray, mu: np.ndarray) -> np.ndarray | None:
        """Independent check of ``(lam, Q, mu)`` with ``eigvalsh`` (the F'QF
        form, not the solver's); a hair of slack is removed by shrinking Q
        (a larger, still checked ellipsoid) and inflating mu."""
        Qv = checked_invariant_ellipsoid(self.Ft, self.H, self.z0, lam, Q, mu, mu_floor=1e-12)
        if Qv is None:
            return None
        r = np.sqrt(np.diag(np.linalg.inv(Qv))) * self.s * (1 + 1e-9)
        if not np.all(np.isfinite(r)):
            return None
        return np.maximum(np.abs(self.xc - r), np.abs(self.xc + r))


#: from this many states on, the invariant-ellipsoid SDPs go through the
#: structured barrier solver (``sdp``); below, cvxpy + CLARABEL (the shipped
#: examples' exact path)
STRUCTURED_ELLIPSOID_MIN_STATES = 9
#: relative duality-gap bound at which the structured ellipsoid solve stops
ELLIPSOID_GAP = 5e-3
#: ... or when its objective (weighted squared semi-axes) has fallen by at
#: most this fraction over the last ``ELLIPSOID_STALL_ITERS`` iterations
ELLIPSOID_STALL = 1e-3
ELLIPSOID_STALL_ITERS = 3


def structured_ellipsoid(A: np.ndarray, H, z0, lam: float, Wobj: np.ndarray,
                         time_limit: float = 60.0):
    """Invariant ellipsoid ``{z : z' Q z <= 1}`` for ``z+ = A_k z + H_k d``,
    ``|d_j| <= 1``, by the structured barrier solver of ``sdp`` in the shape
    variable ``X = Q^-1``: the S-procedure condition of
    :func:`checked_invariant_ellipsoid` is, by a Schur complement and the
    congruence ``diag(X, I, I)``, the LMI (linear in ``X`` and ``mu_k``)::

        [[lam X, 0,          X A_k'],
         [0,     diag(mu_k), H_k'  ],   >= 0,   lam + sum(mu_k) <= 1,
         [A_k X, H_k,        X     ]]

    and ``z0 in E`` is ``[[1, z0'], [z0, X]] >= 0``; the objective
    ``trace(Wobj X)`` is linear (``Wobj = diag(w)``: the weighted squared
    semi-axes ``(Q^-1)_ii``). No ``N^2 x N^2`` KKT block: memory stays
    ``O(n^4)`` floats for ``n`` states (cvxpy + CLARABEL needed > 3 GB at
    ``n = 40``). Both phases by the primal-dual method ``sdp.solve_pd``:
    phase I (slack ``t`` on the mode LMIs from ``X = alpha I``, stopped at
    ``t < -margin``), then the objective to a gap of ``ELLIPSOID_GAP``;
    margins ``1e-6 (1 - lam)`` as in the cvxpy form.

    A (M, n, n), H sequence of (n, d), z0 sequence of (n,), Wobj (n, n)
    symmetric >= 0. Returns ``(Q (n, n), mu (M, d))`` UNVERIFIED (the caller
    checks them with :func:`checked_invariant_ellipsoid`), or None."""
    from . import sdp

    M, n, _ = A.shape
    d = H[0].shape[1]
    N = 2 * n + d
    om = 1.0 - lam
    delta = 1e-6 * om
    J0 = np.zeros((N, n)); J0[:n] = np.eye(n)
    J2 = np.zeros((N, n)); J2[n + d:] = np.eye(n)
    alpha = max(1.0, 2.0 * max(float(z @ z) for z in z0))
    kappa = 1e4 * alpha
    r2 = 1.0 / np.sqrt(2.0)

    def build(with_t: bool):
        pr = sdp.Problem()
        pr.sym_group("X", n)
        for k in range(M):
            pr.vec_group(f"mu{k}", d)
        if with_t:
            pr.vec_group("t", 1)
        I = np.eye(n)
        pr.add(sdp.Lmi(n, kappa * I, sym={"X": [(I, -I)]}, name="X<=kI"))
        for z in z0:
            Jz = np.zeros((n + 1, n)); Jz[1:] = I
            C0 = np.zeros((n + 1, n + 1)); C0[0, 0] = 1.0; C0[0, 1:] = z; C0[1:, 0] = z
            pr.add(sdp.Lmi(n + 1, C0, sym={"X": [(Jz, Jz)]}, name="start"))
        for k in range(M):
            C0 = np.zeros((N, N))
            C0[n + d:, n:n + d] = H[k]
            C0[n:n + d, n + d:] = H[k].T
            C0 -= delta * np.eye(N)
            U = np.zeros((d, N, 1))
            for j in range(d):
                U[j, n + j, 0] = r2
            vec = {f"mu{k}": (U, U.copy())}
            if with_t:
                vec["t"] = (np.eye(N)[None] * r2, np.eye(N)[None] * r2)
            JA = J2 @ A[k]
            pr.add(sdp.Lmi(N, C0, sym={"X": [(J0, lam * J0), (J2, J2), (JA, J0), (J0, JA)]},
                           vec=vec, name=f"mode{k}"))
            pr.add(sdp.Lmi(1, np.array([[om * (1 - 1e-5)]]),
                           vec={f"mu{k}": (np.full((d, 1, 1), r2), np.full((d, 1, 1), -r2))},
                           name=f"sum{k}"))
        return pr

    q = n * (n + 1) // 2
    ia, ib = np.triu_indices(n)
    pr = build(True)
    x0 = np.zeros(pr.nx)
    x0[:q] = (alpha * np.eye(n))[ia, ib]
    x0[q:q + M * d] = om * (1 - 1e-5) / (2.0 * d)
    worst = 0.0
    for lmi in pr.lmis:
        if lmi.name.startswith("mode"):
            worst = max(worst, -float(np.linalg.eigvalsh(pr.evaluate(lmi, x0))[0]))
    x0[-1] = worst + 1.0
    c = np.zeros(pr.nx); c[-1] = 1.0
    cpu0 = time.process_time()
    r1 = pr.solve_pd(c, x0, tau0=1.0 / max(1e-12, x0[-1]), stop=lambda x: x[-1] < -delta,
                  time_limit=time_limit)
    if r1.x is None or not r1.x[-1] < -delta:
        return None
    pr2 = build(False)
    x = r1.x[:-1].copy()
    W = 0.5 * (Wobj + Wobj.T)
    c2 = np.zeros(pr2.nx)
    c2[:q] = np.where(ia == ib, 1.0, 2.0) * W[ia, ib]
    obj0 = float(c2 @ x)
    hist = []

    def stalled(xk) -> bool:
        # the duality gap often stalls at a few % (a rounding floor) and the
        # run ends in a numerical breakdown 10+ iterations later; the primal
        # objective stops moving first (40 x 8 chain: 31 -> ~20 iterations,
        # the same bound to 1e-4)
        hist.append(float(c2 @ xk))
        return len(hist) > ELLIPSOID_STALL_ITERS and \
            hist[-1 - ELLIPSOID_STALL_ITERS] - hist[-1] <= ELLIPSOID_STALL * abs(hist[-1])

    r2_ = pr2.solve_pd(c2, x, tau0=pr2.nu() / max(obj0, 1e-300), max_iter=200,
                    gap_tol=lambda v: ELLIPSOID_GAP * abs(v), stop=stalled,
                    time_limit=max(1.0, time_limit - (time.process_time() - cpu0)))
    if r2_.x is not None:
        x = r2_.x
    X = pr2.smat("X", x)
    try:
        Q = np.linalg.inv(X)
    except np.linalg.LinAlgError:
        return None
    mu = x[q:q + M * d].reshape(M, d)
    return 0.5 * (Q + Q.T), mu


def _response_size(F, G, lo, hi, y_lo, y_hi, xc, blocks: int = 400) -> np.ndarray:
    """Rough per-state size of the reachable set (the l1 impulse response of
    mode 0, truncated) to scale the ellipsoid SDP; only conditioning
    depends on it."""
    n = F.shape[1]
    half = (hi - lo) / 2
    pows, FB = _power_block(F[0])
    acc, C = np.zeros(n), np.eye(n)
    for _ in range(blocks):
        blk = np.einsum("in,bnm->bim", C, pows)
        acc += (np.abs(blk @ G[0]) @ half).sum(axis=0)
        C = C @ FB
        if not np.all(np.isfinite(C)) or np.abs(C).max() < 1e-3:
            break
    s = acc + np.abs(xc) + max(abs(y_lo), abs(y_hi), 1.0)
    return np.where(np.isfinite(s) & (s > 0), s, max(abs(y_lo), abs(y_hi), 1.0))


def ellipsoid_bound(F: np.ndarray, G: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    y_lo: float, y_hi: float, rho: float, solver: str = "CLARABEL") -> np.ndarray | None:
    """Tighter guaranteed bound on ``|xa_i|`` [degC]: invariant ellipsoids
    common to all modes (S-procedure, :class:`_EllipsoidSDP`).

    The ellipsoid is centred on the mean over the modes of the equilibria
    at the centre of the input box: the reachable set of the
    absolute-temperature observer sits around the operating temperatures,
    not around 0 degC, and a centred ellipsoid is about half as wide (the
    origin is the fallback centre). ``lam`` is searched on a grid with the
    sum of the per-state extents as objective; then (models with
    ``n * M <= 24``, to bound the cost) every state is minimised on its own
    at its best ``lam``. Every solution is re-verified
    with ``eigvalsh``; the result is the per-state minimum over all verified
    ellipsoids (each one is a valid bound). Returns (n,) or None."""
    M, n, _ = F.shape
    wc = (lo + hi) / 2
    centres = []
    try:
        xc = np.mean([np.linalg.solve(np.eye(n) - F[k], G[k] @ wc) for k in range(M)], axis=0)
        if np.all(np.isfinite(xc)):
            centres.append(xc)
    except np.linalg.LinAlgError:
        pass
    centres.append(np.zeros(n))
    best = None
    for xc in centres:
        sdp = _EllipsoidSDP(F, G, lo, hi, y_lo, y_hi, xc,
                            _response_size(F, G, lo, hi, y_lo, y_hi, xc), solver)
        found = []
        # large models: few decay rates (each structured solve costs
        # seconds): 0.9 and 0.7, and 0.4 only when 0.7 was the better one
        # (the thermal chains' best is 0.9 -- 10-40 states, 2026-12-17: 3-30 %
        # below 0.7 and 0.3 --, a random 10-state system's 0.5-0.7)
        grid = (0.9, 0.7, 0.5, 0.3, 0.15) if not sdp.structured else (0.9, 0.7, 0.4)
        for t, f in enumerate(grid):
            if sdp.structured and t == 2 and not (len(found) == 2 and found[1][1].sum() < found[0][1].sum()):
                break
            lam = 1.0 - (1.0 - rho ** 2) * f
            b = sdp.solve(lam, np.ones(n))
            if b is not None:
                found.append((lam, b))
                best = b if best is None else np.minimum(best, b)
        if 1 < n and n * M <= 24 and found:       # per-state refinement: small models only (cost)
            for i in range(n):
                lam = min(found, key=lambda x: x[1][i])[0]
                w = np.full(n, 1e-4)
                w[i] = 1.0
                b = sdp.solve(lam, w)
                if b is not None:
                    best = np.minimum(best, b)
        if best is not None:
            break
    return best


def l1_bound(F: np.ndarray, G: np.ndarray, P: np.ndarray, rho: float, lo: np.ndarray,
             hi: np.ndarray, y_lo: float, y_hi: float, rel_tol: float = 1e-5,
             max_steps: int = 250_000) -> np.ndarray | None:
    """Exact bound on ``|xa_i|`` [degC] for a ONE-mode observer (None if
    ``M > 1``): the l1 norm of the impulse response towards each state.

    ``sup_N e_i' x[N] = sup_N [h0(c_N) + sum_{t<N} hW(G' c_t)]`` with the
    costate ``c_t = (F')^t e_i``, the support functions ``hW`` of the input
    box and ``h0`` of the start ``{y0 1}``. The partial sums are evaluated
    exactly (up to float rounding, covered by a ``1e-6`` relative margin)
    for ``N <= K``; for ``N > K`` the rest is bounded with the common-P
    contraction ``||F' c||_{P^-1} <= rho ||c||_{P^-1}``:
    ``sum_{t>=K} |hW| + |h0(c_N)| <= ||c_K||_{P^-1} (beta / (1 - rho) + ||x0||_P)``.
    ``K`` grows until that tail is below ``rel_tol`` of the bound (or
    ``max_steps``: still valid, only less tight). This is the smallest valid
    bound (the worst input sequence attains it up to the tail), which no
    ellipsoid reaches for a box of inputs."""
    from scipy.linalg import eigh

    M, n, _ = F.shape
    if M != 1:
        return None
    Fk, Gk = F[0], G[0]
    # re-verify the contraction used for the tail (never trust the caller)
    rho_chk = float(np.sqrt(max(0.0, eigh(Fk.T @ P @ Fk, P, eigvals_only=True)[-1])))
    rho = max(float(rho), rho_chk)
    if not rho < 1:
        return None
    wc, half = (lo + hi) / 2, (hi - lo) / 2
    Pinv = np.linalg.inv(P)
    beta, x0P = _pnorm_terms(G, P, lo, hi, y_lo, y_hi)
    tail_gain = beta / (1.0 - rho) + x0P
    pows, FB = _power_block(Fk)
    B = len(pows)
    Ct = np.eye(n)                           # rows c_t' = e_i' F^t, t = block start
    cum_p = np.zeros(n)
    cum_m = np.zeros(n)
    best_p = np.full(n, -np.inf)
    best_m = np.full(n, -np.inf)
    one = np.ones(n)
    steps = 0
    while True:
        blk = np.einsum("in,bnm->bim", Ct, pows)           # (B, n, n): e_i' F^(t + b)
        V = blk @ Gk                                         # (B, n, d)
        hp = V @ wc + np.abs(V) @ half                       # max over the box of  c' G w
        hm = -V @ wc + np.abs(V) @ half                      # max over the box of -c' G w
        s = blk @ one                                        # c' 1
        h0p = np.maximum(s * y_lo, s * y_hi)
        h0m = np.maximum(-s * y_lo, -s * y_hi)
        # partial sums before each step of the block: cum + sum_{b' < b} h
        pre_p = cum_p + np.concatenate([np.zeros((1, n)), np.cumsum(hp, axis=0)[:-1]])
        pre_m = cum_m + np.concatenate([np.zeros((1, n)), np.cumsum(hm, axis=0)[:-1]])
        best_p = np.maximum(best_p, np.max(pre_p + h0p, axis=0))
        best_m = np.maximum(best_m, np.max(pre_m + h0m, axis=0))
        cum_p = cum_p + hp.sum(axis=0)
        cum_m = cum_m + hm.sum(axis=0)
        Ct = Ct @ FB
        steps += B
        if not np.all(np.isfinite(Ct)):
            return None
        tail = np.sqrt(np.einsum("in,nm,im->i", Ct, Pinv, Ct)) * tail_gain
        bp = np.maximum(best_p, cum_p + tail)
        bm = np.maximum(best_m, cum_m + tail)
        if np.all(tail <= rel_tol * np.maximum(np.maximum(np.abs(bp), np.abs(bm)), 1e-300)) or \
                steps >= max_steps:
            break
    X = np.maximum(bp, bm)
    return X * (1 + 1e-6) + 1e-12


def _frac_bits_for(bound: float, width: int, guard_bits: int) -> int:
    """Largest f with ``bound * 2**(f + guard_bits) <= 2**(width-1) - 1``."""
    if bound <= 0:
        return width - 1 - guard_bits
    f = int(np.floor(np.log2((2.0 ** (width - 1) - 1) / bound))) - guard_bits
    return f


def _row(Mrow: np.ndarray, fxi: int, fv: np.ndarray, vmax: list[int], wc: int,
         s_max: int = 62) -> tuple[list[int], int, int]:
    """Integer row and shift: the largest shift ``s`` whose coefficients
    fit ``wc`` bits and whose worst-case accumulator fits int64."""
    cmax = (1 << (wc - 1)) - 1
    xs = [float(m) for m in Mrow]
    fs = [int(f) for f in fv]
    # the entry most likely to overflow first: rejects most shifts with one rounding
    top = max(range(len(xs)), key=lambda j: abs(xs[j]) * 2.0 ** (fxi - fs[j])) if xs else None
    for s in range(min(s_max, _row_start(Mrow, fxi, fv, wc)), 0, -1):
        if top is not None and abs(_round_half_up(xs[top], fxi + s - fs[top])) > cmax:
            continue
        c = [_round_half_up(x, fxi + s - f) for x, f in zip(xs, fs)]
        if max(abs(x) for x in c) > cmax:
            continue
        acc = acc_bound(c, vmax, s)
        if acc <= INT64_MAX:
            return c, s, acc
    raise DesignError("a coefficient is too large for the coefficient word length even with shift 1; "
                      "raise fixed_point.coef_bits or lower fixed_point.state_bits")


def _row_start(Mrow, fxi: int, fv, wc: int) -> int:
    """A shift ``s0`` such that every shift ``s >= s0`` makes some
    coefficient ``round(m_j 2^(fxi + s - fv_j))`` exceed ``2^(wc-1) - 1``:
    the search in :func:`_row` starts there (same first success as from 62,
    without the exact roundings of shifts that cannot fit)."""
    cmax = (1 << (wc - 1)) - 1
    top = max((abs(float(m)) * 2.0 ** (int(fxi) - int(f)) for m, f in zip(Mrow, fv)), default=0.0)
    if not (top > 0 and math.isfinite(top)):
        return 62
    s0 = math.floor(math.log2((cmax + 0.5) / top)) + 2   # +1: certainly too big; +1: float log2 margin
    return int(max(1, min(62, s0)))


def _round_half_up(x: float, e: int) -> int:
    """``floor(x * 2**e + 1/2)`` computed exactly (Fraction for safety)."""
    v = math.ldexp(float(x), int(e))           # exact: a power-of-two scaling
    if math.isfinite(v) and abs(v) < 2.0 ** 51 and (v == 0 or abs(v) > 2.0 ** -900):
        return math.floor(v + 0.5)              # exact: v + 1/2 needs no rounding below 2^51
    from fractions import Fraction

    return int(np.floor(Fraction(x) * (Fraction(2) ** e) + Fraction(1, 2)))


def _rows(W: np.ndarray, f_x, fv, vmax, wc: int, s_max) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_row` for every row of ``W`` (M, n, nv) at once (the same
    integers: the same float roundings, the exact ``_round_half_up``
    fallback only where it can matter, exact Python-int accumulator bounds):
    ``(coef (M, n, nv) int64, shift (M, n) int64, acc (M, n) object)``.
    ``s_max`` (M, n) int: the largest shift tried per row. Raises
    DesignError like :func:`_row` when a row fits no shift."""
    M, n, nv = W.shape
    cmax = (1 << (wc - 1)) - 1
    fx = np.asarray(f_x, dtype=np.int64)[None, :, None]
    fvv = np.asarray(fv, dtype=np.int64)[None, None, :]
    E0 = fx - fvv                                       # (1, n, nv): exponent at shift 0
    # _row_start for every row (its +2 covers a one-ulp difference of the log)
    mag = np.abs(W) * np.ldexp(1.0, E0)
    top = mag.max(axis=2)
    good = (top > 0) & np.isfinite(top)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        s0 = np.floor(np.log2((cmax + 0.5) / np.where(good, top, 1.0))) + 2
    start = np.where(good, np.clip(s0, 1, 62), 62).astype(np.int64)
    s = np.minimum(np.asarray(s_max, dtype=np.int64), start)
    coef = np.zeros((M, n, nv), dtype=np.int64)
    shift = np.zeros((M, n), dtype=np.int64)
    acc = np.zeros((M, n), dtype=object)
    # operand magnitudes grouped by value: acc = sum_g v_g * sum_{j in g} |c_j| + 2^(s-1)
    vals = [int(x) for x in vmax]
    groups = [(v, np.array([j for j in range(nv) if vals[j] == v])) for v in dict.fromkeys(vals)]
    todo = np.ones((M, n), dtype=bool)
    while todo.any():
        if np.any(todo & (s < 1)):
            raise DesignError("a coefficient is too large for the coefficient word length even with shift 1; "
                              "raise fixed_point.coef_bits or lower fixed_point.state_bits")
        ks, is_ = np.nonzero(todo)
        sr = s[ks, is_]
        v = np.ldexp(W[ks, is_], E0[0, is_] + sr[:, None])      # (r, nv), exact scalings
        big = ~np.isfinite(v) | (np.abs(v) >= 2.0 ** 51)        # |c| > cmax for sure
        c = np.floor(np.where(big, 0.0, v) + 0.5)
        c = np.where(np.abs(v) <= 2.0 ** -900, 0.0, c)          # floor(v + 1/2) = 0 exactly
        ok = ~big.any(axis=1) & (np.abs(c).max(axis=1) <= cmax)
        ci = c.astype(np.int64)
        sums = [np.abs(ci[:, g]).sum(axis=1) for _, g in groups]    # exact int64 (< nv 2^31)
        approx = sum(float(vg) * sg.astype(float) for (vg, _), sg in zip(groups, sums)) + np.ldexp(1.0, sr - 1)
        ok &= approx < 2.0 ** 63 * (1 + 1e-9)                 # clearly too large otherwise
        rows = np.flatnonzero(ok)
        exact = [sum(vg * int(sg[r]) for (vg, _), sg in zip(groups, sums)) + (1 << (int(sr[r]) - 1))
                 for r in rows.tolist()]
        fit = np.array([a <= INT64_MAX for a in exact], dtype=bool)
        rows = rows[fit] if len(rows) else rows
        kk, ii = ks[rows], is_[rows]
        coef[kk, ii], shift[kk, ii] = ci[rows], sr[rows]
        acc[kk, ii] = np.array([a for a, f in zip(exact, fit) if f] + [None], dtype=object)[:-1]
        todo[kk, ii] = False
        s = np.where(todo, s - 1, s)
    return coef, shift, acc


def _tables(W, f_x, f_u, fT, ws, wc, scaling, delta, uniform: bool = False, pattern=None):
    """Integer tables for the state formats ``f_x``: ``(fv, coef, shift,
    acc_bound, F_hat, G_hat)`` (see :func:`quantize`). ``uniform``: one
    shift per row for all modes (the smallest of the modes' own), so the
    generated step uses its fast row forms for every row. ``pattern``
    (n, nv) bool: coefficients outside it are 0 (the step multiplies only
    what some mode uses: the cost stays that of the pattern)."""
    M, n, _ = W.shape
    m = len(f_u)
    fv = np.concatenate([f_x, f_u, [fT, fT]]).astype(np.int64)
    vmax = operand_max(n, m + 2, ws)
    # every row at once (:func:`_rows`: the same integers as :func:`_row` row by row)
    coef, shift, accb = _rows(W, f_x, fv, vmax, wc, np.full((M, n), 62))
    if scaling == "matrix":
        s = np.repeat(shift.min(axis=1, keepdims=True), n, axis=1)
        coef, shift, accb = _rows(W, f_x, fv, vmax, wc, s)
    if uniform:
        s = np.repeat(shift.min(axis=0, keepdims=True), M, axis=0)
        redo = shift != s
        if redo.any():
            c2, s2, a2 = _rows(W, f_x, fv, vmax, wc, s)
            if np.any(s2[redo] != s[redo]):        # cannot happen (a smaller shift always fits)
                raise DesignError("no common row shift")
            coef[redo], shift[redo], accb[redo] = c2[redo], s2[redo], a2[redo]
    if pattern is not None:
        coef = np.where(pattern[None], coef, 0)
        for k in range(M):
            for i in range(n):
                accb[k, i] = acc_bound(coef[k, i], vmax, int(shift[k, i]))
    # Exact dyadic values: c * 2**(fv_j - f_x_i - s_i) (exact in float64).
    expo = fv[None, None, :] - f_x[None, :, None] - shift[:, :, None]
    What = np.ldexp(coef.astype(np.float64), expo.astype(np.int64))
    F_hat = What[:, :, :n] + (np.eye(n) if delta else 0.0)  # exact: entries are dyadic
    return fv, coef, shift, accb, F_hat, What[:, :, n:]


def _pnorm_box(P: np.ndarray, D: np.ndarray) -> float:
    """Upper bound of ``sqrt(d' P d)`` over ``|d_i| <= D_i``."""
    return float(np.sqrt(D @ np.abs(P) @ D))


def fixed_float_error(F_hat, G_hat, F, G, X, f_x, f_T: int, P: np.ndarray, rho: float,
                      lo, hi, inflate: float = 1.0) -> np.ndarray:
    """Bound on ``|x_fixed_i - x_float_i|`` [degC] (n,) when every ``F_hat_k``
    contracts by ``rho < 1`` in ``P``: ``e+ = F_hat e + d`` with ``|d_i| <=
    sum_j |F_hat - F|_ij X_j + sum_j |G_hat - G|_ij W_j + LSB_i / 2`` (X:
    state bound (n,), W: largest |input| of the box ``(lo, hi)``), so
    ``|e_i| <= sqrt((P^-1)_ii) max(||e0||_P, ||d||_P / (1 - rho))``.
    ``inflate`` multiplies the radius and the result (certify.py covers its
    own float rounding with it). Used by :func:`quantize` to choose the
    state formats and by ``certify.certify`` (with the certified rho)."""
    Wmax = np.maximum(np.abs(lo), np.abs(hi))
    f_x = np.asarray(f_x)
    lsb = np.ldexp(1.0, -f_x.astype(int))
    D = np.zeros(len(f_x))
    for k in range(len(F)):
        D = np.maximum(D, np.abs(F_hat[k] - F[k]) @ X + np.abs(G_hat[k] - G[k]) @ Wmax + 0.5 * lsb)
    e0 = np.where(f_x < f_T, 0.5 * lsb, 0.0)
    R = max(_pnorm_box(P, e0), _pnorm_box(P, D) / (1.0 - rho)) * inflate
    return np.sqrt(np.diag(np.linalg.inv(P))) * R * inflate


def _error_proxy(F_hat, G_hat, F, G, X, f_x, fT, ws, P, lo, hi, est) -> float:
    """Predicted bound on |estimate_fixed - estimate_float| [degC]
    (:func:`fixed_float_error` with the float contraction of ``F_hat`` in
    ``P``; inf if it is not contractive or a state would not fit)."""
    from scipy.linalg import eigh

    Pf = P / np.max(np.abs(P))
    try:
        rho = max(float(np.sqrt(max(0.0, eigh(Fk.T @ Pf @ Fk, Pf, eigvals_only=True)[-1]))) for Fk in F_hat)
    except (np.linalg.LinAlgError, ValueError):
        return float("inf")
    if not rho < 1:
        return float("inf")
    err = fixed_float_error(F_hat, G_hat, F, G, X, f_x, fT, Pf, rho, lo, hi)
    cap = (2.0 ** (ws - 1) - 1) * np.ldexp(1.0, -np.asarray(f_x, dtype=int))
    if not np.all(X + err <= cap * (1 - 1e-6)):
        return float("inf")
    return float(err[est])


class _Axis0Convolver:
    """Full linear convolution along axis 0 of a fixed ``a`` (N, ...) with
    arrays ``b`` (N, ...) broadcasting against it: the same operations as
    ``scipy.signal.fftconvolve(a, b, axes=0)`` (real FFTs of length
    ``next_fast_len(2N - 1)``, so the same values), with ``a``'s spectrum
    computed once and without importing ``scipy.signal`` (~0.5 s)."""

    def __init__(self, a: np.ndarray):
        from scipy import fft as sp_fft

        self.fft, self.N = sp_fft, a.shape[0]
        self.L = 2 * self.N - 1
        self.shape = [sp_fft.next_fast_len(self.L, True)]
        self.a = a
        self.sa = sp_fft.rfftn(a, self.shape, axes=[0]) if self.N > 1 else None

    def __call__(self, b: np.ndarray) -> np.ndarray:
        if b.shape[0] != self.N:
            raise ValueError("both operands need the same length along axis 0")
        if self.N == 1:                     # fftconvolve drops length-1 axes: a plain product
            return self.a * b
        sb = self.fft.rfftn(b, self.shape, axes=[0])
        return self.fft.irfftn(self.sa * sb, self.shape, axes=[0])[:self.L].copy()


def sensitivity(F: np.ndarray, G: np.ndarray, lo, hi, y_lo: float, y_hi: float, est: int,
                tol: float = 1e-6, cap: int = 40000) -> tuple[np.ndarray, np.ndarray]:
    """First-order worst-case effect [degC] of coefficient and rounding
    errors on the estimate, per mode held (used to choose the formats).

    With ``g_i(t) = e_est' F^t e_i`` (how an error injected into row ``i``
    reaches the estimate ``t`` steps later), a unit error in coefficient
    ``(i, j)`` perturbs row ``i`` by the operand ``v_j(t)``: for an input
    column ``|v_j|`` is the declared input (``sum|g_i| half_j +
    |sum g_i| |centre_j|``), for a state column it is the float state
    itself, a response to the inputs and the start (the l1 norm of the
    convolution ``g_i * (e_j' F^s G)`` over the box, plus the start). So
    ``sum_ij |dW_ij| S_ij + sum_i R_i LSB_i / 2`` bounds the estimate's
    error to first order (ignoring the error's effect on the dynamics).

    Returns ``S`` (M, n, nv) and ``R`` (M, n) = ``sum_t |g_i(t)|``."""
    M, n, _ = F.shape
    if n >= STRUCTURED_ELLIPSOID_MIN_STATES:
        return _sensitivity_decimated(F, G, lo, hi, y_lo, y_hi, est, tol)
    d = G.shape[2]
    wc, half = (lo + hi) / 2, (hi - lo) / 2
    ymax = max(abs(y_lo), abs(y_hi))
    S = np.zeros((M, n, n + d))
    R = np.zeros((M, n))
    for k in range(M):
        Fk, Gk = F[k], G[k]
        g, P, s1 = [], [], []
        c = np.zeros(n)
        c[est] = 1.0
        Pk = Gk.copy()
        one = np.ones(n)
        for t in range(cap):
            g.append(c)
            P.append(Pk)
            s1.append(one)
            c = c @ Fk
            Pk = Fk @ Pk
            one = Fk @ one
            if t > 64 and t % 64 == 0 and max(np.abs(c).max(), np.abs(Pk).max()) < tol:
                break
        g, P, s1 = np.array(g), np.array(P), np.array(s1)       # (N, n), (N, n, d), (N, n)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(P))):
            return np.full((M, n, n + d), np.inf), np.full((M, n), np.inf)
        A1, A0 = np.abs(g).sum(axis=0), g.sum(axis=0)
        R[k] = A1
        S[k, :, n:] = A1[:, None] * half[None, :] + np.abs(A0)[:, None] * np.abs(wc)[None, :]
        conv = _Axis0Convolver(g[:, :, None])
        for j in range(n):
            # (2N-1, n, d): from the inputs through x_j and an injection into row i to the estimate
            h = conv(P[:, j, None, :])
            S[k, :, j] = (np.abs(h) @ half).sum(axis=0) + np.abs(h.sum(axis=0) @ wc) + \
                A1 * np.abs(s1[:, j]).max() * ymax
    return S, R


#: samples per fastest time constant in :func:`_sensitivity_decimated`
SENSITIVITY_SAMPLES_PER_TAU = 8


def _sensitivity_decimated(F, G, lo, hi, y_lo: float, y_hi: float, est: int, tol: float = 1e-6,
                           max_samples: int = 6000) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sensitivity` for large models (from
    ``STRUCTURED_ELLIPSOID_MIN_STATES`` states): the same sums, evaluated on
    every ``D``-th step (``D``: an eighth of the fastest time constant of
    the mode, so the responses are smooth between samples) as Riemann sums
    -- ``sum_t |h(t)| ~ D sum_b |h(bD)|`` and the convolution
    ``h(bD) ~ D sum_b' g((b - b')D) P(b'D)`` -- and with only the input
    columns that vary in the FFT (``sum_t h(t)`` is the product of the
    sums). A proxy that ranks candidate formats (the few best are ranked by
    the exact ``errbound.mode_l1``), not a bound: at 40 states and 8 modes
    the full-resolution form needs ~10^9 convolution outputs (~60 s).
    Returns ``S`` (M, n, nv) and ``R`` (M, n)."""
    M, n, _ = F.shape
    d = G.shape[2]
    wc, half = (lo + hi) / 2, (hi - lo) / 2
    var = np.flatnonzero(half > 0)
    ymax = max(abs(y_lo), abs(y_hi))
    S = np.zeros((M, n, n + d))
    R = np.zeros((M, n))
    for k in range(M):
        Fk, Gk = F[k], G[k]
        lam = float(np.min(np.abs(np.linalg.eigvals(Fk))))
        tau = -1.0 / np.log(lam) if 0 < lam < 1 else 0.0
        D = max(1, int(tau / SENSITIVITY_SAMPLES_PER_TAU))
        FD = np.linalg.matrix_power(Fk, D)
        g, P, s1 = [], [], []
        c = np.zeros(n)
        c[est] = 1.0
        Pk, one = Gk.copy(), np.ones(n)
        for t in range(max_samples):
            g.append(c)
            P.append(Pk)
            s1.append(one)
            c, Pk, one = c @ FD, FD @ Pk, FD @ one
            if t > 8 and max(np.abs(c).max(), np.abs(Pk).max()) < tol:
                break
        g, P, s1 = np.array(g), np.array(P), np.array(s1)       # (N, n), (N, n, d), (N, n)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(P))):
            return np.full((M, n, n + d), np.inf), np.full((M, n), np.inf)
        A1, A0 = D * np.abs(g).sum(axis=0), D * g.sum(axis=0)
        R[k] = A1
        S[k, :, n:] = A1[:, None] * half[None, :] + np.abs(A0)[:, None] * np.abs(wc)[None, :]
        Psum = D * P.sum(axis=0)                                   # (n, d)
        conv = _Axis0Convolver(g[:, :, None])
        for j in range(n):
            hv = D * conv(P[:, j][:, None, var])                      # (2N-1, n, |var|)
            hsum = A0[:, None] * Psum[j][None, :]                  # sum_t h(t) (n, d)
            S[k, :, j] = D * (np.abs(hv) @ half[var]).sum(axis=0) + np.abs(hsum @ wc) + \
                A1 * np.abs(s1[:, j]).max() * ymax
    return S, R


def _proxy(S, R, W, F_hat_full, f_x, delta) -> float:
    """``max_k sum_ij |W_hat - W| S + sum_i R LSB/2`` (:func:`sensitivity`)."""
    lsb = np.ldexp(1.0, -np.asarray(f_x, dtype=int))
    dW = np.abs(F_hat_full - W)
    return float(np.max((dW * S).sum(axis=(1, 2)) + R @ (0.5 * lsb)))


def _search_formats(W, F, G, X, f_max, f_u0, free_u, fT, ws, wc, scaling, delta, lo, hi, est, P):
    """State formats (per-state headroom 0..7 below ``f_max``) and, for
    heaters without a user-fixed format, input formats that minimise the
    first-order error proxy (:func:`sensitivity`): fewer fraction bits of a
    state or an input scale its column's coefficients up (the row shift is
    set by the row's largest entry), so small entries are resolved more
    finely, at the cost of coarser rounding. Coordinate descent from the
    widest formats. A candidate whose quantized modes do not contract in
    the design's ``P`` (float check; certify.py decides exactly) or whose
    states would not fit is never taken; if no candidate passes, the cost
    reference below is returned. Returns ``(f_x, f_u, tables, S)``."""
    M, n, _ = W.shape
    m = len(f_u0)
    S, R = sensitivity(F, G, lo, hi, float(lo[m]), float(hi[m]), est)
    cache = {}
    # The cost reference: the widest formats at the best uniform headroom
    # (the former choice). Candidates keep its split rows (pd_fixed.h,
    # 16-bit coefficients) and multiply at most ~10 % more coefficients
    # (finer formats resolve entries that used to round to 0), and every
    # row has one shift for all modes (fast row forms): the step's
    # instruction count grows by at most ~10 %.
    base, why = None, None
    for head in range(8):
        try:
            tb = _tables(W, f_max - head, f_u0, fT, ws, wc, scaling, delta, uniform=True)
        except DesignError as e:
            why = why or e
            continue
        sc = _error_proxy(tb[4], tb[5], F, G, X, f_max - head, fT, ws, P, lo, hi, est)
        if base is None or sc < base[0]:
            base = (sc, tb)
    if base is None:
        raise why
    n_used = int((base[1][1] != 0).any(axis=0).sum())
    max_used = n_used + max(1, n_used // 10)     # a MAC costs ~3-4 instructions: <= ~10 % more
    split0 = _split_rows(base[1][1], wc, base[1][2], ws, delta)

    proxy = {}

    def candidate(fx, fu):
        """(proxy value, tables) before the admissibility filters of
        :func:`score` (the filters cost more than the proxy: they run only
        where a candidate could be taken)."""
        key = (tuple(fx), tuple(fu))
        if key not in proxy:
            try:
                tabs = _tables(W, np.array(fx, dtype=np.int64), np.array(fu, dtype=np.int64), fT, ws, wc,
                               scaling, delta, uniform=True)
            except DesignError:
                proxy[key] = (np.inf, None)
                return proxy[key]
            F_hat, G_hat = tabs[4], tabs[5]
            full = np.concatenate([F_hat - np.eye(n) if delta else F_hat, G_hat], axis=2)
            with np.errstate(invalid="ignore"):
                proxy[key] = (_proxy(S, R, W, full, fx, delta), tabs)
        return proxy[key]

    def score(fx, fu):
        key = (tuple(fx), tuple(fu))
        if key not in cache:
            v, tabs = candidate(fx, fu)
            if tabs is None or np.any(split0 & ~_split_rows(tabs[1], wc, tabs[2], ws, delta)) or \
                    int((tabs[1] != 0).any(axis=0).sum()) > max_used:
                cache[key] = (np.inf, None)
                return cache[key]
            old = _error_proxy(tabs[4], tabs[5], F, G, X, np.array(fx), fT, ws, P, lo, hi, est)
            cache[key] = (v if np.isfinite(old) else np.inf, tabs)
        return cache[key]

    def better(tx, tu, fx, fu) -> bool:
        """``score(tx, tu) < score(fx, fu) (1 - 1e-9)``, the filters of the
        candidate only evaluated when its proxy is below the bar."""
        bar = score(fx, fu)[0] * (1 - 1e-9)
        return bool(candidate(tx, tu)[0] < bar) and bool(score(tx, tu)[0] < bar)

    def descend(fx, fu):
        for _ in range(6):
            improved = False
            for i in range(n + m):
                if i >= n and not free_u[i - n]:
                    continue
                for step in (-1, 1, -2, 2, -4, 4, -8):
                    tx, tu = list(fx), list(fu)
                    if i < n:
                        tx[i] += step
                        if not (f_max[i] - 12 <= tx[i] <= f_max[i]):
                            continue
                    else:
                        tu[i - n] += step
                        if not (0 <= tu[i - n] <= f_u0[i - n]):
                            continue
                    if better(tx, tu, fx, fu):
                        fx, fu, improved = tx, tu, True
            if not improved:
                break
        return fx, fu

    # Starts: the two best uniform headrooms, each with the widest input
    # formats and with 10 fewer input bits (a coordinate descent alone
    # stops in local minima of this staircase function).
    fx0, fu0 = list(map(int, f_max)), list(map(int, f_u0))
    unif = sorted(([f - h for f in fx0] for h in range(8)), key=lambda c: score(c, fu0)[0])[:2]
    starts = [(c, fu0) for c in unif]
    if any(free_u):
        fu_lo = [max(0, f - 10) if fr else f for f, fr in zip(fu0, free_u)]
        starts += [(c, fu_lo) for c in unif]
    ends = [descend(list(c), list(u)) for c, u in starts]
    # The proxy is first order (it ignores how the coefficient error moves
    # the poles): the few best candidates are ranked by the exact per-mode
    # worst case of the error system instead (errbound.mode_l1).
    ranked = []          # the 4 best admissible candidates seen, by proxy (then key)
    for v, k in sorted((v[0], k) for k, v in proxy.items() if np.isfinite(v[0])):
        if len(ranked) == 4:
            break
        if np.isfinite(score(*k)[0]):
            ranked.append((v, k))
    top = [k for k in dict.fromkeys([k for _, k in ranked[:4]] + [(tuple(a), tuple(b)) for a, b in ends])
           if cache[k][1] is not None and np.isfinite(cache[k][0])]
    if top:
        # min over top of (exact, proxy, position in top), by branch and
        # bound: a candidate is dropped as soon as one held mode exceeds the
        # best exact error so far (the same pick as evaluating them all).
        # The best so far's worst modes go first (most candidates drop at one).
        best_key, order, modes = None, list(range(len(top))), list(range(M))
        order.sort(key=lambda t: cache[top[t]][0])
        for t in order:
            k = top[t]
            got = _exact_error(cache[k][1], k[0], F, G, lo, hi, fT, est,
                               stop_above=None if best_key is None else best_key[0], modes=modes)
            if got is not None and (best_key is None or (got[0], cache[k][0], t) < best_key):
                best_key = (got[0], cache[k][0], t)
                modes = sorted(range(M), key=lambda md: -got[1][md])
        k = top[best_key[2]]
        fx, fu = list(k[0]), list(k[1])
    else:
        fx, fu = min(ends, key=lambda e: score(*e)[0])
    v, tabs = score(fx, fu)
    if tabs is None or not np.isfinite(v):
        tb = base[1]
        return tb[0][:len(fx)].astype(np.int64), np.array(f_u0, dtype=np.int64), tb, S
    return np.array(fx, dtype=np.int64), np.array(fu, dtype=np.int64), tabs, S


def _exact_error(tabs, f_x, F, G, lo, hi, fT: int, est: int, stop_above: float | None = None,
                 modes=None) -> tuple[float, list] | None:
    """Largest over the modes of the exact worst-case estimate error with
    that mode held (``errbound.mode_l1``) for candidate tables, and the
    per-mode values (M,) (-inf where not computed); inf if it cannot be
    computed. ``modes``: the evaluation order (the maximum does not depend
    on it). With ``stop_above``: None as soon as one mode exceeds it (the
    candidate cannot be the smallest)."""
    from types import SimpleNamespace

    from . import errbound

    M, n = F.shape[:2]
    q = SimpleNamespace(n_modes=M, n_states=n, F=F, G=G, F_hat=tabs[4], G_hat=tabs[5],
                        f_x=np.asarray(f_x), f_T=fT)
    m = G.shape[2] - 2
    es = errbound.error_system(q, lo, hi, float(lo[m]), float(hi[m]))
    row = np.zeros((1, 2 * n))
    row[0, n + est] = 1.0
    worst, per = 0.0, [-np.inf] * M
    for k in (range(M) if modes is None else modes):
        b = errbound.mode_l1(es, k, row, rel_tol=1e-3)
        per[k] = float("inf") if b is None else float(b[0])
        worst = max(worst, per[k])
        if stop_above is not None and worst > stop_above:
            return None
        if b is None:
            return worst, per
    return worst, per


def _split_rows(coef, wc: int, shift=None, ws: int = 32, delta: bool = False) -> np.ndarray:
    """Cheap-row flags (k, n) bool that set the step's cost (mirrors
    ``emit.step_plan``'s conditions, which it re-proves): the ARMv6-M
    half-word sums (pd_fixed.h "Split multiplies": 16-bit coefficients with
    ``sum |c| <= 65535`` and negative + positive sums ``<= 65536`` in every
    mode; 32-bit: the same sums of the high halves for the uint32 ``XA``)
    and, with ``shift``, the form-A finish (``w + s <= 62`` and the offset
    sum below 2^63)."""
    c = coef if wc <= 16 else np.floor_divide(coef, 1 << 16)
    a = np.abs(c).sum(axis=2).max(axis=0)
    neg = np.where(c < 0, -c, 0).sum(axis=2).max(axis=0)
    pos = np.where(c > 0, c, 0).sum(axis=2).max(axis=0)
    out = [((a <= 65535) if wc <= 16 else np.ones(len(a), bool)) & (neg + pos <= 65536)]
    if shift is not None:
        M, n, nv = coef.shape
        vmax = operand_max(n, nv - n, ws)
        fa = np.zeros(n, dtype=bool)
        for i in range(n):
            sh = int(shift[:, i].min())
            if ws + sh <= 62 and (shift[:, i] == sh).all():
                fa[i] = form_a_bound(coef[:, i], vmax, sh, ws, delta) <= INT64_MAX
        out.append(fa)
    return np.array(out)


def dc_error_lsb(q, lo, hi) -> np.ndarray:
    """Per mode (M,), the largest steady-state difference between the
    quantized and the float observer's estimate over constant inputs in the
    declared box, in LSB of the estimate: ``sum_j |K_hat - K|_j max|w_j|``
    with the DC gains of :func:`dc_gain`, times ``2**f_T``."""
    dk = dc_gain(q.F_hat, q.G_hat, q.estimate_index) - dc_gain(q.F, q.G, q.estimate_index)
    return np.abs(dk) @ np.maximum(np.abs(lo), np.abs(hi)) * 2.0 ** q.f_T


def dc_gain(F: np.ndarray, G: np.ndarray, est: int) -> np.ndarray:
    """Steady-state gain (M, m + 2) from ``w = [u, y, a]`` to the estimate
    per mode: ``e_est' (I - F_k)^-1 G_k`` (inf where ``I - F_k`` is singular)."""
    M, n, _ = F.shape
    out = np.full((M, G.shape[2]), np.inf)
    for k in range(M):
        try:
            out[k] = np.linalg.solve((np.eye(n) - F[k]).T, np.eye(n)[est]) @ G[k]
        except np.linalg.LinAlgError:
            pass
    return out


def state_bounds(sampled, design, method: str = "ellipsoid") -> np.ndarray:
    """The guaranteed bound on ``|xa_i|`` [degC] (n,) that sets the state
    formats: per state the tightest of the common-P bound
    (:func:`state_bound`), the invariant ellipsoids (:func:`ellipsoid_bound`),
    for one mode the exact l1 bound (:func:`l1_bound`) and, for a switched
    observer with ``method = "polytope"``, the verified invariant polytope
    (:func:`pydesign.core.polytope.polytope_bound`: within ~9 % of what a
    constructed input sequence reaches, ~6 s instead of ~0.3 s for the fuser); each is
    valid on its own. Depends on the design only, not on the word lengths (a
    sweep computes it once per design and passes it to :func:`quantize`)."""
    model = sampled.model
    F, G = observer_matrices(sampled, design)
    return _state_bounds(F, G, *input_box(model), *y_range(model), design, method)


#: ``state_bound = "auto"``: the verified polytope for switched observers
#: up to this many states (the fuser's 4: ~7-9 s CPU, >= 90 % of the bound
#: reached by constructed sequences), common invariant ellipsoids above
POLYTOPE_AUTO_MAX_STATES = 4


def resolve_state_bound(method: str, n_states: int, n_modes: int) -> str:
    """The state-bound method actually used: ``"auto"`` becomes
    ``"polytope"`` for a switched observer of at most
    ``POLYTOPE_AUTO_MAX_STATES`` states, else ``"ellipsoid"``; the others
    are returned as they are."""
    if method == "auto":
        return "polytope" if n_modes > 1 and n_states <= POLYTOPE_AUTO_MAX_STATES else "ellipsoid"
    return method


def _state_bounds(F, G, lo, hi, y_lo, y_hi, design, method: str = "ellipsoid") -> np.ndarray:
    if method not in ("ellipsoid", "polytope", "auto"):
        raise ValueError(f"unknown state bound method {method!r}")
    method = resolve_state_bound(method, F.shape[1], F.shape[0])
    # memoised per process (``memo``): they depend on the design only, so
    # rebuilding it at another word length reuses the verified ellipsoids
    k = memo.key(method, float(y_lo), float(y_hi), float(design.rho), F, G, lo, hi, design.P)
    return memo.cached("state_bounds", k, lambda: _prove_state_bounds(F, G, lo, hi, y_lo, y_hi, design, method))


def _prove_state_bounds(F, G, lo, hi, y_lo, y_hi, design, method: str) -> np.ndarray:
    X = state_bound(F, G, design.P, design.rho, lo, hi, y_lo, y_hi)
    Xe = ellipsoid_bound(F, G, lo, hi, y_lo, y_hi, design.rho)
    if Xe is not None:
        X = np.minimum(X, Xe)
    Xl = l1_bound(F, G, design.P, design.rho, lo, hi, y_lo, y_hi)
    if Xl is not None:
        X = np.minimum(X, Xl)
    elif method == "polytope":
        from .polytope import polytope_bound

        Xp = polytope_bound(F, G, lo, hi, y_lo, y_hi, X, witnesses=False)
        if Xp is not None:
            X = np.minimum(X, Xp.bound)
    return X


def quantize(sampled, design, fp, heater_frac_bits=None, state_bound=None) -> Quantized:
    """Fixed-point realization of the designed observer.

    sampled : SampledModel;  design : Design;  fp : spec.FixedPoint
    (``state_bits``, ``coef_bits``, ``scaling``, ``temperature_frac_bits``).
    heater_frac_bits : optional list (m,) of user-fixed input formats.
    state_bound : optional (n,) [degC], the result of :func:`state_bounds`
    for this very ``(sampled, design)`` (recomputed when None).
    """
    model = sampled.model
    M, n = sampled.Phi.shape[:2]
    m = model.n_inputs
    ws, wc, fT = fp.state_bits, fp.coef_bits, fp.temperature_frac_bits
    F, G = observer_matrices(sampled, design)
    lo, hi = input_box(model)
    X = (_state_bounds(F, G, lo, hi, *y_range(model), design, fp.state_bound)
         if state_bound is None else np.array(state_bound, dtype=float))
    if X.shape != (n,) or not np.all(np.isfinite(X) & (X > 0)):
        raise ValueError(f"state_bound must be {n} positive finite numbers")
    # One guard bit: the fixed-point state may exceed the float state by the
    # quantization error (certify.py checks that it really fits).
    f_max = np.array([_frac_bits_for(b, ws, 1) for b in X], dtype=np.int64)
    if heater_frac_bits is None:
        heater_frac_bits = [None] * m
    f_u = np.array([fb if fb is not None else min(30, _frac_bits_for(max(abs(lo[l]), abs(hi[l])), 32, 1))
                    for l, fb in enumerate(heater_frac_bits)], dtype=np.int64)
    delta = fp.realization == "delta"
    W = np.concatenate([F - np.eye(n) if delta else F, G], axis=2)  # (M, n, nv)
    free_u = [fb is None for fb in heater_frac_bits]
    # The search is pure and takes seconds: its pick (the formats) is
    # memoised per process; the tables are rebuilt from it (milliseconds),
    # so they are the arrays the search itself returns.
    scaling = "row" if fp.scaling == "split" else fp.scaling     # split: the row formats, then split_tables
    args = (W, F, G, X, f_max, f_u, free_u, fT, ws, wc, scaling, delta, lo, hi, model.estimate_index, design.P)
    f_x, f_u = memo.cached("formats", memo.key(*args), lambda: _search_formats(*args)[:2])
    fv, coef, shift, accb, F_hat, G_hat = _tables(W, f_x, f_u, fT, ws, wc, scaling, delta, uniform=True)
    if getattr(fp, "rounding", "nearest") == "dc" and fp.scaling != "split":
        coef = memo.cached("dc_rounding", memo.key(W, F, G, coef, shift, fv, f_x, lo, hi, fT, ws, wc, delta,
                                                   model.estimate_index, DC_TARGET_LSB, DC_WEIGHTS),
                           lambda: dc_preserving(coef, shift, fv, f_x, W, F, G, lo, hi, fT, ws, wc, delta,
                                                 model.estimate_index))
        F_hat, G_hat, accb = _dyadic_tables(coef, shift, fv, f_x, ws, delta)
    split = fp.scaling == "split"
    if split:
        s_y = sensor_state(sampled.C)
        f_x = f_x.copy()
        f_x[s_y] = min(int(f_x[s_y]), fT)
        fv, coef, shift, accb, F_hat, G_hat, mant, sexp = split_tables(F, G, sampled.C, f_x, f_u, fT, ws, wc, delta)
        if getattr(fp, "rounding", "nearest") == "dc":
            mant = memo.cached("dc_split", memo.key(F, G, mant, sexp, shift, fv, f_x, lo, hi, fT, ws, wc, delta,
                                                    model.estimate_index, DC_TARGET_LSB, DC_WEIGHTS),
                               lambda: dc_split(mant, sexp, shift, fv, f_x, F, G, s_y, lo, hi, fT, ws, wc, delta,
                                                model.estimate_index))
            fv, coef, shift, accb, F_hat, G_hat = _split_assemble(mant, sexp, shift, fv, f_x, s_y, fT, ws, delta)
    amb_const = 0 if model.ambient_runtime else to_fixed(model.ambient_value, fT)
    return Quantized(
        state_width=ws, coef_width=wc, scaling=fp.scaling,
        f_x=f_x, f_u=f_u, f_T=fT, fv=fv, coef=coef, shift=shift,
        F_hat=F_hat, G_hat=G_hat, F=F, G=G,
        state_bound=X, acc_bound=accb,
        ambient_runtime=model.ambient_runtime, ambient_const=amb_const,
        estimate_index=model.estimate_index, realization="delta" if delta else "shift",
        y_offset=to_fixed(float(getattr(model, "sensor_offset", 0.0)), fT),
        rounding=getattr(fp, "rounding", "nearest"),
        split_coef=mant if split else None, split_exp=sexp if split else None,
        nu_state=s_y if split else -1,
    )


# ------------------------------------------------ DC-preserving rounding
#: largest DC mismatch [LSB of the estimate] a DC-preserving candidate may
#: keep in a mode (issue 12: within 1 LSB; the float evaluation of the
#: mismatch is good to ~1e-6 LSB)
DC_TARGET_LSB = 0.9
#: weights of the DC residual against the first-order dynamic error in the
#: lattice problem of :func:`dc_preserving` (each gives one candidate)
DC_WEIGHTS = (1e3, 3e3, 1e4, 3e4)


def _dyadic_tables(coef, shift, fv, f_x, ws: int, delta: bool):
    """``(F_hat, G_hat, acc_bound)`` of integer tables (as :func:`_tables`)."""
    M, n, nv = coef.shape
    expo = np.asarray(fv)[None, None, :] - np.asarray(f_x)[None, :, None] - np.asarray(shift)[:, :, None]
    What = np.ldexp(coef.astype(np.float64), expo.astype(np.int64))
    F_hat = What[:, :, :n] + (np.eye(n) if delta else 0.0)
    vmax = operand_max(n, nv - n, ws)
    accb = np.array([[acc_bound(coef[k, i], vmax, int(shift[k, i])) for i in range(n)] for k in range(M)],
                    dtype=object)
    return F_hat, What[:, :, n:], accb


def _lll(B: np.ndarray, delta: float = 0.99, max_iter: int = 100_000) -> tuple[np.ndarray, np.ndarray]:
    """LLL reduction of the rows of ``B`` (k, D) in floating point
    (Cohen, Alg. 2.6.3): ``(B_red, U)`` with ``B_red = U @ B``, ``U``
    unimodular int64. Only the search uses it: every result is checked."""
    B = np.array(B, dtype=float)
    k = B.shape[0]
    U = np.eye(k, dtype=np.int64)
    Bs, mu, Bn = np.zeros_like(B), np.zeros((k, k)), np.zeros(k)
    for i in range(k):
        v = B[i].copy()
        for j in range(i):
            mu[i, j] = (B[i] @ Bs[j]) / Bn[j] if Bn[j] > 0 else 0.0
            v -= mu[i, j] * Bs[j]
        Bs[i], Bn[i] = v, v @ v

    def reduce(i, j):
        q = np.round(mu[i, j])
        if q:
            B[i] -= q * B[j]
            U[i] -= int(q) * U[j]
            mu[i, :j] -= q * mu[j, :j]
            mu[i, j] -= q

    i, it = 1, 0
    while i < k and it < max_iter:
        it += 1
        reduce(i, i - 1)
        if Bn[i] < (delta - mu[i, i - 1] ** 2) * Bn[i - 1]:
            m = mu[i, i - 1]
            bn = Bn[i] + m * m * Bn[i - 1]
            B[[i, i - 1]], U[[i, i - 1]] = B[[i - 1, i]], U[[i - 1, i]]
            mu[[i, i - 1], :i - 1] = mu[[i - 1, i], :i - 1]
            mnew, bni = (m * Bn[i - 1] / bn, Bn[i - 1] * Bn[i] / bn) if bn > 0 else (0.0, 0.0)
            Bn[i - 1], Bn[i], mu[i, i - 1] = bn, bni, mnew
            for j in range(i + 1, k):
                t = mu[j, i]
                mu[j, i] = mu[j, i - 1] - m * t
                mu[j, i - 1] = t + mnew * mu[j, i]
            i = max(i - 1, 1)
        else:
            for j in range(i - 2, -1, -1):
                reduce(i, j)
            i += 1
    return B, U


def _babai(B: np.ndarray, U: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Integer ``x`` with ``x @ B_orig`` near ``t`` (nearest plane on the
    reduced rows ``B = U @ B_orig``)."""
    Qm, R = np.linalg.qr(B.T)
    y = Qm.T @ t
    c = np.zeros(B.shape[0])
    for i in range(B.shape[0] - 1, -1, -1):
        c[i] = np.round((y[i] - R[i, i + 1:] @ c[i + 1:]) / R[i, i]) if R[i, i] != 0 else 0.0
    return np.rint(c).astype(np.int64) @ U


def dc_preserving(coef, shift, fv, f_x, W, F, G, lo, hi, fT: int, ws: int, wc: int, delta: bool,
                  est: int) -> np.ndarray:
    """Integer tables (M, n, nv) whose DC gain from ``w = [u, y, a]`` to the
    estimate equals the float design's within ``DC_TARGET_LSB`` in every
    mode (``fixed_point.rounding = "dc"``, issue 12), from the
    round-to-nearest tables ``coef``: same shifts, same zero pattern, no
    coefficient changes sign, the ARMv6-M split rows and the accumulator
    bounds of ``coef`` kept (the step's cost is unchanged).

    With ``Z = [K; I]`` (``K = (I - F)^-1 G``, the float DC gain) and
    ``phi' = e_est' (I - F_hat)^-1``, the DC mismatch of the estimate is
    exactly ``phi' (W_hat - W) Z`` (d,): a change of one integer
    coefficient ``c_ij`` moves it by ``phi_i 2^e_ij Z_j`` (to first order;
    ``phi`` is re-evaluated). Per mode, the integer change ``delta`` (of
    the coefficients with ``|c| >= 3``) that minimises
    ``omega^2 |mismatch|^2 (LSB) + sum (mu_ij (c_ij + delta_ij - c_float_ij))^2``
    (``mu``: the first-order worst-case effect of one unit on the estimate,
    the format search's :func:`sensitivity`) is a closest-vector problem in
    a lattice of dimension ~n nv: LLL + nearest plane (Babai), two passes,
    for each weight ``omega`` of ``DC_WEIGHTS`` (a coefficient the answer
    would change in sign is held and the problem solved again). Bringing
    ``d`` mismatches from ~10^3 LSB to below 1 needs ~10^(3 d) candidate
    points, i.e. perturbations ~2x the rounding's in a ~26-dimensional
    lattice: the dynamic error roughly doubles (README, issue 12). Of the
    candidates within
    ``DC_TARGET_LSB``, the one with the smallest exact held-mode error bound
    (``errbound.mode_l1``) is kept; when none is, the one with the smallest
    mismatch (the nearest tables included)."""
    M, n, nv = coef.shape
    d = nv - n
    m = d - 2
    cmax = (1 << (wc - 1)) - 1
    wmax = np.maximum(np.abs(lo), np.abs(hi)) * 2.0 ** fT
    expo = np.asarray(fv)[None, :] - np.asarray(f_x)[:, None]
    S = sensitivity(F, G, lo, hi, float(lo[m]), float(hi[m]), est)[0]
    split0 = _split_rows(coef, wc, shift, ws, delta)
    out = coef.copy()
    row = np.zeros((1, 2 * n))
    row[0, n + est] = 1.0
    eye = np.eye(n)
    for k in range(M):
        ek = expo - np.asarray(shift[k])[:, None]                  # (n, nv)
        lsb = np.ldexp(1.0, ek)
        try:
            Z = np.vstack([np.linalg.solve(eye - F[k], G[k]), np.eye(d)])
        except np.linalg.LinAlgError:
            continue
        cf = W[k] / lsb                                             # the float coefficients, in units

        def mismatch(c):
            Wh = c * lsb
            phi = np.linalg.solve((eye - (Wh[:, :n] + (eye if delta else 0.0))).T, eye[est])
            return phi, phi @ ((Wh - W[k]) @ Z) * wmax               # (n,), (d,) signed LSB

        def admissible(c):
            if np.abs(c).max() > cmax or np.any(np.sign(c) != np.sign(coef[k])):
                return False
            trial = out.copy()
            trial[k] = c
            if np.any(split0 & ~_split_rows(trial, wc, shift, ws, delta)):
                return False
            vmax = operand_max(n, nv - n, ws)
            return all(acc_bound(c[i], vmax, int(shift[k, i])) <= INT64_MAX for i in range(n))

        phi0, r0 = mismatch(coef[k].astype(float))
        if np.abs(r0).sum() <= DC_TARGET_LSB:
            continue
        idx = [(i, j) for i in range(n) for j in range(nv) if abs(int(coef[k, i, j])) >= 3]
        ii, jj = np.array([p[0] for p in idx]), np.array([p[1] for p in idx])
        mu = S[k, ii, jj] * lsb[ii, jj] * 2.0 ** fT                 # first-order error per unit [LSB]
        mu = np.maximum(mu, 1e-6 * mu.max())
        cands = _dc_candidates(coef[k].astype(np.int64), coef[k], cf, ii, jj, mu, lsb, Z, wmax, phi0, r0,
                               admissible, mismatch)

        def tables(c):
            F_hat, G_hat, _ = _dyadic_tables(c[None], shift[k:k + 1], fv, f_x, ws, delta)
            return F_hat, G_hat

        out[k] = _dc_pick(cands, tables, F[k:k + 1], G[k:k + 1], n, f_x, fT, lo, hi, m, row)
    return out


def _dc_candidates(c0, sign_ref, cf, ii, jj, mu, lsb, Z, wmax, phi0, r0, admissible, mismatch) -> list:
    """The lattice search of the DC-preserving rounding (shared by the row
    and the split tables): from the integers ``c0`` (n, nv), nearest-plane
    steps on the entries ``(ii, jj)`` that trade the first-order dynamic
    error (weights ``mu`` [LSB per unit]) against the DC mismatch ``r`` (of
    ``mismatch(c)``, [LSB]) for each weight of ``DC_WEIGHTS``; an entry that
    would change sign against ``sign_ref`` stays where it is. Returns
    ``[(c, |r|_1)]``, the start first."""
    cands = [(c0.copy(), np.abs(r0).sum())]
    for om in DC_WEIGHTS:
        c, phi, r = c0.copy(), phi0, r0
        for _ in range(2):
            free = np.ones(len(ii), dtype=bool)
            for _ in range(4):       # a coefficient that would change sign stays where it is
                fi, fj = ii[free], jj[free]
                A = phi[fi, None] * lsb[fi, fj, None] * Z[fj] * wmax[None, :]     # (P, d) LSB per unit
                rho = c[fi, fj] - cf[fi, fj]
                Bred, Uu = _lll(np.hstack([np.diag(mu[free]), om * A]))
                step = _babai(Bred, Uu, -np.concatenate([mu[free] * rho, om * r]))
                flip = np.sign(c[fi, fj] + step) != np.sign(sign_ref[fi, fj])
                if not flip.any():
                    break
                free[np.flatnonzero(free)[flip]] = False
            c = c.copy()
            c[fi, fj] += step
            if not admissible(c):
                break
            phi, r = mismatch(c.astype(float))
            cands.append((c.copy(), np.abs(r).sum()))
            if np.abs(r).sum() <= 0.05 * DC_TARGET_LSB:
                break
    return cands


def _dc_pick(cands, tables, F, G, n, f_x, fT, lo, hi, m, row):
    """Of the candidates within ``DC_TARGET_LSB``, the one with the smallest
    held-mode error bound of the estimate ``row`` (``tables(c)`` -> the
    one-mode ``F_hat, G_hat``); if none is within, the smallest mismatch."""
    from types import SimpleNamespace

    from . import errbound

    good = [c for c, v in cands if v <= DC_TARGET_LSB]
    if not good:
        return min(cands, key=lambda t: t[1])[0]
    best = None
    for c in good:
        F_hat, G_hat = tables(c)
        qk = SimpleNamespace(n_modes=1, n_states=n, F=F, G=G, F_hat=F_hat, G_hat=G_hat,
                             f_x=np.asarray(f_x), f_T=fT)
        b = errbound.mode_l1(errbound.error_system(qk, lo, hi, float(lo[m]), float(hi[m])), 0, row,
                             rel_tol=1e-3)
        v = float("inf") if b is None else float(b[0])
        if best is None or v < best[0]:
            best = (v, c)
    return best[1]


# ------------------------------------------- split scaling (innovation form)
def sensor_state(C: np.ndarray) -> int:
    """The state ``s`` a sensor reads directly (``C = e_s``, (1, n)), which
    ``scaling = "split"`` needs for its innovation ``y - x_s``; DesignError
    otherwise."""
    c = np.asarray(C, dtype=float).reshape(-1)
    nz = np.flatnonzero(c)
    if np.asarray(C).shape[0] != 1 or len(nz) != 1 or c[nz[0]] != 1.0:
        raise DesignError('fixed_point.scaling = "split" needs a sensor that reads one state (C = e_s)')
    return int(nz[0])


def split_tables(F, G, C, f_x, f_u, fT: int, ws: int, wc: int, delta: bool):
    """Integer tables of the innovation form (``scaling = "split"``, module
    docstring) for the state formats ``f_x`` (``f_x[s] <= fT``).

    Per row ``i`` one shift for all modes, the largest at which every MODEL
    entry (``Phi_k`` or ``Phi_k - I``, ``Gamma_k``, ``g_k``) rounds into
    ``wc`` bits; the gain ``L_k[i]`` (the innovation's column) is rounded to
    a ``wc``-bit mantissa times ``2**t_i``, the smallest ``t_i >= 0`` that
    fits, ``t_i <= 32 - wc`` (mantissa times ``2**t`` stays an int32) and
    the accumulator bound of the effective row within int64 (else the
    shift is lowered). Returns ``(fv, coef, shift, acc_bound, F_hat, G_hat,
    split_coef, split_exp)`` (:func:`_split_assemble`)."""
    M, n, _ = F.shape
    m = G.shape[2] - 2
    s_y = sensor_state(C)
    if int(f_x[s_y]) > fT:
        raise ValueError("split tables need f_x[s] <= f_T")
    jn = n + m
    L = G[:, :, m]
    Phi = F + L[:, :, None] * np.asarray(C, float)[0][None, None, :]
    Wn = np.concatenate([Phi - np.eye(n) if delta else Phi, G], axis=2)
    f_x = np.asarray(f_x, dtype=np.int64)
    fv = np.concatenate([f_x, np.asarray(f_u, dtype=np.int64), [fT, fT]]).astype(np.int64)
    nv = len(fv)
    cmax = (1 << (wc - 1)) - 1
    t_cap = 32 - wc if wc <= 16 else 0       # mantissa 2^t within int32; wider tables: no exponent
    vmax = operand_max(n, nv - n, ws)
    model = np.array([j != jn for j in range(nv)])
    mant = np.zeros((M, n, nv), dtype=np.int64)
    sexp = np.zeros((n, nv), dtype=np.int64)
    shift = np.zeros((M, n), dtype=np.int64)
    for i in range(n):
        for sh in range(62, 0, -1):
            E = f_x[i] + sh - fv                                       # (nv,) exponents at this shift
            v = np.ldexp(Wn[:, i, :], E[None, :])
            if np.any(np.abs(v[:, model]) >= cmax + 0.5):
                continue
            row = np.floor(v + 0.5)
            t = 0
            while t <= t_cap and np.abs(np.floor(np.ldexp(Wn[:, i, jn], int(E[jn]) - t) + 0.5)).max() > cmax:
                t += 1
            if t > t_cap:
                continue
            row[:, jn] = np.floor(np.ldexp(Wn[:, i, jn], int(E[jn]) - t) + 0.5)
            ri = row.astype(np.int64)
            eff = ri.copy()
            eff[:, jn] = eff[:, jn] << t
            if all(acc_bound(eff[k], vmax, sh) <= INT64_MAX for k in range(M)):
                mant[:, i], sexp[i, jn], shift[:, i] = ri, t, sh
                break
        else:
            raise DesignError("a coefficient is too large for the coefficient word length even with shift 1; "
                              "raise fixed_point.coef_bits or lower fixed_point.state_bits")
    fv, coef, shift, accb, F_hat, G_hat = _split_assemble(mant, sexp, shift, fv, f_x, s_y, fT, ws, delta)
    return fv, coef, shift, accb, F_hat, G_hat, mant, sexp


def split_effective(mant: np.ndarray, sexp: np.ndarray) -> np.ndarray:
    """The innovation-form coefficients ``split_coef * 2**split_exp`` (M, n,
    nv) int64 (exact: ``|mantissa| 2**t < 2**31``)."""
    return np.asarray(mant, dtype=np.int64) << np.asarray(sexp, dtype=np.int64)[None]


def _split_assemble(mant, sexp, shift, fv, f_x, s_y: int, fT: int, ws: int, delta: bool):
    """``(fv, coef, shift, acc_bound, F_hat, G_hat)`` of split tables: the
    equivalent table on ``[xa, u, y, a]`` (``c nu = c y - c 2**(fT -
    f_x[s]) x_s``: exact integers), its exact dyadic matrices, and the
    accumulator bound of the innovation-form rows themselves (``|nu| <=
    2**31``)."""
    M, n, nv = mant.shape
    m = nv - n - 2
    eff = split_effective(mant, sexp)
    coef = eff.copy()
    coef[:, :, s_y] -= eff[:, :, n + m] * (1 << (fT - int(f_x[s_y])))
    F_hat, G_hat, _ = _dyadic_tables(coef, shift, fv, f_x, ws, delta)
    vmax = operand_max(n, nv - n, ws)
    accb = np.array([[acc_bound(eff[k, i], vmax, int(shift[k, i])) for i in range(n)] for k in range(M)],
                    dtype=object)
    return fv, coef, shift, accb, F_hat, G_hat


def dc_split(mant, sexp, shift, fv, f_x, F, G, s_y: int, lo, hi, fT: int, ws: int, wc: int, delta: bool,
             est: int) -> np.ndarray:
    """:func:`dc_preserving` for the innovation form's mantissas (``scaling
    = "split"``, ``rounding = "dc"``): the same lattice problem (LLL +
    nearest plane per weight of ``DC_WEIGHTS``, the candidate within
    ``DC_TARGET_LSB`` with the smallest exact held-mode error bound kept),
    with the unit of each mantissa ``2**(fv - f_x - s + split_exp)`` and the
    innovation column acting on ``y - x_s``. Same exponents, shifts and
    zero pattern; no mantissa changes sign or leaves ``wc`` bits; every
    row's accumulator bound is re-proved. Returns the mantissas (M, n, nv)."""
    M, n, nv = mant.shape
    d = nv - n
    m = d - 2
    jn = n + m
    cmax = (1 << (wc - 1)) - 1
    L = G[:, :, m]
    e_s = np.eye(n)[s_y]
    Wstd = np.concatenate([F - np.eye(n) if delta else F, G], axis=2)
    Wn = np.concatenate([(F + L[:, :, None] * e_s[None, None, :]) - (np.eye(n) if delta else 0.0), G], axis=2)
    wmax = np.maximum(np.abs(lo), np.abs(hi)) * 2.0 ** fT
    S = sensitivity(F, G, lo, hi, float(lo[m]), float(hi[m]), est)[0]
    vmax = operand_max(n, nv - n, ws)
    eye = np.eye(n)
    row = np.zeros((1, 2 * n))
    row[0, n + est] = 1.0
    out = np.asarray(mant, dtype=np.int64).copy()
    sexp = np.asarray(sexp, dtype=np.int64)
    for k in range(M):
        lsb = np.ldexp(1.0, (np.asarray(fv)[None, :] - np.asarray(f_x)[:, None] - np.asarray(shift[k])[:, None]
                             + sexp).astype(np.int64))
        try:
            Z = np.vstack([np.linalg.solve(eye - F[k], G[k]), np.eye(d)])
        except np.linalg.LinAlgError:
            continue
        Zn = Z.copy()
        Zn[jn] = Z[n + m] - Z[s_y]                  # the innovation's column acts on y - x_s
        cf = Wn[k] / lsb

        def std(c):
            Wh = c * lsb
            Wh[:, s_y] -= Wh[:, jn]
            return Wh

        def mismatch(c):
            Wh = std(c)
            phi = np.linalg.solve((eye - (Wh[:, :n] + (eye if delta else 0.0))).T, eye[est])
            return phi, phi @ ((Wh - Wstd[k]) @ Z) * wmax

        def admissible(c):
            if np.abs(c).max() > cmax or np.any(np.sign(c) != np.sign(mant[k])):
                return False
            eff = c << sexp
            return all(acc_bound(eff[i], vmax, int(shift[k, i])) <= INT64_MAX for i in range(n))

        phi0, r0 = mismatch(out[k].astype(float))
        if np.abs(r0).sum() <= DC_TARGET_LSB:
            continue
        idx = [(i, j) for i in range(n) for j in range(nv) if abs(int(mant[k, i, j])) >= 3]
        ii, jj = np.array([p[0] for p in idx]), np.array([p[1] for p in idx])
        Sn = S[k].copy()
        Sn[:, jn] = S[k][:, n + m]
        mu = Sn[ii, jj] * lsb[ii, jj] * 2.0 ** fT
        mu = np.maximum(mu, 1e-6 * mu.max())
        cands = _dc_candidates(out[k].copy(), mant[k], cf, ii, jj, mu, lsb, Zn, wmax, phi0, r0,
                               admissible, mismatch)

        def tables(c):
            return _split_assemble(c[None], sexp, shift[k:k + 1], fv, f_x, s_y, fT, ws, delta)[4:]

        out[k] = _dc_pick(cands, tables, F[k:k + 1], G[k:k + 1], n, f_x, fT, lo, hi, m, row)
    return out
