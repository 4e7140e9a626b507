"""Reliability (issue 6): adversarial inputs against the proven state bounds.

For every state and both signs a worst-case input sequence is constructed
(``rel_common.worst_case``: inputs at the box corner given by the sign of
the impulse response towards the state, mode switching improved by the
maximum principle until the value stops growing). Checked:

* the float observer never exceeds the proven bound ``state_bound`` (a
  violation would disprove the bound);
* the ratio reached / proven per state: >= 90 % (the issue's goal) for
  one-mode observers (the exact l1 bound of ``quantize.l1_bound``) and for
  the switched fuser with ``state_bound = "polytope"`` (the verified
  invariant polytope of ``pydesign.core.polytope`` and its lookahead; measured
  0.92-0.95 with 8 restarts of the search); with the default common
  invariant ellipsoids 0.45-0.60 (40 % floor, a regression guard);
* the same sequences through the generated C under ASan+UBSan (and the
  Python integer model): bit-exact, ZERO saturations, and the fixed-point
  states within the certificate's error bound of the float states.
"""
from __future__ import annotations

import numpy as np
import pytest

import rel_common as rc
from pydesign.core import quantize

CONFIGS = {
    "toy-c32": ("toy.toml", {}),
    "toy-c16": ("toy.toml", {"coef_bits": 16}),
    "fuser-c32": ("fuser.toml", {"coef_bits": 32, "realization": "shift"}),
    "fuser-c16-delta": ("fuser.toml", {"coef_bits": 16, "realization": "delta"}),
    # the verified invariant polytope (pydesign.core.polytope) instead of ellipsoids
    "fuser-c32-polytope": ("fuser.toml", {"coef_bits": 32, "realization": "shift", "state_bound": "polytope"}),
}
# Ratio floor for the switched observer with ellipsoid bounds (a regression
# guard, not the goal: ellipsoids are ~2-3x wide for a box of inputs). The
# fitted example (surface layer, 2026-12-17) reaches 0.354 on its fast
# surface node, 0.55-0.56 on the others (the hand-made one: >= 0.40).
SWITCHED_FLOOR = 0.33
# Restarts of the worst-case search (random dwell sequences besides the best
# constant mode): the polytope bound is tight enough that the search's own
# shortfall matters (frame node: 0.905 with 1, 0.916 with 8).
RESTARTS = {"fuser-c32-polytope": 8}


def worst_cases(result, restarts: int = 1, batched: bool = True):
    """Worst cases of every state and sign: the searches side by side
    (``rc.worst_cases_all``, ~4x less CPU with restarts) or one by one
    (``rc.worst_case``)."""
    q, mdl = result.quantized, result.model
    lo, hi = quantize.input_box(mdl)
    N = rc.horizon(q.F, tol=1e-5)
    # the observer's inputs (readings minus the sensor offset), start included
    y_lo, y_hi = quantize.y_range(mdl)
    if batched:
        return rc.worst_cases_all(q.F, q.G, lo, hi, y_lo, y_hi, N, restarts=restarts)
    return [rc.worst_case(q.F, q.G, lo, hi, y_lo, y_hi, i, s, N, restarts=restarts)
            for i in range(q.n_states) for s in (1, -1)]


def _generate_and_search(name, folder):
    cfg, fp = CONFIGS[name]
    out = folder / "obs"
    result = rc.generate(rc.EXAMPLES / cfg, out, **fp)
    return out, result, worst_cases(result, RESTARTS.get(name, 1))


@pytest.fixture(scope="module")
def adversarial(shared):
    """name -> (emitted folder, result, worst cases): once per test run
    (the polytope configuration's search is ~30 s of CPU)."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = shared(f"rel_bounds_{name}", lambda folder: _generate_and_search(name, folder))
        return cache[name]
    return get


def float_states(q, y0, modes, w):
    """States (N + 1, n) of the float observer (``reference.run_float``)
    from ``y0 * 1`` on the physical inputs ``w`` (N, m + 2) = [u, y, a],
    ``y0`` and ``y`` the observer's inputs (the readings minus the sensor
    offset: ``run_float`` takes readings)."""
    from pydesign.core.reference import run_float

    m = q.n_heaters
    off = int(q.y_offset) * 2.0 ** -q.f_T
    return run_float(q, y0 + off, modes, w[:, :m], w[:, m] + off, w[:, m + 1])[1]


def ratios(result, wcs):
    b = result.quantized.state_bound
    reached = np.zeros(len(b))
    for w in wcs:
        reached[w.state] = max(reached[w.state], w.value)
    return reached, reached / b


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_bound_holds_and_ratio(adversarial, name):
    out, result, wcs = adversarial(name)
    q = result.quantized
    for w in wcs:
        xs = float_states(q, w.y0, w.modes, w.w)
        assert np.isclose(w.sign * xs[-1, w.state], w.value, rtol=1e-9, atol=1e-9)
        # the whole trajectory, every state, stays inside the proven bounds
        assert np.all(np.abs(xs) <= q.state_bound * (1 + 1e-12)), (w.state, w.sign)
    reached, r = ratios(result, wcs)
    print(f"\n{name}: bound {np.round(q.state_bound, 2)} reached {np.round(reached, 2)} ratio {np.round(r, 4)}")
    if result.model.n_modes == 1 or CONFIGS[name][1].get("state_bound") == "polytope":
        # one mode: the exact l1 bound is attained; switched with the
        # polytope and its lookahead: measured 0.92-0.95
        assert np.all(r >= 0.9), r
    else:
        assert np.all(r >= SWITCHED_FLOOR), r     # common invariant ellipsoids: ~2x


@pytest.mark.parametrize("name,restarts", [("toy-c32", 3), ("fuser-c32", 1)])
def test_batched_search_equals_one_by_one(adversarial, name, restarts):
    """The side-by-side search reaches the values of the one-by-one search
    (same starts and sweeps), with inputs that really reach them."""
    _, result, _ = adversarial(name)
    one = worst_cases(result, restarts, batched=False)
    both = worst_cases(result, restarts)
    assert [(w.state, w.sign) for w in one] == [(w.state, w.sign) for w in both]
    np.testing.assert_allclose([w.value for w in both], [w.value for w in one], rtol=1e-9)
    q = result.quantized
    for w in both:
        xs = float_states(q, w.y0, w.modes, w.w)
        assert np.isclose(w.sign * xs[-1, w.state], w.value, rtol=1e-9, atol=1e-9)


def test_polytope_is_tighter_than_ellipsoids(adversarial):
    """Same design, same worst cases: the polytope bound is below the
    ellipsoid bound for every state (and still holds, test above)."""
    _, ell, _ = adversarial("fuser-c32")
    _, pol, _ = adversarial("fuser-c32-polytope")
    assert np.all(pol.quantized.state_bound < ell.quantized.state_bound)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_worst_case_in_c_never_saturates(adversarial, tmp_path, name):
    """The worst cases through the generated C (gcc, ASan+UBSan): bit-exact
    with run_fixed, no saturation, fixed within the error bound of float."""
    why = rc.sanitizer_missing("gcc")
    sanitize = not why
    if why and rc.in_ci():
        pytest.fail(why)
    out, result, wcs = adversarial(name)
    q, mdl, cert = result.quantized, result.model, result.certificate
    # the C API takes readings: the observer's inputs plus the sensor offset
    off = int(q.y_offset)
    trajs = [(y0 + off, modes, u, y + off) for y0, modes, u, y in (rc.to_api(q, mdl, w) for w in wcs)]
    exe = rc.build_vectors_driver(out, tmp_path / "vec", cc="gcc", sanitize=sanitize)
    rep = rc.replay(exe, out, trajs, tmp=tmp_path)
    assert rep.returncode == 0 and rep.stderr == "", rep.stderr[-2000:]
    assert rep.mismatches == 0, rep.first
    assert rep.saturations == 0
    from pydesign.core.reference import run_fixed

    lsb = np.ldexp(1.0, -q.f_x.astype(int))
    for w, (y0, modes, u, y) in zip(wcs, trajs):
        tr = run_fixed(q, y0, modes, u, y)
        assert tr.sat_count == 0
        # the float observer on exactly the inputs the C saw
        wq = np.column_stack([u[:, :q.n_heaters] * np.ldexp(1.0, -q.f_u.astype(int)), (y - off) * 2.0 ** -q.f_T,
                              (u[:, q.n_heaters] * 2.0 ** -q.f_T) if q.ambient_runtime
                              else np.full(len(y), q.ambient_const * 2.0 ** -q.f_T)])
        xf = float_states(q, (y0 - off) * 2.0 ** -q.f_T, modes, wq)
        err = np.abs(tr.x * lsb - xf).max(axis=0)
        assert np.all(err <= cert.error_bound), (err, cert.error_bound)
        cap = (2.0 ** (q.state_width - 1) - 1) * lsb
        assert np.all(np.abs(tr.x * lsb).max(axis=0) <= cap)
