"""check: the emitted C on the host (cffi) against reference.run_fixed, bit
for bit, and the folder-only reconstruction of the Quantized."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from pydesign.verify import check
from pydesign.codegen import emit
from pydesign.verify.check import HostObserver, load_quantized
from pydesign.core.fixedpoint import INT32_MAX, INT32_MIN
from pydesign.core.reference import ERR_MODE, run_fixed
from synthetic import FUSER_TOML, VARIANTS, synthetic_result


@pytest.fixture(scope="module")
def hosts(emitted):
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = HostObserver(emitted(name))
        return cache[name]
    return get


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_load_quantized_roundtrip(emitted, variant):
    q0, q1 = synthetic_result(**VARIANTS[variant]).quantized, load_quantized(emitted(variant))
    for f in ("state_width", "coef_width", "scaling", "f_T", "ambient_runtime", "ambient_const",
              "estimate_index"):
        assert getattr(q0, f) == getattr(q1, f), f
    for f in ("f_x", "f_u", "fv", "coef", "shift", "F_hat", "G_hat", "F", "G", "state_bound"):
        assert np.array_equal(np.asarray(getattr(q0, f)), np.asarray(getattr(q1, f))), f
    assert [int(v) for v in np.ravel(q0.acc_bound)] == [int(v) for v in np.ravel(q1.acc_bound)]


@pytest.mark.parametrize("variant,steps", [("phys16", 100_000), ("rand32", 100_000),
                                           ("phys32", 30_000), ("rand16", 30_000)])
def test_host_equals_reference_bit_for_bit(emitted, variant, steps):
    rep = check.check(emitted(variant), n_random=steps)
    assert rep.ok and rep.mismatches == 0 and rep.first_mismatch is None, rep.verdict
    assert rep.steps == steps and rep.verdict.startswith("PASS")
    assert rep.saturations > 0           # the int32 extremes reach the saturation path


def test_run_returns_everything_of_run_fixed(emitted, hosts):
    q, h = load_quantized(emitted("rand16")), hosts("rand16")
    rng = np.random.default_rng(7)
    N = 500
    modes = rng.integers(0, 4, size=N)               # 2, 3 are invalid
    u = rng.integers(INT32_MIN, INT32_MAX + 1, size=(N, 1))
    y = rng.integers(-(1 << 24), 1 << 24, size=N)
    est, xf, sat, status = h.run(INT32_MAX, modes, u, y)
    ref = run_fixed(q, INT32_MAX, modes, u, y)
    assert est.dtype == np.int64 and np.array_equal(est, ref.est)
    assert np.array_equal(xf, ref.x[N]) and sat == ref.sat_count > 0
    assert np.array_equal(status, ref.status) and (status == ERR_MODE).sum() == (modes >= 2).sum()


@pytest.mark.parametrize("bad_mode", [2, 3, 255])
def test_invalid_mode_leaves_state_untouched(hosts, bad_mode):
    h = hosts("phys32")
    s = h.new_state()
    h.fn("init")(s, 25 << 16)
    u = h.ffi.new("int32_t[]", [300 << 16, 23 << 16])
    assert h.fn("step")(s, 1, u, 30 << 16) == 0
    before = (list(s.x), s.sat_count, s.mode)
    assert h.fn("step")(s, bad_mode, u, INT32_MAX) == h.lib.FUSER_ERR_MODE == -1
    assert (list(s.x), s.sat_count, s.mode) == before == (before[0], 0, 1)
    assert h.lib.FUSER_N_MODES == 2 and h.lib.FUSER_N_INPUTS == 2


def test_init_and_estimate_semantics(hosts):
    h = hosts("rand16")                              # state width 24, f_x = 20, f_T = 16
    s = h.new_state()
    h.fn("init")(s, INT32_MIN)
    assert list(s.x) == [-(1 << 23)] * 3 and s.sat_count == 3 and s.mode == 0
    assert h.fn("estimate")(s) == -(1 << 19) and s.sat_count == 3
    h.fn("init")(s, 5 << 16)
    assert list(s.x) == [5 << 20] * 3 and s.sat_count == 0


def test_build_twice_in_one_process(emitted):
    a, b = check.build(emitted("phys16")), check.build(emitted("phys16"))
    assert a.__name__ != b.__name__
    sa, sb = a.ffi.new("fuser_state_t *"), b.ffi.new("fuser_state_t *")
    a.lib.fuser_init(sa, 7 << 16)
    b.lib.fuser_init(sb, 7 << 16)
    assert list(sa.x) == list(sb.x)


def test_check_detects_a_changed_coefficient(emitted, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(emitted("phys16"), bad)
    c = (bad / "fuser.c").read_text()
    m = re.compile(r"\{ (-?\d+), ").search(c, c.index("fuser_coef["))
    c = c[:m.start(1)] + str(int(m.group(1)) - 1) + c[m.end(1):]
    (bad / "fuser.c").write_text(c)
    rep = check.check(bad, n_random=2000)
    assert not rep.ok and rep.mismatches > 0 and rep.first_mismatch is not None
    assert rep.verdict.startswith("FAIL")


def test_check_strict_flags_reject_bad_code(emitted, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(emitted("phys16"), bad)
    with open(bad / "fuser.c", "a") as fh:
        fh.write("int fuser_narrow(long v);\nint fuser_narrow(long v) { return v; }\n")
    with pytest.raises(check.CompileError) as e:
        check.build(bad)
    assert "-Werror" in e.value.stderr or "conversion" in e.value.stderr


def test_check_replays_given_data(emitted):
    N = 300
    data = {"y0": 20 << 16, "modes": np.arange(N) % 2, "u": np.full((N, 1), 500 << 16),
            "y": np.linspace(20 << 16, 180 << 16, N).astype(np.int64)}
    rep = check.check(emitted("phys16"), n_random=1000, data=data)
    assert rep.ok and rep.steps == 1000 + N and rep.trajectories == 6


def test_cli_check_from_folder_alone(emitted, tmp_path):
    folder = tmp_path / "moved"
    shutil.copytree(emitted("rand32"), folder)       # only the folder, nothing else
    r = subprocess.run([sys.executable, "-m", "pydesign", "check", str(folder), "--steps", "5000"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "PASS" in r.stdout, r.stdout + r.stderr


@pytest.mark.parametrize("example", ["fuser", "toy"])
@pytest.mark.parametrize("coef_bits,realization", [(16, "shift"), (32, "shift"), (16, "delta")])
def test_real_pipeline_bit_exact(tmp_path, example, coef_bits, realization):
    """The shipped examples: generated C == Python integer model over 1e5
    steps (random switching, range extremes, int32 extremes)."""
    from pydesign.core import pipeline

    res = pipeline.build(FUSER_TOML.parent / f"{example}.toml", coef_bits=coef_bits, realization=realization)
    assert res.certificate.certified
    out = emit.write(res, tmp_path / "out")
    rep = check.check(out, n_random=100_000)
    assert rep.ok and rep.steps >= 100_000, rep.verdict
