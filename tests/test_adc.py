"""[sensor.adc] -> <PREFIX>_Y_FROM_ADC(counts) in the generated header
(issue 12, item 4): through the real compiler (strict flags, cffi) over
every count of the ADC against the exact rational conversion, the header
unchanged without the declaration, and one-line errors for bad keys."""
from __future__ import annotations

import math
import uuid
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest

from pydesign.codegen import adc, emit
from pydesign.core import spec
from pydesign.errors import DesignError
from pydesign.verify.check import STRICT_FLAGS, compile_c, import_cffi
from synthetic import REPO, VARIANTS, synthetic_result

TOY = (REPO / "examples" / "toy.toml").read_text()


def exact_y(t0: float, t1: float, bits: int, f: int, c: int) -> int:
    """Nearest integer, ties up, of the exact (rational) linear map in Q(f)."""
    full = (1 << bits) - 1
    c = min(c, full)
    t = Fraction(t0) + (Fraction(t1) - Fraction(t0)) * c / full
    return math.floor(t * (1 << f) + Fraction(1, 2))


def compiled_all_counts(out, prefix: str, n: int, tmp):
    """y = <PREFIX>_Y_FROM_ADC(c) for c = 0..n-1 and two counts beyond full
    scale, computed by the compiled header (one C call)."""
    import cffi

    P = prefix.upper()
    src = tmp / "adc_all.c"
    src.write_text(f'#include "{prefix}.h"\n'
                   "void adc_all(uint32_t n, int32_t *y);\n"
                   "void adc_all(uint32_t n, int32_t *y)\n{\n"
                   f"    for (uint32_t c = 0; c < n; c++) y[c] = {P}_Y_FROM_ADC(c);\n"
                   f"    y[n] = {P}_Y_FROM_ADC(n);\n    y[n + 1] = {P}_Y_FROM_ADC(UINT32_MAX);\n}}\n")
    obj = compile_c([src], tmp / "adc_all.o", [out], STRICT_FLAGS + ["-fPIC"])
    name = f"_pd_adc_{uuid.uuid4().hex[:12]}"
    ffi = cffi.FFI()
    ffi.cdef("void adc_all(uint32_t n, int32_t *y);")
    ffi.set_source(name, "#include <stdint.h>\nvoid adc_all(uint32_t n, int32_t *y);\n",
                   extra_objects=[str(obj)])
    mod = import_cffi(ffi, name, tmp)
    y = np.zeros(n + 2, dtype=np.int32)
    mod.lib.adc_all(n, mod.ffi.from_buffer("int32_t[]", y, require_writable=True))
    return y.astype(np.int64)


@pytest.fixture(scope="module")
def base():
    return synthetic_result(**VARIANTS["phys16"])


@pytest.mark.parametrize("bits,span", [(12, [0.0, 300.0]), (12, [-40.0, 125.3]), (10, [150.0, -20.5])])
def test_y_from_adc_compiled_equals_exact_over_all_counts(base, tmp_path, bits, span):
    res = replace(base, adc=spec.SensorAdc(bits=bits, span=span))
    out = emit.write(res, tmp_path / "out")
    f = int(res.quantized.f_T)
    full = (1 << bits) - 1
    y = compiled_all_counts(out, res.prefix, full + 1, tmp_path)
    ref = np.array([exact_y(span[0], span[1], bits, f, c) for c in range(full + 1)] + [0, 0])
    ref[-2:] = ref[full]                                 # beyond full scale: clamped
    assert np.array_equal(y, ref), np.flatnonzero(y != ref)[:5]
    conv = adc.conversion(bits, span, f)
    assert [adc.y_from_adc(conv, c) for c in range(full + 1)] == list(ref[:-2])   # the Python mirror
    assert conv.err_lsb < 1e-4 and conv.K * conv.full + conv.Z < 1 << 63
    header = (out / f"{res.prefix}.h").read_text()
    assert f"#define {res.prefix.upper()}_ADC_BITS {bits}\n" in header and "float" not in header.split(
        "Sensor ADC")[1].split("#endif")[0] and "double" not in header


def test_header_unchanged_without_adc(base):
    """Without [sensor.adc] nothing of the ADC is emitted; with it the header
    gains exactly the ADC block (the rest byte-identical)."""
    plain = emit.render(base)
    with_adc = emit.render(replace(base, adc=spec.SensorAdc(bits=12, span=[0.0, 300.0])))
    h = f"{base.prefix}.h"
    assert "ADC" not in plain[h]
    a = with_adc[h].index("\n/* Sensor ADC")
    b = with_adc[h].index(f"#define {base.prefix.upper()}_Y_FROM_ADC(counts) ")
    b = with_adc[h].index("\n", b) + 1
    assert with_adc[h][:a] + with_adc[h][b:] == plain[h]
    assert {k: v for k, v in with_adc.items() if k != h} == {k: v for k, v in plain.items() if k != h}


def test_adc_out_of_int32_is_refused(base):
    with pytest.raises(DesignError, match="does not fit int32"):
        emit.render(replace(base, adc=spec.SensorAdc(bits=12, span=[0.0, 1e6])))


ADC_BAD = {
    "bits too small": ("bits = 1\nspan = [0.0, 300.0]", "bits"),
    "bits too large": ("bits = 32\nspan = [0.0, 300.0]", "bits"),
    "bits as float": ("bits = 12.0\nspan = [0.0, 300.0]", "bits"),
    "no span": ("bits = 12", "span"),
    "one-value span": ("bits = 12\nspan = [300.0]", "span"),
    "flat span": ("bits = 12\nspan = [25.0, 25.0]", "must differ"),
    "infinite span": ("bits = 12\nspan = [0.0, inf]", "span"),
    "typo": ("bit = 12\nspan = [0.0, 300.0]", "bit"),
}


@pytest.mark.parametrize("case", sorted(ADC_BAD))
def test_bad_adc_keys_are_one_line(case):
    body, needle = ADC_BAD[case]
    text = TOY.replace("[ambient]", f"[sensor.adc]\n{body}\n\n[ambient]")
    with pytest.raises(DesignError) as e:
        spec.parse(text, "x.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("x.toml: ") and needle in msg, msg


def test_adc_spec_parses_and_reaches_the_result():
    text = TOY.replace("[ambient]", "[sensor.adc]\nbits = 12\nspan = [0.0, 300.0]\n\n[ambient]")
    sp = spec.parse(text, "x.toml")
    assert sp.sensor.adc == spec.SensorAdc(bits=12, span=[0.0, 300.0])
    assert "adc" not in spec.parse(TOY).sensor.model_dump()      # the canonical dump is unchanged
    assert sp.sensor.model_dump()["adc"] == {"bits": 12, "span": [0.0, 300.0]}


@pytest.mark.parametrize("kind", ["thermal", "statespace"])
def test_init_template_adc_block_parses_when_uncommented(kind):
    from pydesign.resources import templates_dir

    text = (templates_dir() / f"init_{kind}.toml").read_text()
    assert "# [sensor.adc]" in text
    for key in ("[sensor.adc]", "bits = 12", "span = [-20.0, 300.0]"):
        text = text.replace(f"# {key}", key, 1)
    assert spec.parse(text, "t.toml").sensor.adc == spec.SensorAdc(bits=12, span=[-20.0, 300.0])
