"""The public Python API (``import pydesign``) and the test-suite hygiene."""
from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def test_no_test_module_imports_another_test_module():
    bad = []
    for f in sorted(TESTS.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            bad += [f"{f.name}: {n}" for n in names if n.split(".")[0].startswith("test_")]
        if f.name != Path(__file__).name:  # code run in a subprocess, too
            bad += [f"{f.name}: in a string" for _ in range(f.read_text().count("from test_"))]
    assert not bad, bad


# ------------------------------------------------------------ public API
import inspect  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import pydesign  # noqa: E402
from pydesign import DesignError  # noqa: E402

REPO = TESTS.parent
TOY = REPO / "examples" / "toy.toml"
A_IDLE = np.array([[-0.01, 0.0], [0.25, -0.25]])
A_RUN = np.array([[-0.03, 0.0], [0.25, -0.25]])
B = np.array([[0.004], [0.0]])
C = np.array([[0.0, 1.0]])
SS = dict(Ts=0.1, inputs=[{"name": "heater", "unit": "W", "min": 0.0, "max": 500.0}],
          region={"type": "ellipse", "c": 0.4, "ra": 0.36, "rb": 0.4}, states=["core", "sensor"],
          estimate="core")


def readme_example() -> str:
    text = (REPO / "README.md").read_text()
    m = re.search(r"## Python API\n.*?```python\n(.*?)```", text, re.S)
    assert m, "README has no Python API example"
    return m.group(1)


def test_import_is_light_and_all_resolves():
    code = "import sys, pydesign; print(sorted(m for m in ('numpy', 'cvxpy', 'scipy', 'pydantic') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"
    for name in pydesign.__all__:
        assert getattr(pydesign, name) is not None, name
    with pytest.raises(AttributeError):
        pydesign.no_such_name  # noqa: B018


def test_version_matches_the_package_metadata():
    import tomllib

    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert pydesign.__version__ == meta


def test_every_public_name_has_a_numpydoc_docstring():
    from numpydoc.docscrape import FunctionDoc

    missing = []
    for name in pydesign.__all__:
        if name == "__version__":
            continue
        obj = getattr(pydesign, name)
        if inspect.isclass(obj):
            if not (obj.__doc__ or "").strip():
                missing.append(f"{name}: no docstring")
            continue
        doc = FunctionDoc(obj)
        params = [p for p in inspect.signature(obj).parameters.values()]
        documented = {n.strip() for p in doc["Parameters"] for n in p.name.replace("*", "").split(",")}
        for p in params:
            if p.name not in documented:
                missing.append(f"{name}: parameter {p.name} undocumented")
        for sec in ("Returns", "Raises"):
            if not doc[sec]:
                missing.append(f"{name}: no {sec} section")
        if not doc["Summary"]:
            missing.append(f"{name}: no summary")
    assert not missing, missing


def test_load_accepts_path_text_dict_and_numpy():
    a = pydesign.load(TOY)
    b = pydesign.load(TOY.read_text())
    d = a.model_dump(exclude_none=True)
    d["thermal"]["C"] = np.array(d["thermal"]["C"])          # numpy where the file has lists
    d["Ts"] = np.float64(d["Ts"])
    c = pydesign.load(d)
    assert a == b == c
    with pytest.raises(DesignError, match=r"unknown key: thermal\.Cap \(did you mean 'C'\?\)"):
        pydesign.load(TOY.read_text().replace("C = [2.5]", "Cap = [2.5]"))
    with pytest.raises(DesignError, match="cannot read a design from int"):
        pydesign.load(3)


def test_build_from_a_path_matches_the_command_line_hash():
    from pydesign.core import pipeline

    r1, r2 = pydesign.build(TOY), pipeline.build(TOY)
    assert r1.spec_hash == r2.spec_hash and r1.spec_name == r2.spec_name == "toy.toml"
    assert np.array_equal(r1.quantized.coef, r2.quantized.coef)
    with pytest.raises(DesignError, match=r"fixed_point: coef_bits: Input should be less than or equal to 32"):
        pydesign.build(TOY, coef_bits=40)


class _Sys:  # duck-typed python-control StateSpace
    def __init__(self, A, B, C, D=None, dt=0):
        self.A, self.B, self.C, self.D, self.dt = A, B, C, np.zeros((1, 1)) if D is None else D, dt


@pytest.mark.parametrize("kind", ["tuples", "objects", "control"])
def test_spec_from_systems_builds_a_certified_observer(kind, tmp_path):
    if kind == "control":
        control = pytest.importorskip("control")
        systems = {"idle": control.ss(A_IDLE, B, C, 0), "running": control.ss(A_RUN, B, C, 0)}
    elif kind == "objects":
        systems = [("idle", _Sys(A_IDLE, B, C)), ("running", _Sys(A_RUN, B, C))]
    else:
        systems = {"idle": (A_IDLE, B, C), "running": (A_RUN, B.tolist(), C, [[0.0]])}
    spec = pydesign.spec_from_systems(systems, **SS)
    assert spec.statespace.states == ["core", "sensor"] and [m.name for m in spec.modes] == ["idle", "running"]
    assert spec.modes[1].A == A_RUN.tolist()
    res = pydesign.build(spec)
    assert res.certificate.certified and res.model.estimate_index == 0
    out = pydesign.write(res, tmp_path / "obs")
    assert (out / "observer.h").is_file()


def test_spec_from_systems_refuses_what_it_cannot_represent():
    with pytest.raises(DesignError, match="D must be zero"):
        pydesign.spec_from_systems({"a": _Sys(A_IDLE, B, C, D=np.ones((1, 1)))}, **SS)
    with pytest.raises(DesignError, match="C differs"):
        pydesign.spec_from_systems({"a": (A_IDLE, B, C), "b": (A_RUN, B, 2 * C)}, **SS)
    with pytest.raises(DesignError, match="continuous-time"):
        pydesign.spec_from_systems({"a": _Sys(A_IDLE, B, C, dt=0.1)}, **SS)
    with pytest.raises(DesignError, match=r"modes\.0\.A\.0\.0: Input should be a finite number"):
        pydesign.spec_from_systems({"a": (np.array([[np.nan, 0], [0, 1]]), B, C)}, **SS)


def test_simulate_checks_the_log_against_the_design(tmp_path):
    res = pydesign.build(TOY)
    rows = ["t_s,mode,u_w,y_sensor_c"] + [f"{0.02 * i:.2f},0,100,{20 + i * 0.01:.3f}" for i in range(50)]
    good = tmp_path / "good.csv"
    good.write_text("\n".join(rows) + "\n")
    fixed, flt = pydesign.simulate(res, good), pydesign.simulate(res, pydesign.load_log(good, res), "float")
    assert fixed.estimate.shape == (50,) and fixed.sat_count == 0 and fixed.rms_error() is None
    assert np.max(np.abs(fixed.estimate - flt.estimate)) <= res.certificate.estimate_error_bound
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(rows[:10] + ["0.18,0,1e300,2000"] + rows[11:]) + "\n")
    with pytest.raises(DesignError, match=r"input heat: 1 of 50 samples outside \[0, 250\] W .*line 11.*"
                                          r"sensor: 1 of 50 samples outside \[-50, 300\]"):
        pydesign.simulate(res, bad)


def test_readme_python_api_example_runs(tmp_path):
    script = tmp_path / "example.py"
    script.write_text(readme_example())
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "PASS" in r.stdout and "RMS error" in r.stdout
    assert (tmp_path / "build" / "api_fuser" / "design.json").is_file()


def test_sweep_accepts_a_dict_spec():
    d = pydesign.load(TOY).model_dump(exclude_none=True)
    res = pydesign.sweep(d, coef_bits=(16,), state_bits=(32,), speeds=(1.0,), realizations=("shift",),
                         noise=(0.1,), adc_bits=(0,), datasets=1, steps=500, verify=False)
    assert len(res.rows) == 1 and res.rows[0]["certified"]
