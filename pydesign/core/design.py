"""Stage 4 -- design: observer gains by LMI pole placement with one common
Lyapunov matrix for all modes (paper section IV; Chilali & Gahinet 1996).

Sign convention: the error matrix is ``A - L C`` (continuous) and
``Phi - L C`` (discrete); the paper writes ``A + L C``, so its ``L`` is the
negative of ours.

Continuous design (paper, kept for comparison): find ``P = P' >= I`` and
``Y_k`` with, for every mode ``k`` and every primitive ``(L_D, M_D)`` of the
s-region,

    kron(L_D, P) + kron(M_D, P A_k - Y_k C) + kron(M_D', (P A_k - Y_k C)') <= -margin I

then ``L_k = P^-1 Y_k``. ``P A_cl = P A - Y C`` is linear in ``(P, Y)``; with the
right-eigenvector form every eigenvalue of ``A_k - L_k C`` lies in the region,
and the common ``P`` gives a common quadratic Lyapunov function.

Discrete design (shipped): the same LMI for ``F_k = Phi_k - L_k C`` and the
z-region ``z_image(region, Ts)`` (an ellipse inside the image of the s-region
and the disk ``|z| < rho_max``). It is solved in the *delta plane*
``w = (z - 1)/Ts``: with ``G_k = (F_k - I)/Ts = (A_k Psi_k - L_k C)/Ts``
(``Phi - I = A Psi`` exactly, no cancellation) and ``Y_k = P L_k / Ts``.
Thermal poles sit within ``1e-4`` of ``z = 1`` at ``Ts = 0.1 s``; in ``z`` the
region coefficients are ``O(1/(1 - |z|))`` and the solver's tolerance eats
the margin, in ``w`` they are ``O(1)``. ``P`` is the same matrix in both planes.

Objective "min_gain": minimise ``mu`` with ``[[mu I, Y_k'], [Y_k, P]] >= 0``,
i.e. ``L_k' P L_k <= mu`` (smallest gains, least noise); "feasibility": none.

Objective "h2" (accuracy; mixed H2 / LMI-region design in the Chilali &
Gahinet sense, discrete method only): the error of mode ``k`` held forever
is ``e+ = F_k e + w - L_k v`` with process noise ``w`` (covariance ``W`` per
step) and sensor noise ``v`` (variance ``V``); its H2 cost is the trace of
the steady error covariance, ``trace(W P_k) + V L_k' P_k L_k`` with the
observability Gramian ``P_k = F_k' P_k F_k + I``. Minimised: the sum (or the
max) over modes of an upper bound, subject to the region LMIs with the ONE
common ``P``. Choice of Lyapunov matrices: each mode gets its OWN H2 matrix
``P_k`` (less conservative than one matrix for region and H2), coupled to
the common ``P`` through the extended (slack-variable) LMI of de Oliveira,
Bernussou & Geromel (1999) with the slack equal to ``P``:

    [[P_k - I, F_k' P], [P F_k, 2 P - P_k]] > 0   =>   F_k' P_k F_k - P_k + I < 0

(``2P - P_k <= P P_k^-1 P``), which is linear in ``(P, Y_k = P L_k, P_k)``
because ``P F_k = P Phi_k - Y_k C``. ``P_k = P`` recovers the one-P design,
so this is never worse; switched stability stays certified by the common
region ``P`` alone (the ``P_k`` certify nothing and are not used after the
solve). The sensor term uses the same slack: ``[[z_k, sqrt(V) Y_k'],
[sqrt(V) Y_k, 2 P - P_k]] >= 0`` gives ``z_k >= V L_k' P_k L_k``. Near
``z = 1`` the first LMI is written after the congruence ``[[I, 0], [-I, I]]``
and division by ``Ts`` in delta-plane variables (``X_k = P G_k``,
``R_k = (Ts P_k - P)/Ts``): ``[[-(I + X_k + X_k'), (X_k + R_k)'], [X_k + R_k,
P/Ts - R_k]] >= 0``, whose entries are O(1) instead of O(1/(1 - |z|)). The
optimum is backed off by ``BACKOFF_H2`` and re-solved as a feasibility
problem (as for min_gain), then verified like every design; the achieved
costs are recomputed from ``L`` alone by a discrete Lyapunov solve and
reported next to the per-mode Kalman predictor (DARE), the unconstrained
lower bound (``Design.accuracy``).

Every solution is verified from the returned ``P`` and ``L`` only (never
from the solver status; SCS has reported "optimal" for wrong answers):
region LMIs by ``eigvalsh``, eigenvalues by ``Region.contains``, ``P >= I``
and the discrete Lyapunov decrease ``F_k' P F_k <= rho^2 P``, ``rho < 1``
(generalised eigenproblem). A failure raises ``DesignError`` with one line.
"""
from __future__ import annotations

import time
import warnings as _warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .discretize import SampledModel
from ..errors import DesignError
from .regions import Region, disk, region_warnings, z_image

METHODS = ("discrete", "continuous")
OBJECTIVES = ("min_gain", "feasibility", "h2")
H2_AGGREGATES = ("sum", "max")
#: relative PBH tolerance: sigma_min([A - lam I; C]) <= OBS_TOL * (|A| + |C|)
OBS_TOL = 1e-9
#: P is rescaled so that lambda_min(P) >= 1 + P_EPS (P >= I check has margin 0)
P_EPS = 1e-9
#: min_gain: relative back-off of the optimal gain bound before the centring
#: re-solve (gains grow by about BACKOFF/2, the LMIs get slack)
BACKOFF = 0.05
#: h2: relative back-off of the optimal (summed or max) H2 bound
BACKOFF_H2 = 0.02


@dataclass(frozen=True)
class LmiCheck:
    """Independent verification of one LMI of a solution.

    name : e.g. "region[mode=rotation]", "lyapunov[mode=off]", "P>=I".
    max_eig : largest eigenvalue (``eigvalsh``) of the matrix that must be
        negative definite, evaluated at the returned numbers.
    margin : the margin it had to beat (``max_eig <= -margin`` passes).
    passed : bool.
    """

    name: str
    max_eig: float
    margin: float
    passed: bool


@dataclass(frozen=True)
class ContinuousDesign:
    """The paper's continuous-time design (kept for comparison).

    P : (n, n) common Lyapunov matrix, ``P >= I``.
    L : (M, n, 1) [1/s] continuous gains, error matrix ``A_k - L_k C``.
    eig : (M, n) complex closed-loop eigenvalues [rad/s].
    checks : tuple of LmiCheck.
    decay : float [1/s], guaranteed decay rate of ``x' P x`` under
        arbitrary switching (``c - ra`` for the ellipse).
    """

    P: np.ndarray
    L: np.ndarray
    eig: np.ndarray
    checks: tuple
    decay: float


@dataclass(frozen=True)
class Accuracy:
    """H2 accuracy of discrete gains, each mode held forever (independent
    of how the gains were found).

    W : (n, n) process noise covariance per step [K^2].
    V : float, sensor noise variance [degC^2].
    cost : (M,) trace of the steady-state error covariance [K^2] with the
        design's gains (discrete Lyapunov solve, scipy).
    kalman : (M,) the same for the per-mode steady-state Kalman predictor
        (scipy DARE): the lower bound no constrained design can beat (nan
        if the DARE failed).
    est_var : (M,) steady error variance of the estimated state [K^2].
    bound : (M,) the SDP's upper bound on ``cost`` (objective "h2"; else nan).
    aggregate : "sum" or "max" (how the h2 objective combined the modes).
    """

    W: np.ndarray
    V: float
    cost: np.ndarray
    kalman: np.ndarray
    est_var: np.ndarray
    bound: np.ndarray
    aggregate: str = "sum"


@dataclass(frozen=True)
class Design:
    """The discrete observer used by the firmware.

    method : "discrete" (LMI on the sampled modes) or "continuous" (the
        continuous gains mapped to ``L_d = Psi_k L_c``).
    region : Region, the configured s-plane region [rad/s].
    z_region : Region, the z-plane region used (inner approximation of the
        image ``exp(s Ts)`` of ``region``).
    P : (n, n) common Lyapunov matrix: ``F_k' P F_k <= rho^2 P`` all k.
    L : (M, n, 1) discrete gains [1 per step], ``F_k = Phi_k - L_k C``.
    F : (M, n, n) closed-loop error matrices.
    rho : float < 1, contraction of ``sqrt(x' P x)`` per step, any switching.
    eig : (M, n) complex discrete closed-loop eigenvalues.
    checks : tuple of LmiCheck (all passed, or the design raised).
    continuous : ContinuousDesign or None.
    warnings : tuple of str (region far from the plant time scale, ...).
    solver : dict with solver name, status, solve time [s].
    accuracy : Accuracy or None (only when noise levels were given).
    """

    method: str
    region: Region
    z_region: Region
    P: np.ndarray
    L: np.ndarray
    F: np.ndarray
    rho: float
    eig: np.ndarray
    checks: tuple
    continuous: ContinuousDesign | None
    warnings: tuple = ()
    solver: dict = field(default_factory=dict)
    accuracy: Accuracy | None = None

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


@dataclass(frozen=True)
class Verification:
    """Result of an independent check of ``(P, L)``.

    checks : tuple of LmiCheck.
    eig : (M, n) complex closed-loop eigenvalues (s- or z-plane).
    rho : float, discrete contraction ``max_k sqrt(lambda_max(F_k' P F_k, P))``
        (nan for a continuous check).
    decay : float [1/s], continuous decay rate ``min_k lambda_min(-(P A_cl +
        A_cl' P), P) / 2`` (nan for a discrete check).
    """

    checks: tuple
    eig: np.ndarray
    rho: float = float("nan")
    decay: float = float("nan")

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failures(self) -> tuple:
        return tuple(c for c in self.checks if not c.passed)

    def summary(self) -> str:
        """One line naming the failing checks (empty if all passed)."""
        f = self.failures
        if not f:
            return ""
        head = ", ".join(f"{c.name} max eig {c.max_eig:.3g} > {(-c.margin) + 0.0:.3g}"
                         for c in f[:3])
        return head + (f" (+{len(f) - 3} more)" if len(f) > 3 else "")


@dataclass(frozen=True)
class LmiSolution:
    """Raw SDP result (unverified). ``P`` (n, n) rescaled to ``P >= I``,
    ``L`` (M, n, p) gains in the caller's coordinates, ``None`` on failure."""

    P: np.ndarray | None
    L: np.ndarray | None
    status: str
    solve_time_s: float
    solver_time_s: float
    solver: str
    bound: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.P is not None


# --------------------------------------------------------------- numerics
def _sym(X: np.ndarray) -> np.ndarray:
    return 0.5 * (X + X.T)


def _region_matrix(Lr: np.ndarray, Mr: np.ndarray, P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``kron(L, P) + kron(M, X) + kron(M', X')`` (symmetrised), X = P A_cl."""
    return _sym(np.kron(Lr, P) + np.kron(Mr, X) + np.kron(Mr.T, X.T))


def _max_eig(S: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(_sym(S))[-1])


def _p_check(P: np.ndarray) -> LmiCheck:
    me = _max_eig(np.eye(P.shape[0]) - P)
    return LmiCheck("P>=I", me, 0.0, bool(np.isfinite(me) and me <= 0.0))


def _normalize_P(P: np.ndarray) -> np.ndarray | None:
    """Symmetrise and scale ``P`` (the LMIs are homogeneous in (P, Y), the
    gains ``P^-1 Y`` are not affected) so that ``lambda_min(P) >= 1 + P_EPS``;
    scaling up only makes the region LMIs more negative."""
    P = _sym(np.asarray(P, dtype=float))
    if not np.all(np.isfinite(P)):
        return None
    lmin = float(np.linalg.eigvalsh(P)[0])
    if lmin <= 0:
        return None
    return P * max(1.0, (1.0 + P_EPS) / lmin)


def _region_checks(region: Region, P: np.ndarray, drift: np.ndarray, name: str,
                   margin: float) -> list:
    X = P @ drift
    out = []
    many = len(region.primitives()) > 1
    for prim in region.primitives():
        me = _max_eig(_region_matrix(prim.L, prim.M, P, X))
        tag = f"region[{prim.name}, mode={name}]" if many else f"region[mode={name}]"
        out.append(LmiCheck(tag, me, margin / 2, bool(np.isfinite(me) and me <= -margin / 2)))
    return out


def _eig_check(region: Region, eig: np.ndarray, name: str) -> LmiCheck:
    v = float(np.max(region.value(eig))) if np.all(np.isfinite(eig)) else float("inf")
    return LmiCheck(f"eig[mode={name}] in {region.plane}-region", v, 0.0, bool(v < 0))


def verify_continuous(A: np.ndarray, C: np.ndarray, region: Region, P: np.ndarray,
                      L: np.ndarray, margin: float = 1e-6, mode_names=None) -> Verification:
    """Check a continuous design from its numbers alone.

    Parameters
    ----------
    A : (M, n, n) [1/s].  C : (p, n).  region : s-plane Region [rad/s].
    P : (n, n).  L : (M, n, p) [1/s], error matrix ``A_k - L_k C``.
    margin : the LMI margin; each region LMI must have max eig <= -margin/2.

    Checks: ``P >= I``; per mode and region primitive the region LMI at
    ``X = P (A_k - L_k C)``; the eigenvalues inside the region; the common
    decay rate > 0."""
    M = A.shape[0]
    names = mode_names if mode_names is not None else [str(k) for k in range(M)]
    checks = [_p_check(P)]
    eigs, decays = [], []
    for k in range(M):
        Acl = A[k] - L[k] @ C
        checks += _region_checks(region, P, Acl, names[k], margin)
        e = np.linalg.eigvals(Acl)
        eigs.append(e)
        checks.append(_eig_check(region, e, names[k]))
        X = P @ Acl
        try:
            decays.append(0.5 * float(sla.eigh(-_sym(X + X.T), P, eigvals_only=True)[0]))
        except (np.linalg.LinAlgError, ValueError):
            decays.append(-np.inf)
    decay = float(min(decays))
    checks.append(LmiCheck("decay>0", -decay, 0.0, bool(decay > 0)))
    return Verification(tuple(checks), np.array(eigs), decay=decay)


def verify_discrete(sampled: SampledModel, z_region: Region, P: np.ndarray, L: np.ndarray,
                    margin: float = 1e-6, modes=None, region_lmi: bool = True) -> Verification:
    """Check a discrete design ``F_k = Phi_k - L_k C`` from its numbers alone.

    Parameters
    ----------
    sampled : SampledModel.  z_region : z-plane Region.
    P : (n, n).  L : (len(modes), n, p) [1 per step].
    margin : LMI margin; the delta-plane region LMIs (the form solved) must
        have max eig <= -margin/2.
    modes : mode indices that ``L`` belongs to (default all).
    region_lmi : False for the "continuous" method (no z-region LMI was
        imposed): only ``P >= I``, Lyapunov and ``rho < 1`` are checked.

    Checks: ``P >= I``; per mode the region LMI of every primitive of
    ``z_region.delta(Ts)`` at ``X = P G_k``, ``G_k = (A_k Psi_k - L_k C)/Ts``;
    eigenvalues ``1 + eig(F_k - I)`` in ``z_region``; the Lyapunov decrease
    ``(F_k' P F_k - P)/Ts < 0`` (formed as ``(D' P + P D + D' P D)/Ts``,
    ``D = F_k - I``, to keep the digits near ``z = 1``); ``rho < 1``."""
    mdl = sampled.model
    Ts, C = mdl.Ts, mdl.C
    idx = list(range(mdl.n_modes)) if modes is None else list(modes)
    checks = [_p_check(P)]
    wreg = z_region.delta(Ts) if region_lmi else None
    eigs, rhos = [], []
    for j, k in enumerate(idx):
        name = mdl.mode_names[k]
        D = mdl.A[k] @ sampled.Psi[k] - L[j] @ C          # F - I, exact form
        G = D / Ts
        if region_lmi:
            checks += _region_checks(wreg, P, G, name, margin)
        e = 1.0 + np.linalg.eigvals(D)
        eigs.append(e)
        if region_lmi:
            checks.append(_eig_check(z_region, e, name))
        Q = _sym(D.T @ P + P @ D + D.T @ P @ D)          # F'PF - P
        me = _max_eig(Q / Ts)
        checks.append(LmiCheck(f"lyapunov[mode={name}]", me, 0.0, bool(np.isfinite(me) and me < 0)))
        try:
            lmax = float(sla.eigh(Q, P, eigvals_only=True)[-1])
            rhos.append(float(np.sqrt(max(0.0, 1.0 + lmax))))
        except (np.linalg.LinAlgError, ValueError):
            rhos.append(np.inf)
    rho = float(max(rhos)) if rhos else float("nan")
    checks.append(LmiCheck("rho<1", rho - 1.0, 0.0, bool(rho < 1.0)))
    return Verification(tuple(checks), np.array(eigs), rho=rho)


# ------------------------------------------------------------------- SDPs
def _sym_basis(n: int) -> np.ndarray:
    """(n(n+1)/2, n, n) basis of symmetric matrices: E_ii and E_ij + E_ji."""
    out = []
    for i in range(n):
        for j in range(i, n):
            E = np.zeros((n, n))
            E[i, j] = E[j, i] = 1.0
            out.append(E)
    return np.array(out)


def _kron_stack(Lr: np.ndarray, Xs: np.ndarray) -> np.ndarray:
    """``kron(Lr, X)`` for a stack ``Xs`` (k, n, n) -> (k, d n, d n)."""
    k, n, _ = Xs.shape
    d = Lr.shape[0]
    return np.einsum("ab,kij->kaibj", Lr, Xs).reshape(k, d * n, d * n)


def _region_coeffs(Lr, Mr, Pb, D, Yb, C):
    """Columns of the linear map ``(P, Y) -> kron(L,P) + kron(M,X) + kron(M',X')``,
    ``X = P D - Y C``, on the bases ``Pb`` (q, n, n) and ``Yb`` (r, n, p).
    Returns (N*N, q + r) with ``N = d n``; each column is a symmetric matrix."""
    XP = Pb @ D                                   # P-part of X
    XY = -(Yb @ C)                                # Y-part of X
    FP = _kron_stack(Lr, Pb) + _kron_stack(Mr, XP) + _kron_stack(Mr.T, XP.transpose(0, 2, 1))
    FY = _kron_stack(Mr, XY) + _kron_stack(Mr.T, XY.transpose(0, 2, 1))
    F = np.concatenate([FP, FY], axis=0)
    return F.reshape(F.shape[0], -1).T


def _lmi(cp, coeffs: np.ndarray, v, const: np.ndarray):
    """Affine matrix ``const + mat(coeffs @ v)`` as ONE cvxpy product: the
    structured LMI in standard form compiles in milliseconds, where a block
    expression tree (bmat of kron terms) took ~0.3 s for 5 states x 5 modes.
    Every column is symmetric, so C/F reshape order does not matter."""
    import scipy.sparse as sp

    N = const.shape[0]
    A = sp.csr_matrix(coeffs)
    return cp.reshape(A @ v, (N, N), order="C") + const


def _solver_opts(solver: str, opts: dict | None) -> dict:
    o = dict(opts or {})
    if solver == "SCS":
        o.setdefault("max_iters", 20000)
    return o


def _run(cp, prob, solver: str, opts: dict):
    """Solve; return (status, wall [s], solver-reported time [s])."""
    t0 = time.perf_counter()
    try:
        with _warnings.catch_warnings():  # "may be inaccurate": we verify anyway
            _warnings.simplefilter("ignore")
            prob.solve(solver=solver, **opts)
        status = str(prob.status)
    except (cp.error.SolverError, ValueError, ArithmeticError) as e:
        status = f"solver_error: {type(e).__name__}"
    wall = time.perf_counter() - t0
    st = getattr(prob, "solver_stats", None)
    stime = float(getattr(st, "solve_time", None) or 0.0) if st is not None else 0.0
    return status, wall, stime


def solve_region_lmi(drifts: np.ndarray, C: np.ndarray, region: Region, margin: float = 1e-6,
                     objective: str = "min_gain", solver: str = "CLARABEL",
                     solver_opts: dict | None = None, h2: dict | None = None) -> LmiSolution:
    """Solve the common-P region LMI for ``drift_k - L_k C``.

    Parameters
    ----------
    drifts : (M, n, n), ``A_k`` [1/s] (continuous) or ``(Phi_k - I)/Ts``
        (delta plane).  C : (p, n).  region : Region in the matching plane
        ("s" or "w").  margin : LMI margin (``<= -margin I``, ``P >= I``).
    objective : "min_gain", "feasibility" or "h2".  solver : cvxpy solver name.
    h2 : for objective "h2" (delta-plane drifts only): dict with ``Ts`` [s],
        ``W`` (n, n) and ``V`` (float) noise covariances (any common scale:
        the argmin does not depend on it) and ``aggregate`` "sum" or "max".

    Decision vector ``v = [svec(P), vec(Y_0), ..., vec(Y_{M-1}), mu]``.
    "h2" appends ``[svec(R_0), ..., svec(R_{M-1}), z_0, ..., z_{M-1}, t]``
    (module docstring).
    "min_gain" minimises ``mu`` (``[[mu I, Y_k'], [Y_k, P]] >= 0``), then
    backs the bound off by ``BACKOFF`` and re-solves as a feasibility
    problem: the optimum lies on the constraint boundary, where the solver
    tolerance can push an LMI past ``-margin``; the re-solve lands inside
    with slack, at ~``BACKOFF/2`` larger gains.

    Returns
    -------
    LmiSolution with ``L`` (M, n, p) in the drift's units (continuous gains,
    or delta-plane gains ``L_discrete / Ts``) and, for "h2", ``bound`` (M,)
    the per-mode H2 bounds in the units of ``W``. Unverified."""
    import cvxpy as cp

    M, n, _ = drifts.shape
    p = C.shape[0]
    Pb = _sym_basis(n)
    q, r = Pb.shape[0], n * p
    Yb = np.eye(r).reshape(r, n, p)                       # vec basis of one Y_k
    nv = q + M * r + 1
    if objective == "h2":
        if h2 is None or p != 1:
            raise DesignError("objective 'h2' needs noise levels and a single sensor")
        nv0 = nv
        nv = nv0 + M * q + M + 1
    v = cp.Variable(nv)
    iP = np.arange(q)
    imu = nv - 1
    cons = []
    # P >= I
    cons.append(_lmi(cp, Pb.reshape(q, -1).T, v[iP], -np.eye(n)) >> 0)
    for k in range(M):
        iY = np.arange(q + k * r, q + (k + 1) * r)
        idx = np.concatenate([iP, iY])
        for Lr, Mr in region.blocks():
            co = _region_coeffs(Lr, Mr, Pb, drifts[k], Yb, C)
            N = Lr.shape[0] * n
            cons.append(_lmi(cp, co, v[idx], margin * np.eye(N)) << 0)
    if objective == "min_gain":
        # [[mu I_p, Y'], [Y, P]] >= 0, linear in (P, Y_k, mu)
        Np = p + n
        for k in range(M):
            cols = []
            for B in Pb:
                G = np.zeros((Np, Np)); G[p:, p:] = B; cols.append(G.ravel())
            for B in Yb:
                G = np.zeros((Np, Np)); G[p:, :p] = B; G[:p, p:] = B.T; cols.append(G.ravel())
            G = np.zeros((Np, Np)); G[:p, :p] = np.eye(p); cols.append(G.ravel())
            idx = np.concatenate([iP, np.arange(q + k * r, q + (k + 1) * r), [imu]])
            cons.append(_lmi(cp, np.array(cols).T, v[idx], np.zeros((Np, Np))) >> 0)
    costs = None
    if objective == "h2":
        costs, h2cons = _h2_constraints(cp, v, drifts, C, Pb, Yb, q, r, nv0, h2)
        cons += h2cons
    opts = _solver_opts(solver, solver_opts)
    wall = stime = 0.0
    bound = None
    if objective == "h2":
        it = nv - 1
        agg = h2.get("aggregate", "sum")
        cons += [c <= v[it] for c in costs] if agg == "max" else [sum(costs) <= v[it]]
        status, w, t = _run(cp, cp.Problem(cp.Minimize(v[it]), cons), solver, opts)
        wall, stime = wall + w, stime + t
        vals = None if v.value is None or status not in ("optimal", "optimal_inaccurate") \
            else np.array(v.value)
        if vals is not None and np.isfinite(vals[it]):
            cap = float(vals[it]) * (1.0 + BACKOFF_H2) + 1e-12
            st2, w, t = _run(cp, cp.Problem(cp.Minimize(0), cons + [v[it] <= cap]), solver, opts)
            wall, stime = wall + w, stime + t
            if v.value is not None and st2 in ("optimal", "optimal_inaccurate"):
                status, vals = st2, np.array(v.value)
        if vals is not None:
            bound = np.array([float(c.value) for c in costs]) if all(
                c.value is not None for c in costs) else None
    elif objective == "min_gain":
        status, w, t = _run(cp, cp.Problem(cp.Minimize(v[imu]), cons), solver, opts)
        wall, stime = wall + w, stime + t
        vals = None if v.value is None or status not in ("optimal", "optimal_inaccurate") \
            else np.array(v.value)
        if vals is not None and np.isfinite(vals[imu]):
            cap = float(vals[imu]) * (1.0 + BACKOFF) + 1e-12
            st2, w, t = _run(cp, cp.Problem(cp.Minimize(0), cons + [v[imu] <= cap]), solver, opts)
            wall, stime = wall + w, stime + t
            if v.value is not None and st2 in ("optimal", "optimal_inaccurate"):
                status, vals = st2, np.array(v.value)
    else:
        status, wall, stime = _run(cp, cp.Problem(cp.Minimize(0), cons), solver, opts)
        vals = None if v.value is None or status not in ("optimal", "optimal_inaccurate") \
            else np.array(v.value)
    if vals is None or not np.all(np.isfinite(vals)):
        return LmiSolution(None, None, status, wall, stime, solver)
    Pv = np.tensordot(vals[:q], Pb, axes=1)
    Ys = [vals[q + k * r:q + (k + 1) * r].reshape(n, p) for k in range(M)]
    try:
        L = np.array([np.linalg.solve(Pv, Y) for Y in Ys])
    except np.linalg.LinAlgError:
        return LmiSolution(None, None, status + " (singular P)", wall, stime, solver)
    Pn = _normalize_P(Pv)
    if Pn is None or not np.all(np.isfinite(L)):
        return LmiSolution(None, None, status + " (P not positive)", wall, stime, solver)
    return LmiSolution(Pn, L, status, wall, stime, solver, bound)


def _h2_constraints(cp, v, drifts, C, Pb, Yb, q, r, off, h2):
    """The H2 LMIs of objective "h2" (module docstring) in delta-plane
    variables. ``v[off + k q : off + (k+1) q]`` is ``svec(R_k)``,
    ``v[off + M q + k]`` is ``z_k``. Returns ``(costs, constraints)`` with
    ``costs[k]`` the cvxpy expression of the H2 bound of mode ``k``,
    ``trace(W P)/Ts + trace(W R_k) + z_k`` (units of ``W``)."""
    M, n, _ = drifts.shape
    Ts, W, V = float(h2["Ts"]), np.asarray(h2["W"], float), float(h2["V"])
    sv = np.sqrt(V)
    iP = np.arange(q)
    Z = np.zeros((n, n))
    # columns shared by every mode: R_k part of the 2n block and the noise block
    HR = [np.block([[Z, B], [B, -B]]).ravel() for B in Pb]
    NP = [np.block([[np.zeros((1, 1)), np.zeros((1, n))], [np.zeros((n, 1)), B / Ts]]).ravel()
          for B in Pb]
    NY = [np.block([[np.zeros((1, 1)), sv * E.T], [sv * E, Z]]).ravel() for E in Yb]
    NR = [np.block([[np.zeros((1, 1)), np.zeros((1, n))], [np.zeros((n, 1)), -B]]).ravel()
          for B in Pb]
    Nz = np.zeros((n + 1, n + 1)); Nz[0, 0] = 1.0
    Hconst = np.block([[-np.eye(n), Z], [Z, Z]])
    wP = np.array([np.trace(W @ B) for B in Pb])
    cons, costs = [], []
    for k in range(M):
        D = drifts[k]
        HP = []
        for B in Pb:
            X = B @ D
            HP.append(np.block([[-(X + X.T), X.T], [X, B / Ts]]).ravel())
        HY = []
        for E in Yb:
            X = -(E @ C)
            HY.append(np.block([[-(X + X.T), X.T], [X, Z]]).ravel())
        iY = np.arange(q + k * r, q + (k + 1) * r)
        iR = np.arange(off + k * q, off + (k + 1) * q)
        iz = off + M * q + k
        co = np.array(HP + HY + HR).T
        cons.append(_lmi(cp, co, v[np.concatenate([iP, iY, iR])], Hconst) >> 0)
        co = np.array(NP + NY + NR + [Nz.ravel()]).T
        cons.append(_lmi(cp, co, v[np.concatenate([iP, iY, iR, [iz]])],
                         np.zeros((n + 1, n + 1))) >> 0)
        costs.append(wP @ v[iP] / Ts + wP @ v[iR] + v[iz])
    return costs, cons


def _solve_lyapunov_bisect(sampled: SampledModel, L: np.ndarray, margin: float, solver: str,
                           solver_opts: dict | None, steps: int = 8):
    """Common ``P >= I`` with ``(F_k' P F_k - P)/Ts + sigma P <= -margin I``
    for fixed ``F_k``, maximising ``sigma = (1 - rho^2)/Ts`` by bisection
    (linear in ``P`` because ``F`` is fixed; written with ``G = (F - I)/Ts``
    so that no digits are lost near ``z = 1``; ``sigma`` is a cvxpy Parameter,
    so the problem compiles once). Returns ``(P, sigma, status, wall)`` for
    the best verified sigma, or ``(None, 0, status, wall)``."""
    import cvxpy as cp

    mdl = sampled.model
    Ts, C, n = mdl.Ts, mdl.C, mdl.n_states
    Gs = [(mdl.A[k] @ sampled.Psi[k] - L[k] @ C) / Ts for k in range(mdl.n_modes)]
    Pb = _sym_basis(n)
    q = Pb.shape[0]
    v = cp.Variable(q)
    sig = cp.Parameter(nonneg=True)
    cons = [_lmi(cp, Pb.reshape(q, -1).T, v, -np.eye(n)) >> 0]
    cP = Pb.reshape(q, -1).T
    for G in Gs:
        co = np.array([(G.T @ B + B @ G + Ts * G.T @ B @ G).ravel() for B in Pb]).T
        cons.append(_lmi(cp, co, v, margin * np.eye(n)) + sig * _lmi(cp, cP, v, np.zeros((n, n)))
                    << 0)
    prob = cp.Problem(cp.Minimize(0), cons)
    opts = _solver_opts(solver, solver_opts)
    wall = 0.0

    def attempt(sv):
        nonlocal wall
        sig.value = sv
        st, w, _ = _run(cp, prob, solver, opts)
        wall += w
        if st in ("optimal", "optimal_inaccurate") and v.value is not None:
            Pn = _normalize_P(np.tensordot(np.array(v.value), Pb, axes=1))
            if Pn is not None:
                ver = verify_discrete(sampled, _UNIT_DISK, Pn, L, margin, region_lmi=False)
                if ver.passed:
                    return Pn, st
        return None, st

    rad = max(float(np.max(np.abs(np.linalg.eigvals(np.eye(n) + Ts * G)))) for G in Gs)
    best, status = attempt(0.0)
    if best is None:
        return None, 0.0, status, wall
    best_sig, lo, hi = 0.0, 0.0, max(0.0, (1.0 - rad ** 2) / Ts)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        Pm, st = attempt(mid)
        if Pm is not None:
            best, best_sig, lo, status = Pm, mid, mid, st
        else:
            hi = mid
    return best, best_sig, status, wall


#: z-region argument for Lyapunov-only verification (``region_lmi=False``
#: never tests membership in it)
_UNIT_DISK = disk(0.0, 1.0, plane="z")


# ------------------------------------------------------------- diagnostics
def _unobservable(A: np.ndarray, C: np.ndarray, tol: float = OBS_TOL):
    """PBH test: the eigenvalue ``lam`` of ``A`` with the smallest
    ``sigma_min([A - lam I; C])`` if that is ``<= tol (|A| + |C|)``, else None."""
    n = A.shape[0]
    scale = np.linalg.norm(A, 2) + np.linalg.norm(C, 2)
    worst = None
    for lam in np.linalg.eigvals(A):
        s = np.linalg.svd(np.vstack([A - lam * np.eye(n), C]), compute_uv=False)[-1]
        if worst is None or s < worst[1]:
            worst = (lam, s)
    if worst is not None and worst[1] <= tol * max(scale, np.finfo(float).tiny):
        return worst
    return None


def _check_observable(sampled: SampledModel) -> None:
    mdl = sampled.model
    for k, name in enumerate(mdl.mode_names):
        # the sampled mode is tested as (Phi - I)/Ts = A Psi/Ts: same scale as A
        delta = mdl.A[k] @ sampled.Psi[k] / mdl.Ts
        for mat, what, unit in ((mdl.A[k], "A", " rad/s"), (delta, "(Phi - I)/Ts (sampled)",
                                                              " rad/s")):
            bad = _unobservable(mat, mdl.C)
            if bad is not None:
                lam, s = bad
                raise DesignError(
                    f"mode {name!r} is unobservable from the sensor: eigenvalue "
                    f"{_fmt_c(lam)}{unit} of {what} has PBH margin {s:.2g}; "
                    f"connect that part of the model to the sensor state (or change Ts)")


def _fmt_c(z) -> str:
    z = complex(z)
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{z.imag:+.4g}j"


def _hint(region: Region) -> str:
    kinds = []
    for p in region.primitives():
        h = {"ellipse": "a smaller c or larger ra/rb", "disk": "a centre nearer the plant poles "
             "or a larger radius", "halfplane": "a smaller alpha"}.get(p.kind, "a larger region")
        if h not in kinds:
            kinds.append(h)
    return "try " + " / ".join(kinds)


def _plant_rates(A: np.ndarray, idx) -> tuple[float, float]:
    """(slowest pole real part, fastest |pole|) over modes ``idx`` [rad/s]."""
    ev = np.concatenate([np.linalg.eigvals(A[k]) for k in idx])
    return float(np.max(ev.real)), float(np.max(np.abs(ev)))


def _timescale_warnings(sampled: SampledModel, region: Region) -> list:
    mdl = sampled.model
    w = []
    slow, fast = _plant_rates(mdl.A, range(mdl.n_modes))
    ev = np.concatenate([np.linalg.eigvals(a) for a in mdl.A])
    slow_rate = float(np.min(np.abs(ev.real))) if ev.size else 0.0
    alpha = region.decay_rate()
    if fast > 0 and alpha > 100 * fast:
        w.append(f"region {region.label()} is far faster than the plant: its slowest decay "
                 f"{alpha:.3g} rad/s is >100x the fastest plant pole |{fast:.3g}| rad/s "
                 f"(large gains, noise); check the region's time units")
    if np.isfinite(alpha) and alpha < slow_rate:
        w.append(f"region {region.label()} allows observer poles slower than the slowest plant "
                 f"pole ({-alpha:.3g} vs {-slow_rate:.3g} rad/s): the observer may converge "
                 f"slower than the open loop")
    if region.is_bounded():
        smax = float(np.max(np.abs(region.boundary_points(128))))
        if smax * mdl.Ts > 0.5:
            w.append(f"region {region.label()} reaches |s| Ts = {smax * mdl.Ts:.3g} > 0.5 at "
                     f"Ts={mdl.Ts:g} s: the sampling period is long for these observer poles")
    if fast * mdl.Ts > 0.5:
        w.append(f"fastest plant pole |{fast:.3g}| rad/s gives |lambda| Ts = {fast * mdl.Ts:.3g} "
                 f"> 0.5 at Ts={mdl.Ts:g} s: sample faster")
    return w


def _diagnose(solve_one, verify_one, names, A, region: Region, plane_note: str,
              joint_msg: str) -> str:
    """One-line reason for a failed common design: which modes fail alone,
    else which pair cannot share P, else the joint solver/verifier message."""
    M = len(names)
    alone = []
    for k in range(M):
        sol = solve_one([k])
        if not sol.ok or not verify_one(sol, [k]).passed:
            alone.append(k)
    alpha = region.decay_rate()
    if alone:
        slow, _ = _plant_rates(A, alone)
        return (f"LMI infeasible: region {region.label()} cannot be reached for modes "
                f"[{', '.join(names[k] for k in alone)}]{plane_note}; slowest plant pole "
                f"{slow:.3g} rad/s vs region decay {alpha:.3g} rad/s; {_hint(region)}")
    if M > 2 and M <= 8:
        for a in range(M):
            for b in range(a + 1, M):
                sol = solve_one([a, b])
                if not sol.ok or not verify_one(sol, [a, b]).passed:
                    return (f"LMI infeasible: modes [{names[a]}, {names[b]}] cannot share one "
                            f"Lyapunov matrix P in region {region.label()}{plane_note} (each "
                            f"mode alone is feasible); {_hint(region)}, or merge those modes")
    return (f"LMI infeasible: no common Lyapunov matrix P for modes [{', '.join(names)}] in "
            f"region {region.label()}{plane_note} (each mode alone is feasible; {joint_msg}); "
            f"{_hint(region)}")


# ------------------------------------------------------------------ design
def _place(drifts, C, region_lmi: Region, margin, objective, solver, solver_opts,
           verify, names, A, region_user: Region, plane_note: str, notes: list, h2=None):
    """Solve, verify, retry once without the gain objective, else diagnose.
    ``verify(sol, idx) -> Verification``. Returns ``(sol, ver, n_solves)``."""
    tries = [objective] if objective == "feasibility" else [objective, "feasibility"]
    msgs = []
    wall = 0.0
    for obj in tries:
        sol = solve_region_lmi(drifts, C, region_lmi, margin, obj, solver, solver_opts,
                               h2=h2 if obj == "h2" else None)
        wall += sol.solve_time_s
        if not sol.ok:
            msgs.append(f"{obj}: solver {solver} status {sol.status!r}")
            continue
        ver = verify(sol, list(range(len(names))))
        if ver.passed:
            if obj != objective:
                worse = "not accuracy-optimal" if objective == "h2" else "larger gains"
                notes.append(f"{plane_note.strip(' ()')}: the {objective} solution failed "
                             f"verification ({msgs[-1]}); used the feasibility solution "
                             f"({worse})")
            return sol, ver, wall
        msgs.append(f"{obj}: solver {solver} status {sol.status!r} but verification failed: "
                    f"{ver.summary()}")

    def solve_one(idx):
        return solve_region_lmi(drifts[idx], C, region_lmi, margin, "feasibility", solver,
                                solver_opts)

    def verify_one(sol, idx):
        return verify(sol, idx)

    raise DesignError(_diagnose(solve_one, verify_one, names, A, region_user, plane_note,
                                msgs[-1] if msgs else "no solution"))


def _continuous(sampled: SampledModel, region: Region, margin, objective, solver, solver_opts,
                notes: list):
    mdl = sampled.model
    names = list(mdl.mode_names)

    def verify(sol, idx):
        return verify_continuous(mdl.A[idx], mdl.C, region, sol.P, sol.L, margin,
                                 [names[k] for k in idx])

    sol, ver, wall = _place(mdl.A, mdl.C, region, margin, objective, solver, solver_opts,
                            verify, names, mdl.A, region, " (continuous design)", notes)
    cd = ContinuousDesign(P=sol.P, L=sol.L, eig=ver.eig, checks=ver.checks, decay=ver.decay)
    return cd, sol, wall


def noise_covariances(n: int, process_noise, sensor_noise) -> tuple[np.ndarray, float]:
    """``(W, V)`` from the spec's noise levels: ``W = diag(process_noise^2)``
    (n, n) [K^2 per step], ``V = sensor_noise^2`` [degC^2]. Raises
    DesignError (one line) for a wrong length or a bad value."""
    if process_noise is None or sensor_noise is None:
        raise DesignError("objective 'h2' needs design.process_noise (std per step [K] for each "
                          "model state) and design.sensor_noise (std [degC])")
    w = np.asarray(process_noise, dtype=float).ravel()
    if w.size != n:
        raise DesignError(f"design.process_noise has {w.size} entries but the model has {n} "
                          f"states (every node, the sensor state and any extra state)")
    if not (np.all(np.isfinite(w)) and np.all(w >= 0)):
        raise DesignError("design.process_noise entries must be finite and >= 0")
    sv = float(sensor_noise)
    if not (np.isfinite(sv) and sv > 0):
        raise DesignError(f"design.sensor_noise must be > 0 degC, got {sensor_noise!r}")
    return np.diag(w ** 2), sv ** 2


def error_covariance(F: np.ndarray, L: np.ndarray, W: np.ndarray, V: float) -> np.ndarray:
    """Steady error covariance ``X = F X F' + W + V L L'`` of
    ``e+ = F e + w - L v`` (scipy discrete Lyapunov solve). F (n, n),
    L (n, 1). Returns (n, n) [K^2]; inf-filled if ``F`` is not Schur."""
    if np.max(np.abs(np.linalg.eigvals(F))) >= 1.0:
        return np.full(F.shape, np.inf)
    X = sla.solve_discrete_lyapunov(F, W + V * (L @ L.T))
    return _sym(X)


def kalman_predictor(Phi: np.ndarray, C: np.ndarray, W: np.ndarray, V: float):
    """Steady-state Kalman one-step predictor of one mode (scipy DARE):
    ``(L (n, 1), X (n, n))``, ``L = Phi X C' / (C X C' + V)``, ``X`` the
    predicted error covariance [K^2]. ``(None, None)`` if the DARE fails."""
    try:
        X = sla.solve_discrete_are(Phi.T, C.T, W, np.atleast_2d(V))
    except (np.linalg.LinAlgError, ValueError):
        return None, None
    X = _sym(X)
    L = Phi @ X @ C.T / float((C @ X @ C.T)[0, 0] + V)
    return L, X


def accuracy(sampled: SampledModel, L: np.ndarray, W: np.ndarray, V: float,
             bound=None, aggregate: str = "sum") -> Accuracy:
    """H2 accuracy of the discrete gains ``L`` (M, n, 1) against the
    per-mode Kalman predictors (see Accuracy); computed from ``L`` alone."""
    mdl = sampled.model
    C, e = mdl.C, mdl.estimate_index
    cost, kal, ev = [], [], []
    for k in range(mdl.n_modes):
        X = error_covariance(sampled.Phi[k] - L[k] @ C, L[k], W, V)
        cost.append(float(np.trace(X)))
        ev.append(float(X[e, e]))
        _, Xk = kalman_predictor(sampled.Phi[k], C, W, V)
        kal.append(float(np.trace(Xk)) if Xk is not None else float("nan"))
    b = np.full(mdl.n_modes, np.nan) if bound is None else np.asarray(bound, float)
    return Accuracy(W=W, V=float(V), cost=np.array(cost), kalman=np.array(kal),
                    est_var=np.array(ev), bound=b, aggregate=aggregate)


def design(sampled: SampledModel, region: Region, method: str = "discrete",
           objective: str = "min_gain", margin: float = 1e-6, solver: str = "CLARABEL",
           solver_opts: dict | None = None, process_noise=None, sensor_noise=None,
           h2_aggregate: str = "sum") -> Design:
    """Design the switched observer gains by LMI pole placement.

    Parameters
    ----------
    sampled : SampledModel, the exact-ZOH modes (``Phi``, ``Psi`` (M, n, n),
        ``model.A`` (M, n, n) [1/s], ``model.C`` (1, n), ``model.Ts`` [s]).
    region : Region, plane "s" [rad/s], where the observer poles must lie.
    method : "discrete" (LMI on the sampled modes in the z-region
        ``z_image(region, Ts)``; shipped) or "continuous" (paper's LMI in
        the s-plane, gains mapped ``L_d,k = Psi_k L_c,k``, then a common
        discrete Lyapunov ``P`` from a second SDP).
    objective : "min_gain" (smallest ``max_k L_k' P L_k``), "feasibility" or
        "h2" (smallest summed / max H2 error cost; discrete method only).
    margin : float > 0, LMI margin (``<= -margin I`` with ``P >= I``).
    solver : "CLARABEL" (default) or "SCS" (or any cvxpy SDP solver).
    solver_opts : dict, extra keyword arguments for ``Problem.solve``.
    process_noise : (n,) std per step [K] of each model state, or None.
    sensor_noise : float, sensor noise std [degC], or None. Both are needed
        for "h2"; given with another objective they only fill ``accuracy``.
    h2_aggregate : "sum" or "max" over modes (objective "h2").

    Returns
    -------
    Design with ``L`` (M, n, 1) [1 per step], ``F`` (M, n, n), ``P`` (n, n),
    ``rho < 1``, ``eig`` (M, n) and every check passed. ``continuous`` holds
    the continuous design (None, with a warning, if it failed and
    ``method="discrete"``; with "h2" it uses "min_gain"). ``accuracy`` is
    filled when the noise levels are given.

    Raises
    ------
    DesignError (one line): bad arguments, an unobservable mode, an
    infeasible region (naming the modes) or a solution that fails
    verification."""
    if method not in METHODS:
        raise DesignError(f"design.method must be one of {METHODS}, got {method!r}")
    if objective not in OBJECTIVES:
        raise DesignError(f"design.objective must be one of {OBJECTIVES}, got {objective!r}")
    if not (isinstance(margin, (int, float)) and np.isfinite(margin) and margin > 0):
        raise DesignError(f"design.margin must be a number > 0, got {margin!r}")
    if region.plane != "s":
        raise DesignError(f"design needs an s-plane region [rad/s], got plane {region.plane!r}")
    if h2_aggregate not in H2_AGGREGATES:
        raise DesignError(f"design.h2_aggregate must be one of {H2_AGGREGATES}, got "
                          f"{h2_aggregate!r}")
    if objective == "h2" and method != "discrete":
        raise DesignError("design.objective 'h2' needs method 'discrete'")
    noise = None
    if objective == "h2" or (process_noise is not None and sensor_noise is not None):
        noise = noise_covariances(sampled.model.n_states, process_noise, sensor_noise)
    import cvxpy as cp

    if solver not in cp.installed_solvers():
        raise DesignError(f"design.solver {solver!r} is not installed; have "
                          f"{sorted(cp.installed_solvers())}")
    mdl = sampled.model
    Ts, C, M = mdl.Ts, mdl.C, mdl.n_modes
    names = list(mdl.mode_names)

    _check_observable(sampled)
    warns = list(region_warnings(region)) + _timescale_warnings(sampled, region)
    z_region = z_image(region, Ts)

    cont, csol, cwall = None, None, 0.0
    try:
        cont, csol, cwall = _continuous(sampled, region, margin,
                                        "min_gain" if objective == "h2" else objective, solver,
                                        solver_opts, warns)
    except DesignError as e:
        if method == "continuous":
            raise
        warns.append(f"continuous design (comparison only) failed: {e}")

    if method == "discrete":
        drifts = np.array([mdl.A[k] @ sampled.Psi[k] / Ts for k in range(M)])  # (Phi-I)/Ts
        wreg = z_region.delta(Ts)

        def verify(sol, idx):
            return verify_discrete(sampled, z_region, sol.P, sol.L * Ts, margin, modes=idx)

        h2 = None
        if objective == "h2":
            # normalised by V: the argmin does not depend on a common scale
            h2 = {"Ts": Ts, "W": noise[0] / noise[1], "V": 1.0, "aggregate": h2_aggregate}
        sol, ver, wall = _place(drifts, C, wreg, margin, objective, solver, solver_opts, verify,
                                names, mdl.A, region, f" (discrete design, Ts={Ts:g} s)", warns,
                                h2=h2)
        P, L = sol.P, sol.L * Ts
        status = sol.status
        bound = None if sol.bound is None else sol.bound * noise[1]
    else:
        L = np.array([sampled.Psi[k] @ cont.L[k] for k in range(M)])
        P, sigma, status, wall = _solve_lyapunov_bisect(sampled, L, margin, solver, solver_opts)
        if P is None:
            rad = [float(np.max(np.abs(np.linalg.eigvals(sampled.Phi[k] - L[k] @ C))))
                   for k in range(M)]
            bad = [names[k] for k in range(M) if rad[k] >= 1]
            why = (f"modes [{', '.join(bad)}] are unstable after sampling" if bad else
                   "no common P exists for the sampled modes")
            raise DesignError(f"continuous method: gains Psi_k L_c,k give no common discrete "
                              f"Lyapunov matrix ({why}; solver status {status!r}); use "
                              f"method='discrete' or a shorter Ts")
        ver = verify_discrete(sampled, z_region, P, L, margin, region_lmi=False)
        ver = Verification(tuple(cont.checks) + ver.checks, ver.eig, rho=ver.rho)
        outside = [names[k] for k in range(M) if not np.all(z_region.contains(ver.eig[k]))]
        if outside:
            warns.append(f"continuous method: sampled closed-loop eigenvalues of modes "
                         f"[{', '.join(outside)}] lie outside the z-image of the region "
                         f"(the s-region holds for the continuous gains only)")
        wall += cwall
    if not ver.passed:  # belt and braces: _place already guarantees this
        raise DesignError(f"design failed verification: {ver.summary()}")
    F = np.array([sampled.Phi[k] - L[k] @ C for k in range(M)])
    acc = None
    if noise is not None:
        acc = accuracy(sampled, L, noise[0], noise[1],
                       bound if method == "discrete" else None, h2_aggregate)
    return Design(method=method, region=region, z_region=z_region, P=P, L=L, F=F,
                  rho=float(ver.rho), eig=ver.eig, checks=ver.checks, continuous=cont,
                  warnings=tuple(warns),
                  solver={"name": solver, "status": status, "solve_time_s": float(wall),
                          "objective": objective,
                          "continuous_solve_time_s": float(cwall)},
                  accuracy=acc)
