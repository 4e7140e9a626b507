"""Reliability (issue 6): every primitive of ``c_runtime/pd_fixed.h`` against
an independent oracle, apytypes (arbitrary-width fixed point with explicit
quantization and overflow modes), never against pydesign's own Python.

Extends ``test_fixedpoint.py`` (round_shift+sat, requantize vs Python, the
product vs Python ints): here every primitive, the ARMv6-M split variants
(``PD_SPLIT_MUL=1`` compiled on the host), the fast row forms, and the
boundaries of each contract: ``INT32_MIN``/``INT32_MAX``, the int64 limits
the contract allows, shifts of 0 (floor shift, left shift, requantize with
equal formats) and of the full width (floor shift 63, round shift 62,
requantize by 31), widths 2 and 32, negative values everywhere. The same
edge grid also runs through ``tests/c/prim_vectors.c`` under ASan+UBSan
(gcc, clang), so an undefined shift or overflow at a boundary is a finding.
"""
from __future__ import annotations

import itertools
import struct
import subprocess

import pytest
from apytypes import APyFixed, OverflowMode
from apytypes import QuantizationMode as QM
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rel_common as rc
from pydesign.resources import runtime_dir

TIES_UP = getattr(QM, "TIES_POS", None) or QM.RND      # round half toward +inf
FLOOR = getattr(QM, "TO_NEG", None) or QM.TRN          # truncation = floor
I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1
I64_MIN, I64_MAX = -(1 << 63), (1 << 63) - 1
U64 = (1 << 64) - 1
HEADER = runtime_dir() / "pd_fixed.h"
FUNCS = rc.header_functions(HEADER)
SETTINGS = settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


# ------------------------------------------------------------ the oracle
def fx(v: int, int_bits: int, frac_bits: int = 0) -> APyFixed:
    """The integer ``v`` read as a two's-complement Q(frac_bits) word."""
    w = int_bits + frac_bits
    assert -(1 << (w - 1)) <= v < (1 << (w - 1)), (v, w)
    return APyFixed(v & ((1 << w) - 1), int_bits=int_bits, frac_bits=frac_bits)


def val(a: APyFixed) -> int:
    """The integer word of ``a`` (its bits, signed)."""
    w = a.int_bits + a.frac_bits
    b = a.to_bits()
    return b - (1 << w) if b >> (w - 1) else b


def o_mul(c, x):
    return val(fx(c, 32) * fx(x, 32))


def o_shift(a, s, mode):
    """floor or round-half-up of a / 2^s: a read as Q(s), cast to Q(0)."""
    return val(fx(a, 64 - s + 1, s).cast(int_bits=66 - s, frac_bits=0, quantization=mode))


def o_sat(v, w):
    """(clamped value, clamped?) of v to w bits (apytypes SAT)."""
    r = val(fx(v, 66).cast(int_bits=w, frac_bits=0, overflow=OverflowMode.SAT))
    return r, int(r != v)


def o_requantize(v, f_from, f_to, w):
    a = fx(v, 32 - f_from, f_from)
    b = a.cast(int_bits=w - f_to, frac_bits=f_to, quantization=TIES_UP, overflow=OverflowMode.SAT)
    exact = a.cast(int_bits=40, frac_bits=f_to, quantization=TIES_UP)   # rounded, never clamped
    return val(b), int(val(b) != val(exact))


def o_shl(v, s):
    return val((fx(v, 64) << s).cast(int_bits=66 + s, frac_bits=0))


def o_wrap64(a: APyFixed) -> int:
    """a mod 2^64 as an unsigned 64-bit word (apytypes WRAP to 64 bits)."""
    return a.cast(int_bits=max(a.int_bits, 64), frac_bits=0).cast(int_bits=64, frac_bits=0,
                                                                    overflow=OverflowMode.WRAP).to_bits()


def o_mac(acc, c, x):
    return o_wrap64(fx(acc, 66) + fx(c, 32) * fx(x, 32))


def o_mac_shl(acc, x, s):
    return o_wrap64(fx(acc, 66) + (fx(x, 32) << s))


def o_row(S, s, w, x=0):
    """sat_w(x + round_half_up(S / 2^s)) and whether it clamped."""
    a = fx(S, 66 - s, s) + fx(x, 33)
    r = val(a.cast(int_bits=w, frac_bits=0, quantization=TIES_UP, overflow=OverflowMode.SAT))
    e = val(a.cast(int_bits=70, frac_bits=0, quantization=TIES_UP))
    return r, int(r != e)


# ------------------------------------------------------------ C via cffi
def _module(tmp, split: int):
    return rc.runtime_module(tmp, "\n".join(FUNCS.values()), split)


@pytest.fixture(scope="module", params=[0, 1], ids=["native", "split"])
def crt(request, tmp_path_factory):
    return _module(tmp_path_factory.mktemp(f"crt{request.param}"), request.param)


def need(*names):
    missing = [n for n in names if n not in FUNCS]
    if missing:
        pytest.skip(f"pd_fixed.h has no {missing}")


def edge(lo, hi, extra=()):
    """Integers in [lo, hi] with the boundaries, 0, +-1 and ``extra`` drawn often."""
    pts = sorted({v for v in (lo, lo + 1, hi - 1, hi, 0, 1, -1, *extra) if lo <= v <= hi})
    return st.one_of(st.sampled_from(pts), st.integers(lo, hi))


I32 = edge(I32_MIN, I32_MAX, (1 << 15, -(1 << 15), (1 << 16) - 1, -(1 << 16)))
C16 = edge(-(1 << 15), 1 << 15)            # |c| <= 2^15: the coefficients of <= 16 bits


# ----------------------------------------------------------- the tests
@SETTINGS
@given(c=I32, x=I32)
def test_mul(crt, c, x):
    _, lib = crt
    assert lib.pd_mul(c, x) == o_mul(c, x)


@SETTINGS
@given(c=C16, x=I32)
def test_mul16(crt, c, x):
    need("pd_mul16")
    _, lib = crt
    assert lib.pd_mul16(c, x) == o_mul(c, x)


@SETTINGS
@given(v=I32)
def test_hi16_lo16(crt, v):
    need("pd_hi16", "pd_lo16")
    _, lib = crt
    h = o_shift(v, 16, FLOOR)
    assert lib.pd_hi16(v) == h
    assert lib.pd_lo16(v) == val(fx(v, 34) - (fx(h, 34) << 16))
    assert 0 <= lib.pd_lo16(v) < 1 << 16


@SETTINGS
@given(a=edge(I64_MIN, I64_MAX), s=st.integers(0, 63))
def test_floor_shift_all_shifts(crt, a, s):
    """0 <= s <= 63: the full range, negative values included."""
    _, lib = crt
    assert lib.pd_floor_shift(a, s) == o_shift(a, s, FLOOR)


@SETTINGS
@given(data=st.data(), s=st.integers(1, 62))
def test_round_shift(crt, data, s):
    """The contract: 1 <= s <= 62 and acc + 2^(s-1) <= INT64_MAX."""
    _, lib = crt
    acc = data.draw(edge(I64_MIN, I64_MAX - (1 << (s - 1))))
    assert lib.pd_round_shift(acc, s) == o_shift(acc, s, TIES_UP)


@SETTINGS
@given(v=edge(I64_MIN, I64_MAX, (I32_MIN, I32_MAX, I32_MIN - 1, I32_MAX + 1)), w=st.integers(2, 32))
def test_sat_and_counter(crt, v, w):
    ffi, lib = crt
    cnt = ffi.new("uint32_t *", 7)
    r, clamped = o_sat(v, w)
    assert lib.pd_sat(v, w, cnt) == r
    assert cnt[0] == 7 + clamped


@SETTINGS
@given(v=I32, f_from=st.integers(0, 31), f_to=st.integers(0, 31), w=st.integers(2, 32))
def test_requantize(crt, v, f_from, f_to, w):
    """Rounded right shift by up to 31, exact left shift by up to 31, equal
    formats (shift 0), every width; clamps counted."""
    ffi, lib = crt
    cnt = ffi.new("uint32_t *")
    r, clamped = o_requantize(v, f_from, f_to, w)
    assert lib.pd_requantize(v, f_from, f_to, w, cnt) == r
    assert cnt[0] == clamped


@SETTINGS
@given(v=I32, s=st.integers(0, 31))
def test_shl(crt, v, s):
    """|v| < 2^31, s <= 31: the contract's range (incl. INT32_MIN * 2^31)."""
    _, lib = crt
    assert lib.pd_shl(v, s) == o_shl(v, s)


@SETTINGS
@given(acc=edge(0, U64), c=I32, x=I32)
def test_mac_wraps_mod_2_64(crt, acc, c, x):
    need("pd_mac")
    _, lib = crt
    assert lib.pd_mac(acc, c, x) == o_mac(acc, c, x)


@SETTINGS
@given(acc=edge(0, U64), c=C16, x=I32)
def test_mac16(crt, acc, c, x):
    need("pd_mac16")
    _, lib = crt
    assert lib.pd_mac16(acc, c, x) == o_mac(acc, c, x)


@SETTINGS
@given(acc=edge(0, U64), x=I32, s=st.integers(0, 62))
def test_mac_shl(crt, acc, x, s):
    need("pd_mac_shl")
    _, lib = crt
    assert lib.pd_mac_shl(acc, x, s) == o_mac_shl(acc, x, s)


@SETTINGS
@given(acc=edge(0, U64), c=C16, t=st.integers(0, 16), x=I32)
def test_mac_exp(crt, acc, c, t, x):
    """Innovation form: acc + (c 2^t) x mod 2^64 for a 16-bit mantissa."""
    need("pd_mac_exp")
    _, lib = crt
    assert lib.pd_mac_exp(acc, c, t, x) == o_wrap64(fx(acc, 66) + ((fx(c, 32) << t) * fx(x, 32)))


@SETTINGS
@given(y=I32, xs=I32, d=st.integers(0, 31), c0=edge(0, 0xFFFFFFFF))
def test_innov(crt, y, xs, d, c0):
    """pd_innov(y, xs, d) == sat32(y - xs 2^d) (apytypes SAT), counted."""
    need("pd_innov")
    ffi, lib = crt
    cnt = ffi.new("uint32_t *", c0)
    r, clamped = o_sat(y - o_shl(xs, d), 32)
    assert lib.pd_innov(y, xs, d, cnt) == r
    assert cnt[0] == min(c0 + clamped, 0xFFFFFFFF)


@SETTINGS
@given(data=st.data(), w=st.integers(2, 32))
def test_row_sat_form_a(crt, data, w):
    """Form A: accumulator started at T0 = 2^(w-1+s) + 2^(s-1), w + s <= 62,
    |S| + T0 < 2^63 for the true sum S; result sat_w(round_shift(S, s))."""
    need("pd_row_sat")
    ffi, lib = crt
    s = data.draw(st.integers(1, 62 - w))
    t0 = (1 << (w - 1 + s)) + (1 << (s - 1))
    lim = (1 << 63) - 1 - t0
    S = data.draw(edge(-lim, lim, (-(1 << (w - 1 + s)), (1 << (w - 1 + s)) - 1)))
    cnt = ffi.new("uint32_t *")
    r, clamped = o_row(S, s, w)
    assert lib.pd_row_sat((t0 + S) & U64, s, w, cnt) == r
    assert cnt[0] == clamped


@SETTINGS
@given(data=st.data(), w=st.integers(2, 32), s=st.integers(1, 62))
def test_row_finish_form_b(crt, data, w, s):
    """Form B: started at 2^63 + 2^(s-1), any 1 <= s <= 62; the true start
    + sum in (0, 2^64); result sat_w(x + round_shift(S, s))."""
    need("pd_row_finish")
    ffi, lib = crt
    t0 = (1 << 63) + (1 << (s - 1))
    S = data.draw(edge(1 - t0, U64 - t0))
    x = data.draw(edge(-(1 << (w - 1)), (1 << (w - 1)) - 1))
    cnt = ffi.new("uint32_t *")
    r, clamped = o_row(S, s, w, x)
    assert lib.pd_row_finish(t0 + S, s, w, x, cnt) == r
    assert cnt[0] == clamped


@SETTINGS
@given(y=I32, off=I32, c0=edge(0, 0xFFFFFFFF))
def test_sub_sat32(crt, y, off, c0):
    """pd_sub_sat32(y, off) == sat32(y - off) (the contract's pd_sat of the
    int64 difference, apytypes SAT), clamps counted, the counter stopping
    at UINT32_MAX."""
    need("pd_sub_sat32")
    ffi, lib = crt
    cnt = ffi.new("uint32_t *", c0)
    r, clamped = o_sat(y - off, 32)
    assert lib.pd_sub_sat32(y, off, cnt) == r
    assert cnt[0] == min(c0 + clamped, 0xFFFFFFFF)


@SETTINGS
@given(c0=edge(0, 0xFFFFFFFF), k=st.integers(0, 64))
def test_count_add_is_k_saturating_increments(crt, c0, k):
    need("pd_count_add")
    ffi, lib = crt
    cnt = ffi.new("uint32_t *", c0)
    lib.pd_count_add(cnt, k)
    assert cnt[0] == min(c0 + k, 0xFFFFFFFF)


def test_counter_stops_at_uint32_max(crt):
    ffi, lib = crt
    cnt = ffi.new("uint32_t *", 0xFFFFFFFF)
    assert lib.pd_sat(I64_MIN, 32, cnt) == I32_MIN and cnt[0] == 0xFFFFFFFF
    assert lib.pd_requantize(I32_MAX, 0, 31, 32, cnt) == I32_MAX and cnt[0] == 0xFFFFFFFF
    if "pd_row_sat" in FUNCS:
        assert lib.pd_row_sat(1 << 63, 1, 32, cnt) == I32_MIN and cnt[0] == 0xFFFFFFFF


# --------------------------------------------- edge grid under sanitizers
OPS = ["mul", "floor_shift", "round_shift", "sat", "requantize", "shl", "hi16", "lo16", "mul16", "mac",
       "mac16", "mac_shl", "row_sat", "row_finish"]
E32 = [I32_MIN, I32_MIN + 1, -(1 << 16), -(1 << 15) - 1, -(1 << 15), -2, -1, 0, 1, 2, (1 << 15) - 1, 1 << 15,
       (1 << 16) - 1, I32_MAX - 1, I32_MAX]
E16 = [-(1 << 15), -(1 << 15) + 1, -1, 0, 1, (1 << 15) - 1, 1 << 15]
E64 = [I64_MIN, I64_MIN + 1, -(1 << 62), I32_MIN - 1, I32_MIN, -1, 0, 1, I32_MAX, I32_MAX + 1, 1 << 62,
       I64_MAX - 1, I64_MAX]
EU64 = [0, 1, (1 << 32) - 1, 1 << 63, (1 << 63) - 1, U64 - 1, U64]


def edge_grid():
    """(op, a, b, c, d, expected result, expected counter) for every primitive."""
    g = []
    for c, x in itertools.product(E32, E32):
        g.append(("mul", c, x, 0, 0, o_mul(c, x), 0))
    for a, s in itertools.product(E64, [0, 1, 2, 15, 16, 31, 32, 61, 62, 63]):
        g.append(("floor_shift", a, s, 0, 0, o_shift(a, s, FLOOR), 0))
    for a, s in itertools.product(E64, [1, 2, 31, 32, 61, 62]):
        if a + (1 << (s - 1)) <= I64_MAX:
            g.append(("round_shift", a, s, 0, 0, o_shift(a, s, TIES_UP), 0))
    for v, w in itertools.product(E64, [2, 3, 16, 24, 31, 32]):
        g.append(("sat", v, w, 0, 0, *o_sat(v, w)))
    for v, ff, ft, w in itertools.product(E32, [0, 1, 16, 31], [0, 1, 16, 31], [2, 16, 32]):
        g.append(("requantize", v, ff, ft, w, *o_requantize(v, ff, ft, w)))
    for v, s in itertools.product(E32, [0, 1, 16, 31]):
        g.append(("shl", v, s, 0, 0, o_shl(v, s), 0))
    for v in E32:
        g.append(("hi16", v, 0, 0, 0, o_shift(v, 16, FLOOR), 0))
        g.append(("lo16", v, 0, 0, 0, v & 0xFFFF, 0))
    for c, x in itertools.product(E16, E32):
        g.append(("mul16", c, x, 0, 0, o_mul(c, x), 0))
    for acc, c, x in itertools.product(EU64, E32[::3], E32[::2]):
        g.append(("mac", acc, c, x, 0, o_mac(acc, c, x), 0))
    for acc, c, x in itertools.product(EU64, E16, E32[::2]):
        g.append(("mac16", acc, c, x, 0, o_mac(acc, c, x), 0))
    for acc, x, s in itertools.product(EU64, E32[::2], [0, 1, 30, 31, 32, 62]):
        g.append(("mac_shl", acc, x, s, 0, o_mac_shl(acc, x, s), 0))
    for w, s in itertools.product([2, 16, 31, 32], [1, 2, 16, 29, 30]):
        if w + s > 62:
            continue
        t0 = (1 << (w - 1 + s)) + (1 << (s - 1))
        lim = (1 << 63) - 1 - t0
        for S in (-lim, -(1 << (w - 1 + s)) - 1, -(1 << (w - 1 + s)), -1, 0, 1, (1 << (w - 1 + s)) - 1,
                  1 << (w - 1 + s), lim):
            g.append(("row_sat", (t0 + S) & U64, s, w, 0, *o_row(S, s, w)))
    for w, s in itertools.product([2, 16, 32], [1, 2, 31, 32, 62]):
        t0 = (1 << 63) + (1 << (s - 1))
        for S, x in itertools.product((1 - t0, -1, 0, 1, U64 - t0), (-(1 << (w - 1)), 0, (1 << (w - 1)) - 1)):
            g.append(("row_finish", t0 + S, s, w, x, *o_row(S, s, w, x)))
    return [r for r in g if f"pd_{r[0]}" in FUNCS]


def _u64(v):
    return v & U64


@pytest.mark.parametrize("split", [0, 1])
@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_edge_grid_under_sanitizers(tmp_path, cc, split):
    why = rc.sanitizer_missing(cc)
    if why:
        if rc.in_ci():
            pytest.fail(why)
        pytest.skip(why)
    grid = edge_grid()
    assert len(grid) > 2000
    exe = rc.compile_exe([rc.CDIR / "prim_vectors.c"], tmp_path / "prim", [runtime_dir()], cc,
                         rc.san_flags(cc), [f"PD_SPLIT_MUL={split}"] + [f"PD_HAVE_{n}=1" for n in FUNCS])
    fin, fout = tmp_path / "in.bin", tmp_path / "out.bin"
    recs = [struct.pack("<B7xQQQQ", OPS.index(op), _u64(a), _u64(b), _u64(c), _u64(d))
            for op, a, b, c, d, _, _ in grid]
    fin.write_bytes(b"PDP1" + struct.pack("<I", len(recs)) + b"".join(recs))
    r = subprocess.run([str(exe), str(fin), str(fout)], capture_output=True, text=True, env=rc.sanitizer_env(),
                       timeout=120)
    assert r.returncode == 0 and r.stderr == "", r.stderr[-3000:]
    buf = fout.read_bytes()
    assert buf[:4] == b"PDQ1" and len(buf) == 4 + 16 * len(grid)
    bad = []
    for i, (op, a, b, c, d, want, want_cnt) in enumerate(grid):
        got, cnt = struct.unpack_from("<QI", buf, 4 + 16 * i)
        unsigned = op in ("mac", "mac16", "mac_shl")
        got = got if unsigned else (got - (1 << 64) if got >> 63 else got)
        if got != want or cnt != want_cnt:
            bad.append((op, a, b, c, d, got, want, cnt, want_cnt))
    assert not bad, bad[:10]
