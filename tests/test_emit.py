"""emit: folder contents, C hygiene (strict flags, no floating point,
literals, sanitized comments), determinism, atomic write, selftest, CMake.

The designs come from ``synthetic.py`` (a helper module); the ``emitted``
fixture from ``conftest.py``.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from pydesign.codegen import emit
from pydesign.codegen import artifact
from pydesign.verify.check import STRICT_FLAGS, compile_c
from pydesign.errors import DesignError
from pydesign.core.fixedpoint import int_range, to_fixed
from pydesign.resources import runtime_dir

from synthetic import EDGE, FUSER_TOML, REPO, VARIANTS, real_result, reduced, synthetic_result


def test_edge_cases_one_mode_and_no_input(tmp_path):
    from pydesign.verify.check import check

    for name, kw in EDGE.items():
        out = emit.write(reduced(synthetic_result(coef_width=16, kind="random"), **kw), tmp_path / name)
        h = (out / "fuser.h").read_text()
        assert ("#define FUSER_N_MODES 1" in h) == (name == "onemode")
        assert ("#define FUSER_N_INPUTS 0" in h) == (name == "noinput")
        exe = cc_strict(tmp_path, [out / "test" / "fuser_selftest.c", out / "fuser.c"], f"{name}_st")
        assert subprocess.run([str(exe)], capture_output=True).returncode == 0
        rep = check(out, n_random=5000)
        assert rep.ok, rep.verdict


def cc_strict(tmp: Path, sources, out_name="a.out", cc="gcc", link=True, extra=()):
    return compile_c(sources, tmp / out_name, [], STRICT_FLAGS + list(extra), cc=cc, link=link)


# ---------------------------------------------------------------- tests
def test_folder_layout_and_runtime_copy(emitted):
    out = emitted("phys16")
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == ["design.json", "fuser.c", "fuser.h", "pd_fixed.h", "test/fuser_selftest.c"]
    assert (out / "pd_fixed.h").read_bytes() == (runtime_dir() / "pd_fixed.h").read_bytes()


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_no_floating_point_heap_or_foreign_includes(emitted, variant):
    out = emitted(variant)
    for name in ("fuser.h", "fuser.c", "pd_fixed.h"):
        text = (out / name).read_text()
        assert not re.search(r"\bfloat\b|\bdouble\b", text), name
        assert not re.search(r"\b(malloc|calloc|realloc|free|alloca)\b", text), name
        incs = set(re.findall(r'#include\s*([<"][^>"]+[>"])', text))
        assert incs <= {"<stdint.h>", "<stddef.h>", '"pd_fixed.h"', '"fuser.h"'}, (name, incs)
    c = (out / "fuser.c").read_text()
    assert "int16_t fuser_coef" in c if "16" in variant else "int32_t fuser_coef" in c


def _compilers():
    yield "gcc"
    if shutil.which("clang"):
        yield "clang"
    else:
        yield pytest.param("clang", marks=pytest.mark.skip(reason="clang not installed"))


@pytest.mark.parametrize("cc", list(_compilers()))
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_strict_flags_compile_and_selftest_passes(emitted, tmp_path, cc, variant):
    out = emitted(variant)
    cc_strict(tmp_path, [out / "fuser.c"], "fuser.o", cc=cc, link=False)
    exe = cc_strict(tmp_path, [out / "test" / "fuser_selftest.c", out / "fuser.c"], "selftest", cc=cc)
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "200 steps OK" in r.stdout


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_selftest_clean_under_sanitizers(emitted, tmp_path, variant):
    """UBSan would flag any signed overflow or bad shift on the vector."""
    out = emitted(variant)
    try:
        exe = cc_strict(tmp_path, [out / "test" / "fuser_selftest.c", out / "fuser.c"], "st",
                        extra=["-fsanitize=undefined,address", "-fno-sanitize-recover=all"])
    except DesignError as e:
        pytest.skip(f"no sanitizer runtime: {e}")
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and not r.stderr, r.stdout + r.stderr


def test_observer_needs_no_fpu(emitted, tmp_path):
    """-mgeneral-regs-only (x86/aarch64 gcc) rejects any floating point."""
    probe = subprocess.run(["gcc", "-mgeneral-regs-only", "-x", "c", "-c", "-o", os.devnull, "-"],
                           input="int f(int x){return x;}\n", capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("gcc has no -mgeneral-regs-only on this target")
    for v in ("phys16", "rand32"):
        cc_strict(tmp_path, [emitted(v) / "fuser.c"], f"{v}.o", link=False, extra=["-mgeneral-regs-only"])


@pytest.mark.skipif(not shutil.which("arm-none-eabi-gcc"), reason="arm-none-eabi-gcc not installed")
@pytest.mark.parametrize("cpu", ["cortex-m0", "cortex-m4"])
def test_cross_compiles_for_cortex_m(emitted, tmp_path, cpu):
    for v in ("phys16", "rand32"):
        cc_strict(tmp_path, [emitted(v) / "fuser.c"], f"{v}.o", cc="arm-none-eabi-gcc", link=False,
                  extra=[f"-mcpu={cpu}", "-mthumb", "-ffreestanding"])


def test_selftest_detects_a_wrong_coefficient(emitted, tmp_path):
    out = emitted("phys32")
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    c = (bad / "fuser.c").read_text()
    m = re.compile(r"\{ (-?\d+), ").search(c, c.index("fuser_coef["))  # mode 0, row 0, v[0]
    c = c[:m.start(1)] + str(int(m.group(1)) + 1) + c[m.end(1):]
    (bad / "fuser.c").write_text(c)
    exe = cc_strict(tmp_path, [bad / "test" / "fuser_selftest.c", bad / "fuser.c"], "selftest")
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "FAILED" in r.stdout


def test_render_is_deterministic_across_processes(tmp_path):
    res = synthetic_result(coef_width=16, kind="random")
    a, b = emit.render(res), emit.render(res)
    assert a == b
    digest = hashlib.sha256(json.dumps(a, sort_keys=True).encode()).hexdigest()
    code = ("import sys, json, hashlib; sys.path.insert(0, %r)\n"
            "from synthetic import synthetic_result\nfrom pydesign.codegen import emit\n"
            "a = emit.render(synthetic_result(coef_width=16, kind='random'))\n"
            "print(hashlib.sha256(json.dumps(a, sort_keys=True).encode()).hexdigest())") % str(REPO / "tests")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       env={**os.environ, "PYTHONHASHSEED": "12345"})
    assert r.stdout.strip() == digest
    w1, w2 = emit.write(res, tmp_path / "w1"), emit.write(res, tmp_path / "w2")
    for p in w1.rglob("*"):
        if p.is_file():
            assert p.read_bytes() == (w2 / p.relative_to(w1)).read_bytes()


def test_header_documents_formats_modes_certificate(emitted):
    out = emitted("phys32")
    h = (out / "fuser.h").read_text()
    res = synthetic_result(**VARIANTS["phys32"])
    assert res.spec_hash in h and "synthetic.toml" in h
    assert "UNCERTIFIED" not in h and "#define FUSER_CERTIFIED 1" in h
    for s in ("Q20", "Q16", "pd_fixed.h", "offset 0", "rho_hat", "#define FUSER_MODE_STANDBY 0",
              "#define FUSER_MODE_PRINTING 1", "#define FUSER_N_INPUTS 2", "#define FUSER_U_AMBIENT 1",
              "#define FUSER_ERR_MODE (-1)", "#define FUSER_TEMP_ONE 65536", "FUSER_U0_FROM_W(x)",
              "void fuser_init(fuser_state_t *s, int32_t y0);",
              "int fuser_step(fuser_state_t *s, uint8_t mode, const int32_t *u, int32_t y);",
              "int32_t fuser_estimate(const fuser_state_t *s);"):
        assert s in h, s
    assert "(-2147483647 - 1)" in (emitted("rand32") / "fuser.c").read_text()
    assert "(-32767 - 1)" in (emitted("rand16") / "fuser.c").read_text()
    assert "#define FUSER_AMBIENT_CONST ((int32_t)1507328)" in (emitted("phys16") / "fuser.h").read_text()


def test_header_design_facts_compile_and_match(emitted, tmp_path):
    """Sampling period, realization, hash and certified bounds are macros
    with the values of design.json (issue 12, item 4), usable from C."""
    out = emitted("phys32")
    doc = json.loads((out / "design.json").read_text())
    prog = tmp_path / "facts.c"
    prog.write_text('#include <stdio.h>\n#include <string.h>\n#include "fuser.h"\nint main(void)\n{\n'
                    '    printf("%lu %d %s %lu %ld %ld\\n", (unsigned long)FUSER_TS_US, FUSER_REALIZATION_DELTA,'
                    ' FUSER_SPEC_HASH, (unsigned long)FUSER_SPEC_HASH32, (long)FUSER_X0_BOUND_Q,'
                    ' (long)FUSER_EST_ERROR_BOUND_Q);\n    return 0;\n}\n')
    exe = compile_c([prog], tmp_path / "facts", [out], STRICT_FLAGS, link=True)
    ts, delta, h, h32, x0, eq = subprocess.run([str(exe)], capture_output=True, text=True,
                                                check=True).stdout.split()
    assert int(ts) == round(doc["Ts"] * 1e6)
    assert int(delta) == (doc["quantized"]["realization"] == "delta")
    assert h == doc["spec_hash"] and int(h32) == int(doc["spec_hash"][:8], 16)
    f0, b0 = doc["states"][0]["frac_bits"], doc["quantized"]["state_bound"][0]
    assert int(x0) * 2.0 ** -f0 >= b0 > (int(x0) - 1) * 2.0 ** -f0          # rounded up, in Q(f_x[0])
    e = doc["certificate"]["estimate_error_bound"]
    assert int(eq) * 2.0 ** -16 >= e > (int(eq) - 1) * 2.0 ** -16


def test_c_int_literals():
    assert emit.c_int(-(1 << 31)) == "(-2147483647 - 1)"
    assert emit.c_int(-(1 << 15), 16) == "(-32767 - 1)"
    assert emit.c_int(-(1 << 63), 64) == "(-INT64_C(9223372036854775807) - 1)"
    assert emit.c_int(5, 64) == "INT64_C(5)" and emit.c_int(-7) == "-7"
    with pytest.raises(ValueError):
        emit.c_int(1 << 31)


def test_conversion_macros_match_to_fixed(emitted, tmp_path):
    out = emitted("phys32")
    vals = [0.0, 25.5, -3.25, 199.99999, -0.5 / 65536, 1.5 / 65536, 1e-9]
    prog = tmp_path / "conv.c"
    prog.write_text('#include <stdio.h>\n#include "fuser.h"\nint main(void)\n{\n'
                    + "".join(f'    printf("%ld %ld\\n", (long)FUSER_TEMP_FROM_C({v!r}), '
                              f'(long)FUSER_U0_FROM_W({v!r}));\n' for v in vals)
                    + '    printf("%d\\n", FUSER_TEMP_TO_C(FUSER_TEMP_ONE * 3) == 3.0);\n    return 0;\n}\n')
    exe = compile_c([prog], tmp_path / "conv", [out], STRICT_FLAGS, link=True)
    lines = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    got = [int(t) for t in lines[:-1]]
    assert got == [f(v) for v in vals for f in (lambda x: to_fixed(x, 16), lambda x: to_fixed(x, 16))]
    assert lines[-1] == "1"


def test_comment_text_is_sanitized(tmp_path):
    s = emit.comment_text("a */ b /* c\nd \u00e9 ??/ e\\ float double */*/")
    assert "*/" not in s and "/*" not in s and "\n" not in s and "??" not in s and "\\" not in s
    assert s.isascii() and not re.search(r"\bfloat\b|\bdouble\b", s)
    evil = synthetic_result(spec_name="ev*/il\n#error boom /* \u00fc??/.toml")
    out = emit.write(evil, tmp_path / "out")
    h = (out / "fuser.h").read_text()
    assert "#error" in h and "\n#error" not in h        # still inside the comment
    cc_strict(tmp_path, [out / "fuser.c"], "x.o", link=False)


def test_mode_macro_collisions_refused():
    with pytest.raises(DesignError, match="collide"):
        emit.render(synthetic_result(mode_names=("Print", "print")))


def test_emit_refuses_uncertified(tmp_path):
    res = synthetic_result(certified=False)
    with pytest.raises(DesignError, match="not certified") as e:
        emit.write(res, tmp_path / "out")
    assert "\n" not in str(e.value)
    assert "mode printing: rho_hat^2 P - F'PF not positive definite" in str(e.value)   # the reason
    assert not (tmp_path / "out").exists()
    out = emit.write(res, tmp_path / "out", allow_uncertified=True)
    h = (out / "fuser.h").read_text()
    assert "UNCERTIFIED" in h.split("*/")[0][:1200] and "#define FUSER_CERTIFIED 0" in h
    assert artifact.load(out).doc["certificate"]["certified"] is False


def test_atomic_write(tmp_path, monkeypatch):
    res = synthetic_result()
    out = tmp_path / "out"
    real = emit.render_template

    def failing(name, ctx):
        if name == "selftest.c.j2":
            raise RuntimeError("boom")
        return real(name, ctx)
    monkeypatch.setattr(emit, "render_template", failing)
    with pytest.raises(RuntimeError):
        emit.write(res, out)
    assert list(tmp_path.iterdir()) == []            # nothing, not even a temp folder
    monkeypatch.setattr(emit, "render_template", real)
    emit.write(res, out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}

    # a failure while writing the files leaves the previous folder intact
    real_open = open

    def bad_open(path, *a, **k):
        if str(path).endswith("design.json"):
            raise OSError("disk full")
        return real_open(path, *a, **k)
    monkeypatch.setattr("builtins.open", bad_open)
    with pytest.raises(OSError):
        emit.write(synthetic_result(coef_width=16), out)
    monkeypatch.setattr("builtins.open", real_open)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]

    emit.write(synthetic_result(coef_width=16), out)  # replaces a previous output
    assert "int16_t fuser_coef" in (out / "fuser.c").read_text()
    other = tmp_path / "precious"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(DesignError, match="refusing"):
        emit.write(res, other)
    assert (other / "notes.txt").read_text() == "keep"


def test_design_json_contents(emitted):
    doc = artifact.load(emitted("phys32")).doc
    assert doc["prefix"] == "fuser" and doc["files"]["source"] == "fuser.c"
    assert [i["name"] for i in doc["inputs"]] == ["lamp", "ambient"]
    assert doc["inputs"][0] == {"name": "lamp", "unit": "W", "frac_bits": 16, "lsb": 2.0 ** -16, "offset": 0,
                                "range": [0.0, 1200.0], "range_q": [0, 1200 << 16]}
    md = doc["modes"][1]
    for key in ("A", "B", "Phi", "Gamma", "L", "F", "G", "eig", "coef", "shift", "acc_bound", "certificate"):
        assert key in md
    assert len(md["eig"][0]) == 2 and doc["certificate"]["certified"] is True
    assert doc["design"]["warnings"] and doc["spec_hash"]


def test_too_wide_tables_are_refused():
    res = synthetic_result(coef_width=32, kind="random", ambient_runtime=True)
    q = res.quantized
    coef = q.coef.copy()
    coef[1, 2, :] = int_range(32)[1]                 # sum |c| * 2^31 > 2^63
    with pytest.raises(DesignError, match="overflow"):
        emit.render(replace(res, quantized=replace(q, coef=coef)))


def _cmake_build(tmp_path, *defs):
    b = tmp_path / "build"
    for cmd in (["cmake", "-S", str(REPO), "-B", str(b), *defs],
                ["cmake", "--build", str(b)], ["ctest", "--test-dir", str(b), "--output-on-failure"]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, " ".join(cmd) + "\n" + r.stdout + r.stderr
    return r.stdout


@pytest.mark.skipif(not shutil.which("cmake"), reason="cmake not installed")
def test_cmake_with_pregenerated_folder(emitted, tmp_path):
    log = _cmake_build(tmp_path, f"-DPYDESIGN_GENERATED_DIR={emitted('rand16')}")
    assert "100% tests passed" in log


@pytest.mark.skipif(not shutil.which("cmake"), reason="cmake not installed")
def test_cmake_generates_from_spec(tmp_path):
    if not (REPO / "pydesign" / "cli.py").is_file():
        pytest.skip("pydesign CLI not available yet")
    real_result()                                    # skips while the pipeline cannot build it
    log = _cmake_build(tmp_path, f"-DPYDESIGN_PYTHON={sys.executable}")
    assert "100% tests passed" in log


def test_real_pipeline_output_identical_across_processes(tmp_path):
    """``generate`` in a fresh process with a fixed hash seed writes byte for
    byte what this process (another hash seed) writes from the same design
    file: ``emit.write`` of ``pipeline.build``, the two calls ``generate``
    makes (one subprocess: the in-process build is shared with other tests)."""
    emit.write(real_result(), tmp_path / "g0")
    seed = "999" if os.environ.get("PYTHONHASHSEED") == "1" else "1"
    subprocess.run([sys.executable, "-m", "pydesign", "generate", str(FUSER_TOML), "--out", str(tmp_path / "g1")],
                   check=True, capture_output=True, env={**os.environ, "PYTHONHASHSEED": seed})
    files = sorted(p.relative_to(tmp_path / "g0") for p in (tmp_path / "g0").rglob("*") if p.is_file())
    assert len(files) == 5
    for f in files:
        assert (tmp_path / "g0" / f).read_bytes() == (tmp_path / "g1" / f).read_bytes(), f


def test_real_pipeline_emits_and_selftest_passes(tmp_path):
    res = real_result()
    out = emit.write(res, tmp_path / "out")
    p = res.prefix
    exe = cc_strict(tmp_path, [out / "test" / f"{p}_selftest.c", out / f"{p}.c"], "selftest")
    assert subprocess.run([str(exe)], timeout=60).returncode == 0
