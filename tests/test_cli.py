"""Every CLI error path: exit code 2, one line on stderr, no traceback,
nothing written to --out. And the happy paths of each command."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FUSER = (ROOT / "examples" / "fuser.toml").read_text()
DATA = ROOT / "examples" / "data" / "public_set1.csv"

# mode "broken": node b is invisible to the sensor and its pole (-0.01) lies outside the region
# (Re s < -0.05), so the observer cannot be certified there (a stable pole inside is accepted)
RAW_UNOBS = """
Ts = 0.1
[statespace]
states = ["a", "b", "s"]
C = [[0.0, 0.0, 1.0]]
estimate = "a"
inputs = [{ name = "p", unit = "W", min = 0.0, max = 100.0 }]
[[modes]]
name = "ok"
A = [[-0.1, 0.0, 0.0], [0.0, -0.2, 0.0], [0.25, 0.05, -0.25]]
B = [[0.01], [0.0], [0.0]]
[[modes]]
name = "broken"
A = [[-0.1, 0.0, 0.0], [0.0, -0.01, 0.0], [0.25, 0.0, -0.25]]
B = [[0.01], [0.0], [0.0]]
[region]
type = "halfplane"
alpha = 0.05
"""


def run(*args, cwd=None):
    env = dict(os.environ)
    env.pop("PYDESIGN_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "pydesign", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


def assert_one_line_error(r, needle):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert "Traceback" not in r.stderr and "\n" not in err, r.stderr
    assert err.startswith("pydesign: error: ") and needle in err, err


CASES = {
    "missing file": (None, "cannot read"),
    "toml syntax": (FUSER.replace("Ts = 0.1", "Ts = = 0.1"), "line 12"),
    "schema": (FUSER.replace("Ts = 0.1", "Ts = 0.1\nbogus = 3"), "bogus"),
    "non-finite": (FUSER.replace("Ts = 0.1", "Ts = nan"), "Ts"),
    "negative capacitance": (FUSER.replace("C = [67.8,", "C = [-1.0,"), "thermal.C.0"),
    "dimension mismatch": (RAW_UNOBS.replace("B = [[0.01], [0.0], [0.0]]", "B = [[0.01], [0.0]]", 1), "B must be 3 x 1"),
    "unobservable mode": (RAW_UNOBS, "unobservable"),
    "infeasible LMI": (FUSER.replace('type = "ellipse"\nc = 0.4\nra = 0.36\nrb = 0.4',
                                     'type = "halfplane"\nalpha = 0.5'), "infeasible"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_generate_errors(tmp_path, case):
    text, needle = CASES[case]
    cfg = tmp_path / "in.toml"
    if text is not None:
        cfg.write_text(text)
    out = tmp_path / "out"
    r = run("generate", cfg, "--out", out)
    assert_one_line_error(r, needle)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == (["in.toml"] if text is not None else [])


def test_uncertified_refused_then_allowed(tmp_path):
    cfg = tmp_path / "in.toml"
    # 8-bit coefficients in the shift form: not certified (the delta form is, since issue 12)
    text = FUSER.replace("coef_bits = 16", "coef_bits = 8").replace('realization = "delta"', 'realization = "shift"')
    assert text != FUSER
    cfg.write_text(text)
    out = tmp_path / "out"
    r = run("generate", cfg, "--out", out)
    assert_one_line_error(r, "certif")
    assert not out.exists()
    r = run("generate", cfg, "--out", out, "--allow-uncertified")
    assert r.returncode == 0, r.stderr
    assert "UNCERTIFIED" in (out / "fuser_obs.h").read_text()
    assert "NOT CERTIFIED" in r.stdout


def test_usage_error_is_exit_2():
    assert_one_line_error(run("generate"), "required")
    assert_one_line_error(run("frobnicate"), "invalid choice")


def test_simulate_bad_data(tmp_path):
    cfg = ROOT / "examples" / "fuser.toml"
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,mode,u_w\n0,0,1\n")
    out = tmp_path / "o.csv"
    assert_one_line_error(run("simulate", cfg, "--data", bad, "--out", out), "y_sensor_c")
    bad.write_text("t_s,mode,u_w,y_sensor_c,ambient_c\n0,9,1,20,20\n")
    assert_one_line_error(run("simulate", cfg, "--data", bad, "--out", out), "mode ids [9]")
    bad.write_text("t_s,mode,u_w,y_sensor_c,ambient_c\n0,0,x,20,20\n")
    assert_one_line_error(run("simulate", cfg, "--data", bad, "--out", out), "non-numeric")
    assert not out.exists()


def test_check_not_a_design_folder(tmp_path):
    assert_one_line_error(run("check", tmp_path), "design.json")


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """backend -> CSV written by ``pydesign simulate`` of the fuser on one
    log (each backend run once per module)."""
    cache = {}

    def get(backend: str) -> Path:
        if backend not in cache:
            out = tmp_path_factory.mktemp("sim") / f"{backend}.csv"
            r = run("simulate", ROOT / "examples" / "fuser.toml", "--data", DATA, "--backend", backend,
                    "--out", out)
            assert r.returncode == 0, r.stderr
            cache[backend] = out
        return cache[backend]
    return get


@pytest.mark.parametrize("backend", ["float", "fixed", "c"])
def test_simulate_backends(simulated, backend):
    out = simulated(backend)
    head = out.read_text().splitlines()[0].split(",")
    assert head == ["t_s", "mode", "u_w", "y_sensor_c", "theta_true_c", "ambient_c", "theta_est_c"]
    est = np.loadtxt(out, delimiter=",", skiprows=1)[:, -1]
    assert len(est) == 3600 and np.all(np.isfinite(est))


def test_fixed_and_c_backends_identical(simulated):
    """The generated C (compiled through cffi) and the Python integer
    reference write the same file, byte for byte."""
    assert simulated("fixed").read_text() == simulated("c").read_text()


def test_generate_check_demo(tmp_path):
    out = tmp_path / "gen"
    r = run("generate", ROOT / "examples" / "toy.toml", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "CERTIFIED" in r.stdout
    r = run("check", out, "--steps", "20000")
    assert r.returncode == 0 and "PASS" in r.stdout, r.stdout + r.stderr
    r = run("demo", "--out", tmp_path / "demo", "--steps", "20000", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for key in ("certificate: CERTIFIED", "bit-exact  : PASS", "bounds", "max |fixed - float|"):
        assert key in r.stdout, r.stdout


def test_non_editable_install_finds_templates(tmp_path):
    """A wheel install (not the source tree) carries templates and runtime."""
    wheel_dir = tmp_path / "wheel"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(wheel_dir), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    site = tmp_path / "site"
    whl = next(wheel_dir.glob("pydesign-*.whl"))
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(whl)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import pydesign, pydesign.cli as c;"
            "assert pydesign.__file__.startswith(sys.argv[1]), pydesign.__file__;"
            "sys.exit(c.main(['generate', sys.argv[2], '--out', sys.argv[3]]))")
    out = tmp_path / "gen"
    r = subprocess.run([sys.executable, "-c", code, str(site), str(ROOT / "examples" / "toy.toml"), str(out)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (out / "toy_obs.c").exists() and (out / "pd_fixed.h").exists()


def _walk(parser, path=("pydesign",)):
    """(command path, action) for every option and positional of every
    (sub)command."""
    import argparse

    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _walk(sp, path + (name,))
        elif not isinstance(a, argparse._HelpAction):
            yield path, a


def test_every_option_has_help_text():
    from pydesign import cli

    actions = list(_walk(cli.make_parser()))
    assert len(actions) > 60
    missing = [f"{' '.join(p)} {a.option_strings or a.dest}" for p, a in actions if not (a.help or "").strip()]
    assert not missing, missing
    cmds = {p[1] for p, _ in actions if len(p) > 1}
    assert {"generate", "simulate", "check", "demo", "init", "identify", "sweep", "paper", "target-report"} <= cmds


def test_version():
    import pydesign

    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"pydesign {pydesign.__version__}", r.stdout + r.stderr


@pytest.mark.parametrize("kind", ["thermal", "statespace"])
def test_init_writes_a_commented_template_generate_accepts(tmp_path, kind):
    from pydesign.core import spec

    cfg = tmp_path / f"{kind}.toml"
    r = run("init", f"--{kind}", cfg)
    assert r.returncode == 0, r.stderr
    text = cfg.read_text()
    assert text.count("#") >= 10 and f"[{kind}]" in text
    sp, _ = spec.load(cfg)
    assert (sp.thermal is not None) == (kind == "thermal")
    assert_one_line_error(run("init", cfg), "exists")
    assert cfg.read_text() == text
    if kind == "statespace":  # the thermal one is generated by tests/test_wheel.py
        r = run("generate", cfg, "--out", tmp_path / "gen")
        assert r.returncode == 0 and "certificate: CERTIFIED" in r.stdout, r.stdout + r.stderr


def test_polytope_bound_is_announced(tmp_path):
    """The minutes-long polytope bound says so before it starts; an error
    still leaves exactly one line on stderr (here: an infeasible region)."""
    cfg = tmp_path / "in.toml"
    cfg.write_text(FUSER.replace("scaling = \"row\"", "scaling = \"row\"\nstate_bound = \"polytope\"")
                   .replace('type = "ellipse"\nc = 0.4\nra = 0.36\nrb = 0.4', 'type = "halfplane"\nalpha = 0.5'))
    r = run("generate", cfg, "--out", tmp_path / "out")
    assert_one_line_error(r, "infeasible")
    assert 'state_bound = "polytope": proving the switched state bounds takes minutes' in r.stdout


def test_ctrl_c_inside_an_import_is_reported_as_an_interruption():
    """A SIGINT that lands in an extension module's initialisation surfaces
    as ImportError ("initialization failed"); the CLI reports it as an
    interruption (exit 130), not as an internal error."""
    from pydesign import cli

    seen = cli._SigintSeen()
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ImportError("initialization failed")
    except ImportError as e:
        chained = e
    assert cli._interrupted(chained, seen)
    assert not cli._interrupted(ImportError("initialization failed"), seen)
    with pytest.raises(KeyboardInterrupt):
        seen(2, None)
    assert seen.fired and cli._interrupted(ImportError("initialization failed"), seen)
