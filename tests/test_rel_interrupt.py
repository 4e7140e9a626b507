"""Reliability (issue 6): interrupting ``pydesign generate`` (SIGINT or
SIGTERM) leaves no partial output: after the process ends, ``--out`` is
either absent (or the previous output, byte for byte) or the complete new
folder, and no temporary sibling is left behind.

Deterministic cases slow the file writes down (a wrapper patches the
``open`` that ``emit`` uses, announcing each file on stderr) and send the
signal while the folder is being written, and during the commit of a
regeneration; random-time cases interrupt an unpatched run at spread-out
moments. ``pydesign sweep`` gets the same treatment.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import rel_common as rc

WRAPPER = r"""
import builtins, sys, time
import pydesign.atomic as atomic
import pydesign.codegen.emit as emit
real_open = builtins.open
def slow_open(path, mode="r", *a, **k):
    f = real_open(path, mode, *a, **k)
    if "w" in mode:
        sys.stderr.write("WRITING %s\n" % path); sys.stderr.flush()
        time.sleep(0.4)
    return f
emit.open = slow_open
if "--slow-commit" in sys.argv:
    sys.argv.remove("--slow-commit")
    import os
    real_replace = os.replace
    def slow_replace(a, b):
        sys.stderr.write("REPLACING %s\n" % a); sys.stderr.flush()
        time.sleep(0.4)
        return real_replace(a, b)
    atomic.os = type(sys)("os_proxy")
    atomic.os.__dict__.update(os.__dict__)
    atomic.os.replace = slow_replace
from pydesign import cli
sys.exit(cli.main(sys.argv[1:]))
"""


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(parent: Path, keep) -> list:
    return sorted(p.name for p in parent.iterdir() if p.name not in keep)


def complete(out: Path) -> bool:
    doc = rc.design_doc(out)
    return all((out / f).is_file() for f in doc["files"].values())


def start(args, tmp, wrapper=True):
    env = dict(os.environ)
    env.pop("PYDESIGN_DEBUG", None)
    cmd = [sys.executable, "-c", WRAPPER] if wrapper else [sys.executable, "-m", "pydesign"]
    return subprocess.Popen(cmd + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp, env=env)


def wait_for(proc, marker: str, nth: int = 1, timeout: float = 120) -> list:
    """Read stderr lines until the nth line containing marker."""
    seen, lines, t0 = 0, [], time.time()
    while time.time() - t0 < timeout:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if marker in line:
            seen += 1
            if seen == nth:
                return lines
    raise AssertionError(f"{marker!r} not seen: {''.join(lines)}")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("nth", [1, 3])
def test_interrupt_while_writing(tmp_path, sig, nth):
    out = tmp_path / "out"
    proc = start(["generate", rc.EXAMPLES / "toy.toml", "--out", out], tmp_path)
    wait_for(proc, "WRITING", nth)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, err)
    assert "interrupted" in err and "Traceback" not in err, err
    assert not out.exists()
    assert leftovers(tmp_path, ()) == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("phase", ["writing", "commit"])
def test_interrupted_regeneration_keeps_previous_output(tmp_path, sig, phase):
    out = tmp_path / "out"
    rc.generate(rc.EXAMPLES / "toy.toml", out)
    before = snapshot(out)
    args = ["generate", rc.EXAMPLES / "toy.toml", "--out", out, "--coef-bits", "16"]
    if phase == "commit":
        args.append("--slow-commit")
    proc = start(args, tmp_path)
    wait_for(proc, "WRITING" if phase == "writing" else "REPLACING", 2 if phase == "writing" else 1)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    assert leftovers(tmp_path, ("out",)) == [], leftovers(tmp_path, ("out",))
    after = snapshot(out)
    if phase == "writing":
        assert proc.returncode == 130 and after == before
    else:
        # the signal was held back during the commit: the new folder is complete
        assert after != before and complete(out) and "int16_t" in (out / "toy_obs.c").read_text()


@pytest.mark.parametrize("delay", [0.4, 0.8, 1.4, 2.0, 2.8])
def test_interrupt_at_random_moments(tmp_path, delay):
    """Unpatched runs on the fuser, SIGINT/SIGTERM after ``delay`` s:
    whatever the moment, the folder is absent or complete."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        out = tmp_path / f"out{int(sig)}"
        proc = start(["generate", rc.EXAMPLES / "fuser.toml", "--out", out], tmp_path, wrapper=False)
        time.sleep(delay)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        if "init_import_site" in err:
            # the signal came while the interpreter itself was starting (slow
            # on a loaded machine), before any pydesign code ran: nothing written
            assert not out.exists(), err
            continue
        assert "Traceback" not in err, err
        assert proc.returncode in (0, 130, -int(sig)), (proc.returncode, err)
        if out.exists():
            assert complete(out)
        else:
            assert proc.returncode != 0
    assert leftovers(tmp_path, ("out2", "out15")) == []


SWEEP_ARGS = ["--coef-bits", "8,12,16", "--state-bits", "32", "--speeds", "1", "--realizations", "shift",
              "--noise", "0.1", "--adc-bits", "0", "--datasets", "1", "--steps", "2000", "--workers", "1",
              "--no-progress", "--no-verify"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("delay", [1.0, 2.5])
def test_interrupt_sweep(tmp_path, sig, delay):
    """``pydesign sweep`` interrupted mid-run: the report folder is absent
    or complete (report.html, results.csv, results.json), no temp left."""
    out = tmp_path / "sweep"
    proc = start(["sweep", rc.EXAMPLES / "toy.toml", "--out", out, *SWEEP_ARGS], tmp_path, wrapper=False)
    time.sleep(delay)
    interrupted = proc.poll() is None
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    assert "Traceback" not in err and "usage:" not in err, err
    assert proc.returncode in (0, 130, -int(sig)), (proc.returncode, err)
    if out.exists():
        import json

        assert proc.returncode == 0
        assert {"report.html", "results.csv", "results.json"} <= {p.name for p in out.iterdir()}
        json.loads((out / "results.json").read_text())
    else:
        assert interrupted and proc.returncode != 0
    assert leftovers(tmp_path, ("sweep",)) == []
