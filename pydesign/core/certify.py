"""Stage 6 -- certify: exact re-verification of the quantized observer.

The quantized matrices ``F_hat_k`` are dyadic rationals (``quantize.py``),
so the Lyapunov certificate of the firmware observer can be checked with no
rounding at all: ``P_hat`` is the design's ``P`` rounded to a dyadic
rational, and ``rho2 P_hat - F_hat_k' P_hat F_hat_k`` is shown positive
definite by an LDL' factorization in :class:`fractions.Fraction` (all
pivots > 0; Sylvester's criterion). Solver status is never used.

The same ``P_hat`` and ``rho_hat`` then bound the fixed-vs-float error:
with ``e = x_fixed - x_float``, ``e+ = F_hat e + d`` where ``d`` collects
the coefficient error times the (bounded) float state and inputs and the
rounding of each narrowing (half an LSB), so
``||e||_P <= max(||e0||_P, max||d||_P / (1 - rho_hat))``.
"""
from __future__ import annotations

from dataclasses import dataclass

from fractions import Fraction

import numpy as np

from . import memo
from .quantize import fixed_float_error


@dataclass(frozen=True)
class ModeCertificate:
    """Exact check of one mode: ``rho_hat^2 P_hat - F_hat' P_hat F_hat > 0``.

    mode : str.  passed : bool (checked with Fractions, LDL' pivots).
    min_pivot : float, smallest LDL' pivot of ``P_hat - F_hat' P_hat F_hat``
        (exact value rounded for display).
    rho_hat : float, the smallest verified contraction for this mode.
    """

    mode: str
    passed: bool
    min_pivot: float
    rho_hat: float


@dataclass(frozen=True)
class Certificate:
    """Certificate of the quantized switched observer.

    certified : bool, every mode passed and ``rho_hat < 1``.
    rho_hat : float, an exactly verified contraction factor of
        ``sqrt(x' P_hat x)`` per step under arbitrary switching (its exact
        square is the Fraction ``rho2_exact``; inf if none was found).
    P_hat : (n, n) float, the dyadic rational Lyapunov matrix (exact).
    modes : tuple of ModeCertificate.
    error_bound : (n,) float [degC], guaranteed bound on
        ``|x_fixed - x_float|`` per state for the declared input ranges.
    estimate_error_bound : float [degC], the same for the estimate
        (includes the final requantization to Q(f_T)).
    fits_format : bool, ``state_bound + error_bound`` fits every state
        format, so no state can saturate for in-range inputs.
    reasons : tuple of str, why the certificate failed (empty if certified).
    mode_error : (M,) float [degC], per mode the exact worst case of
        ``|estimate_fixed - estimate_float|`` when that mode is held
        (``errbound.mode_l1``; inf when not computed).
    estimate_error_method : str, which bound gave ``estimate_error_bound``:
        "l1" (one mode, exact), "ellipsoid" (error-system invariant
        ellipsoid, any switching) or "pnorm" (the common-P formula).
    adversarial_error : float [degC], the largest
        ``|estimate_fixed - estimate_float|`` an adversarial search reached
        through the bit-exact integer model (a lower bound on the true
        worst case; nan when not run).
    """

    certified: bool
    rho_hat: float
    rho2_exact: object
    P_hat: np.ndarray
    modes: tuple
    error_bound: np.ndarray
    estimate_error_bound: float
    fits_format: bool
    reasons: tuple = ()
    mode_error: tuple = ()
    estimate_error_method: str = "pnorm"
    adversarial_error: float = float("nan")


def dyadic(A: np.ndarray, bits: int = 48) -> list[list[Fraction]]:
    """Round a matrix to dyadic rationals with ``bits`` bits relative to
    its largest entry (exact Fractions)."""
    scale = max(float(np.max(np.abs(A))), 1e-300)
    e = bits - int(np.ceil(np.log2(scale)))
    return [[Fraction(int(round(float(x) * 2.0 ** e))) / (Fraction(2) ** e) for x in row] for row in A]


def _frac(A: np.ndarray) -> list[list[Fraction]]:
    """Exact Fractions of a float matrix (float64 values are dyadic)."""
    return [[Fraction(float(x)) for x in row] for row in A]


def ldl_pivots(S: list[list[Fraction]]) -> list[Fraction]:
    """Pivots of the LDL' factorization of a symmetric rational matrix
    (exact). S > 0 iff all pivots are > 0; stops at the first pivot <= 0."""
    n = len(S)
    A = [row[:] for row in S]
    piv = []
    for k in range(n):
        p = A[k][k]
        piv.append(p)
        if p <= 0:
            return piv
        for i in range(k + 1, n):
            f = A[i][k] / p
            if f:
                for j in range(k + 1, i + 1):
                    A[i][j] -= f * A[k][j]
                    A[j][i] = A[i][j]
    return piv


def is_posdef(S: list[list[Fraction]]) -> tuple[bool, Fraction]:
    """Exact positive-definiteness test; returns (passed, smallest pivot)."""
    piv = ldl_pivots(S)
    return all(p > 0 for p in piv) and len(piv) == len(S), min(piv)


def certify_rho(P_hat, F_hats, rho_guess: float) -> tuple[Fraction | None, list]:
    """Smallest verified ``rho2`` (exact) near ``rho_guess**2``: tries
    ``rho2 = rho_guess^2 + t (1 - rho_guess^2)`` for growing ``t`` up to 1
    (``rho2 = 1`` is plain stability). Returns (rho2 or None, per-mode
    (passed, pivot at rho2, or at 1 when none passed)).

    Exact throughout, in integers: with ``P_hat = Pi / dP``, ``F = Fi / dF``
    and ``rho2 = p / q``, ``q dF^2 dP (rho2 P_hat - F' P_hat F) = p dF^2 Pi
    - q Fi' Pi Fi`` is an integer matrix, and its fraction-free (Bareiss)
    elimination gives the same LDL' pivots as :func:`ldl_pivots` on the
    Fractions (``det_k / det_(k-1)``, divided by the positive scale), without
    a gcd per operation (40 states: seconds instead of a minute)."""
    Pi, dP = _as_int(P_hat)
    FtPF = []
    for F in F_hats:
        Fi, dF = _as_int(F)
        FtPF.append((Fi.T.dot(Pi).dot(Fi), dF * dF))
    base = Fraction(min(rho_guess, 1.0) ** 2).limit_denominator(1 << 60)

    def check(rho2: Fraction, early: bool):
        p, q = rho2.numerator, rho2.denominator
        res = []
        for X, dF2 in FtPF:
            res.append(_int_posdef(p * dF2 * Pi - q * X, q * dF2 * dP))
            if early and not res[-1][0]:
                break              # this rho2 fails: the other modes' pivots are not reported
        return res

    for t in (Fraction(1, 10 ** 6), Fraction(1, 10 ** 4), Fraction(1, 100), Fraction(1, 10), Fraction(1, 2), Fraction(1)):
        rho2 = min(Fraction(1), base + t * (1 - base))
        if rho2 >= 1:
            continue
        res = check(rho2, early=True)
        if len(res) == len(FtPF) and all(r[0] for r in res):
            return rho2, res
    return None, check(Fraction(1), early=False)


def _as_int(A) -> tuple[np.ndarray, int]:
    """A matrix of Fractions as ``(N, D)``: an integer object array ``N``
    and the common denominator ``D > 0`` with ``A = N / D`` exactly."""
    import math

    D = math.lcm(*(x.denominator for row in A for x in row))
    return np.array([[x.numerator * (D // x.denominator) for x in row] for row in A], dtype=object), D


def _int_posdef(S: np.ndarray, scale: int) -> tuple[bool, Fraction]:
    """:func:`is_posdef` of the symmetric rational matrix ``S / scale``
    (``S`` an integer object array, ``scale > 0``) by Bareiss' fraction-free
    elimination: the k-th diagonal entry is the leading principal minor
    ``det_k`` (exact integer divisions), the LDL' pivot ``det_k /
    det_(k-1) / scale``; stops at the first pivot <= 0, as
    :func:`ldl_pivots` does."""
    A = S.copy()
    n = len(A)
    prev, piv = 1, []
    for k in range(n):
        p = A[k, k]
        piv.append(Fraction(p, prev * scale))
        if p <= 0:
            break
        if k + 1 < n:
            A[k + 1:, k + 1:] = (A[k + 1:, k + 1:] * p - np.outer(A[k + 1:, k], A[k, k + 1:])) // prev
        prev = p
    return all(x > 0 for x in piv) and len(piv) == n, min(piv)


def certify(q, P: np.ndarray, mode_names, box: tuple[np.ndarray, np.ndarray],
            adversarial: bool = True) -> Certificate:
    """Exact certificate and fixed-vs-float error bound of the quantized
    observer ``q`` (``quantize.Quantized``), with the design's common
    Lyapunov matrix ``P`` (n, n) as candidate and the declared input box
    ``(lo, hi)`` (m + 2,) of ``w = [u, y, a]`` (the sensor range is its
    ``y`` column). The estimate's error bound is the tightest of the
    common-P formula, the per-mode exact l1 bound of the error system (one
    mode) and its verified invariant ellipsoid (any switching; ``errbound``).
    ``adversarial``: also run ``errbound.adversarial`` (a few seconds)."""
    n = q.n_states
    P_hat = dyadic(P / np.max(np.abs(P)))
    P_f = np.array([[float(x) for x in r] for r in P_hat])
    F_hats = [q.exact_F(k) for k in range(q.n_modes)]
    # Float guess of the contraction of the quantized matrices under P_hat.
    from scipy.linalg import eigh

    guess = max(float(np.sqrt(max(eigh(q.F_hat[k].T @ P_f @ q.F_hat[k], P_f, eigvals_only=True))))
                for k in range(q.n_modes))
    reasons = []
    ok_p, _ = is_posdef(P_hat)
    rho2, res = certify_rho(P_hat, F_hats, guess) if ok_p else (None, [(False, Fraction(0))] * q.n_modes)
    if not ok_p:
        reasons.append("P_hat is not positive definite")
    if rho2 is None:
        bad = [mode_names[k] for k, r in enumerate(res) if not r[0]]
        reasons.append(f"quantized observer not certified for modes {bad} "
                       "(coefficient word length too short for these poles)")
    modes = []
    for k in range(q.n_modes):
        mk = float(np.sqrt(max(eigh(q.F_hat[k].T @ P_f @ q.F_hat[k], P_f, eigvals_only=True))))
        modes.append(ModeCertificate(mode_names[k], bool(res[k][0]), float(res[k][1]), mk))
    if rho2 is None:
        rho_hat = float("inf")
        err = np.full(n, np.inf)
        est_err = float("inf")
        fits = False
    else:
        rho_hat = float(np.nextafter(np.sqrt(float(rho2)), np.inf))
        X = q.state_bound
        lsb = np.ldexp(1.0, -q.f_x.astype(int))
        # Small relative inflation covers float rounding in this evaluation.
        err = fixed_float_error(q.F_hat, q.G_hat, q.F, q.G, X, q.f_x, q.f_T, P_f, rho_hat, *box,
                                inflate=1 + 1e-9)
        i = q.estimate_index
        req = 0.5 * 2.0 ** -q.f_T if q.f_x[i] > q.f_T else 0.0      # final requantization
        est_err = float(err[i] + req)
        mode_err, method, adv = memo.cached(      # pure (and seconds): memoised per process
            "error_bounds", memo.key(q, box[0], box[1], rho_hat, adversarial),
            lambda: _error_system_bounds(q, box, rho_hat, adversarial))
        if len(mode_err) == 1 and np.isfinite(mode_err[0]):
            cand, how = float(mode_err[0]), "l1"
        else:
            cand, how = method
        if cand + req < est_err:
            est_err, method_name = cand + req, how
            err = err.copy()
            err[i] = min(err[i], cand)
        else:
            method_name = "pnorm"
        cap = (2.0 ** (q.state_width - 1) - 1) * lsb
        fits = bool(np.all(X + err <= cap))
        if not fits:
            bad = [i for i in range(n) if X[i] + err[i] > cap[i]]
            reasons.append(f"state bound + error bound exceeds the format of states {bad}")
    if rho2 is None:
        mode_err, method_name, adv = (), "pnorm", float("nan")
    certified = rho2 is not None and rho_hat < 1 and fits and ok_p
    return Certificate(certified=bool(certified), rho_hat=rho_hat, rho2_exact=rho2, P_hat=P_f,
                       modes=tuple(modes), error_bound=err, estimate_error_bound=est_err,
                       fits_format=fits, reasons=tuple(reasons), mode_error=tuple(mode_err),
                       estimate_error_method=method_name, adversarial_error=adv)


def _error_system_bounds(q, box, rho_hat: float, adversarial: bool):
    """Per-mode exact bounds (M,), the switched bound ``(value, "ellipsoid")``
    (inf if none verifies) and the adversarial figure for the estimate
    (``errbound``); the requantization of the estimate is not included."""
    from . import errbound

    lo, hi = box
    m = q.n_heaters
    es = errbound.error_system(q, lo, hi, float(lo[m]), float(hi[m]))
    n, i = q.n_states, q.estimate_index
    rows = np.hstack([np.zeros((n, n)), np.eye(n)])
    # every error row's per-mode bound only scales the switched ellipsoid's
    # coordinates; where that bound is not tried (too many start vertices:
    # 40-state chain, 8 x 40 rows over ~1e5 steps, ~45 s CPU) the estimate
    # row's alone
    full = errbound.switched_applies(es)
    pm = [errbound.mode_l1(es, k, rows if full else rows[i:i + 1]) for k in range(q.n_modes)]
    mode_err = [float(p[i if full else 0]) if p is not None else float("inf") for p in pm]
    sw = (float("inf"), "ellipsoid")
    if q.n_modes > 1 and full and all(p is not None for p in pm):
        scale = np.concatenate([q.state_bound, np.max(pm, axis=0)])
        b = errbound.switched_bound(es, rows[i:i + 1], scale, min(rho_hat, 1 - 1e-9))
        if b is not None:
            sw = (max(float(b[0]), max(mode_err)), "ellipsoid")
    adv = float("nan")
    if adversarial:
        try:
            memo = {}          # the second search repeats the first one's start exactly: evaluated once
            adv = errbound.adversarial(q, None, es, memo=memo).value
            # more search effort only where the bound is not yet within 4x
            # of what the search reached (issue 12's goal): mode sequences
            # from every constant mode and a random one (~3x the cost)
            if q.n_modes > 1 and np.isfinite(sw[0]) and sw[0] > 4 * adv:
                adv = max(adv, errbound.adversarial(q, None, es, starts=q.n_modes, memo=memo).value)
        except (ValueError, np.linalg.LinAlgError):
            pass
    return mode_err, sw, adv
