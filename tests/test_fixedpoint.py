"""The arithmetic contract: Python (fixedpoint.py) == C (pd_fixed.h) ==
apytypes (independent oracle), including the extremes."""
import numpy as np
import pytest
from apytypes import APyFixed, OverflowMode, QuantizationMode
from hypothesis import given, settings
from hypothesis import strategies as st

from pydesign.core import fixedpoint as fx
import rel_common as rc

I64 = st.integers(min_value=-(1 << 62), max_value=(1 << 62) - 1)
I32 = st.integers(min_value=fx.INT32_MIN, max_value=fx.INT32_MAX)


def oracle_round_shift_sat(acc: int, s: int, w: int) -> int:
    """apytypes: acc as Q(s) in 64 bits, cast to Q(0) with RND and SAT."""
    a = APyFixed(acc & ((1 << 64) - 1), int_bits=64 - s, frac_bits=s)
    b = a.cast(int_bits=w, frac_bits=0, quantization=QuantizationMode.RND, overflow=OverflowMode.SAT)
    v = b.to_bits()
    return v - (1 << w) if v >= 1 << (w - 1) else v


@pytest.fixture(scope="module")
def crt(tmp_path_factory):
    """The C runtime compiled through cffi (fresh folder, unique name)."""
    return rc.runtime_module(tmp_path_factory.mktemp("crt"), """
        int64_t pd_round_shift(int64_t acc, unsigned s);
        int64_t pd_floor_shift(int64_t a, unsigned s);
        int32_t pd_sat(int64_t v, unsigned w, uint32_t *count);
        int32_t pd_requantize(int32_t v, int f_from, int f_to, unsigned w, uint32_t *count);
        int64_t pd_mul(int32_t c, int32_t x);
    """)


EDGE64 = [0, 1, -1, 2, -2, (1 << 62) - 1, -(1 << 62), 12345, -12345, (1 << 31), -(1 << 31)]


@pytest.mark.parametrize("acc", EDGE64)
@pytest.mark.parametrize("s", [1, 2, 15, 31, 32, 62])
def test_round_shift_edges(crt, acc, s):
    ffi, lib = crt
    assert lib.pd_round_shift(acc, s) == fx.round_shift(acc, s)
    for w in (8, 16, 32):
        cnt = ffi.new("uint32_t *")
        want = oracle_round_shift_sat(acc, s, w)
        assert fx.saturate(fx.round_shift(acc, s), w)[0] == want
        assert lib.pd_sat(lib.pd_round_shift(acc, s), w, cnt) == want


@settings(max_examples=400, deadline=None)
@given(acc=I64, s=st.integers(1, 62), w=st.sampled_from([8, 12, 16, 24, 32]))
def test_round_shift_sat_property(crt, acc, s, w):
    ffi, lib = crt
    cnt = ffi.new("uint32_t *")
    py, clamped = fx.saturate(fx.round_shift(acc, s), w)
    assert py == oracle_round_shift_sat(acc, s, w)
    assert lib.pd_sat(lib.pd_round_shift(acc, s), w, cnt) == py
    assert cnt[0] == int(clamped)
    assert lib.pd_floor_shift(acc, s) == acc >> s


@settings(max_examples=300, deadline=None)
@given(v=I32, f_from=st.integers(0, 31), f_to=st.integers(0, 31), w=st.sampled_from([16, 32]))
def test_requantize(crt, v, f_from, f_to, w):
    ffi, lib = crt
    cnt = ffi.new("uint32_t *")
    py, clamped = fx.requantize(v, f_from, f_to, w)
    assert lib.pd_requantize(v, f_from, f_to, w, cnt) == py
    assert cnt[0] == int(clamped)


@settings(max_examples=200, deadline=None)
@given(c=I32, x=I32)
def test_product_exact(crt, c, x):
    _, lib = crt
    assert lib.pd_mul(c, x) == c * x


def test_saturation_counter_saturates(crt):
    ffi, lib = crt
    cnt = ffi.new("uint32_t *", fx.UINT32_MAX)
    assert lib.pd_sat(1 << 40, 32, cnt) == fx.INT32_MAX
    assert cnt[0] == fx.UINT32_MAX


def test_numpy_shift_matches_python():
    acc = np.array(EDGE64, dtype=np.int64)
    for s in (1, 7, 31, 62):
        assert [int(v) for v in (acc + (1 << (s - 1))) >> s] == [fx.round_shift(int(a), s) for a in EDGE64]


def test_accumulator_bounds_are_the_contract():
    """fixedpoint.acc_bound / form_a_bound (the one owner of the no-overflow
    proofs that quantize and emit use) against their definitions, at the
    int64 edge."""
    vmax = fx.operand_max(2, 3, 32, ambient_const=-7)
    assert vmax == [1 << 31, 1 << 31, 1 << 31, 1 << 31, 7]
    assert fx.operand_max(1, 2, 24) == [1 << 23, 1 << 31, 1 << 31]
    c = [-(1 << 15), 3, 0, 1 << 14, -2]
    assert fx.acc_bound(c, vmax, 5) == sum(abs(a) * v for a, v in zip(c, vmax)) + 16
    rows = [[1, -2, 0, 0, 1], [-5, 0, 0, 1, 0]]
    w, s = 32, 20
    worst = max(sum(abs(a) * v for a, v in zip(r, vmax)) for r in rows)
    assert fx.form_a_bound(rows, vmax, s, w, False) == worst + fx.row_init_a(s, w)
    assert fx.form_a_bound(rows, vmax, s, w, True) == worst + fx.row_init_a(s, w) + (1 << (w - 1 + s))
    # the largest row the contract admits: one coefficient short of 2^63
    s = 1
    big = [(fx.INT64_MAX - 1) // (1 << 31)]
    assert fx.acc_bound(big, [1 << 31], s) <= fx.INT64_MAX < fx.acc_bound([big[0] + 1], [1 << 31], s)


def test_to_fixed_array_is_to_fixed():
    """The vector form used by the adversarial search gives to_fixed's
    values: ties (round half up), negative ties, saturation at both ends."""
    f = 16
    t = 2.0 ** -f
    x = np.array([0.0, -0.0, 0.5 * t, -0.5 * t, 1.5 * t, -1.5 * t, 2.5 * t, 1e-300, -1e-300, 299.99, -20.0,
                  32767.99999, 32768.0, -32768.0, -32768.1, 1e12, -1e12, 750.0, 3.3e-5])
    for width in (32, 24):
        assert fx.to_fixed_array(x, f, width).tolist() == [fx.to_fixed(v, f, width) for v in x]
    rng = np.random.default_rng(3)
    y = rng.normal(0, 500, 2000)
    assert fx.to_fixed_array(y, 20).tolist() == [fx.to_fixed(v, 20) for v in y]
