"""The fixed-point arithmetic contract (Python side).

This module and ``c_runtime/pd_fixed.h`` state the same contract; each
points to the other. Change one, change both: ``tests/test_fixedpoint.py``
checks the two against each other and against apytypes as an independent
oracle.

An integer ``q`` in format Q(f) stands for ``q * 2**-f``.

* product: ``c * x`` exact (C: int32 x int32 -> int64, ``pd_mul``).
* accumulate: exact sum in int64. Every row satisfies
  ``acc_bound = sum |c_j| * max|x_j| + 2**(s-1) <= INT64_MAX``
  (:func:`acc_bound` over :func:`operand_max`; the quantizer chooses the
  tables so, ``emit`` re-proves it), so the int64 accumulator of the C code
  never overflows and Python ints (or numpy int64) give the same value.
* rounding: ``round_shift(acc, s) = floor((acc + 2**(s-1)) / 2**s)``,
  ``1 <= s <= 62``: round to nearest, ties toward +inf (apytypes ``RND``).
* saturation: ``saturate(v, w)`` clamps to ``[-2**(w-1), 2**(w-1) - 1]``
  and reports whether it clamped (C counts clamps in the state, saturating
  at ``UINT32_MAX``).
* change of binary point: ``requantize(v, f_from, f_to, w)``: rounded
  right shift when ``f_from > f_to``, exact multiplication by ``2**(f_to -
  f_from)`` otherwise, then saturation to ``w`` bits.

Innovation form (``[fixed_point] scaling = "split"``, pd_fixed.h same
section name): the operand after the heaters is :func:`innovation`
``sat32(y - x_s 2**d)`` and a coefficient may carry an exponent, ``c *
2**t`` (``|c| <= 2**15``, ``0 <= t <= 16``): an exact int32, so the product
and the accumulator bound above are the contract's (``pd_mac_exp``).

Fast row form and ARMv6-M split multiplies (``pd_fixed.h``, same section
names): the generated step computes the SAME values as the contract with a
wrapping uint64 accumulator and offsets (:func:`row_sat_a`,
:func:`row_finish_b`) and, on Cortex-M0/M0+, with exact 16-bit-half
products (:func:`hi16`, :func:`lo16`, :func:`mul16`). The products stay
exact, so :func:`reference.run_fixed` is the model of every variant; the
mirrors below exist for the tests that check the equivalence
(``tests/test_target.py``) and for ``emit.step_plan``'s proofs
(:func:`form_a_bound`, :func:`row_init_a`, :func:`row_init_b`).
"""
from __future__ import annotations

import numpy as np

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
INT64_MAX = (1 << 63) - 1
UINT32_MAX = (1 << 32) - 1


def int_range(width: int) -> tuple[int, int]:
    """Smallest and largest two's-complement integer of ``width`` bits."""
    return -(1 << (width - 1)), (1 << (width - 1)) - 1


def round_shift(acc, s: int):
    """``floor((acc + 2**(s-1)) / 2**s)`` for int or int64 arrays, ``s >= 1``.

    Python's and numpy's ``>>`` on signed integers is a floor shift, the
    same value as the C runtime's ``pd_floor_shift`` (which avoids shifting
    negative numbers)."""
    if s < 1 or s > 62:
        raise ValueError(f"shift {s} outside 1..62")
    return (acc + (1 << (s - 1))) >> s


def saturate(v: int, width: int) -> tuple[int, bool]:
    """Clamp ``v`` to ``width`` bits; return ``(value, clamped)``."""
    lo, hi = int_range(width)
    if v > hi:
        return hi, True
    if v < lo:
        return lo, True
    return v, False


def saturate_array(v: np.ndarray, width: int) -> tuple[np.ndarray, int]:
    """Vector form of :func:`saturate`; returns the clamped int64 array and
    the number of clamped elements."""
    lo, hi = int_range(width)
    n = int(np.count_nonzero((v > hi) | (v < lo)))
    return np.clip(v, lo, hi), n


def requantize(v: int, f_from: int, f_to: int, width: int) -> tuple[int, bool]:
    """Move ``v`` from Q(f_from) to Q(f_to), rounded and saturated (C:
    ``pd_requantize``)."""
    if f_from > f_to:
        return saturate(round_shift(int(v), f_from - f_to), width)
    return saturate(int(v) * (1 << (f_to - f_from)), width)


def innovation(y: int, xs: int, d: int) -> tuple[int, bool]:
    """``sat32(y - xs * 2**d)`` and whether it clamped (C: ``pd_innov``),
    ``0 <= d <= 31``: the innovation operand of the split scaling."""
    if not 0 <= d <= 31:
        raise ValueError(f"innovation shift {d} outside 0..31")
    return saturate(int(y) - int(xs) * (1 << d), 32)


def operand_max(n_states: int, n_other: int, state_width: int, ambient_const: int | None = None) -> list[int]:
    """Largest ``|v_j|`` of the operand vector ``v = [xa (n_states), u, y,
    a]`` (``n_other`` = m + 2 entries after the states): ``2**(w-1)`` for a
    state, ``2**31`` for an int32 input; a constant ambient
    (``ambient_const``, not None) is its own magnitude."""
    vmax = [1 << (state_width - 1)] * n_states + [1 << 31] * n_other
    if ambient_const is not None:
        vmax[-1] = abs(int(ambient_const))
    return vmax


def acc_bound(coefs, vmax, s: int) -> int:
    """Worst-case ``|acc|`` plus the rounding bias of one row:
    ``sum_j |c_j| vmax_j + 2**(s-1)`` (exact Python int); the contract needs
    it ``<= INT64_MAX`` (pd_fixed.h "accumulate")."""
    return sum(abs(int(c)) * v for c, v in zip(coefs, vmax)) + (1 << (s - 1))


def form_a_bound(rows, vmax, s: int, w: int, delta: bool) -> int:
    """Largest true value of a form-A accumulator (pd_fixed.h "Fast row
    form") over the modes' rows ``rows`` [mode][j]: :func:`row_init_a`
    plus the largest ``sum_j |c_j| vmax_j``, plus ``2**(w-1+s)`` for the
    delta realization's state term. Form A is valid when ``w + s <= 62`` and
    this is ``<= INT64_MAX``."""
    worst = max(sum(abs(int(c)) * v for c, v in zip(r, vmax)) for r in rows)
    return worst + row_init_a(s, w) + ((1 << (w - 1 + s)) if delta else 0)


def to_fixed(x: float, frac_bits: int, width: int = 32) -> int:
    """Physical value -> nearest integer in Q(frac_bits), saturated. Used
    for inputs only (the C macros do the same with round-half-up)."""
    import math

    q = math.floor(x * (2.0 ** frac_bits) + 0.5)
    return saturate(q, width)[0]


def to_fixed_array(x: np.ndarray, frac_bits: int, width: int = 32) -> np.ndarray:
    """:func:`to_fixed` of every element of the float array ``x`` (int64,
    the same values: the same float product and ``floor(. + 1/2)``, then the
    clamp; x finite)."""
    lo, hi = int_range(width)
    q = np.floor(np.asarray(x, dtype=np.float64) * (2.0 ** frac_bits) + 0.5)
    return np.clip(q, lo, hi).astype(np.int64)


# ------------------------------------------- fast row form (pd_fixed.h mirror)
U64 = (1 << 64) - 1


def hi16(v: int) -> int:
    """``pd_hi16``: floor(v / 2**16), in [-2**15, 2**15)."""
    return int(v) >> 16


def lo16(v: int) -> int:
    """``pd_lo16``: v - 2**16 hi16(v), in [0, 2**16)."""
    return int(v) & 0xFFFF


def mul16(c: int, x: int) -> int:
    """``pd_mul16`` on ARMv6-M: 2**16 (c hi16(x)) + c lo16(x), each partial
    product a 32-bit value; equals c * x for |c| <= 2**15."""
    p1, p2 = c * hi16(x), c * lo16(x)
    assert -(1 << 31) <= p1 < (1 << 31) and -(1 << 31) <= p2 < (1 << 31)
    return p1 * (1 << 16) + p2


def row_init_a(s: int, w: int) -> int:
    """Start value of a form-A row: 2**(w-1+s) + 2**(s-1)."""
    return (1 << (w - 1 + s)) + (1 << (s - 1))


def row_init_b(s: int) -> int:
    """Start value of a form-B row: 2**63 + 2**(s-1)."""
    return (1 << 63) + (1 << (s - 1))


def row_sat_a(acc_u: int, s: int, w: int) -> tuple[int, bool]:
    """``pd_row_sat`` on the wrapped uint64 ``acc_u`` (form A)."""
    acc_u &= U64
    if acc_u < (1 << (w + s)):
        return (acc_u >> s) - (1 << (w - 1)), False
    lo, hi = int_range(w)
    return (lo if acc_u >> 63 else hi), True


def row_finish_b(acc_u: int, s: int, w: int, x: int) -> tuple[int, bool]:
    """``pd_row_finish`` on the wrapped uint64 ``acc_u`` (form B)."""
    v = ((acc_u & U64) >> s) + (int(x) & U64) + ((1 << (w - 1)) - (1 << (63 - s)))
    v &= U64
    if v < (1 << w):
        return v - (1 << (w - 1)), False
    lo, hi = int_range(w)
    return (lo if v >> 63 else hi), True
