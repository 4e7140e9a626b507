"""The whole ``generate`` at scale (issue 14): the format search's batched
tables, the integer exact certificate, the decimated sensitivity proxy and a
thermal chain through the structured path, certified."""
from __future__ import annotations

import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from pydesign.core import certify, pipeline, quantize
from pydesign.core.fixedpoint import operand_max
from pydesign.errors import DesignError

ROOT = Path(__file__).resolve().parent.parent


def _tables_row_by_row(W, f_x, f_u, fT, ws, wc, scaling, uniform):
    """The tables as ``quantize._row`` defines them, one row at a time (the
    former ``_tables`` loop): the reference of the batched ``_rows``."""
    M, n, _ = W.shape
    fv = np.concatenate([f_x, f_u, [fT, fT]]).astype(np.int64)
    vmax = operand_max(n, len(f_u) + 2, ws)
    coef = np.zeros(W.shape, dtype=np.int64)
    shift = np.zeros((M, n), dtype=np.int64)
    acc = np.zeros((M, n), dtype=object)
    for k in range(M):
        rows = [quantize._row(W[k, i], int(f_x[i]), fv, vmax, wc) for i in range(n)]
        if scaling == "matrix":
            s = min(r[1] for r in rows)
            rows = [quantize._row(W[k, i], int(f_x[i]), fv, vmax, wc, s_max=s) for i in range(n)]
        for i, (c, s, a) in enumerate(rows):
            coef[k, i], shift[k, i], acc[k, i] = c, s, a
    if uniform:
        for i in range(n):
            s = int(shift[:, i].min())
            for k in range(M):
                if shift[k, i] != s:
                    coef[k, i], shift[k, i], acc[k, i] = quantize._row(W[k, i], int(f_x[i]), fv, vmax, wc,
                                                                       s_max=s)
    return coef, shift, acc


def test_batched_tables_equal_the_row_by_row_definition():
    """``quantize._tables`` (all rows at once) gives the very integers,
    shifts and exact accumulator bounds of ``_row`` row by row, and refuses
    what it refuses: random magnitudes over 12 decades, zeros, exact powers of
    two and rounding ties, every word length, both scalings."""
    rng = np.random.default_rng(1)
    compared = refused = 0
    for trial in range(150):
        M, n, m = int(rng.integers(1, 5)), int(rng.integers(1, 8)), int(rng.integers(1, 3))
        W = rng.normal(size=(M, n, n + m + 2)) * 10.0 ** rng.uniform(-8, 4, size=(M, n, n + m + 2))
        W[rng.random(W.shape) < 0.2] = 0.0
        if trial % 5 == 0:
            W[..., 0] = 2.0 ** rng.integers(-5, 5)
            W[..., 1] = 0.5 + 2.0 ** -40
        ws, wc = int(rng.choice([16, 24, 32])), int(rng.choice([4, 8, 16, 24, 32]))
        f_x = rng.integers(-3, ws - 1, size=n)
        f_u = rng.integers(0, 20, size=m)
        fT = int(rng.integers(4, 20))
        for scaling in ("row", "matrix"):
            for uniform in (True, False):
                try:
                    ref = _tables_row_by_row(W, f_x, f_u, fT, ws, wc, scaling, uniform)
                except DesignError:
                    with pytest.raises(DesignError):
                        quantize._tables(W, f_x, f_u, fT, ws, wc, scaling, False, uniform=uniform)
                    refused += 1
                    continue
                got = quantize._tables(W, f_x, f_u, fT, ws, wc, scaling, False, uniform=uniform)
                assert np.array_equal(got[1], ref[0]) and np.array_equal(got[2], ref[1])
                assert [int(a) for a in got[3].ravel()] == [int(a) for a in ref[2].ravel()]
                compared += 1
    assert compared >= 100 and refused >= 20


def _certify_rho_fractions(P_hat, F_hats, rho_guess):
    """The former Fraction-arithmetic ``certify.certify_rho`` (reference)."""
    def mul(A, B):
        return [[sum(A[i][t] * B[t][j] for t in range(len(B))) for j in range(len(B[0]))]
                for i in range(len(A))]

    FtPF = [mul(mul([list(r) for r in zip(*F)], P_hat), F) for F in F_hats]

    def gap(X, rho2):
        return [[rho2 * P_hat[i][j] - X[i][j] for j in range(len(P_hat))] for i in range(len(P_hat))]

    base = Fraction(min(rho_guess, 1.0) ** 2).limit_denominator(1 << 60)
    for t in (Fraction(1, 10 ** 6), Fraction(1, 10 ** 4), Fraction(1, 100), Fraction(1, 10),
              Fraction(1, 2), Fraction(1)):
        rho2 = min(Fraction(1), base + t * (1 - base))
        res = [certify.is_posdef(gap(X, rho2)) for X in FtPF]
        if all(r[0] for r in res) and rho2 < 1:
            return rho2, res
    return None, [certify.is_posdef(gap(X, Fraction(1))) for X in FtPF]


def test_integer_certificate_equals_the_fraction_ldl():
    """``certify.certify_rho`` in integers (Bareiss) returns exactly the
    contraction and the per-mode pivots of the LDL' in Fractions, for
    certified, uncertified and indefinite cases."""
    rng = np.random.default_rng(0)
    outcomes = set()
    for trial in range(30):
        n, M = int(rng.integers(1, 7)), int(rng.integers(1, 4))
        A = rng.normal(size=(n, n))
        P = A @ A.T + 0.1 * np.eye(n) - (0.6 * np.eye(n) if trial % 5 == 0 else 0.0)
        P_hat = certify.dyadic(P / np.abs(P).max())
        F_hats = [[[Fraction(float(np.ldexp(np.round(np.ldexp(x, 20)), -20))) for x in r]
                   for r in rng.normal(size=(n, n)) * rng.uniform(0.1, 0.6)] for _ in range(M)]
        guess = float(rng.uniform(0.3, 1.2))
        got = certify.certify_rho(P_hat, F_hats, guess)
        assert got == _certify_rho_fractions(P_hat, F_hats, guess), trial
        outcomes.add(got[0] is None)
    assert outcomes == {True, False}


def test_decimated_sensitivity_tracks_the_full_resolution_proxy(monkeypatch):
    """From ``STRUCTURED_ELLIPSOID_MIN_STATES`` states on the format search's
    first-order proxy is evaluated on every D-th step: on a 10-state
    switched system it stays within a factor 2 of the full-resolution sums
    (median within 5 %)."""
    rng = np.random.default_rng(3)
    n = 10
    F = []
    for _ in range(2):
        B = rng.standard_normal((n, n))
        F.append(np.eye(n) - 0.004 * (B @ B.T / n + 0.3 * np.eye(n)))
    F = np.array(F)
    G = np.stack([np.column_stack([0.01 * rng.random(n), 0.02 * rng.random(n), 0.01 * rng.random(n)])
                  for _ in range(2)])
    lo, hi = np.array([0.0, -20.0, 25.0]), np.array([750.0, 300.0, 25.0])
    assert n >= quantize.STRUCTURED_ELLIPSOID_MIN_STATES
    Sd, Rd = quantize.sensitivity(F, G, lo, hi, -20.0, 300.0, 0)
    monkeypatch.setattr(quantize, "STRUCTURED_ELLIPSOID_MIN_STATES", 10 ** 6)
    Sf, Rf = quantize.sensitivity(F, G, lo, hi, -20.0, 300.0, 0)
    big = Sf > 1e-9 * Sf.max()
    r = Sd[big] / Sf[big]
    assert 0.5 < r.min() and r.max() < 2.0 and abs(np.median(r) - 1) < 0.05, (r.min(), r.max(), np.median(r))
    assert np.all((Rd > 0.5 * Rf) & (Rd < 2 * Rf))


@pytest.mark.slow
def test_thermal_chain_sensed_at_one_end_generates_certified():
    """A 10-state (9 nodes + sensor), 2-mode chain heated and sensed at one
    end, with the bench's region (slow end 1.3x the slowest pole: the
    weakly observable far nodes' poles are moved), goes through the
    structured state bound, the batched format search and the integer
    certificate: CERTIFIED, and no random switching trajectory of the float
    observer leaves the proven state bound."""
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        from bench_scale import chain_toml
    finally:
        sys.path.remove(str(ROOT / "bench"))
    from pydesign.core import spec as _spec

    sp = _spec.parse(chain_toml(9, 2, slow=1.3))
    r = pipeline.run(sp, "x" * 64, "chain.toml")
    q = r.quantized
    assert q.n_states == 10 >= quantize.STRUCTURED_ELLIPSOID_MIN_STATES
    assert r.certificate.certified, r.certificate.reasons
    lo, hi = quantize.input_box(r.model)
    rng = np.random.default_rng(0)
    worst = np.zeros(q.n_states)
    for _ in range(4):
        x = np.full(q.n_states, rng.uniform(lo[1], hi[1]))
        for _ in range(3000):
            k = rng.integers(q.n_modes)
            x = q.F[k] @ x + q.G[k] @ np.where(rng.random(len(lo)) < 0.5, lo, hi)
            worst = np.maximum(worst, np.abs(x))
    assert np.all(worst <= q.state_bound)


def test_auto_state_bound_rule():
    """``state_bound = "auto"``: the polytope for switched observers up to
    ``POLYTOPE_AUTO_MAX_STATES`` states, ellipsoids above (cost), and the
    bound of a larger switched system is the ellipsoid one, memo and all."""
    from pydesign.core import memo, spec

    k = quantize.POLYTOPE_AUTO_MAX_STATES
    assert quantize.resolve_state_bound("auto", k, 5) == "polytope"
    assert quantize.resolve_state_bound("auto", k + 1, 5) == "ellipsoid"
    assert quantize.resolve_state_bound("auto", 2, 1) == "ellipsoid"        # one mode: exact l1 anyway
    assert quantize.resolve_state_bound("polytope", 40, 8) == "polytope"     # explicit stays explicit
    assert spec.FixedPoint(state_bound="auto").state_bound == "auto"
    rng = np.random.default_rng(2)
    n = k + 1
    F = np.array([np.eye(n) - 0.05 * np.diag(rng.uniform(0.5, 1.5, n)) for _ in range(2)])
    G = rng.uniform(0.0, 0.02, size=(2, n, 3))
    lo, hi = np.array([0.0, -20.0, 25.0]), np.array([500.0, 300.0, 25.0])

    class D:
        P, rho = np.eye(n), 0.98
    memo.clear()
    auto = quantize._state_bounds(F, G, lo, hi, -20.0, 300.0, D, "auto")
    memo.clear()
    assert np.array_equal(auto, quantize._state_bounds(F, G, lo, hi, -20.0, 300.0, D, "ellipsoid"))
