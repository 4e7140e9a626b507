"""A wheel that works anywhere: built from a copy of the source tree,
installed into a fresh venv in a temporary folder, run from a folder that
is not the checkout (`pydesign demo`, `init` + `generate`, `paper toy`,
`paper table1` with the bundled logs, the README's Python API example).

The fresh venv gets the test venv's dependencies through a ``.pth`` line
(no index, no network); pydesign itself must come from the wheel.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "dist", "__pycache__", "*.egg-info", ".pytest_cache",
                                ".hypothesis", "scratch", "build-*")


def _run(cmd, cwd, timeout=600, env=None):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert r.returncode == 0, f"{cmd}: {r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


@pytest.fixture(scope="module")
def installed(shared):
    """(venv python, clean env, work folder outside the checkout): built
    once per test run."""
    return shared("wheel_venv", _build_and_install)


def _build_and_install(tmp):
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=IGNORE)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", tmp / "dist", src],
         cwd=tmp)
    whl = next((tmp / "dist").glob("pydesign-*.whl"))
    names = set(zipfile.ZipFile(whl).namelist())
    for need in ("pydesign/_examples/fuser.toml", "pydesign/_examples/toy.toml",
                 "pydesign/_examples/fuser_template.toml", "pydesign/_examples/data/public_set3.csv",
                 "pydesign/_examples/data/public_train_1.csv",
                 "pydesign/_templates/observer.c.j2", "pydesign/_templates/init_thermal.toml",
                 "pydesign/_c_runtime/pd_fixed.h", "pydesign/studies/replay.py"):
        assert need in names, need
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp)
    py = venv / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp)
                .stdout.strip())
    # Dependencies from the test venv, after the wheel's own site-packages;
    # its editable pydesign finder is a .pth there and is not processed.
    (site / "zz_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "-q", whl], cwd=tmp)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    work = tmp / "work"
    work.mkdir()
    r = _run([py, "-c", "import pydesign, pydesign.resources as r; print(pydesign.__file__); "
              "print(r.examples_dir())"], cwd=work, env=env)
    file_, examples = r.stdout.split()
    assert file_.startswith(str(site)) and examples.startswith(str(site)), r.stdout
    return py, env, work


def test_demo_and_init_from_the_wheel(installed):
    py, env, work = installed
    exe = py.parent / "pydesign"
    assert re.fullmatch(r"pydesign \d+\.\d+\.\d+\n", _run([exe, "--version"], work, env=env).stdout)
    r = _run([exe, "demo", "--out", "demo", "--steps", "5000"], work, env=env)
    for key in ("certificate: CERTIFIED", "bit-exact  : PASS", "trace      : 8 logs (public_set1.csv", "accuracy   :"):
        assert key in r.stdout, r.stdout
    # fit's default template (no --config) is the bundled file
    r = _run([py, "-c", "from pydesign.studies import fit; from pydesign.core import spec; "
              "from pydesign.resources import example; "
              "print(len(spec.load(example(fit.DEFAULT_TEMPLATE))[0].modes))"], work, env=env)
    assert r.stdout.strip() == "5", r.stdout
    for kind in ("thermal", "statespace"):
        _run([exe, "init", f"--{kind}", f"{kind}.toml"], work, env=env)
        r = _run([exe, "generate", f"{kind}.toml", "--out", f"gen_{kind}"], work, env=env)
        assert "certificate: CERTIFIED" in r.stdout, r.stdout


def test_paper_from_the_wheel(installed):
    py, env, work = installed
    exe = py.parent / "pydesign"
    _run([exe, "paper", "toy", "--out", "toy"], work, env=env)
    assert (work / "toy" / "toy.csv").is_file()
    # --quick: fit's reduced grid (the command, the bundled logs and template from the wheel; the
    # full grid's figures are bench/README material, minutes per model)
    r = _run([exe, "paper", "table1", "--quick", "--out", "table1"], work, env=env, timeout=900)
    assert (work / "table1" / "table1.csv").is_file(), r.stdout
    assert "public_set8" in (work / "table1" / "table1.csv").read_text()


def test_readme_api_example_from_the_wheel(installed):
    py, env, work = installed
    text = (ROOT / "README.md").read_text()
    code = re.search(r"## Python API\n.*?```python\n(.*?)```", text, re.S).group(1)
    (work / "api_example.py").write_text(code)
    r = _run([py, "api_example.py"], work, env=env)
    assert "PASS" in r.stdout and "RMS error" in r.stdout, r.stdout
