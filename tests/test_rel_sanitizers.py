"""Reliability (issue 6), the C side: the generated observer and c_runtime
built with -fsanitize=undefined,address -fno-sanitize-recover=all (gcc, and
clang), replaying the bit-exact suite through the stand-alone driver
``tests/c/pd_vectors.c`` (binary vectors written here, every state of every
step read back and compared with ``reference.run_fixed``; no cffi, no
Python inside the sanitized process). Zero findings, zero mismatches.

The suite per configuration: 10^5 random steps of ``check.random_trajectories``
(in range, exact range ends with fast switching, full-int32 extremes,
extremes held for hundreds of steps so that the states saturate, recovery,
invalid modes M, M+1, 255) plus the bundled log ``public_set3.csv``.
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest

import rel_common as rc
from pydesign.codegen import artifact
from pydesign.verify import check

STEPS = 100_000
CONFIGS = {
    "fuser-c32": ("fuser.toml", {"coef_bits": 32}),
    "fuser-c16": ("fuser.toml", {"coef_bits": 16}),
    "fuser-c16-delta": ("fuser.toml", {"coef_bits": 16, "realization": "delta"}),
    "fuser-s24-matrix": ("fuser.toml", {"state_bits": 24, "coef_bits": 24, "scaling": "matrix"}),
    "toy-c32": ("toy.toml", {}),
    "toy-c16": ("toy.toml", {"coef_bits": 16}),
}
# Builds: (compiler, defines). "split": the ARMv6-M exact split multiplies
# (PD_SPLIT_MUL=1) forced on the host, so the Cortex-M0 arithmetic is
# sanitized and compared too (16-bit and 32-bit coefficient row splits).
BUILDS = {"gcc": ("gcc", []), "clang": ("clang", []), "gcc-split": ("gcc", ["PD_SPLIT_MUL=1"]),
          "clang-split": ("clang", ["PD_SPLIT_MUL=1"])}
CASES = [(name, b) for name in sorted(CONFIGS) for b in BUILDS]


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    """Lazily generated folders and their trajectories (per xdist worker)."""
    cache = {}

    def get(name):
        if name not in cache:
            cfg, fp = CONFIGS[name]
            out = tmp_path_factory.mktemp(name) / "obs"
            rc.generate(rc.EXAMPLES / cfg, out, **fp)
            doc = rc.design_doc(out)
            trajs = check.random_trajectories(artifact.parse(dict(doc)), STEPS, seed=6)
            trajs.append(rc.data_trajectory(out, rc.EXAMPLES / "data" / "public_set3.csv"))
            cache[name] = (out, trajs)
        return cache[name]
    return get


def _require(cc):
    why = rc.sanitizer_missing(cc)
    if why:
        if rc.in_ci():
            pytest.fail(f"CI must run the sanitizer suite: {why}")
        pytest.skip(why)


@pytest.mark.parametrize("name,build", CASES)
def test_bit_exact_suite_under_sanitizers(suite, tmp_path, name, build):
    cc, defines = BUILDS[build]
    _require(cc)
    out, trajs = suite(name)
    exe = rc.build_vectors_driver(out, tmp_path / f"vec_{build}", cc=cc, sanitize=True, defines=defines)
    rep = rc.replay(exe, out, trajs, tmp=tmp_path)
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert rep.stderr == "", rep.stderr[-3000:]           # no sanitizer report, no driver complaint
    assert rep.mismatches == 0, f"{rep.mismatches} mismatches, first at {rep.first}"
    assert rep.steps == sum(len(t[1]) for t in trajs) >= STEPS
    assert rep.saturations > 0                            # the extremes reached the saturation path


def test_sanitizers_catch_a_planted_bug(suite, tmp_path):
    """The harness is not blind: an observer with a read past ``u`` (an
    ASan finding) and one with a signed overflow (a UBSan finding) fail."""
    _require("gcc")
    out, trajs = suite("toy-c32")
    doc = rc.design_doc(out)
    p, P, header, source = rc.api_names(doc)
    src = (out / source).read_text()
    plants = {
        "heap-buffer-overflow": src.replace("= u[0];", "= u[1];", 1),                  # read past u
        "signed integer overflow": src.replace("    return 0;\n", "    s->x[0] = s->x[0] * 65536;\n"
                                               "    return 0;\n", 1),
    }
    for what, text in plants.items():
        assert text != src, what
        planted = tmp_path / what.replace(" ", "_")
        shutil.copytree(out, planted)
        (planted / source).write_text(text)
        exe = rc.build_vectors_driver(planted, tmp_path / f"vec_{what[:4]}", cc="gcc", sanitize=True)
        short = [(y0, m[:2000], u[:2000], y[:2000]) for y0, m, u, y in trajs[:1]]
        rep = rc.replay(exe, planted, short, tmp=tmp_path)
        assert rep.returncode != 0 and what in rep.stderr, (what, rep.returncode, rep.stderr[-500:])


def test_driver_without_sanitizers_agrees(suite, tmp_path):
    """The same vectors through an unsanitized -O1 build: the sanitizers do
    not change what is computed."""
    out, trajs = suite("fuser-c16-delta")
    exe = rc.build_vectors_driver(out, tmp_path / "plain", cc="gcc", sanitize=False)
    rep = rc.replay(exe, out, trajs[:2], tmp=tmp_path)
    assert rep.returncode == 0 and rep.mismatches == 0, (rep.stderr, rep.first)


def test_vector_file_roundtrip(tmp_path):
    trajs = [(5, np.array([0, 1, 255]), np.array([[1, -2], [3, 4], [2**31 - 1, -2**31]]),
              np.array([7, -8, 9]))]
    rc.write_vectors(tmp_path / "v.bin", 2, 3, trajs)
    b = (tmp_path / "v.bin").read_bytes()
    assert b[:4] == b"PDV1" and len(b) == 4 + 12 + 8 + 3 + 24 + 12
