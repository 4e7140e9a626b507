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

    def get(real, bits, state_bits=32):
        if (real, bits, state_bits) not in cache:
            cache[real, bits, state_bits] = pipeline.build(FUSER, coef_bits=bits, realization=real,
                                                           state_bits=state_bits)
        return cache[real, bits, state_bits]
    return get


# the points that failed the 4x before the steered search, the centred
# ellipsoid and its tolerance repair (delta 12: 4.6x, shift 24: 5.1x, delta
# 32: 24x; 16-bit states: the ellipsoid missed its check by 1e-6 relative,
# so the common-P fallback, 150x)
@pytest.mark.parametrize("real,bits,state_bits", [("delta", 12, 32), ("shift", 24, 32), ("delta", 32, 32),
                                                  ("delta", 16, 16)])
def test_certified_bound_above_and_within_4x_of_the_adversarial_search(builds, real, bits, state_bits):
    c = builds(real, bits, state_bits).certificate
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


def test_worst_start_takes_the_init_rounding(builds):
    """With 16-bit states the coarse state formats (LSB up to 256 degC) make
    the init requantization error large: ``errbound.worst_start`` picks the
    sensor reading whose roundings push the costate's value up, never below
    the linear model's end of the range."""
    from pydesign.core.fixedpoint import requantize

    r = builds("delta", 16, 16)
    q = r.quantized
    lo, hi = quantize.input_box(r.model)
    m, n = q.n_heaters, q.n_states
    es = errbound.error_system(q, lo, hi, float(lo[m]), float(hi[m]))
    assert np.any(q.f_x < q.f_T - 4)
    c = np.zeros(2 * n)
    c[n + q.estimate_index] = -1.0
    N = errbound.horizon(es.A)
    _, sig, y0, _ = errbound.worst_sequence(es, c, N, rounding=True)
    c0 = errbound._costates(np.transpose(es.A, (0, 2, 1)), sig, c)[0]

    def value(y):
        xh = np.array([requantize(y, q.f_T, int(f), q.state_width)[0] * 2.0 ** -int(f) for f in q.f_x])
        return float(c0[:n].sum() * y * 2.0 ** -q.f_T + c0[n:] @ (xh - y * 2.0 ** -q.f_T))
    plain = to_fixed(y0, q.f_T)
    got = errbound.worst_start(q, es, c0, plain)
    assert lo[m] <= got * 2.0 ** -q.f_T <= hi[m]
    assert value(got) >= value(plain)
    rng = np.random.default_rng(1)
    ys = rng.integers(int(lo[m] * 2 ** q.f_T), int(hi[m] * 2 ** q.f_T), 200)
    assert value(got) >= max(value(int(y)) for y in ys)


def _near_defective_error_system():
    """One mode whose float and quantized matrices differ by ~1e-9: the error
    system's eigenvalues come in near-double pairs, the case where the
    Lyapunov matrix of ``A`` itself gives a contraction within ~1e-8 of 1."""
    n, d = 3, 2
    F = np.array([[0.995, 0.3, 0.0], [0.0, 0.99, 0.4], [0.0, 0.0, 0.98]])
    Fh = F + np.array([[1e-9, 0, 0], [0, -2e-9, 0], [3e-9, 0, 1e-9]])
    G = np.array([[0.01, 0.002], [0.0, 0.003], [0.004, 0.0]])
    A = np.zeros((1, 2 * n, 2 * n))
    A[0, :n, :n], A[0, n:, :n], A[0, n:, n:] = F, Fh - F, Fh
    B = np.zeros((1, 2 * n, d + n))
    B[0, :n, :d], B[0, n:, :d], B[0, n:, d:] = G, 1e-9, np.eye(n)
    r = 0.5 * 2.0 ** -20 * np.ones(n)
    lo, hi = np.concatenate([[0.0, 20.0], -r]), np.concatenate([[100.0, 200.0], r])
    return errbound.ErrorSystem(A, B, lo, hi, 20.0, 200.0, np.concatenate([np.ones(n), np.zeros(n)]),
                                np.array([0.0, r[0], 0.0]), n)


def test_mode_contraction_decays_at_the_spectral_rate_and_the_l1_bound_is_the_direct_sum():
    """``errbound._contraction`` on a near-defective error system: a valid
    contraction (``Q > 0``, ``||Rc A Rc^-1||_2 <= rho`` by SVD in Q's
    Cholesky coordinates) with ``1 - rho`` at least a fifth of the spectral
    gap ``1 - r0`` (issue 14: the former ``Q`` from ``A`` itself gave ``1 -
    rho = 2e-8`` here and 400k-step loops elsewhere); and ``mode_l1`` equals
    the worst case summed directly over 20000 steps (>> the time constant)
    up to its margins, never below it."""
    es = _near_defective_error_system()
    A, B = es.A[0], es.B[0]
    r0 = float(np.max(np.abs(np.linalg.eigvals(A))))
    Q, rho = errbound._contraction(A)
    assert np.linalg.eigvalsh(Q)[0] > 0
    Rc = np.linalg.cholesky(Q).T
    assert np.linalg.norm(Rc @ A @ np.linalg.inv(Rc), 2) <= rho * (1 + 1e-9)
    assert 1 - rho >= 0.2 * (1 - r0), (rho, r0)
    n = es.n
    rows = np.hstack([np.zeros((n, n)), np.eye(n)])
    got = errbound.mode_l1(es, 0, rows)
    # direct: sup_N of h0(c_N) + sum_{t<N} hW(B' c_t), c_t = (A')^t r, both signs
    wc, half = (es.lo + es.hi) / 2, (es.hi - es.lo) / 2
    best = np.full(n, -np.inf)
    for sign in (1, -1):
        c, cum = sign * rows.copy(), np.zeros(n)
        for _ in range(20000):
            s = c @ es.s0
            h0 = np.maximum(s * es.y_lo, s * es.y_hi) + np.abs(c[:, n:]) @ es.e0
            best = np.maximum(best, cum + h0)
            v = c @ B
            cum = cum + v @ wc + np.abs(v) @ half
            c = c @ A
    assert np.all(got >= best) and np.all(got <= best * (1 + 1e-5)), (got, best)


# What ``make example`` makes from the public training logs (2026-12-17,
# branch m4cost-example): 4 nodes + sensor, 5 states. The error system has
# 2n = 10 >= ``quantize.STRUCTURED_ELLIPSOID_MIN_STATES`` dimensions, which
# used to send it to the structured solver: 1.86 degC certified against
# 0.206 adversarial at delta 16 bits (9.0x), 9.88 / 0.80 at 14 bits (12x).
FIVE_STATE = Path(__file__).with_name("fuser_5state.toml")


def test_five_state_error_system_bound_within_4x():
    """The 5-state model's error-system ellipsoid (cvxpy + CLARABEL: the
    structured solver is kept for observers of STRUCTURED_ELLIPSOID_MIN_STATES
    states and more) is above the adversarial search and within 4x of it
    at 16 bits, delta form (measured 0.389 / 0.206 degC, 1.89x; at 14 bits
    1.46 / 0.69, 2.12x; one build: ~7 s)."""
    c = pipeline.build(FIVE_STATE, coef_bits=16, realization="delta").certificate
    assert c.certified and c.estimate_error_method == "ellipsoid"
    assert max(c.mode_error) <= c.estimate_error_bound
    assert c.adversarial_error <= c.estimate_error_bound <= 4 * c.adversarial_error, \
        (c.estimate_error_bound, c.adversarial_error)
