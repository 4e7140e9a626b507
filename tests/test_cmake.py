"""CMake for firmware projects: a temporary parent project vendors this
repository as ``pydesign/`` (a folder that would shadow the installed
package if the generator ran with the parent's folder on ``sys.path``),
calls ``add_subdirectory(pydesign)`` and ``pydesign_add_observer``, and

* on the host: builds, runs the self-test (ctest) and a small program
  linked against the observer; touching the design file regenerates;
* with cmake/arm-none-eabi.cmake and PYDESIGN_CPU=cortex-m4: links a
  bare-metal firmware ELF; the observer object and the firmware are ARMv7E-M
  (``arm-none-eabi-readelf -A``: Tag_CPU_arch v7E-M), no self-test target;
  without a CPU the configure step refuses.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOY = ROOT / "examples" / "toy.toml"
IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "dist", "__pycache__", "*.egg-info", ".pytest_cache",
                                ".hypothesis", "tests", "bench", "scratch", "build-*")
needs_cmake = pytest.mark.skipif(not shutil.which("cmake"), reason="cmake not installed")
needs_arm = pytest.mark.skipif(not shutil.which("arm-none-eabi-gcc"), reason="arm-none-eabi-gcc not installed")

PARENT = """cmake_minimum_required(VERSION 3.19)
project(firmware C)
enable_testing()
add_subdirectory(pydesign)
pydesign_add_observer(toy_observer SPEC ${{CMAKE_CURRENT_SOURCE_DIR}}/design/toy.toml SELFTEST toy_selftest)
add_executable(firmware{ext} main.c)
target_link_libraries(firmware{ext} PRIVATE toy_observer)
{link}
"""
MAIN = """#include <stdint.h>
#include "toy_obs.h"

static toy_obs_state_t s;
volatile int32_t sink;

int main(void) {
    const int32_t u[1] = { 100 * TOY_OBS_U0_ONE };
    toy_obs_init(&s, 0);
    for (int k = 0; k < 100; k++) {
        (void)toy_obs_step(&s, 0u, u, 0);
    }
    sink = toy_obs_estimate(&s);
    return 0;
}
"""
START = """extern int main(void);
void Reset_Handler(void);
void Reset_Handler(void) { (void)main(); for (;;) { } }
"""


def _parent(tmp: Path, arm: bool) -> Path:
    src = tmp / "fw"
    shutil.copytree(ROOT, src / "pydesign", ignore=IGNORE)
    (src / "design").mkdir()
    shutil.copy(TOY, src / "design" / "toy.toml")
    main = MAIN
    link = ""
    if arm:
        main += START
        link = ("target_link_options(firmware.elf PRIVATE -nostdlib -nostartfiles -Wl,-e,Reset_Handler "
                "-Wl,-Ttext=0x0 -Wl,--gc-sections)\ntarget_link_libraries(firmware.elf PRIVATE gcc)")
    (src / "main.c").write_text(main)
    (src / "CMakeLists.txt").write_text(PARENT.format(ext=".elf" if arm else "", link=link))
    return src


def _run(cmd, cwd=None, ok=True, pythonpath=None):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath:
        env["PYTHONPATH"] = str(pythonpath)
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600, cwd=cwd, env=env)
    if ok:
        assert r.returncode == 0, " ".join(map(str, cmd)) + "\n" + r.stdout[-3000:] + r.stderr[-3000:]
    return r


@needs_cmake
def test_parent_project_host(tmp_path):
    src = _parent(tmp_path, arm=False)
    b = tmp_path / "build"
    # A stale vendored copy of the Python package on PYTHONPATH (and in the
    # build folder, the generator's working directory) must not be imported.
    shadow = tmp_path / "shadow" / "pydesign"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('the vendored copy was imported')\n")
    b.mkdir()
    shutil.copytree(shadow, b / "pydesign")
    _run(["cmake", "-S", src, "-B", b, f"-DPYDESIGN_PYTHON={sys.executable}"], cwd=src, pythonpath=shadow.parent)
    r = _run(["cmake", "--build", b], cwd=src, pythonpath=shadow.parent)
    assert "pydesign: generating toy_observer" in r.stdout
    assert "100% tests passed" in _run(["ctest", "--test-dir", b, "--output-on-failure"]).stdout
    assert _run([b / "firmware"]).returncode == 0
    # Unchanged: no regeneration. Design file changed: regenerated.
    assert "pydesign: generating" not in _run(["cmake", "--build", b], cwd=src).stdout
    spec, header = src / "design" / "toy.toml", b / "toy_observer_gen" / "toy_obs.h"
    before = header.read_text()
    spec.write_text(spec.read_text().replace("max = 250.0", "max = 200.0"))
    r = _run(["cmake", "--build", b], cwd=src)
    assert "pydesign: generating toy_observer" in r.stdout
    assert header.read_text() != before


def _readelf_arch(path: Path) -> set:
    out = _run(["arm-none-eabi-readelf", "-A", path]).stdout
    return {ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.strip().startswith("Tag_CPU_arch:")}


@needs_cmake
@needs_arm
def test_parent_project_cortex_m4(tmp_path):
    src = _parent(tmp_path, arm=True)
    toolchain = src / "pydesign" / "cmake" / "arm-none-eabi.cmake"
    b = tmp_path / "build-arm"
    r = _run(["cmake", "-S", src, "-B", tmp_path / "nocpu", f"-DCMAKE_TOOLCHAIN_FILE={toolchain}",
              f"-DPYDESIGN_PYTHON={sys.executable}"], cwd=src, ok=False)
    assert r.returncode != 0 and "without -mcpu" in r.stderr, r.stderr
    r = _run(["cmake", "-S", src, "-B", b, f"-DCMAKE_TOOLCHAIN_FILE={toolchain}", "-DPYDESIGN_CPU=cortex-m4",
              f"-DPYDESIGN_PYTHON={sys.executable}"], cwd=src)
    assert "toy_selftest skipped" in r.stdout
    _run(["cmake", "--build", b], cwd=src)
    lib = next(b.rglob("libtoy_observer.a"))
    elf = b / "firmware.elf"
    assert _readelf_arch(lib) == {"v7E-M"}
    assert _readelf_arch(elf) == {"v7E-M"}
    assert not list(b.rglob("toy_selftest"))
    syms = _run(["arm-none-eabi-nm", elf]).stdout
    assert " toy_obs_step" in syms and " Reset_Handler" in syms
