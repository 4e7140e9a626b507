"""Reliability (issue 6): hostile design files and output paths.

Every case: exit code 2, exactly one line ``pydesign: error: ...`` on
stderr naming the problem (the key, the name, the constraint), no
traceback, and nothing written anywhere: the whole temporary tree (input
folder, --out's parent, the working directory) is compared before and
after. The cases are built here from ``examples/toy.toml`` (and a raw
state-space model); ``HOSTILE`` lists them. ``python -m pytest
tests/test_rel_hostile.py --hostile-dump DIR`` is not needed: the cases
are plain data, see ``hostile_cases()``.
"""
from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

import rel_common as rc

TOY = (rc.EXAMPLES / "toy.toml").read_text()
FUSER = (rc.EXAMPLES / "fuser.toml").read_text()
RAW = """
name = "raw"
Ts = 0.1
[statespace]
states = ["a", "s"]
C = [[0.0, 1.0]]
estimate = "a"
inputs = [{ name = "p", unit = "W", min = 0.0, max = 100.0 }]
[[modes]]
name = "m0"
A = [[-0.1, 0.0], [0.25, -0.25]]
B = [[0.01], [0.0]]
[region]
type = "halfplane"
alpha = 0.02
"""


def sub(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def hostile_cases() -> dict:
    """id -> (file content (str or bytes), needle that the one line must contain)."""
    T = TOY
    c = {
        # syntax
        "syntax-double-equals": (sub(T, "Ts = 0.02", "Ts = = 0.02"), "line 5"),
        "syntax-unterminated-string": (sub(T, 'name = "paper toy problem"', 'name = "paper toy'), "TOML syntax error"),
        "syntax-duplicate-key": (sub(T, "Ts = 0.02", "Ts = 0.02\nTs = 0.03"), "TOML syntax error"),
        "syntax-big-integer": (sub(T, "Ts = 0.02", "Ts = 99999999999999999999"), "Ts"),
        "not-utf8": (b"Ts = 0.02\nname = \"\xff\xfe\"\n", "not UTF-8"),
        "empty-file": ("", "Ts"),
        "binary-garbage": (bytes(range(256)) * 4, "UTF-8"),
        # wrong types and non-finite numbers
        "type-Ts-string": (sub(T, "Ts = 0.02", 'Ts = "fast"'), "Ts"),
        "type-nodes-not-list": (sub(T, 'nodes = ["body"]', 'nodes = "body"'), "thermal.nodes"),
        "type-state-bits-float": (T + "\n[fixed_point]\nstate_bits = 31.5\n", "fixed_point.state_bits"),
        "nan-Ts": (sub(T, "Ts = 0.02", "Ts = nan"), "Ts"),
        "inf-Ts": (sub(T, "Ts = 0.02", "Ts = inf"), "Ts"),
        "nan-capacity": (sub(T, "C = [2.5]", "C = [nan]"), "thermal.C.0"),
        "inf-heater-max": (sub(T, "max = 250.0", "max = inf"), "thermal.heaters.0.max"),
        "nan-region": (sub(T, "c = 3.0", "c = nan"), "region"),
        # physically impossible / absurd values
        "negative-capacity": (sub(T, "C = [2.5]", "C = [-2.5]"), "thermal.C.0"),
        "zero-capacity": (sub(T, "C = [2.5]", "C = [0.0]"), "thermal.C.0"),
        "negative-loss": (sub(T, "loss = [1.1]", "loss = [-1.1]"), "thermal.loss.0"),
        "huge-capacity": (sub(T, "C = [2.5]", "C = [1e300]"), "thermal.C.0"),
        "huge-heater-power": (sub(T, "max = 250.0", "max = 1e300"), "thermal.heaters.0.max"),
        "huge-sensor-range": (sub(T, "max = 300.0", "max = 1e200"), "sensor.max"),
        "tiny-Ts": (sub(T, "Ts = 0.02", "Ts = 1e-300"), "Ts"),
        "huge-Ts": (sub(T, "Ts = 0.02", "Ts = 1e9"), "Ts"),
        "zero-sensor-lag": (sub(T, "T = 5.0", "T = 0.0"), "sensor.T"),
        "heater-min-above-max": (sub(T, "min = 0.0, max = 250.0", "min = 300.0, max = 250.0"), "min must be below max"),
        "ambient-outside-range": (sub(T, "value = 0.0", "value = 99.0"), "ambient"),
        "margin-above-one": (T + "\n[design]\nmargin = 2.0\n", "design.margin"),
        "negative-ellipse-radius": (sub(T, "ra = 2.0", "ra = -2.0"), "region"),
        "state-bits-64": (T + "\n[fixed_point]\nstate_bits = 64\n", "fixed_point.state_bits"),
        "coef-bits-2": (T + "\n[fixed_point]\ncoef_bits = 2\n", "fixed_point.coef_bits"),
        "heater-frac-bits-99": (sub(T, "max = 250.0 }", "max = 250.0, frac_bits = 99 }"), "frac_bits"),
        "statespace-huge-entry": (sub(RAW, "B = [[0.01], [0.0]]", "B = [[1e300], [0.0]]"), "modes.0.B"),
        # structure
        "empty-modes": (sub(sub(T, '[[modes]]\nname = "on"\n', ""), "Ts = 0.02", "Ts = 0.02\nmodes = []"),
                        "modes: List should have at least 1 item"),
        "no-modes": (sub(T, '[[modes]]\nname = "on"\n', ""), "modes"),
        "too-many-nodes": (sub(sub(T, 'nodes = ["body"]', "nodes = [" + ", ".join(f'"n{i}"' for i in range(40)) + "]"),
                               "C = [2.5]", "C = [" + ", ".join(["2.5"] * 40) + "]"), "thermal.nodes"),
        "dimension-mismatch": (sub(T, "C = [2.5]", "C = [2.5, 3.0]"), "C has 2 entries for 1 nodes"),
        "statespace-dims": (sub(RAW, "A = [[-0.1, 0.0], [0.25, -0.25]]", "A = [[-0.1, 0.0]]"), "A must be 2 x 2"),
        "thermal-and-statespace": (TOY + RAW.split("[[modes]]")[0].split("Ts = 0.1")[1].replace("[statespace]", "[statespace]"),
                                   "exactly one"),
        "unknown-key": (sub(T, "Ts = 0.02", "Ts = 0.02\nbogus = 3"), "bogus"),
        "unknown-key-with-newline": (sub(T, "Ts = 0.02", 'Ts = 0.02\n"bo\\ngus" = 3'), "bo gus"),
        "heater-on-unknown-node": (sub(T, 'node = "body"', 'node = "nowhere"'), "unknown node"),
        "self-coupling": (sub(T, "loss = [1.1]", 'loss = [1.1]\ncouplings = [{ a = "body", b = "body", g = 1.0 }]'),
                          "coupling"),
        "unknown-region-type": (sub(T, 'type = "ellipse"', 'type = "circle"'), "region"),
        # names: duplicates, C keywords, comment breakers, preprocessor, newlines, non-ASCII
        "duplicate-mode-names": (sub(T, '[[modes]]\nname = "on"\n', '[[modes]]\nname = "on"\n[[modes]]\nname = "on"\n'),
                                 "mode names must be unique"),
        "duplicate-node-names": (sub(sub(sub(T, 'nodes = ["body"]', 'nodes = ["body", "body"]'), "C = [2.5]",
                                         "C = [2.5, 2.5]"), "loss = [1.1]", "loss = [1.1, 1.1]"),
                                 "node names must be unique"),
        "mode-macro-collision": (sub(T, '[[modes]]\nname = "on"\n', '[[modes]]\nname = "on"\n[[modes]]\nname = "ON"\n'),
                                 "collide"),
        "node-name-c-keyword": (sub(sub(T, 'nodes = ["body"]', 'nodes = ["int"]'), 'node = "body"', 'node = "int"'),
                                "C keyword"),
        "mode-name-c-keyword": (sub(T, 'name = "on"', 'name = "while"'), "C keyword"),
        "prefix-c-keyword": (sub(T, 'prefix = "toy_obs"', 'prefix = "static"'), "C keyword"),
        "prefix-comment-close": (sub(T, 'prefix = "toy_obs"', 'prefix = "a*/b"'), "c.prefix"),
        "name-comment-close": (sub(T, 'name = "paper toy problem"', 'name = "x */ int evil; /*"'), "name"),
        "heater-name-include": (sub(T, 'name = "heat"', 'name = "#include <stdio.h>"'), "thermal.heaters.0.name"),
        "unit-comment-close": (sub(T, "max = 250.0 }", 'max = 250.0, unit = "W */ #define X" }'), "unit"),
        "prefix-newline": (sub(T, 'prefix = "toy_obs"', 'prefix = "toy\\n#define X 1"'), "c.prefix"),
        "name-newline": (sub(T, 'name = "paper toy problem"', 'name = "two\\nlines"'), "name"),
        "node-name-non-ascii": (sub(sub(T, 'nodes = ["body"]', 'nodes = ["rollé"]'), 'node = "body"', 'node = "rollé"'),
                                "'rollé' is not a C identifier"),
        "name-non-ascii": (sub(T, 'name = "paper toy problem"', 'name = "Fixierwalze ä"'), "name"),
        "name-bidi-override": (sub(T, 'name = "paper toy problem"', 'name = "toy\\u202ecod"'), "name"),
        "prefix-too-long": (sub(T, 'prefix = "toy_obs"', 'prefix = "' + "p" * 40 + '"'), "c.prefix"),
        # paths: names that would escape --out or clobber the runtime
        "prefix-dotdot": (sub(T, 'prefix = "toy_obs"', 'prefix = "../../evil"'), "c.prefix"),
        "prefix-absolute": (sub(T, 'prefix = "toy_obs"', 'prefix = "/etc/passwd"'), "c.prefix"),
        "prefix-subdir": (sub(T, 'prefix = "toy_obs"', 'prefix = "test/x"'), "c.prefix"),
        "prefix-runtime-header": (sub(T, 'prefix = "toy_obs"', 'prefix = "pd_fixed"'), "pd_fixed"),
        # design-level refusals
        # an unstable node the sensor cannot see (a stable one inside the region is accepted: detectable)
        "unobservable": (sub(RAW, "A = [[-0.1, 0.0], [0.25, -0.25]]", "A = [[0.02, 0.0], [0.0, -0.25]]"),
                         "unobservable"),
        "infeasible-region": (sub(sub(T, "c = 3.0", "c = 3000.0"), "rb = 5.0", "rb = 0.5"), "infeasible"),
        "uncertified-coarse": (T + "\n[fixed_point]\ncoef_bits = 4\n", "certif"),
        # issue 13: what used to escape as an internal error or a misleading message
        "deeply-nested-array": (sub(T, "Ts = 0.02", "Ts = 0.02\nx = " + "[" * 5000 + "]" * 5000),
                                "TOML nested too deeply"),
        "deeply-nested-table": (sub(T, "Ts = 0.02", "Ts = 0.02\nx = " + "{ a = " * 3000 + "1" + " }" * 3000),
                                "TOML nested too deeply"),
        "typo-key-did-you-mean": (sub(T, "C = [2.5]", "Cap = [2.5]"),
                                  "unknown key: thermal.Cap (did you mean 'C'?)"),
        "typos-all-listed": (sub(sub(sub(T, "loss = [1.1]", "los = [1.1]"), "T = 5.0", "T = 5.0\nmaxx = 1.0"),
                                 "rb = 5.0", "rbb = 5.0"),
                             "3 unknown keys: thermal.los (did you mean 'loss'?), sensor.maxx (did you mean 'max'?), "
                             "region.rbb (did you mean 'rb'?)"),
        "capacity-in-kJ": (sub(FUSER, "C = [67.8, 85.9, 610.0]", "C = [0.0678, 0.0859, 0.610]"),
                           "capacities are in J/K (kJ/K values? multiply by 1000)"),
    }
    return c


HOSTILE = hostile_cases()


def tree(root: Path) -> dict:
    """Every path under root with its size and mtime (what 'nothing
    written' is checked against)."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(root))] = (p.is_dir(), st.st_size, st.st_mtime_ns)
    return out


def run_cli(args, cwd):
    from pydesign import cli

    err, out = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(cwd)
    env_debug = os.environ.pop("PYDESIGN_DEBUG", None)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            code = cli.main([str(a) for a in args])
    finally:
        os.chdir(old)
        if env_debug is not None:
            os.environ["PYDESIGN_DEBUG"] = env_debug
    return code, out.getvalue(), err.getvalue()


def assert_one_line(code, err, needle):
    assert code == 2, (code, err)
    line = err.rstrip("\n")
    assert "\n" not in line and "Traceback" not in err, err
    assert line.startswith("pydesign: error: "), line
    assert needle in line, (needle, line)


def test_at_least_30_hostile_inputs():
    assert len(HOSTILE) >= 30


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_spec(tmp_path, case):
    content, needle = HOSTILE[case]
    root = tmp_path / "root"
    work = root / "a" / "b"
    work.mkdir(parents=True)
    cfg = work / "in.toml"
    cfg.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    before = tree(root)
    code, _, err = run_cli(["generate", cfg, "--out", work / "out"], cwd=work)
    assert_one_line(code, err, needle)
    assert tree(root) == before, "something was written"


def test_out_is_an_existing_file(tmp_path):
    (tmp_path / "toy.toml").write_text(TOY)
    target = tmp_path / "out"
    target.write_text("precious")
    before = tree(tmp_path)
    code, _, err = run_cli(["generate", tmp_path / "toy.toml", "--out", target], cwd=tmp_path)
    assert_one_line(code, err, "refusing")
    assert tree(tmp_path) == before and target.read_text() == "precious"


def test_out_is_a_foreign_folder(tmp_path):
    """A non-empty folder that is not a pydesign output is never replaced."""
    (tmp_path / "toy.toml").write_text(TOY)
    target = tmp_path / "src"
    target.mkdir()
    (target / "main.c").write_text("int main(void) { return 0; }\n")
    before = tree(tmp_path)
    code, _, err = run_cli(["generate", tmp_path / "toy.toml", "--out", target], cwd=tmp_path)
    assert_one_line(code, err, "refusing")
    assert tree(tmp_path) == before


def test_failed_regeneration_keeps_the_previous_output(tmp_path):
    (tmp_path / "toy.toml").write_text(TOY)
    out = tmp_path / "out"
    code, _, err = run_cli(["generate", tmp_path / "toy.toml", "--out", out], cwd=tmp_path)
    assert code == 0, err
    (tmp_path / "bad.toml").write_text(sub(TOY, "C = [2.5]", "C = [-2.5]"))
    before = tree(tmp_path)
    code, _, err = run_cli(["generate", tmp_path / "bad.toml", "--out", out], cwd=tmp_path)
    assert_one_line(code, err, "thermal.C.0")
    assert tree(tmp_path) == before


def test_output_names_stay_inside_out(tmp_path):
    """A valid spec writes exactly the documented files, all inside --out."""
    (tmp_path / "toy.toml").write_text(TOY)
    code, _, err = run_cli(["generate", tmp_path / "toy.toml", "--out", tmp_path / "o"], cwd=tmp_path)
    assert code == 0, err
    files = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert files == ["o/design.json", "o/pd_fixed.h", "o/test/toy_obs_selftest.c", "o/toy_obs.c", "o/toy_obs.h",
                     "toy.toml"]


@pytest.mark.parametrize("case", ["syntax-double-equals", "prefix-dotdot", "negative-capacity", "not-utf8",
                                  "infeasible-region"])
def test_hostile_through_the_console_script(tmp_path, case):
    """The same through a real process (interpreter start, exit status)."""
    content, needle = HOSTILE[case]
    cfg = tmp_path / "in.toml"
    cfg.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    before = tree(tmp_path)
    env = dict(os.environ)
    env.pop("PYDESIGN_DEBUG", None)
    r = subprocess.run([sys.executable, "-m", "pydesign", "generate", str(cfg), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert_one_line(r.returncode, r.stderr, needle)
    assert r.stdout == "" and tree(tmp_path) == before


# ------------------------------------------- command-line options and logs
LOG_HEAD = "t_s,mode,u_w,y_sensor_c,ambient_c"


def _log(rows) -> str:
    return "\n".join([LOG_HEAD] + [",".join(map(str, r)) for r in rows]) + "\n"


GOOD_ROWS = [(round(0.02 * i, 2), 0, 100.0, 20.0 + 0.1 * i, 0.0) for i in range(20)]
OPTION_CASES = {
    "coef-bits-3": (["generate", "{toy}", "--out", "{out}", "--coef-bits", "3"], "--coef-bits: 3 outside 4..32"),
    "coef-bits-40": (["generate", "{toy}", "--out", "{out}", "--coef-bits", "40"], "--coef-bits: 40 outside 4..32"),
    "state-bits-40": (["generate", "{toy}", "--out", "{out}", "--state-bits", "40"], "--state-bits: 40 outside 8..32"),
    "coef-bits-word": (["generate", "{toy}", "--out", "{out}", "--coef-bits", "many"], "'many' is not an integer"),
    "time-backwards": (["simulate", "{toy}", "--data", "{log}", "--out", "{out}"],
                       "time t_s must increase: 0.05 s at line 8 follows 0.1 s (1 such steps)"),
    "time-constant": (["simulate", "{toy}", "--data", "{log}", "--out", "{out}"], "time t_s must increase"),
    "heater-1e300": (["simulate", "{toy}", "--data", "{log}", "--out", "{out}"],
                     "input heat: 2 of 20 samples outside [0, 250] W (first 1e+300 at line 4"),
    "sensor-2000": (["simulate", "{toy}", "--data", "{log}", "--out", "{out}"],
                    "sensor: 1 of 20 samples outside [-50, 300] degC (first 2000 at line 11"),
}
LOGS = {
    "time-backwards": GOOD_ROWS[:6] + [(0.05, 0, 100.0, 21.0, 0.0)] + GOOD_ROWS[7:],
    "time-constant": [(0.0, 0, 1.0, 20.0, 0.0)] * 5,
    "heater-1e300": GOOD_ROWS[:2] + [(0.04, 0, 1e300, 20.2, 0.0), (0.06, 0, -1.0, 20.3, 0.0)] + GOOD_ROWS[4:],
    "sensor-2000": GOOD_ROWS[:9] + [(0.18, 0, 100.0, 2000.0, 0.0)] + GOOD_ROWS[10:],
}


@pytest.mark.parametrize("case", sorted(OPTION_CASES))
def test_hostile_options_and_logs(tmp_path, case):
    args, needle = OPTION_CASES[case]
    (tmp_path / "toy.toml").write_text(TOY)
    (tmp_path / "log.csv").write_text(_log(LOGS.get(case, GOOD_ROWS)))
    names = {"toy": tmp_path / "toy.toml", "log": tmp_path / "log.csv", "out": tmp_path / "out"}
    before = tree(tmp_path)
    code, _, err = run_cli([a.format(**names) for a in args], cwd=tmp_path)
    assert_one_line(code, err, needle)
    assert tree(tmp_path) == before, "something was written"


@pytest.mark.parametrize("cmd", ["check", "simulate-c", "demo"])
def test_no_c_compiler(tmp_path, monkeypatch, cmd):
    (tmp_path / "toy.toml").write_text(TOY)
    code, _, err = run_cli(["generate", tmp_path / "toy.toml", "--out", tmp_path / "gen"], cwd=tmp_path)
    assert code == 0, err
    (tmp_path / "log.csv").write_text(_log(GOOD_ROWS))
    monkeypatch.setenv("CC", str(tmp_path / "no" / "cc"))
    args = {"check": ["check", tmp_path / "gen", "--steps", "100"],
            "simulate-c": ["simulate", tmp_path / "toy.toml", "--data", tmp_path / "log.csv", "--backend", "c",
                           "--out", tmp_path / "est.csv"],
            "demo": ["demo", "--config", tmp_path / "toy.toml", "--data", tmp_path / "log.csv",
                     "--out", tmp_path / "gen", "--steps", "100"]}[cmd]
    before = tree(tmp_path)
    code, _, err = run_cli(args, cwd=tmp_path)
    assert_one_line(code, err, "no C compiler")
    assert "install gcc or clang, or set CC" in err
    assert tree(tmp_path) == before, "something was written"
