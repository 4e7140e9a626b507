"""Stage 4 -- design: observer gains by LMI pole placement with one common
Lyapunov matrix for all modes (paper section IV; Chilali & Gahinet 1996).

Sign convention: the error matrix is ``A - L C`` (continuous) and
``Phi - L C`` (discrete); the paper writes ``A + L C``, so its ``L`` is the
negative of ours.

Continuous design (paper; kept for comparison, solved only when asked for
with the discrete method): find ``P = P' >= I`` and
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
from functools import cached_property, partial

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
    continuous : ContinuousDesign or None (property). With method
        "continuous" it is the design the gains came from; with "discrete"
        it is the paper's design for comparison only, solved on first
        access (nothing in the flow reads it, and it is two of the four
        SDPs) and None if it fails or the model has
        ``STRUCTURED_MIN_STATES`` states or more.
    comparison : the ContinuousDesign, a zero-argument callable returning
        it (solved lazily by ``continuous``), or None.
    warnings : tuple of str (region far from the plant time scale, ...).
    solver : dict with solver name, status, solve time [s].
    accuracy : Accuracy or None (property; only when noise levels were
        given): computed from ``L`` on first access (nothing in the flow
        reads it; its per-mode DARE and Lyapunov solves were ~10 % of the
        fuser's design time).
    accuracy_source : the Accuracy, a zero-argument callable returning it,
        or None.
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
    warnings: tuple = ()
    solver: dict = field(default_factory=dict)
    accuracy_source: object = field(default=None, repr=False, compare=False)
    comparison: object = field(default=None, repr=False, compare=False)

    @cached_property
    def accuracy(self) -> Accuracy | None:
        src = self.accuracy_source
        return src() if callable(src) else src

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @cached_property
    def continuous(self) -> ContinuousDesign | None:
        src = self.comparison
        return src() if callable(src) else src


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
    #: structured min_gain / h2 only: solutions between the end point and
    #: the (strictly feasible, slack) start of the optimisation phase, tried
    #: in order by ``_place`` when the end point fails verification
    retreats: tuple = field(default=(), repr=False, compare=False)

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
    if _balanced(P):    # S (I - P) S, exact congruence
        sc = _pow2_scale(P)
        me = _max_eig(np.diag(sc ** 2) - P * sc[:, None] * sc[None, :])
    else:
        me = _max_eig(np.eye(P.shape[0]) - P)
    return LmiCheck("P>=I", me, 0.0, bool(np.isfinite(me) and me <= 0.0))


def _pow2_scale(P: np.ndarray) -> np.ndarray:
    """(n,) powers of two ``s_i ~ 1/sqrt(P_ii)``: the congruence ``S P S``
    is exact in floating point and balances a graded ``P`` (condition number
    1e12 and more for a 40-state chain sensed at one end), so that the
    eigenvalue checks of the large-model path are not swamped by the
    rounding ``eps |P|`` of the large entries."""
    d = np.sqrt(np.clip(np.diag(P), np.finfo(float).tiny, None))
    return np.exp2(-np.round(np.log2(d)))


def _balanced(P: np.ndarray) -> bool:
    """Large models are checked in power-of-two balanced coordinates; the
    small (shipped) ones exactly as before."""
    return P.shape[0] >= STRUCTURED_MIN_STATES


def _normalize_P(P: np.ndarray) -> np.ndarray | None:
    """Symmetrise and scale ``P`` (the LMIs are homogeneous in (P, Y), the
    gains ``P^-1 Y`` are not affected) so that ``lambda_min(P) >= 1 + P_EPS``;
    scaling up only makes the region LMIs more negative. Large models: the
    smallest eigenvalue from the balanced inverse and the scale raised until
    ``S^2 - S P S`` (the P >= I check) is negative definite."""
    P = _sym(np.asarray(P, dtype=float))
    if not np.all(np.isfinite(P)):
        return None
    if not _balanced(P):
        lmin = float(np.linalg.eigvalsh(P)[0])
        if lmin <= 0:
            return None
        return P * max(1.0, (1.0 + P_EPS) / lmin)
    s2 = _pow2_scale(P)
    Pb = P * s2[:, None] * s2[None, :]
    try:
        Pbi = np.linalg.inv(np.linalg.cholesky(Pb))
    except np.linalg.LinAlgError:
        return None
    Xi = (Pbi.T @ Pbi) * s2[:, None] * s2[None, :]        # P^-1, accurate entrywise
    lmin = 1.0 / float(np.linalg.eigvalsh(_sym(Xi))[-1])
    sc = max(1.0, (1.0 + P_EPS) / lmin)
    for i in range(40):
        if _max_eig(np.diag(s2 ** 2) - sc * Pb) <= 0:
            return P * sc
        sc *= 1.0 + 1e-9 * 2.0 ** i
    return None


def _region_checks(region: Region, P: np.ndarray, drift: np.ndarray, name: str,
                   margin: float, sc: np.ndarray | None = None) -> list:
    """Region LMI checks ``R <= -margin/2 I``. With ``sc`` (balanced
    coordinates: ``P``, ``drift`` already congruent by ``S = diag(sc)``) the
    test is ``S (R + margin/2 I) S <= 0``, the same condition; the reported
    max eig is then that of the balanced matrix minus ``margin/2``."""
    X = P @ drift
    out = []
    many = len(region.primitives()) > 1
    for prim in region.primitives():
        R = _region_matrix(prim.L, prim.M, P, X)
        if sc is None:
            me = _max_eig(R)
        else:
            d = prim.L.shape[0]
            me = _max_eig(R + (margin / 2) * np.diag(np.tile(sc ** 2, d))) - margin / 2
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
    # large models: every matrix check after the exact power-of-two
    # congruence S (.) S (P -> S P S, D -> S^-1 D S); the same definiteness
    sc = _pow2_scale(P) if _balanced(P) else None
    Pc = P if sc is None else P * sc[:, None] * sc[None, :]
    eigs, rhos = [], []
    for j, k in enumerate(idx):
        name = mdl.mode_names[k]
        D = mdl.A[k] @ sampled.Psi[k] - L[j] @ C          # F - I, exact form
        Dc = D if sc is None else D * (1.0 / sc)[:, None] * sc[None, :]
        G = Dc / Ts
        if region_lmi:
            checks += _region_checks(wreg, Pc, G, name, margin, sc)
        e = 1.0 + np.linalg.eigvals(D)
        eigs.append(e)
        if region_lmi:
            checks.append(_eig_check(z_region, e, name))
        Q = _sym(Dc.T @ Pc + Pc @ Dc + Dc.T @ Pc @ Dc)    # F'PF - P
        me = _max_eig(Q / Ts)
        checks.append(LmiCheck(f"lyapunov[mode={name}]", me, 0.0, bool(np.isfinite(me) and me < 0)))
        try:
            lmax = float(sla.eigh(Q, Pc, eigvals_only=True)[-1])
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


class _Conic:
    """The design SDP in standard form, independent of the modelling layer:
    ``minimise v[obj]`` (or 0) subject to LMIs ``sign (const + mat(coeffs @
    v[idx])) >= 0`` and linear rows ``a' v <= b``. CLARABEL is called on its
    own API (the LMIs go in as PSD-triangle cones built here with numpy: for
    the 4-state fuser this replaces ~0.1 s of cvxpy canonicalization per
    solve); any other solver goes through cvxpy (the same constraints)."""

    def __init__(self, nv: int):
        self.nv = nv
        self.lmis = []          # (idx, coeffs (N*N, len(idx)), const (N, N), sign)
        self._A = None

    def lmi(self, idx, coeffs: np.ndarray, const: np.ndarray, sign: float):
        self.lmis.append((np.asarray(idx, dtype=np.int64), np.asarray(coeffs, float),
                          np.asarray(const, float), float(sign)))
        self._A = None

    def _psd_data(self):
        """(A (rows, nv) csc, b, sizes) of the PSD cones: ``s = b - A v`` is
        the upper triangle, column by column, off-diagonals times sqrt(2)
        (CLARABEL's PSDTriangleCone)."""
        import scipy.sparse as sp

        if self._A is None:
            rows, cols, vals, bs, sizes = [], [], [], [], []
            r0 = 0
            for idx, co, const, sign in self.lmis:
                N = const.shape[0]
                jj, ii = np.tril_indices(N)          # (j >= i): upper entry (i, j), by column
                w = np.where(ii == jj, 1.0, np.sqrt(2.0))[:, None]
                # symmetrised as cvxpy does it, (a sqrt2 + b sqrt2)/2: the same
                # floating-point data, so the same solver path and digits
                blk = (co[ii * N + jj] * w + co[jj * N + ii] * w) / 2.0 * (-sign)
                nz = np.nonzero(blk)
                rows.append(nz[0] + r0); cols.append(idx[nz[1]]); vals.append(blk[nz])
                bs.append(sign * w[:, 0] * const[ii, jj])
                sizes.append(N)
                r0 += ii.size
            self._A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                            np.concatenate(cols))),
                                    shape=(r0, self.nv))
            self._b = np.concatenate(bs)
            self._sizes = sizes
        return self._A, self._b, self._sizes

    def solve(self, obj, lin, solver: str, opts: dict):
        """``obj``: index minimised or None; ``lin``: list of ``(a (nv,), b)``.
        Returns ``(status, values (nv,) or None, wall [s], solver time [s])``
        with cvxpy's status names."""
        t0 = time.perf_counter()
        if solver != "CLARABEL":
            return self._solve_cvxpy(obj, lin, solver, opts, t0)
        import clarabel
        import scipy.sparse as sp

        A, b, sizes = self._psd_data()
        cones = []
        if lin:
            Al = sp.csc_matrix(np.array([a for a, _ in lin]))
            A = sp.vstack([Al, A], format="csc")
            b = np.concatenate([[bb for _, bb in lin], b])
            cones.append(clarabel.NonnegativeConeT(len(lin)))
        cones += [clarabel.PSDTriangleConeT(N) for N in sizes]
        q = np.zeros(self.nv)
        if obj is not None:
            q[obj] = 1.0
        st = clarabel.DefaultSettings()
        st.verbose = False
        for k, val in opts.items():
            setattr(st, k, val)
        try:
            res = clarabel.DefaultSolver(sp.csc_matrix((self.nv, self.nv)), q, A, b, cones,
                                         st).solve()
        except (ValueError, ArithmeticError, RuntimeError) as e:
            return f"solver_error: {type(e).__name__}", None, time.perf_counter() - t0, 0.0
        status = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}.get(
            str(res.status), str(res.status))
        x = np.array(res.x, dtype=float) if status in ("optimal", "optimal_inaccurate") else None
        return status, x, time.perf_counter() - t0, float(res.solve_time)

    def _solve_cvxpy(self, obj, lin, solver, opts, t0):
        import cvxpy as cp
        import scipy.sparse as sp

        v = cp.Variable(self.nv)
        cons = []
        for idx, co, const, sign in self.lmis:
            N = const.shape[0]
            e = cp.reshape(sp.csr_matrix(co) @ v[idx], (N, N), order="C") + const
            cons.append(e >> 0 if sign > 0 else e << 0)
        cons += [a @ v <= bb for a, bb in lin]
        prob = cp.Problem(cp.Minimize(v[obj] if obj is not None else 0), cons)
        status, wall, stime = _run(cp, prob, solver, opts)
        x = None if v.value is None or status not in ("optimal", "optimal_inaccurate") \
            else np.array(v.value)
        return status, x, wall, stime


def solve_region_lmi(drifts: np.ndarray, C: np.ndarray, region: Region, margin: float = 1e-6,
                     objective: str = "min_gain", solver: str = "CLARABEL",
                     solver_opts: dict | None = None, h2: dict | None = None) -> LmiSolution:
    """Solve the common-P region LMI for ``drift_k - L_k C``.

    Parameters
    ----------
    drifts : (M, n, n), ``A_k`` [1/s] (continuous) or ``(Phi_k - I)/Ts``
        (delta plane).  C : (p, n).  region : Region in the matching plane
        ("s" or "w").  margin : LMI margin (``<= -margin I``, ``P >= I``).
    objective : "min_gain", "feasibility" or "h2".  solver : "CLARABEL"
        (called on its own API, ``_Conic``) or any cvxpy SDP solver name.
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
    prob = _Conic(nv)
    iP = np.arange(q)
    imu = nv - 1
    # P >= I
    prob.lmi(iP, Pb.reshape(q, -1).T, -np.eye(n), 1.0)
    for k in range(M):
        iY = np.arange(q + k * r, q + (k + 1) * r)
        idx = np.concatenate([iP, iY])
        for Lr, Mr in region.blocks():
            co = _region_coeffs(Lr, Mr, Pb, drifts[k], Yb, C)
            N = Lr.shape[0] * n
            prob.lmi(idx, co, margin * np.eye(N), -1.0)
    if objective == "min_gain":
        # [[mu I_p, Y'], [Y, P]] >= 0, linear in (P, Y_k, mu): the same
        # coefficient columns for every mode
        Np = p + n
        cols = []
        for B in Pb:
            G = np.zeros((Np, Np)); G[p:, p:] = B; cols.append(G.ravel())
        for B in Yb:
            G = np.zeros((Np, Np)); G[p:, :p] = B; G[:p, p:] = B.T; cols.append(G.ravel())
        G = np.zeros((Np, Np)); G[:p, :p] = np.eye(p); cols.append(G.ravel())
        cols = np.array(cols).T
        for k in range(M):
            idx = np.concatenate([iP, np.arange(q + k * r, q + (k + 1) * r), [imu]])
            prob.lmi(idx, cols, np.zeros((Np, Np)), 1.0)
    costs = None
    if objective == "h2":
        costs = _h2_constraints(prob, drifts, C, Pb, Yb, q, r, nv0, h2)
    opts = _solver_opts(solver, solver_opts)
    wall = stime = 0.0
    bound = None

    def e(i):
        a = np.zeros(nv); a[i] = 1.0
        return a

    if objective in ("h2", "min_gain"):
        if objective == "h2":
            it, back = nv - 1, BACKOFF_H2
            agg = h2.get("aggregate", "sum")
            lin = [(c - e(it), 0.0) for c in costs] if agg == "max" else \
                [(sum(costs) - e(it), 0.0)]
        else:
            it, back, lin = imu, BACKOFF, []
        status, vals, w, t = prob.solve(it, lin, solver, opts)
        wall, stime = wall + w, stime + t
        if vals is not None and np.isfinite(vals[it]):
            cap = float(vals[it]) * (1.0 + back) + 1e-12
            st2, v2, w, t = prob.solve(None, lin + [(e(it), cap)], solver, opts)
            wall, stime = wall + w, stime + t
            if v2 is not None:
                status, vals = st2, v2
        if objective == "h2" and vals is not None:
            bound = np.array([float(c @ vals) for c in costs])
    else:
        status, vals, wall, stime = prob.solve(None, [], solver, opts)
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


def _h2_constraints(prob, drifts, C, Pb, Yb, q, r, off, h2):
    """The H2 LMIs of objective "h2" (module docstring) in delta-plane
    variables. ``v[off + k q : off + (k+1) q]`` is ``svec(R_k)``,
    ``v[off + M q + k]`` is ``z_k``. Adds the LMIs to ``prob`` (_Conic) and
    returns ``costs``: ``costs[k]`` (nv,) the linear form of the H2 bound of
    mode ``k``,
    ``trace(W P)/Ts + trace(W R_k) + z_k`` (units of ``W``)."""
    M, n, _ = drifts.shape
    Ts, W, V = float(h2["Ts"]), np.asarray(h2["W"], float), float(h2["V"])
    sv = np.sqrt(V)
    iP = np.arange(q)
    Z = np.zeros((n, n))

    def blk(a, b, c, d):
        """``np.block([[a, b], [c, d]]).ravel()`` by slices (the same
        numbers; np.block's checks were ~5 ms of the fuser's design)."""
        r0, c0 = a.shape
        out = np.empty((r0 + c.shape[0], c0 + b.shape[1]))
        out[:r0, :c0], out[:r0, c0:], out[r0:, :c0], out[r0:, c0:] = a, b, c, d
        return out.ravel()

    z11, z1n, zn1 = np.zeros((1, 1)), np.zeros((1, n)), np.zeros((n, 1))
    # columns shared by every mode: R_k part of the 2n block and the noise block
    HR = [blk(Z, B, B, -B) for B in Pb]
    NP = [blk(z11, z1n, zn1, B / Ts) for B in Pb]
    NY = [blk(z11, sv * E.T, sv * E, Z) for E in Yb]
    NR = [blk(z11, z1n, zn1, -B) for B in Pb]
    Nz = np.zeros((n + 1, n + 1)); Nz[0, 0] = 1.0
    Hconst = np.block([[-np.eye(n), Z], [Z, Z]])
    wP = np.array([np.trace(W @ B) for B in Pb])
    costs = []
    for k in range(M):
        D = drifts[k]
        HP = []
        for B in Pb:
            X = B @ D
            HP.append(blk(-(X + X.T), X.T, X, B / Ts))
        HY = []
        for E in Yb:
            X = -(E @ C)
            HY.append(blk(-(X + X.T), X.T, X, Z))
        iY = np.arange(q + k * r, q + (k + 1) * r)
        iR = np.arange(off + k * q, off + (k + 1) * q)
        iz = off + M * q + k
        co = np.array(HP + HY + HR).T
        prob.lmi(np.concatenate([iP, iY, iR]), co, Hconst, 1.0)
        co = np.array(NP + NY + NR + [Nz.ravel()]).T
        prob.lmi(np.concatenate([iP, iY, iR, [iz]]), co, np.zeros((n + 1, n + 1)), 1.0)
        a = np.zeros(prob.nv)
        a[iP] = wP / Ts
        a[iR] = wP
        a[iz] = 1.0
        costs.append(a)
    return costs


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
def _unobservable_all(A: np.ndarray, C: np.ndarray, tol: float = OBS_TOL) -> list:
    """PBH test: every eigenvalue ``lam`` of ``A`` with
    ``sigma_min([A - lam I; C]) <= tol (|A| + |C|)``, as ``(lam, sigma)``."""
    n = A.shape[0]
    scale = max(np.linalg.norm(A, 2) + np.linalg.norm(C, 2), np.finfo(float).tiny)
    lams = np.linalg.eigvals(A)
    # one stacked SVD (numpy loops the same LAPACK call over the stack)
    stack = np.empty((n, n + C.shape[0], n), dtype=lams.dtype)
    stack[:, :n] = A[None] - lams[:, None, None] * np.eye(n)[None]
    stack[:, n:] = C[None]
    sig = np.linalg.svd(stack, compute_uv=False)[:, -1]
    return [(lam, s) for lam, s in zip(lams, sig) if s <= tol * scale]


def _unobservable(A: np.ndarray, C: np.ndarray, tol: float = OBS_TOL):
    """The worst ``(lam, sigma)`` of ``_unobservable_all``, or None."""
    bad = _unobservable_all(A, C, tol)
    return min(bad, key=lambda b: b[1]) if bad else None


def _check_observable(sampled: SampledModel, region: Region | None = None) -> list:
    """Detectability, mode by mode. A (numerically) unobservable eigenvalue
    cannot be moved by any gain, so it is a closed-loop eigenvalue as it is:
    it is accepted (a warning is returned) when it is stable and lies in the
    region (the s-region for ``A``; for the sampled ``(Phi - I)/Ts`` its
    image ``1 + Ts lam`` must be inside the unit circle), which the region
    LMIs and the verification then certify like every other eigenvalue;
    otherwise DesignError (one line). Returns the list of warnings."""
    mdl = sampled.model
    warns = []
    for k, name in enumerate(mdl.mode_names):
        # the sampled mode is tested as (Phi - I)/Ts = A Psi/Ts: same scale as A
        delta = mdl.A[k] @ sampled.Psi[k] / mdl.Ts
        for mat, what, unit in ((mdl.A[k], "A", " rad/s"), (delta, "(Phi - I)/Ts (sampled)",
                                                              " rad/s")):
            for lam, s in _unobservable_all(mat, mdl.C):
                if what == "A":
                    stable = lam.real < 0
                    inside = region is not None and bool(region.contains(lam))
                else:
                    stable = abs(1.0 + mdl.Ts * lam) < 1.0
                    inside = True        # the s-plane test above decides
                head = (f"mode {name!r} is unobservable from the sensor: eigenvalue "
                        f"{_fmt_c(lam)}{unit} of {what} has PBH margin {s:.2g}")
                if not stable:
                    raise DesignError(f"{head} and is not stable (not detectable); connect "
                                      f"that part of the model to the sensor state (or change Ts)")
                if not inside:
                    raise DesignError(f"{head}; no gain can move it and it lies outside region "
                                      f"{region.label()}: widen the region to contain it or "
                                      f"connect that part of the model to the sensor state")
                if what == "A":
                    warns.append(f"{head}: kept as it is (stable, inside the region; detectable)")
    return warns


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
    if M > 2 and M <= 8 and A.shape[1] < 20:   # pairs: too many solves for large models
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
        sol = _solve_dispatch(drifts, C, region_lmi, margin, obj, solver, solver_opts,
                              h2 if obj == "h2" else None)
        wall += sol.solve_time_s
        if not sol.ok:
            msgs.append(f"{obj}: solver {sol.solver} found no solution, status {sol.status!r}")
            continue
        ver = verify(sol, list(range(len(names))))
        for alt in sol.retreats if not ver.passed else ():
            # the end point of a structured optimisation missed a margin
            # (rounding at the boundary): a point nearer its start has slack
            va = verify(alt, list(range(len(names))))
            if va.passed:
                sol, ver = alt, va
                break
        if ver.passed:
            if obj != objective:
                worse = "not accuracy-optimal" if objective == "h2" else "larger gains"
                notes.append(f"{plane_note.strip(' ()')}: the {objective} design failed "
                             f"({msgs[-1]}); used the feasibility solution ({worse})")
            return sol, ver, wall
        msgs.append(f"{obj}: solver {sol.solver} status {sol.status!r} but verification failed: "
                    f"{ver.summary()}")

    if sol.solver == "structured" and not sol.ok and "limit" in sol.status:
        # not evidence of infeasibility: say what happened instead of diagnosing
        raise DesignError(f"LMI design of {drifts.shape[1]} states x {len(names)} modes: the "
                          f"structured solver found no point in region {region_user.label()}"
                          f"{plane_note} within its budget ({sol.status}); the region may be "
                          f"infeasible or just hard: {_hint(region_user)}")

    def solve_one(idx):
        return _solve_dispatch(drifts[idx], C, region_lmi, margin, "feasibility", solver,
                               solver_opts, None)

    def verify_one(sol, idx):
        return verify(sol, idx)

    raise DesignError(_diagnose(solve_one, verify_one, names, A, region_user, plane_note,
                                msgs[-1] if msgs else "no solution"))


def _solve_dispatch(drifts, C, region_lmi, margin, obj, solver, solver_opts, h2):
    """cvxpy + ``solver`` up to ``STRUCTURED_MIN_STATES - 1`` states (the
    shipped examples' exact path); from ``STRUCTURED_MIN_STATES`` states on
    the structured primal-dual solver for every objective (cvxpy's dense KKT
    blocks take minutes there), falling back to cvxpy up to 16 states if it
    finds no point."""
    n = drifts.shape[1]
    if n >= STRUCTURED_MIN_STATES and C.shape[0] == 1 and (obj != "h2" or h2 is not None):
        sol = solve_region_structured(drifts, C, region_lmi, margin, obj,
                                      time_limit=STRUCTURED_TIME_LIMIT, h2=h2)
        if sol.ok or n > 16:   # cvxpy would take minutes and gigabytes there
            return sol
    return solve_region_lmi(drifts, C, region_lmi, margin, obj, solver, solver_opts, h2=h2)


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


def _comparison(sampled: SampledModel, region: Region, margin, objective, solver,
                solver_opts) -> ContinuousDesign | None:
    """The continuous design next to a discrete one (``Design.continuous``):
    None if it fails (the shipped design does not depend on it)."""
    try:
        return _continuous(sampled, region, margin, objective, solver, solver_opts, [])[0]
    except DesignError:
        return None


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


def _accuracy_one_thread(*args):
    """``accuracy`` as ``design()`` ran it (single-threaded BLAS)."""
    with _one_blas_thread():
        return accuracy(*args)


_BLAS = []


def _one_blas_thread():
    """A context with single-threaded BLAS (threadpoolctl; the controller is
    built once per process: ~ms). The design's matrices are tiny (4 x 4 to
    80 x 80): on this shared 2-core machine threaded OpenBLAS made one 8 x 8
    ``solve_triangular`` take 8 ms instead of 0.05 ms (the fuser's five
    ``solve_discrete_are`` in ``accuracy``: 80 ms instead of 7 ms CPU).
    Single-threaded kernels give the same bits for these sizes."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController

        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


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
    the continuous design (with ``method="discrete"`` a comparison solved
    on first access, None if it fails; with "h2" it uses "min_gain").
    ``accuracy`` is filled when the noise levels are given.

    Raises
    ------
    DesignError (one line): bad arguments, an unobservable mode, an
    infeasible region (naming the modes) or a solution that fails
    verification."""
    with _one_blas_thread():
        return _design(sampled, region, method, objective, margin, solver, solver_opts,
                       process_noise, sensor_noise, h2_aggregate)


def _design(sampled, region, method, objective, margin, solver, solver_opts, process_noise,
            sensor_noise, h2_aggregate) -> Design:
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
    if solver != "CLARABEL":    # CLARABEL is a dependency, called on its own API
        import cvxpy as cp

        if solver not in cp.installed_solvers():
            raise DesignError(f"design.solver {solver!r} is not installed; have "
                              f"{sorted(cp.installed_solvers())}")
    mdl = sampled.model
    Ts, C, M = mdl.Ts, mdl.C, mdl.n_modes
    names = list(mdl.mode_names)

    obs_warns = _check_observable(sampled, region)
    warns = list(region_warnings(region)) + _timescale_warnings(sampled, region) + obs_warns
    z_region = z_image(region, Ts)

    cont, cwall = None, 0.0
    cont_objective = "min_gain" if objective == "h2" else objective
    if method == "continuous":
        cont, _, cwall = _continuous(sampled, region, margin, cont_objective, solver, solver_opts,
                                     warns)
        comparison = cont
    elif mdl.n_states >= STRUCTURED_MIN_STATES:
        comparison = None
    else:   # comparison only: solved if something asks (Design.continuous)
        comparison = partial(_comparison, sampled, region, margin, cont_objective, solver,
                             solver_opts)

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
        if sol.solver == "structured" and NOT_OPTIMAL in status:
            worse = "not accuracy-optimal" if objective == "h2" else "not the smallest"
            warns.append(f"structured solver: {status}: the gains are verified but {worse}")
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
    if noise is not None:   # solved if something asks (Design.accuracy)
        acc = partial(_accuracy_one_thread, sampled, L, noise[0], noise[1],
                      bound if method == "discrete" else None, h2_aggregate)
    return Design(method=method, region=region, z_region=z_region, P=P, L=L, F=F,
                  rho=float(ver.rho), eig=ver.eig, checks=ver.checks, comparison=comparison,
                  warnings=tuple(warns),
                  solver={"name": sol.solver if method == "discrete" else solver,
                          "status": status, "solve_time_s": float(wall),
                          "objective": objective,
                          "continuous_solve_time_s": float(cwall)},
                  accuracy_source=acc)


# ----------------------------------------------------- structured solver

#: scale the state coordinates before the structured solve
SCALE_STATES = True
#: from this many states on, "h2" is solved in the scaled coordinates with
#: the common-P bound (``R_k = 0`` in the slack formulation: ``F_k' P F_k -
#: P <= -Ts Q``, cost ``trace(W P)/Ts + z_k``): the slack matrices ``R_k``
#: are M n(n+1)/2 more unknowns (n = 40, M = 8: 6,560; a Schur matrix of
#: ~7,700 and ~8 s per iteration), and the unscaled phase I fails there
#: (the chain's common P has a condition number ~1e15)
H2_COMMON_P_STATES = 30
#: iteration cap of the common-P h2 phase: its bound is dominated by the
#: P the region needs on the weakly observable states (rc chain n = 40, M = 8:
#: ~9e14 per mode against an achieved cost of ~1.5e10), so it drifts for
#: 80+ iterations while the achieved cost settles early (summed over the 8
#: modes: feasibility gains 2.4e12; after 5 / 15 / 30 / 82 iterations 1.9e12
#: / 6.7e11 / 1.9e11 / 1.2e11; 26 s CPU at 30 against 43 s at 82)
MAX_ITER_H2_COMMON = 30
#: smallest state scale (relative to the largest) as a multiple of the
#: rounding floor ``sqrt(n eps)`` of the Gramian (see ``_obs_scaling``):
#: 10, i.e. Gramian diagonals below 100 n eps max(W) (two digits above the
#: solver's error) are not trusted
SCALE_CLIP_ULPS = 10.0


def _obs_scaling(drifts: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(n,) diagonal scaling ``s_i = sqrt(W_ii)`` of the observability
    Gramian ``D' W + W D = -C'C`` of the mean drift, relative to the
    largest and clipped below at ``sqrt(n eps)`` (times
    ``SCALE_CLIP_ULPS``); ones if the mean drift is not Hurwitz.

    The clip comes from the rounding floor of the Gramian itself: a
    backward-stable Lyapunov solve errs by about ``n eps |W|`` in every
    entry, so a diagonal entry near that is noise and its square root says
    nothing about the state's observability; entries below ``100 n eps
    |W|`` (two digits of safety) are clipped, ``s >= 10 sqrt(n eps)``
    (n = 40: 9.4e-7; it replaces a constant 1e-7 tuned on one chain).
    Measured on rc chains n = 40 / M = 8 with the primal-dual phase I: seed 0
    (raw minimum 5.8e-8) fails with no clip, 1e-8 and ``sqrt(n eps)`` =
    9.4e-8, verifies at 1e-7 (83 steps), 9.4e-7 (53 steps) and 1e-6; seeds
    1-3 (raw minima 2.3e-7 to 9.2e-7) verify with the clip; chains of up to
    30 states have raw minima >= 6e-6 (clip inactive)."""
    n = drifts.shape[1]
    D = drifts.mean(axis=0)
    if np.max(np.linalg.eigvals(D).real) >= 0:
        return np.ones(n)
    try:
        W = sla.solve_continuous_lyapunov(D.T, -C.T @ C)
    except (np.linalg.LinAlgError, ValueError):
        return np.ones(n)
    d = np.sqrt(np.clip(np.diag(W), 0.0, None))
    if not np.all(np.isfinite(d)) or d.max() <= 0:
        return np.ones(n)
    floor = SCALE_CLIP_ULPS * float(np.sqrt(n * np.finfo(float).eps))
    return np.clip(d / d.max(), floor, 1.0)


#: from this many states on, all three objectives use the structured solver
STRUCTURED_MIN_STATES = 9
#: CPU-time cap [s] of one structured solve phase (an optimisation keeps its
#: last strictly feasible iterate; the status names the gap reached)
STRUCTURED_TIME_LIMIT = 60.0
#: P <= KAPPA I bounds the structured solver's phase I (the LMIs are
#: homogeneous in (P, Y): only the ratio to the margin matters)
KAPPA = 1e6
#: initial barrier weight (x nu / objective) of phase I
TAU0_I = 1.0
#: min_gain: P <= KAPPA2 lambda_max(P_start) I (scaled coordinates) keeps
#: the primal-dual iterates off the flat large-P directions (n = 20, M = 8:
#: 1e1 active, mu 0.0024; 1e2 mu 0.00141; 1e3 / 1e4 / 1e6 the method ended
#: at 0.0038 / 0.005-0.036 / 0.0083; cvxpy + CLARABEL on the same scaled
#: problem 0.00207, the barrier path 0.00188 after 300 steps)
KAPPA2 = 1e2
#: phase I stops at t < -(margin + DEEP_REL |P|): slack for forming L = P^-1 Y
DEEP_REL = 1e-8
#: the optimisation phase also stops when its objective moved by less than
#: STALL_REL (relative) over 3 iterations with the dual residual small: the
#: true gap ``<S, Z> + |rd' x|`` has a rounding floor there (n = 20: the
#: last 15 of 85 iterations changed mu by < 0.1 %)
STALL_REL = 1e-3
#: fractions of the way from the end point of a structured optimisation
#: back to its start tried when the end point fails verification (rc chain
#: n = 40 seed 2 missed the region margin by rounding, -5e-7 against -5e-7,
#: and the feasibility gains were shipped)
RETREAT_STEPS = (1e-3, 1e-2, 1e-1)
#: status tag of a structured optimisation that ended early (design warns)
NOT_OPTIMAL = " [not optimal]"
#: iteration cap of the primal-dual optimisation phase (min_gain, h2)
MAX_ITER_II = 100
#: iteration cap of the primal-dual phase I (n = 20: 16 iterations, n = 40:
#: 53; the barrier path needed 49 / 159 Newton steps)
MAX_NEWTON_I = 300
#: the optimisation phase imposes the region LMIs with the relative margin
#: ``R <= -MARGIN_II margin P``: its end point lies near the boundary, and
#: verification asks for margin/2 after the normalisation P >= I
MARGIN_II = 2.0


def _region_terms(Lr: np.ndarray, Mr: np.ndarray, D: np.ndarray, C: np.ndarray, sign: float):
    """``sign * (kron(L, P) + kron(M, X) + kron(M', X'))``, ``X = P D - Y C``,
    in the structured form of ``sdp.Lmi``: P terms ``[(G, H)]`` and the
    low-rank factors ``(U, V)`` (n, N, d) of the coordinates of ``Y``."""
    d, n = Lr.shape[0], D.shape[0]
    N = d * n
    J = [np.zeros((N, n)) for _ in range(d)]
    for a in range(d):
        J[a][a * n:(a + 1) * n] = np.eye(n)
    terms = []
    for a in range(d):
        H1 = sum(Lr[a, b] * J[b] + Mr[a, b] * J[b] @ D.T for b in range(d))
        H2 = sum(Mr[b, a] * J[b] for b in range(d))
        terms.append((J[a], sign * H1))
        terms.append((J[a] @ D.T, sign * H2))
    U = np.zeros((n, N, d))
    V = np.zeros((n, N, d))
    Ct = C.reshape(-1)
    for a in range(d):
        Va = sum(-Mr[a, b] * J[b] @ Ct for b in range(d))      # (N,)
        for i in range(n):
            U[i, a * n + i, a] = 1.0
            V[i, :, a] = sign * Va
    return terms, (U, V)




def _region_lmis(pr, sdp, drifts, C, blocks, mg: np.ndarray, with_t: bool, rel: float = 0.0):
    """Region LMIs ``-R_kc(P, Y_k) - I (x) diag(mg) - rel I (x) P >= 0`` (plus
    ``t I`` in phase I) of every mode and primitive, added to ``pr``."""
    M = drifts.shape[0]
    for k in range(M):
        for Lr, Mr in blocks:
            n = mg.shape[0]
            N = Lr.shape[0] * n
            terms, UV = _region_terms(Lr, Mr, drifts[k], C, -1.0)
            if rel:
                # -rel I (x) P, folded into the terms (J_a, .) that carry P
                # itself (fewer Kronecker pairs in the Hessian)
                terms = list(terms)
                for a in range(Lr.shape[0]):
                    G, H = terms[2 * a]
                    terms[2 * a] = (G, H - rel * G)
            vec = {f"Y{k}": UV}
            if with_t:
                vec["t"] = (np.eye(N)[None] / np.sqrt(2.0), np.eye(N)[None] / np.sqrt(2.0))
            C0 = -np.kron(np.eye(Lr.shape[0]), mg if mg.ndim == 2 else np.diag(mg))
            pr.add(sdp.Lmi(N, C0, sym={"P": terms}, vec=vec, name=f"region{k}"))


def _gain_lmi(sdp, n: int, k: int):
    """``[[mu, Y_k'], [Y_k, P]] >= 0`` (``L_k' P L_k <= mu``)."""
    Np = n + 1
    J1 = np.zeros((Np, n)); J1[1:] = np.eye(n)
    e0 = np.zeros(Np); e0[0] = 1.0
    U = np.zeros((n, Np, 1)); V = np.zeros((n, Np, 1))
    U[:, 0, 0] = 1.0
    V[np.arange(n), 1 + np.arange(n), 0] = 1.0
    return sdp.Lmi(Np, np.zeros((Np, Np)), sym={"P": [(J1, J1)]},
                   vec={f"Y{k}": (U, V), "mu": (e0[None, :, None] / np.sqrt(2.0),
                                                e0[None, :, None] / np.sqrt(2.0))},
                   name=f"gain{k}")


def _h2_lmis(sdp, D: np.ndarray, C: np.ndarray, Ts: float, V: float, Q: np.ndarray, k: int,
             slack: bool = True):
    """The two H2 LMIs of mode ``k`` (module docstring; ``_h2_constraints``
    is the same for cvxpy) in the structured form, with the error weight
    ``Q`` (n, n) (``I`` in the original coordinates):
    ``[[-(Q + X + X'), (X + R_k)'], [X + R_k, P/Ts - R_k]] >= 0``, ``X = P D - Y_k C``,
    and ``[[z_k, sqrt(V) Y_k'], [sqrt(V) Y_k, P/Ts - R_k]] >= 0``. ``slack``
    False: ``R_k = 0`` (no group ``R{k}``; the common-P bound, its first
    LMI is ``F_k' P F_k - P <= -Ts Q`` by a Schur complement)."""
    n = D.shape[0]
    I = np.eye(n)
    J1 = np.vstack([I, np.zeros((n, n))])
    J2 = np.vstack([np.zeros((n, n)), I])
    C0 = np.zeros((2 * n, 2 * n))
    C0[:n, :n] = -Q
    # X = P D: [[-(PD + D'P), D'P], [PD, P/Ts]]
    tP = [(J1, -J1 @ D.T), (J1 @ D.T, -J1), (J1 @ D.T, J2), (J2, J1 @ D.T), (J2, J2 / Ts)]
    tR = [(J1, J2), (J2, J1), (J2, -J2)]
    # X = -Y C, coordinate i: (a - b) c' + c (a - b)', a = J1 e_i, b = J2 e_i, c = J1 C'
    cv = J1 @ C.reshape(-1)
    U = (J1 - J2).T[:, :, None]                                   # (n, 2n, 1)
    Vv = np.broadcast_to(cv[None, :, None], (n, 2 * n, 1)).copy()
    h1 = sdp.Lmi(2 * n, C0, sym={"P": tP, f"R{k}": tR} if slack else {"P": tP},
                 vec={f"Y{k}": (U, Vv)}, name=f"h2a{k}")
    Np = n + 1
    J = np.zeros((Np, n)); J[1:] = I
    e0 = np.zeros(Np); e0[0] = 1.0
    U2 = np.zeros((n, Np, 1)); V2 = np.zeros((n, Np, 1))
    U2[:, 0, 0] = np.sqrt(V)
    V2[np.arange(n), 1 + np.arange(n), 0] = 1.0
    h2 = sdp.Lmi(Np, np.zeros((Np, Np)),
                 sym={"P": [(J, J / Ts)], f"R{k}": [(J, -J)]} if slack else {"P": [(J, J / Ts)]},
                 vec={f"Y{k}": (U2, V2), f"z{k}": (e0[None, :, None] / np.sqrt(2.0),
                                                  e0[None, :, None] / np.sqrt(2.0))},
                 name=f"h2b{k}")
    return h1, h2


def _svec(X: np.ndarray) -> np.ndarray:
    ia, ib = np.triu_indices(X.shape[0])
    return X[ia, ib]


def _trace_form(W: np.ndarray) -> np.ndarray:
    """(q,) ``w`` with ``trace(W X) = w . svec(X)`` (basis E_aa, E_ab + E_ba)."""
    ia, ib = np.triu_indices(W.shape[0])
    return np.where(ia == ib, 1.0, 2.0) * W[ia, ib]


def solve_region_structured(drifts: np.ndarray, C: np.ndarray, region: Region,
                            margin: float = 1e-6, objective: str = "min_gain",
                            time_limit: float = 600.0, h2: dict | None = None) -> LmiSolution:
    """The problem of ``solve_region_lmi`` (all three objectives) with the
    structured primal-dual solver of ``pydesign.core.sdp``.

    Coordinates: for feasibility and min_gain the states are scaled by
    ``_obs_scaling`` (``x~ = S x``; congruent LMIs, only the normalisation
    ``P >= I`` is taken there); h2 is solved unscaled (its optimum ``P`` is
    ``>= I/2`` in the original coordinates). Phase I: minimise ``t`` with
    ``R_kc(P, Y_k) <= (t - margin) I``, ``I <= P <= KAPPA I``, stopped once
    ``t < -(margin + DEEP_REL |P|)``. "feasibility" ends there. (Asking
    phase I for the relative slack ``2 MARGIN_II margin |P|`` instead cost
    75 instead of 53 iterations at n = 40 and a worse min_gain start.)

    The optimisation phase ("min_gain": ``mu`` with ``[[mu, Y_k'], [Y_k,
    P]] >= 0`` and ``P <= KAPPA2 lambda_max(P_start) I``; "h2": the H2 bound
    of ``solve_region_lmi``) starts from the phase-I point, scaled up to
    meet ``P >= I`` and the margins, after the congruence by the Cholesky
    factor of that start (``P_start -> I``; the constraints are carried
    over exactly). Its region LMIs carry ``MARGIN_II margin`` both as an
    absolute margin and as the relative one ``R <= -eps P`` (congruence
    invariant: after the normalisation ``P >= I`` in the original
    coordinates it still gives ``R <= -eps I``, which the primal-dual end
    point near the boundary needs; ``eps`` smaller if the phase-I point has
    less relative slack). HKM with Mehrotra's corrector; it stops at a
    relative true gap of ``BACKOFF/2`` (min_gain) or ``BACKOFF_H2/2`` (h2),
    or when the objective stalls (the dual residual's rounding floor). The
    last iterate is strictly feasible whatever the status. Unverified, like
    ``solve_region_lmi``; ``bound`` (h2) is the per-mode H2 bound in the
    units of ``h2["W"]``."""
    from . import sdp

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    M, n, _ = drifts.shape
    if C.shape[0] != 1:
        raise DesignError("the structured solver handles one sensor")
    # symmetric diagonal scaling x~ = S x (the region LMIs are congruent, only
    # the normalisation I <= P <= KAPPA I changes): S from the observability
    # Gramian of the mean drift, so weakly observable directions do not need
    # a huge spread of P
    # h2 is solved unscaled: its optimum P is >= I/2 in the original
    # coordinates (the H2 LMIs imply it), i.e. graded like S^-2 in the
    # scaled ones, and the phase-I point scaled up to that was 1e5 x the
    # optimal bound away (n = 20: stuck at 7e7, the optimum is 908)
    scaled = objective != "h2" or n >= H2_COMMON_P_STATES
    Sd = _obs_scaling(drifts, C) if SCALE_STATES and scaled else np.ones(n)
    drifts = drifts * Sd[None, :, None] / Sd[None, None, :]
    C = C / Sd[None, :]
    blocks = region.blocks()
    q = n * (n + 1) // 2
    I = np.eye(n)

    pr = sdp.Problem()
    pr.sym_group("P", n)
    for k in range(M):
        pr.vec_group(f"Y{k}", n)
    pr.vec_group("t", 1)
    pr.add(sdp.Lmi(n, -I, sym={"P": [(I, I)]}, name="P>=I"))
    # bounds the homogeneous problem: without it the barrier has recession
    # directions (P growing where the open loop already meets the region)
    pr.add(sdp.Lmi(n, KAPPA * I, sym={"P": [(I, -I)]}, name="P<=kI"))
    _region_lmis(pr, sdp, drifts, C, blocks, np.full(n, margin), True)
    x0 = np.zeros(pr.nx)
    x0[:q] = _svec(np.sqrt(KAPPA) * I)
    it_ = pr.nx - 1
    worst = 0.0
    for lmi in pr.lmis[2:]:   # the region LMIs
        S = pr.evaluate(lmi, x0)
        worst = max(worst, -float(np.linalg.eigvalsh(S)[0]))
    x0[it_] = worst + 1.0
    c = np.zeros(pr.nx); c[it_] = 1.0

    def deep(x):
        return x[it_] < -(margin + DEEP_REL * np.linalg.norm(pr.smat("P", x), 2))

    # primal-dual phase I (it stops on the primal slack alone)
    r1 = pr.solve_pd(c, x0, tau0=TAU0_I / max(1e-12, abs(x0[it_])), stop=deep,
                     max_iter=MAX_NEWTON_I, time_limit=time_limit)
    status = f"phase I (primal-dual) {r1.status} after {r1.iters} steps"
    x = r1.x
    if x is None or not x[it_] < -margin:
        tval = float("nan") if x is None else float(x[it_])
        return LmiSolution(None, None, f"{status}, t = {tval:.3g}",
                           time.perf_counter() - t0, r1.time_s, "structured")
    stime = r1.time_s
    start = None
    Pv = pr.smat("P", x)
    Ys = np.array([x[q + k * n:q + (k + 1) * n] for k in range(M)])      # (M, n)
    bound = None
    if objective in ("min_gain", "h2"):
        left = max(5.0, time_limit - (time.process_time() - cpu0))
        out = _structured_optimise(sdp, objective, drifts, C, blocks, margin, Sd, Pv, Ys,
                                   float(x[it_]), h2, left)
        if out is not None:
            Pv, Ys, r2, bound, P0, Y0 = out
            start = (P0, Y0)
            stime += r2.time_s
            what = "mu" if objective == "min_gain" else "H2 bound"
            status += (f"; {objective} (primal-dual) {r2.status} after {r2.iters} steps (gap "
                       f"{r2.gap:.2g}, {what} {r2.value:.4g})")
            if r2.status not in ("converged", "objective stalled"):
                status += NOT_OPTIMAL
        else:
            status += f"; {objective}: no strictly feasible start (phase-I point kept)" + \
                NOT_OPTIMAL

    def solution(Pv, Ys, status, retreats=(), bound=bound):
        try:
            L = np.array([np.linalg.solve(Pv, Y.reshape(n, 1)) for Y in Ys]) / Sd[None, :, None]
            Pv = Pv * Sd[:, None] * Sd[None, :]
        except np.linalg.LinAlgError:
            return LmiSolution(None, None, status + " (singular P)", time.perf_counter() - t0,
                               stime, "structured")
        Pn = _normalize_P(Pv)
        if Pn is None or not np.all(np.isfinite(L)):
            return LmiSolution(None, None, status + " (P not positive)",
                               time.perf_counter() - t0, stime, "structured")
        return LmiSolution(Pn, L, status, time.perf_counter() - t0, stime, "structured", bound,
                           retreats)

    retreats = []
    if start is not None:
        # every constraint of the optimisation phase is linear in (P, Y, mu):
        # (1 - th) end + th start is strictly feasible with at least th times
        # the start's slack (the objective grows by at most th (start - end))
        for th in RETREAT_STEPS:
            Pt, Yt = (1 - th) * Pv + th * start[0], (1 - th) * Ys + th * start[1]
            st = status + f" (end point missed a margin; {th:g} of the way back to its start)"
            if NOT_OPTIMAL not in st:
                st += NOT_OPTIMAL
            alt = solution(Pt, Yt, st, bound=None)     # no H2 bound for the mix
            if alt.ok:
                retreats.append(alt)
    return solution(Pv, Ys, status, tuple(retreats))


def _structured_optimise(sdp, objective, drifts, C, blocks, margin, Sd, P1, Y1, t1, h2,
                         time_limit):
    """The optimisation phase of ``solve_region_structured`` from the phase-I
    point ``(P1, Y1)`` (scaled coordinates, region LMIs at ``t1 - margin``).
    Returns ``(P, Y (M, n), Result, bound, P_start, Y_start)`` in the
    scaled coordinates (``bound`` (M,) the per-mode H2 bounds for "h2",
    else None; the start point of the phase, strictly feasible with slack),
    or None without a strictly feasible start."""
    M, n, _ = drifts.shape
    q = n * (n + 1) // 2
    I = np.eye(n)
    # the region LMIs carry the relative margin R <= -MARGIN_II margin P
    # (congruence-invariant: after the normalisation P >= I in any
    # coordinates it gives R <= -MARGIN_II margin I); the phase-I point has it
    if objective == "min_gain":
        lo = np.ones(n)             # P >= I in the scaled coordinates (as phase I)
        alpha = 2.0 / float(np.linalg.eigvalsh(P1)[0])
    else:
        # P >= I in the original coordinates (the problem of solve_region_lmi,
        # whose optimum this matches): P~ >= S^-2; a strictly feasible start
        # with R_k = 0 (P_k = P) needs (1 - rho_k^2) P / Ts > Q: P large enough
        lo = 1.0 / Sd ** 2
        need = float(sla.eigh(np.diag(lo), P1, eigvals_only=True)[-1])
        Ts = float(h2["Ts"])
        rho2 = 0.0
        for k in range(M):
            F = I + Ts * (drifts[k] - np.linalg.solve(P1, Y1[k])[:, None] * C)
            rho2 = max(rho2, float(sla.eigh(_sym(F.T @ P1 @ F), P1, eigvals_only=True)[-1]))
        if not rho2 < 1.0:
            return None
        alpha = max(2.0 * need, need * 4.0 * Ts / (1.0 - rho2))
    # relative slack of the phase-I point: R <= (t1 - margin) I <= -r1 P1
    r1 = (margin - t1) / float(np.linalg.eigvalsh(P1)[-1])
    eps = min(MARGIN_II * margin, 0.5 * r1)
    # ... and the absolute margin MARGIN_II margin diag(lo) needs
    alpha = max(alpha, 4.0 * MARGIN_II * margin * float(np.max(lo)) / (margin - t1))
    P2, Y2 = alpha * P1, alpha * Y1
    # second congruence z = E x~ (E = chol(P_start)'): the start P is I
    E = np.linalg.cholesky(P2).T
    Ei = np.linalg.inv(E)
    P2 = _sym(Ei.T @ P2 @ Ei)
    Y2 = Y2 @ Ei                      # rows: Y_z = E^-T Y
    dr = np.array([E @ D @ Ei for D in drifts])
    Cz = C @ Ei
    lo_z = _sym(Ei.T @ np.diag(lo) @ Ei)
    pr = sdp.Problem()
    pr.sym_group("P", n)
    for k in range(M):
        pr.vec_group(f"Y{k}", n)
    pr.add(sdp.Lmi(n, -lo_z, sym={"P": [(I, I)]}, name="P>=I"))
    # margins: relative eps P (what the start allows, up to MARGIN_II margin)
    # and absolute MARGIN_II margin diag(lo) (P >= diag(lo) is the normalisation)
    _region_lmis(pr, sdp, dr, Cz, blocks, MARGIN_II * margin * lo_z, False, rel=eps)
    x = np.concatenate([_svec(P2), Y2.ravel()])
    if objective == "min_gain":
        kap2 = KAPPA2 * float(np.linalg.eigvalsh(E.T @ P2 @ E)[-1])
        pr.add(sdp.Lmi(n, kap2 * _sym(Ei.T @ Ei), sym={"P": [(I, -I)]}, name="P<=kI"))
        pr.vec_group("mu", 1)
        for k in range(M):
            pr.add(_gain_lmi(sdp, n, k))
        mu0 = max(float(Y2[k] @ np.linalg.solve(P2, Y2[k])) for k in range(M))
        x = np.concatenate([x, [1.5 * mu0 + 1e-9]])
        c = np.zeros(pr.nx); c[-1] = 1.0
        back = BACKOFF
    else:
        Ts, V = float(h2["Ts"]), float(h2["V"])
        T = E * Sd[None, :]                               # z = T x (original x)
        Wz = _sym(T @ np.asarray(h2["W"], float) @ T.T)
        Ti = np.linalg.inv(T)
        Q = _sym(Ti.T @ Ti)                               # e'e = z' Q z
        slack = n < H2_COMMON_P_STATES
        qR = q if slack else 0
        if slack:
            for k in range(M):
                pr.sym_group(f"R{k}", n)
        for k in range(M):
            pr.vec_group(f"z{k}", 1)
        for k in range(M):
            for lm in _h2_lmis(sdp, dr[k], Cz, Ts, V, Q, k, slack):
                pr.add(lm)
        zs = [2.0 * V * Ts * float(Y2[k] @ np.linalg.solve(P2, Y2[k])) + 1e-9 for k in range(M)]
        x = np.concatenate([x, np.zeros(M * qR), zs])
        wq = _trace_form(Wz)
        offR = q + M * n
        offz = offR + M * qR
        costs = []
        for k in range(M):
            a = np.zeros(pr.nx)
            a[:q] = wq / Ts
            a[offR + k * qR:offR + (k + 1) * qR] = wq[:qR]
            a[offz + k] = 1.0
            costs.append(a)
        if h2.get("aggregate", "sum") == "max":
            pr.vec_group("t", 1)
            for k, a in enumerate(costs):
                costs[k] = np.concatenate([a, [0.0]])
            x = np.concatenate([x, [1.5 * max(float(a @ np.append(x, 0.0)) for a in costs)
                                    + 1e-9]])
            _max_lmis(pr, sdp, costs, n, M)
            c = np.zeros(pr.nx); c[-1] = 1.0
        else:
            c = sum(costs)
        back = BACKOFF_H2
    # HKM direction with Mehrotra's corrector; the start dual is S^-1 / tau0
    capped = objective == "h2" and n >= H2_COMMON_P_STATES
    r = pr.solve_pd(c, x, tau0=pr.nu() / max(abs(float(c @ x)), 1e-300),
                    gap_tol=lambda v: 0.5 * back * abs(v),
                    max_iter=MAX_ITER_H2_COMMON if capped else MAX_ITER_II,
                    time_limit=time_limit, true_gap=True, corrector=True,
                    stall_rel=STALL_REL)
    if r.x is None:
        return None
    Pz = pr.smat("P", r.x)
    Yz = np.array([r.x[q + k * n:q + (k + 1) * n] for k in range(M)])
    bound = None
    if objective == "h2":
        bound = np.array([float(a @ r.x) for a in costs])
    # back to the scaled coordinates: P = E Pz E, Y = E Yz; and the start
    return _sym(E.T @ Pz @ E), Yz @ E, r, bound, _sym(E.T @ P2 @ E), Y2 @ E


def _max_lmis(pr, sdp, costs, n, M):
    """``t - cost_k(x) >= 0`` as 1 x 1 LMIs (objective h2, aggregate max)."""
    for k, a in enumerate(costs):
        sym, vec = {}, {}
        for name, (kind, size, off, cnt) in pr.groups.items():
            w = a[off:off + cnt]
            if not np.any(w):
                continue
            if kind == "sym":
                # -trace(Wx X) as sum_l g_l' X h_l, Wx from the svec weights
                ia, ib = np.triu_indices(size)
                Wx = np.zeros((size, size))
                Wx[ia, ib] = np.where(ia == ib, w, w / 2.0)
                Wx = Wx + np.triu(Wx, 1).T
                ev, U = np.linalg.eigh(Wx)
                sym[name] = [(np.sqrt(abs(e)) * U[:, [l]].T,
                              -np.sign(e) * np.sqrt(abs(e)) * U[:, [l]].T)
                             for l, e in enumerate(ev) if e != 0]
            else:
                vec[name] = (np.ones((size, 1, 1)) / np.sqrt(2.0),
                             -(w / np.sqrt(2.0)).reshape(size, 1, 1))
        vec["t"] = (np.ones((1, 1, 1)) / np.sqrt(2.0), np.ones((1, 1, 1)) / np.sqrt(2.0))
        pr.add(sdp.Lmi(1, np.zeros((1, 1)), sym=sym, vec=vec, name=f"max{k}"))
