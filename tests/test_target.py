"""target: Cortex-M cross-build, size report, emulated processor-in-the-loop
(target == host C == Python model), exact instruction counts, the fast row
form / ARMv6-M split multiplies against the contract, the float32 backend.

Cross tests skip with the reason when arm-none-eabi-gcc is missing, emulator
tests when unicorn/capstone are missing (CI installs both: .ci/run installs
gcc-arm-none-eabi, pyproject's test extra has unicorn and capstone)."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pydesign.codegen import artifact
from pydesign.verify import check, target
from pydesign.codegen import emit
from pydesign.core import fixedpoint as fx
from pydesign.verify.check import STRICT_FLAGS, HostObserver, compile_c, load_quantized
from pydesign.core.reference import run_fixed
import rel_common as rc
from synthetic import REPO, VARIANTS, real_result, reduced, synthetic_result

NO_CC = target.toolchain_missing()
NO_EMU = target.emulator_missing()
needs_cc = pytest.mark.skipif(NO_CC is not None, reason=str(NO_CC))
needs_emu = pytest.mark.skipif(NO_CC is not None or NO_EMU is not None, reason=str(NO_CC or NO_EMU))
PIL_STEPS = 10_000


def _uniform_shifts(res, value=None):
    """A synthetic design whose rows have one shift in every mode (the
    random tables then take the fast row forms, 16-bit ones without the
    ARMv6-M split: their coefficient sums are far above 65535); ``value``
    sets every shift (>= 31 with 32-bit states: form B)."""
    q = res.quantized
    shift = np.repeat(q.shift[:1], q.n_modes, axis=0) if value is None else np.full_like(q.shift, value)
    return replace(res, quantized=replace(q, shift=shift))


def _wide32():
    """32-bit coefficients, 16-bit states: row 0's high halves sum past 65536
    (XA of the ARMv6-M split goes to the uint64 XB), row 1 sits exactly on
    the 32-bit XA proof's edge (neg + pos = 65536); mode 1 varies both."""
    res = _uniform_shifts(synthetic_result(coef_width=32, kind="random", state_width=16, ambient_runtime=True))
    q = res.quantized
    coef = q.coef.copy()
    coef[:, 0, :3] = [fx.INT32_MAX, fx.INT32_MAX, fx.INT32_MIN]
    coef[1, 0, :3] = [-5, 12345678, fx.INT32_MIN]
    coef[:, 1, :] = 0
    coef[:, 1, :3] = [fx.INT32_MIN, fx.INT32_MAX, 65536]
    coef[1, 1, :3] = [-65536, fx.INT32_MAX, -1]
    return replace(res, quantized=replace(q, coef=coef))


# name -> result factory; "fuser16": examples/fuser.toml at 16-bit coefficients in
# its own realization (the sweep's pick: the flash goal is checked on it);
# "fuser32": 32-bit coefficients, delta form (the other realization)
DESIGNS = {
    "wide32": _wide32,
    "fuser16": lambda: real_result(coef_bits=16),
    "fuser32": lambda: real_result(coef_bits=32, realization="delta"),
    "rand32b": lambda: _uniform_shifts(synthetic_result(**VARIANTS["rand32"]), 33),
    "phys16": lambda: synthetic_result(**VARIANTS["phys16"]),
    "rand16u": lambda: _uniform_shifts(synthetic_result(**VARIANTS["rand16"])),
    "rand32u": lambda: _uniform_shifts(synthetic_result(**VARIANTS["rand32"])),
}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    cache = {}

    def get(name: str, backend: str = "fixed") -> Path:
        key = (name, backend)
        if key not in cache:
            cache[key] = emit.write(DESIGNS[name](), tmp_path_factory.mktemp(f"{name}_{backend}") / "out",
                                    allow_uncertified=True, backend=backend)
        return cache[key]
    return get


@pytest.fixture(scope="module")
def built(folder, tmp_path_factory):
    cache = {}

    def get(name: str, cpu: str, backend: str = "fixed", **kw):
        key = (name, cpu, backend, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = target.build(folder(name, backend), cpu,
                                      work_dir=tmp_path_factory.mktemp(f"{name}_{cpu}"), **kw)
        return cache[key]
    return get


@pytest.fixture(scope="module")
def hosts(folder):
    cache = {}

    def get(name: str, backend: str = "fixed", split: bool = False):
        key = (name, backend, split)
        if key not in cache:
            cache[key] = HostObserver(folder(name, backend), ["-DPD_SPLIT_MUL=1"] if split else [])
        return cache[key]
    return get


# ------------------------------------------------------------- cross-build
@needs_cc
@pytest.mark.parametrize("cpu", ["cortex-m0plus", "cortex-m3", "cortex-m4"])
@pytest.mark.parametrize("name", ["fuser16", "fuser32"])
def test_cross_build_fixed_has_no_soft_float(built, cpu, name):
    tb = built(name, cpu)
    rep = target.size_report(tb, measure_stack=False)
    assert rep.soft_float == () and not any(target.SOFT_FLOAT_RE.match(e) for e in rep.externals), rep.externals
    assert set(rep.externals) <= {"__aeabi_lmul", "__aeabi_llsl", "__aeabi_llsr", "__aeabi_lasr"}
    assert "__aeabi_lmul" not in rep.externals          # M0+: split multiplies at both word lengths
    assert rep.data == rep.bss == 0 and rep.flash == rep.text + rep.rodata > 0
    assert rep.state_size == 4 * (tb.artifact.n_states + 2)   # int32 x[n], uint32 sat_count, uint8 mode
    assert rep.stack_step is not None and rep.stack_qualifier == "static"
    assert f"{tb.prefix}_step" in rep.functions and rep.flash_linked >= rep.text + rep.rodata


@needs_cc
def test_soft_float_detection_positive_control(built):
    """The float32 backend compiled soft-float must list __aeabi_f* (the
    regex of the fixed-point check really matches), hard-float none."""
    soft = target.size_report(built("fuser16", "cortex-m0plus", "float32"), measure_stack=False)
    assert {"__aeabi_fadd", "__aeabi_fmul"} <= set(soft.soft_float)
    hard = target.size_report(built("fuser16", "cortex-m4f", "float32"), measure_stack=False)
    assert hard.externals == () and hard.soft_float == ()
    assert target.SOFT_FLOAT_RE.match("__aeabi_i2f") and target.SOFT_FLOAT_RE.match("__aeabi_d2iz")
    assert not target.SOFT_FLOAT_RE.match("__aeabi_lmul")


@needs_cc
def test_cross_build_rejects_bad_code(folder, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(folder("phys16"), bad)
    with open(bad / "fuser.c", "a") as fh:
        fh.write("int fuser_narrow(long long v);\nint fuser_narrow(long long v) { return v; }\n")
    with pytest.raises(check.CompileError) as e:
        target.build(bad, "cortex-m4", work_dir=tmp_path / "w")
    assert "conversion" in e.value.stderr


@needs_cc
@pytest.mark.skipif(not shutil.which("cmake"), reason="cmake not installed")
def test_cmake_cross_targets(folder, tmp_path):
    b = tmp_path / "build"
    cmds = [["cmake", "-S", str(REPO), "-B", str(b), f"-DCMAKE_TOOLCHAIN_FILE={REPO / 'cmake/arm-none-eabi.cmake'}",
             "-DPYDESIGN_CROSS=ON", f"-DPYDESIGN_GENERATED_DIR={folder('fuser16')}",
             f"-DPYDESIGN_GENERATED_DIR_F32={folder('fuser16', 'float32')}"],
            ["cmake", "--build", str(b)]]
    for cmd in cmds:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, " ".join(cmd) + "\n" + r.stdout + r.stderr
    for cpu in ("cortex-m0plus", "cortex-m3", "cortex-m4"):
        assert (b / f"libpd_observer_{cpu}.a").is_file()
    assert (b / "libpd_observer_f32_cortex-m4f.a").is_file()
    assert "pydesign external symbols" in r.stdout


# --------------------------------------------------------------- emulator
@needs_emu
@pytest.mark.parametrize("cpu", ["cortex-m0plus", "cortex-m3", "cortex-m4"])
@pytest.mark.parametrize("name", ["fuser16", "fuser32"])
def test_pil_bit_exact_fuser(built, folder, hosts, cpu, name):
    """>= 1e4 steps: random mode switching, range ends, int32 extremes held
    (saturation), invalid modes; target == host C == Python integer model."""
    rep = target.pil_check(built(name, cpu), folder(name), n_random=PIL_STEPS, host=hosts(name))
    assert rep.ok, rep.verdict
    assert rep.steps >= PIL_STEPS and rep.saturations > 0


@needs_emu
@pytest.mark.parametrize("name,cpu", [("phys16", "cortex-m0plus"), ("rand16u", "cortex-m0plus"),
                                      ("rand32u", "cortex-m0plus"), ("rand16u", "cortex-m4"),
                                      ("rand32u", "cortex-m3"), ("rand32b", "cortex-m4"),
                                      ("rand32b", "cortex-m0plus"), ("wide32", "cortex-m0plus")])
def test_pil_bit_exact_every_row_form(built, folder, hosts, name, cpu):
    """Forms A/B, the ARMv6-M split with contract-form rows in the same step,
    16-bit rows too wide for the split, extreme random coefficients."""
    rep = target.pil_check(built(name, cpu), folder(name), n_random=3000, host=hosts(name))
    assert rep.ok, rep.verdict


def test_step_plan_covers_every_row_form():
    forms = set()
    for name in ("phys16", "rand16u", "rand32u", "rand32b"):
        for r in emit.step_plan(DESIGNS[name]().quantized)["rows"]:
            forms.add((r["form"], r["split"]))
    # ("B", True): rand32b's 32-bit rows; their unsplit form B runs wherever PD_SPLIT_MUL=0
    assert {("A", True), ("A", False), ("B", True), ("generic", False)} <= forms
    assert {r["form"] for r in emit.step_plan(DESIGNS["rand32b"]().quantized)["rows"]} == {"B"}   # w + s > 62
    # 32-bit coefficients: every fast row takes the ARMv6-M split, XA in
    # uint32 when proved (also exactly on the proof's edge), else in XB
    rows = emit.step_plan(DESIGNS["wide32"]().quantized)["rows"]
    assert [(r["split"], r["xa32"]) for r in rows[:2]] == [(True, False), (True, True)]
    assert rows[1]["W"] == f"{65535 * 32768}u"          # neg = pos = 32768
    for name in ("fuser32", "rand32u", "rand32b"):
        assert all(r["split"] and r["xa32"] for r in emit.step_plan(DESIGNS[name]().quantized)["rows"])


@needs_emu
@pytest.mark.parametrize("cpu", ["cortex-m0plus", "cortex-m4"])
def test_instruction_counts_exact_and_deterministic(built, cpu):
    """The block-hook count equals an independent per-instruction hook, and
    two runs give the same per-step counts."""
    import unicorn

    tb = built("fuser16", cpu)
    pil = target.PilObserver(tb)
    y0, modes, u, y = target.cost_trajectory(tb.artifact, 60)
    a = pil.step_cost(y0, modes, u, y)
    b = pil.step_cost(y0, modes, u, y)
    assert np.array_equal(a.insns, b.insns) and len(a.insns) == 60
    assert (a.cycles_min <= a.cycles_max).all() and (a.cycles_min >= a.insns // 2).all()
    pil2 = target.PilObserver(tb)
    N, args = pil2._prepare(y0, modes[:5], u[:5], y[:5])
    count = [0]
    h = pil2.emu.uc.hook_add(unicorn.UC_HOOK_CODE, lambda *_: count.__setitem__(0, count[0] + 1))
    pil2._call_run(args)
    pil2.emu.uc.hook_del(h)
    _, stats = pil2._call_run(args, count=True)
    assert count[0] == stats["insns"] and stats["per_call"]["insns"].sum() < stats["insns"]
    assert list(stats["per_call"]["insns"]) == list(a.insns[:5])


@needs_emu
def test_m0_model_rejects_armv7m_code(built):
    """The emulated Cortex-M0 (ARMv6-M) faults on Cortex-M4 code, so the M0+
    figures really come from ARMv6-M instructions."""
    tb = built("fuser16", "cortex-m4")
    m0 = replace(tb, cpu=target.CPUS["cortex-m0plus"])
    pil = target.PilObserver(m0)
    with pytest.raises(Exception, match="fault|did not return"):
        pil.run(25 << 16, [0, 1], np.zeros((2, 2), dtype=np.int64), [30 << 16] * 2)


@needs_emu
def test_size_report_and_cli(folder, tmp_path):
    r = subprocess.run([sys.executable, "-m", "pydesign", "target-report", str(folder("fuser16")), "--cpu",
                        "cortex-m0plus", "--pil-steps", "2000"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    for key in ("flash", "ram", "state struct 24 B", "stack", "externals  : none", "soft-float : none",
                "MACs/step", "instructions (exact, emulated", "ARM DDI 0484C", "PASS: cortex-m0plus"):
        assert key in out, key
    flash = int(re.search(r"flash      : (\d+) B", out).group(1))
    assert 0 < flash < 4096
    # issue 12: both paths, the worst case, the stack figures compared, goals
    for key in ("saturating :", "worst case :", "stack check: static", "goal       : PASS  no soft-float",
                "goal       : PASS  flash"):
        assert key in out, key
    ins = [int(v) for v in re.findall(r"\.\.(\d+) instructions", out)]
    assert int(re.search(r"worst case : (\d+)", out).group(1)) == max(ins)
    r = subprocess.run([sys.executable, "-m", "pydesign", "target-report", str(folder("fuser16")), "--cpu",
                        "cortex-m7"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown CPU" in r.stderr


@needs_emu
def test_shipped_example_meets_the_m4_goal_on_both_paths(tmp_path):
    """examples/fuser.toml as shipped: Cortex-M4 instructions per step,
    worst of the in-range and the saturating path, within 1.3 x 3 x MACs
    + 30 (issue 12); the saturating trajectory really saturates."""
    # what ``generate examples/fuser.toml`` writes (test_emit: the same bytes
    # as the CLI), built in process: shared with the other tests of the worker
    out = emit.write(real_result(), tmp_path / "obs")
    lines = target.report(out, "cortex-m4", work_dir=tmp_path / "w")
    text = "\n".join(lines)
    assert "goal       : PASS  Cortex-M4 instr/step" in text, text
    y0, modes, u, y = target.saturating_trajectory(artifact.load(out))
    assert run_fixed(load_quantized(out), y0, modes, u, y).sat_count > len(modes) // 2


# ------------------------------------------- fast row form == the contract
@pytest.fixture(scope="module")
def crt_split(tmp_path_factory):
    """pd_fixed.h with the ARMv6-M split forced on, on the host (cffi)."""
    return rc.runtime_module(tmp_path_factory.mktemp("crt_split"), """
        int64_t pd_mul16(int32_t c, int32_t x);
        int32_t pd_hi16(int32_t v);
        int32_t pd_lo16(int32_t v);
        uint64_t pd_mac_shl(uint64_t acc, int32_t x, unsigned s);
        int32_t pd_row_sat(uint64_t acc, unsigned s, unsigned w, uint32_t *count);
        int32_t pd_row_finish(uint64_t acc, unsigned s, unsigned w, int32_t x, uint32_t *count);
    """, split=1)


I32 = st.integers(min_value=fx.INT32_MIN, max_value=fx.INT32_MAX)
C16 = st.integers(min_value=-(1 << 15), max_value=(1 << 15))


@settings(max_examples=300, deadline=None)
@given(c=C16, x=I32)
def test_mul16_split_exact(crt_split, c, x):
    _, lib = crt_split
    assert fx.mul16(c, x) == c * x == lib.pd_mul16(c, x)
    assert lib.pd_hi16(x) == fx.hi16(x) and lib.pd_lo16(x) == fx.lo16(x)
    assert x == (fx.hi16(x) << 16) + fx.lo16(x) and 0 <= fx.lo16(x) < 65536


def _contract(total: int, s: int, w: int, x: int) -> tuple[int, bool]:
    return fx.saturate(x + fx.round_shift(total, s), w)


@settings(max_examples=400, deadline=None)
@given(s=st.integers(1, 62), w=st.sampled_from([8, 16, 24, 31, 32]), x=st.integers(-(1 << 31), (1 << 31) - 1),
       frac=st.floats(-1.0, 1.0), delta=st.booleans())
def test_row_forms_equal_contract(crt_split, s, w, x, frac, delta):
    """Form A (when its precondition holds) and form B equal
    sat_w(x + round_shift(sum, s)) for sums up to the contract's bound."""
    ffi, lib = crt_split
    x = max(fx.int_range(w)[0], min(fx.int_range(w)[1], x)) if delta else 0
    lim = fx.INT64_MAX - (1 << (s - 1))          # the contract: |sum| + 2^(s-1) <= INT64_MAX
    total = max(-lim, min(lim, int(frac * lim)))  # (frac * lim rounds in float)
    cnt = ffi.new("uint32_t *")
    accb = (fx.row_init_b(s) + total) & fx.U64
    want = _contract(total, s, w, x)
    assert fx.row_finish_b(accb, s, w, x) == want
    assert lib.pd_row_finish(accb, s, w, x, cnt) == want[0] and cnt[0] == int(want[1])
    t0 = fx.row_init_a(s, w)
    if w + s <= 62 and abs(total) + t0 + ((1 << (w - 1 + s)) if delta else 0) <= fx.INT64_MAX:
        acca = (t0 + total + (x << s)) & fx.U64
        assert fx.row_sat_a(acca, s, w) == want
        cnt[0] = 0
        assert lib.pd_row_sat(acca, s, w, cnt) == want[0] and cnt[0] == int(want[1])
        assert lib.pd_mac_shl((t0 + total) & fx.U64, x, s) == acca


@pytest.mark.parametrize("name", ["phys16", "rand16u", "rand32u", "rand32b", "fuser16", "fuser32", "wide32"])
def test_split_mul_on_host_bit_exact(hosts, folder, name):
    """-DPD_SPLIT_MUL=1 on the host (no emulator needed) == Python model."""
    h = hosts(name, split=True)
    q = load_quantized(folder(name))
    for y0, modes, u, yv in check.random_trajectories(h.artifact, 20_000, seed=3):
        est, xf, sat, status = h.run(y0, modes, u, yv)
        ref = run_fixed(q, y0, modes, u, yv)
        assert np.array_equal(est, ref.est) and np.array_equal(status, ref.status)
        assert np.array_equal(xf, ref.x[len(modes)]) and sat == min(ref.sat_count, fx.UINT32_MAX)


@pytest.mark.parametrize("name", ["phys16", "fuser16", "rand16u", "fuser32", "rand32b", "wide32"])
def test_split_selftest_under_sanitizers(folder, tmp_path, name):
    out = folder(name)
    p = artifact.load(out).prefix
    try:
        exe = compile_c([out / "test" / f"{p}_selftest.c", out / f"{p}.c"], tmp_path / "st", [],
                        STRICT_FLAGS + ["-DPD_SPLIT_MUL=1", "-fsanitize=undefined,address",
                                        "-fno-sanitize-recover=all"], link=True)
    except check.CompileError as e:
        pytest.skip(f"no sanitizer runtime: {e}")
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and not r.stderr, r.stdout + r.stderr


def test_fixed_output_unchanged_by_backend_parameter():
    res = synthetic_result(coef_width=16)
    assert emit.render(res) == emit.render(res, "fixed")
    with pytest.raises(Exception, match="unknown backend"):
        emit.render(res, "float16")


# ---------------------------------------------------------- float32 backend
def test_float32_folder_and_host_bit_exact(folder, hosts, tmp_path):
    out = folder("fuser16", "float32")
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == ["design.json", "fuser_obs.c", "fuser_obs.h", "test/fuser_obs_selftest.c"]
    assert artifact.load(out).backend == "float32" and "pd_fixed.h" not in (out / "fuser_obs.c").read_text()
    c = (out / "fuser_obs.c").read_text()
    assert "static const float fuser_obs_coef" in c and re.search(r"0x1\.[0-9a-f]+p[-+]\d+f", c)
    rep = check.check_real(out, n_random=PIL_STEPS, host=hosts("fuser16", "float32"))
    assert rep.ok and rep.steps >= PIL_STEPS, rep.verdict
    exe = compile_c([out / "test" / "fuser_obs_selftest.c", out / "fuser_obs.c"], tmp_path / "st", [],
                    STRICT_FLAGS + ["-ffp-contract=off"], link=True)
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "200 steps OK" in r.stdout, r.stdout


def test_float32_reference_is_float32_arithmetic(folder):
    """The reference differs from float64 arithmetic (it really rounds to
    float32) and from a fused multiply-add order."""
    import dataclasses

    art = artifact.load(folder("fuser16", "float32"))
    y0, modes, u, y = check.real_trajectories(art, 2000, seed=5)[0]
    a = check.reference_real(art)(y0, modes, u, y)
    d64 = check.reference_real(dataclasses.replace(art, backend="double"))(y0, modes, u, y)
    assert a.est.dtype == np.float32 and d64.est.dtype == np.float64
    assert not np.array_equal(a.est.astype(np.float64), d64.est)
    assert np.max(np.abs(a.est - d64.est)) < 0.01            # but it is the same observer


def test_float32_cli_generate(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pydesign", "generate", str(REPO / "examples" / "fuser.toml"), "--out",
                        str(tmp_path / "f"), "--backend", "float32"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert artifact.load(tmp_path / "f").backend == "float32"
    assert check.check(tmp_path / "f", n_random=2000).ok


@needs_emu
@pytest.mark.parametrize("cpu", ["cortex-m4f", "cortex-m0plus"])
def test_float32_pil_bit_exact(built, folder, hosts, cpu):
    """Cortex-M4F: FPv4-SP instructions in the emulator (unicorn executes
    them); Cortex-M0+: the same C with libgcc's soft-float."""
    tb = built("fuser16", cpu, "float32")
    rep = target.pil_check(tb, folder("fuser16", "float32"), n_random=PIL_STEPS if cpu == "cortex-m4f" else 2000,
                           host=hosts("fuser16", "float32"))
    assert rep.ok, rep.verdict
    if cpu == "cortex-m4f":
        dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(tb.obj)], capture_output=True, text=True).stdout
        assert "vmul.f32" in dis and "vadd.f32" in dis and "vfma" not in dis and "vmla" not in dis


def _edge_designs():

    base = synthetic_result(coef_width=16, kind="random")
    q = base.quantized
    one_shift = np.repeat(q.shift[:1], q.n_modes, axis=0)
    c_noy = q.coef.copy()
    c_noy[:, :, 4] = 0                                # the sensor column is zero in every mode
    c_nou = q.coef.copy()
    c_nou[:, :, [3, 5]] = 0                           # heater and ambient columns zero
    return {"noy": replace(base, quantized=replace(q, coef=c_noy)),
            "nou": replace(base, quantized=replace(q, coef=c_nou, shift=one_shift)),
            "zero": replace(base, quantized=replace(q, coef=np.zeros_like(q.coef), shift=one_shift)),
            "noinput": reduced(synthetic_result(coef_width=16, kind="random"), n_modes=2, heaters=False)}


@pytest.mark.parametrize("name", ["noy", "nou", "zero", "noinput"])
def test_unused_operands_compile_clean_and_bit_exact(tmp_path, name):
    """Operands that no row uses are neither read nor declared: the strict
    flags (-Werror) accept the step with and without the ARMv6-M split."""
    out = emit.write(_edge_designs()[name], tmp_path / "out", allow_uncertified=True)
    ccs = ["gcc"] + (["clang"] if shutil.which("clang") else [])
    for cc in ccs:
        for fl in ([], ["-DPD_SPLIT_MUL=1"]):
            compile_c([out / "fuser.c"], tmp_path / "x.o", [out], STRICT_FLAGS + fl, cc=cc)
    assert check.check(out, n_random=2000).ok
    h = HostObserver(out, ["-DPD_SPLIT_MUL=1"])
    q = load_quantized(out)
    y0, modes, u, yv = check.random_trajectories(h.artifact, 2000, seed=1)[2]
    est, xf, sat, status = h.run(y0, modes, u, yv)
    ref = run_fixed(q, y0, modes, u, yv)
    assert np.array_equal(est, ref.est) and np.array_equal(xf, ref.x[-1]) and sat == ref.sat_count
