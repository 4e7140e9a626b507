"""Issue 12: the fixed-vs-float error bound against the adversarial search
(``pydesign.core.errbound``) across word lengths: the certified bound is
never below what the search reaches through the integer model, and within
4x of it, including at long words where the rounding residues dominate
(the search steers them through the inputs' low bits)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pydesign.core import errbound, pipeline, quantize
from pydesign.core.fixedpoint import to_fixed

pytestmark = pytest.mark.slow     # four fuser builds (~15 s each on a loaded machine)

FUSER = Path(__file__).resolve().parent.parent / "examples" / "fuser.toml"


@pytest.fixture(scope="module")
def builds():
    cache = {}

    def get(real, bits):
        if (real, bits) not in cache:
            cache[real, bits] = pipeline.build(FUSER, coef_bits=bits, realization=real)
        return cache[real, bits]
    return get


# the points that failed the 4x before the steered search and the centred
# ellipsoid (delta 12: 4.6x, shift 24: 5.1x, delta 32: 24x)
@pytest.mark.parametrize("real,bits", [("delta", 12), ("shift", 24), ("delta", 32)])
def test_certified_bound_above_and_within_4x_of_the_adversarial_search(builds, real, bits):
    c = builds(real, bits).certificate
    assert c.certified and c.estimate_error_method == "ellipsoid"
    assert max(c.mode_error) <= c.estimate_error_bound
    assert c.adversarial_error <= c.estimate_error_bound <= 4 * c.adversarial_error, \
        (c.estimate_error_bound, c.adversarial_error)


def test_steered_rounding_realises_the_linear_worst_case(builds):
    """At 32-bit coefficients the error is mostly rounding: with inputs
    rounded to nearest the replay reaches a fraction of the error system's
    worst case with free rounding; with steered low bits
    (``errbound.steer_rounding``) the integer model reaches most of it."""
    r = builds("delta", 32)
    q = r.quantized
    lo, hi = quantize.input_box(r.model)
    m, n = q.n_heaters, q.n_states
    es = errbound.error_system(q, lo, hi, float(lo[m]), float(hi[m]))
    N = errbound.horizon(es.A)
    c = np.zeros(2 * n)
    c[n + q.estimate_index] = 1.0
    v, sig, y0, w = errbound.worst_sequence(es, c, N, rounding=True)
    y0i = to_fixed(y0, q.f_T)
    C = errbound._costates(np.transpose(es.A, (0, 2, 1)), sig, c)
    u, y = errbound.steer_rounding(q, es, sig, y0i, w, C)
    assert u.shape == (N, q.n_api_inputs) and y.shape == (N,)
    # every input inside the declared box
    for j in range(m):
        assert np.all(u[:, j] * 2.0 ** -int(q.f_u[j]) >= lo[j]) and np.all(u[:, j] * 2.0 ** -int(q.f_u[j]) <= hi[j])
    assert np.all(y * 2.0 ** -q.f_T >= lo[m]) and np.all(y * 2.0 ** -q.f_T <= hi[m])
    steered = errbound._replay(q, sig, y0i, u, y)
    plain = errbound._replay(q, sig, y0i, np.column_stack(
        [np.floor(w[:, j] * 2.0 ** int(q.f_u[j]) + 0.5) for j in range(m)] +
        ([np.floor(w[:, m + 1] * 2.0 ** q.f_T + 0.5)] if q.ambient_runtime else [])).astype(np.int64),
        np.floor(w[:, m] * 2.0 ** q.f_T + 0.5).astype(np.int64))
    assert steered <= r.certificate.estimate_error_bound
    assert steered >= 0.8 * v > 2 * plain, (steered, v, plain)
