"""The verified invariant polytope of pydesign.core.polytope on a small switched
system: the bound holds on random and constructed trajectories, lies above
what is reached, is tighter than the common invariant ellipsoid, the
lookahead tightens it below the polytope's own box, and the independent
check rejects a polytope that is not invariant. The machinery: the simplex
walk finds maximising vertices (vs brute force), Howard's fixpoint is the
LP's, modes with the same F share a lookahead branch, progress lines."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pydesign.core import polytope, quantize


@pytest.fixture(scope="module")
def system():
    # two stable 3-state modes that do not commute (a switched observer-like
    # system), inputs [u, y, a] in a box, start y0 * 1
    F = np.array([[[0.95, 0.04, -0.10], [0.02, 0.97, -0.20], [0.05, 0.0, 0.90]],
                  [[0.90, 0.08, -0.05], [0.01, 0.96, -0.30], [0.06, 0.01, 0.88]]])
    G = np.array([[[0.01, 0.10, 0.0], [0.0, 0.20, 0.01], [0.0, 0.05, 0.0]],
                  [[0.0, 0.05, 0.01], [0.0, 0.30, 0.0], [0.0, 0.06, 0.01]]])
    lo, hi = np.array([0.0, -20.0, 0.0]), np.array([750.0, 300.0, 45.0])
    X0 = quantize.ellipsoid_bound(F, G, lo, hi, -20.0, 300.0, 0.999)
    assert X0 is not None
    pb = polytope.polytope_bound(F, G, lo, hi, -20.0, 300.0, X0, n_random=60, every=3)
    assert pb is not None
    return F, G, lo, hi, X0, pb


def test_bound_is_valid_and_tight(system):
    F, G, lo, hi, X0, pb = system
    rng = np.random.default_rng(3)
    worst = np.zeros(3)
    for _ in range(20):                      # random switching, random corners
        x = np.full(3, rng.uniform(-20, 300))
        for _ in range(600):
            k = rng.integers(2)
            x = F[k] @ x + G[k] @ np.where(rng.random(3) < 0.5, lo, hi)
            worst = np.maximum(worst, np.abs(x))
    assert np.all(worst <= pb.bound)
    assert np.all(pb.reached <= pb.bound)
    assert np.all(pb.bound <= pb.box) and np.all(pb.box <= X0)
    # measured 0.995-0.998 (the box of T alone: 0.94-0.98)
    assert np.all(pb.reached >= 0.99 * pb.bound), pb.reached / pb.bound
    assert pb.margin > 0


def test_lookahead_tightens_the_box(system):
    """Root only: the support of T on +-x_i (its box); each larger budget
    is at least as tight, and never below what a real sequence reaches."""
    F, G, lo, hi, X0, pb = system
    sys_ = polytope._Scaled(F, G, lo, hi, -20.0, 300.0, pb.scale)
    n = len(X0)
    for i in range(n):
        best = -np.inf
        for sgn, row in ((1, pb.box_rows[0, i]), (-1, pb.box_rows[1, i])):
            c0 = np.zeros(n)
            c0[i] = sgn * pb.scale[i]
            got = [polytope.lookahead(sys_, pb.C, pb.h, pb.box_rows, c0, e) for e in (0, 100, 3000)]
            assert np.isclose(got[0], pb.h[row] * pb.scale[i], rtol=1e-12)
            assert got[1] <= got[0] * (1 + 1e-12) and got[2] <= got[1] * (1 + 1e-12)
            best = max(best, got[2])
        assert best < pb.box[i] * (1 - 1e-3)
        assert best >= pb.reached[i] * (1 - 1e-12)


def test_check_rejects_a_shrunk_polytope(system):
    F, G, lo, hi, X0, pb = system
    sys_ = polytope._Scaled(F, G, lo, hi, -20.0, 300.0, pb.scale)
    assert polytope.verify(sys_, pb.C, pb.h, pb.box_rows) > 0
    # 5 % smaller is not invariant any more (or no longer holds the start)
    m = polytope.verify(sys_, pb.C, pb.h * 0.95, pb.box_rows)
    assert m is None or m < 0
    # nor is the box of the reached states
    n = len(X0)
    C = np.vstack([np.eye(n), -np.eye(n)])
    box = np.concatenate([pb.reached, pb.reached]) / np.concatenate([pb.scale, pb.scale]) * 0.99
    m = polytope.verify(sys_, C, box, np.array([np.arange(n), n + np.arange(n)]))
    assert m is None or m < 0


def test_walk_finds_the_maximising_vertex(system):
    """The simplex walk on T's vertex graph (from random vertices) ends at
    a maximiser of every direction: its certificate's value equals the
    brute-force maximum over all of qhull's vertices, with lam >= 0."""
    F, G, lo, hi, X0, pb = system
    hull = polytope._Hull(pb.C, pb.h)
    rng = np.random.default_rng(5)
    D = rng.normal(size=(400, 3))
    cols, lam, f, ok = polytope._walk(pb.C, hull, D, rng.integers(len(hull.V), size=len(D)))
    assert ok.all() and np.all(lam >= 0)
    brute = np.max(D @ hull.V.T, axis=1)
    dual = np.einsum("kl,kl->k", lam, pb.h[cols])
    assert np.allclose(dual, brute, rtol=1e-9, atol=1e-12)
    # and the certified value never lies below a point of T
    box = polytope._box(pb.h, pb.box_rows)
    assert np.all(polytope._dual_value(pb.C, pb.h, box, D, cols, lam) >= brute - 1e-12)


def test_howard_fixpoint_is_the_least_fixpoint(system):
    """Howard's policy iteration on the max gives the LP's least fixpoint
    of one policy, and satisfies it exactly (the LP only to its tolerance)."""
    F, G, lo, hi, X0, pb = system
    sys_ = polytope._Scaled(F, G, lo, hi, -20.0, 300.0, pb.scale)
    hull = polytope._Hull(pb.C, pb.h)
    b, D = sys_.b(pb.C), sys_.images(pb.C)
    cols, lam = polytope._images_certificates(sys_, pb.C, pb.h, hull, D)
    h0 = np.max(pb.C @ sys_.z0.T, axis=1)
    hh, _ = polytope._least_fixpoint(b, cols, lam, h0, 1e-6)
    hl = polytope._least_fixpoint_lp(b, cols, lam, h0, 1e-6)
    assert np.allclose(hh, hl, rtol=1e-5)
    g = np.max(np.vstack([h0[None], b + 1e-6 + np.einsum("mkl,mkl->mk", lam, hh[cols])]), axis=0)
    assert np.allclose(g, hh, rtol=1e-12, atol=1e-14)


def test_modes_with_the_same_F_share_a_branch():
    """A mode that only switches an input off (same F up to rounding) is
    one branch of the lookahead; the bound still holds on random switching
    among all three modes and is not below what they reach."""
    F1 = np.array([[0.95, 0.04, -0.10], [0.02, 0.97, -0.20], [0.05, 0.0, 0.90]])
    F2 = np.array([[0.90, 0.08, -0.05], [0.01, 0.96, -0.30], [0.06, 0.01, 0.88]])
    G1 = np.array([[0.01, 0.10, 0.0], [0.0, 0.20, 0.01], [0.0, 0.05, 0.0]])
    G2 = np.array([[0.0, 0.05, 0.01], [0.0, 0.30, 0.0], [0.0, 0.06, 0.01]])
    G3 = G1.copy()
    G3[:, 0] = 0.0                                    # heater off
    F = np.array([F1, F2, F1 + 1e-13])
    G = np.array([G1, G2, G3])
    lo, hi = np.array([0.0, -20.0, 0.0]), np.array([750.0, 300.0, 45.0])
    X0 = quantize.ellipsoid_bound(F, G, lo, hi, -20.0, 300.0, 0.999)
    pb = polytope.polytope_bound(F, G, lo, hi, -20.0, 300.0, X0, n_random=60, every=3, progress=None)
    assert pb is not None
    assert polytope._Scaled(F, G, lo, hi, -20.0, 300.0, pb.scale).groups() == [[0, 2], [1]]
    rng = np.random.default_rng(4)
    worst = np.zeros(3)
    for _ in range(20):
        x = np.full(3, rng.uniform(-20, 300))
        for _ in range(600):
            k = rng.integers(3)
            x = F[k] @ x + G[k] @ np.where(rng.random(3) < 0.5, lo, hi)
            worst = np.maximum(worst, np.abs(x))
    assert np.all(worst <= pb.bound) and np.all(pb.reached <= pb.bound)
    # measured 0.993-0.997
    assert np.all(pb.bound <= pb.box) and np.all(pb.reached >= 0.98 * pb.bound), pb.reached / pb.bound


def test_progress_one_line_per_stage_after_a_second():
    import io

    out = io.StringIO()
    quiet = polytope._Stages(out, after=60.0)
    quiet("policy iteration")
    assert out.getvalue() == ""
    loud = polytope._Stages(out, after=0.0)
    loud("policy iteration")
    loud("lookahead, state 1 of 3")
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("pydesign: polytope state bound: policy iteration (")


def test_post_fixpoint_from_a_polytope_that_is_not_invariant(system):
    """The fallback when the first policy does not contract (the 5-state
    fuser): Kleene steps from a shrunk, non-invariant T reach an h that the
    independent check proves invariant, and policy iteration from that
    post-fixpoint lowers it to a verified T between what is reached and the
    start; random trajectories stay inside."""
    F, G, lo, hi, X0, pb = system
    sys_ = polytope._Scaled(F, G, lo, hi, -20.0, 300.0, pb.scale)
    start = pb.h * 0.9
    m = polytope.verify(sys_, pb.C, start, pb.box_rows)
    assert m is None or m < 0
    h = polytope._post_fixpoint(sys_, pb.C, start, pb.box_rows)
    assert h is not None and polytope.verify(sys_, pb.C, h, pb.box_rows) > 0
    hp = polytope._policy_iteration(sys_, pb.C, h, 30, 1e-6, pb.box_rows, tol=1e-4)
    assert hp is not None and polytope.verify(sys_, pb.C, hp, pb.box_rows) > 0
    box = polytope._box(hp, pb.box_rows) * pb.scale
    assert np.all(box <= polytope._box(h, pb.box_rows) * pb.scale * (1 + 1e-9))
    assert np.all(box >= pb.reached)
    rng = np.random.default_rng(6)
    for _ in range(10):
        x = np.full(3, rng.uniform(-20, 300))
        for _ in range(400):
            k = rng.integers(2)
            x = F[k] @ x + G[k] @ np.where(rng.random(3) < 0.5, lo, hi)
            assert np.all(pb.C @ (x / pb.scale) <= hp * (1 + 1e-9))



# the 5-state model `make example` produced (m4cost-example: 4 nodes + sensor,
# per-mode sensor lags, gain, offset)
FUSER_5STATE = Path(__file__).with_name("fuser_5state.toml")


@pytest.mark.slow
def test_five_state_fuser_gets_a_verified_polytope(tmp_path):
    """The 5-state fuser, whose first policy does not contract: the
    fallback finds a verified invariant polytope tighter than the
    ellipsoids, above what real sequences reach (measured 2026-12-17:
    bound 1,003 / 1,996 / 8,412 / 28,922 / 506 degC vs ellipsoids 1,467 /
    2,877 / 12,118 / 39,628 / 819, reached 62-78 %; ~35 s CPU)."""
    from pydesign.core import pipeline, spec as _spec

    path = FUSER_5STATE
    model, sampled, des = pipeline.design_stage(_spec.load(path)[0])
    F, G = quantize.observer_matrices(sampled, des)
    lo, hi = quantize.input_box(model)
    y_lo, y_hi = quantize.y_range(model)
    X = quantize.state_bound(F, G, des.P, des.rho, lo, hi, y_lo, y_hi)
    Xe = quantize.ellipsoid_bound(F, G, lo, hi, y_lo, y_hi, des.rho)
    assert Xe is not None and F.shape[1] == 5
    X = np.minimum(X, Xe)
    pb = polytope.polytope_bound(F, G, lo, hi, y_lo, y_hi, X, expansions=3000, progress=None)
    assert pb is not None and pb.margin > 0
    sys_ = polytope._Scaled(F, G, lo, hi, y_lo, y_hi, pb.scale)
    assert polytope.verify(sys_, pb.C, pb.h, pb.box_rows) > 0
    assert np.all(pb.bound <= 0.8 * X), pb.bound / X
    assert np.all(pb.reached <= pb.bound) and np.all(pb.reached >= 0.5 * pb.bound), pb.reached / pb.bound
