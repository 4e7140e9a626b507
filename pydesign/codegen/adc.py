"""Raw sensor ADC counts -> the observer's sensor input ``y`` in Q(f_T):
the integer constants of ``<PREFIX>_Y_FROM_ADC(counts)`` (generated header)
and their Python mirror.

``[sensor.adc]`` declares a linear ADC: ``bits`` (counts ``0 .. 2^bits - 1``)
and ``span = [T0, T1]``, the temperatures [degC] at count 0 and at full
scale ``2^bits - 1`` (``T1 < T0`` for a falling characteristic). The exact
value is ``y*(c) = (T0 + (T1 - T0) c / (2^bits - 1)) 2^f_T``. With
``c' = c`` (rising) or ``c' = FULL - c`` (falling), the slope ``K`` is
non-negative and the C code computes, in uint64 only (no signed
overflow, no shift of a negative value)::

    y = (int32_t)((int64_t)((K c' + Z) >> S) - B)

``K = round(|T1 - T0| 2^(f_T + S) / FULL)``, ``Z = round(base 2^(f_T + S))
+ 2^(S-1) + B 2^S`` (``base`` the temperature at ``c' = 0``; ``B >= 0``
makes ``Z`` non-negative). That is ``floor(y* + 1/2 + e)``, the nearest
integer with ties up, up to ``|e| <= (FULL + 1) / 2^(S+1)`` LSB (stated in
the header, about 1e-6 LSB): only an exact value within ``|e|`` of a tie
can round the other way. Counts above full scale are clamped to it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

from ..errors import DesignError

INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1


@dataclass(frozen=True)
class AdcConversion:
    """Constants of the counts -> Q(f_T) conversion (see the module docstring).

    bits : int, full : int = 2^bits - 1, falling : bool (c' = full - c),
    K, Z, S, B : int, f_T : int, span : (T0, T1) [degC], err_lsb : float,
    the bound on ``|e|`` [LSB of Q(f_T)], y0, y_full : int, y at count 0
    and at full scale."""

    bits: int
    full: int
    falling: bool
    K: int
    Z: int
    S: int
    B: int
    f_T: int
    span: tuple
    err_lsb: float
    y0: int
    y_full: int


def conversion(bits: int, span, f_T: int) -> AdcConversion:
    """Choose ``S`` as large as the uint64 sum allows (``K FULL + Z < 2^63``)
    and the integer constants for it. Raises DesignError when a converted
    value would not fit the int32 sensor input."""
    t0, t1 = Fraction(float(span[0])), Fraction(float(span[1]))
    full = (1 << int(bits)) - 1
    scale = Fraction(1 << f_T) if f_T >= 0 else Fraction(1, 1 << -f_T)
    for t in (t0, t1):
        y = math.floor(t * scale + Fraction(1, 2))
        if not INT32_MIN <= y <= INT32_MAX:
            raise DesignError(f"[sensor.adc] span end {float(t):g} degC is {y} in the sensor input's "
                              f"Q{f_T}: it does not fit int32; narrow the span")
    falling = t1 < t0
    base, slope = (t1, (t0 - t1) / full) if falling else (t0, (t1 - t0) / full)
    for S in range(62, 0, -1):
        K = round(slope * scale * (1 << S))
        Z0 = round(base * scale * (1 << S)) + (1 << (S - 1))
        B = max(0, -(Z0 // (1 << S)))          # Z0 + B 2^S >= 0
        Z = Z0 + B * (1 << S)
        if K * full + Z < (1 << 63) and B <= (1 << 32):
            break
    else:   # unreachable for int32-fitting ends: S = 1 needs only |y| < 2^61
        raise DesignError("[sensor.adc]: no uint64 conversion constants found")
    conv = AdcConversion(bits=int(bits), full=full, falling=falling, K=K, Z=Z, S=S, B=B, f_T=int(f_T),
                         span=(float(span[0]), float(span[1])), err_lsb=(full + 1) / 2.0 ** (S + 1),
                         y0=0, y_full=0)
    return AdcConversion(**{**conv.__dict__, "y0": y_from_adc(conv, 0), "y_full": y_from_adc(conv, full)})


def y_from_adc(conv: AdcConversion, counts: int) -> int:
    """Python mirror of the generated ``<prefix>_y_from_adc`` (same integers)."""
    c = min(int(counts), conv.full)
    if conv.falling:
        c = conv.full - c
    return ((conv.K * c + conv.Z) >> conv.S) - conv.B


def header_context(result) -> dict | None:
    """Template numbers of the header's ADC block, or None without ``[sensor.adc]``."""
    adc = getattr(result, "adc", None)
    if adc is None:
        return None
    conv = conversion(adc.bits, adc.span, int(result.quantized.f_T))
    return {"bits": conv.bits, "full": str(conv.full), "falling": conv.falling,
            "K": f"UINT64_C({conv.K})", "Z": f"UINT64_C({conv.Z})", "S": str(conv.S),
            "B": f"INT64_C({conv.B})" if conv.B else None, "t0": repr(conv.span[0]), "t1": repr(conv.span[1]),
            "err": f"{conv.err_lsb:.1e}", "y0": str(conv.y0), "y_full": str(conv.y_full)}
