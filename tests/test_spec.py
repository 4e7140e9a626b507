"""Design-file validation: every bad input is one line naming the key."""
from pathlib import Path

import numpy as np
import pytest

from pydesign.core import model, spec
from pydesign.errors import DesignError

ROOT = Path(__file__).resolve().parent.parent
FUSER = (ROOT / "examples" / "fuser.toml").read_text()
TOY = (ROOT / "examples" / "toy.toml").read_text()

RAW = """
Ts = 0.1
[statespace]
states = ["a", "s"]
C = [[0.0, 1.0]]
estimate = "a"
inputs = [{ name = "p", unit = "W", min = 0.0, max = 100.0 }]
[[modes]]
name = "one"
A = [[-0.1, 0.0], [0.25, -0.25]]
B = [[0.01], [0.0]]
[region]
type = "disk"
center = -0.5
radius = 0.3
"""

BAD = {
    "toml syntax": (FUSER.replace("Ts = 0.1", "Ts = = 0.1"), "line 12"),
    "unknown key": (FUSER.replace("Ts = 0.1", "Ts = 0.1\nfoo = 1"), "foo"),
    "nan": (FUSER.replace("C = [67.8,", "C = [nan,"), "thermal.C.0"),
    "inf": (FUSER.replace("Ts = 0.1", "Ts = inf"), "Ts"),
    "negative capacitance": (FUSER.replace("C = [67.8,", "C = [-67.8,"), "thermal.C.0"),
    "zero capacitance": (FUSER.replace("C = [67.8,", "C = [0.0,"), "thermal.C.0"),
    "huge": (FUSER.replace("C = [67.8,", "C = [1e300,"), "thermal.C.0"),
    "wrong type": (FUSER.replace("Ts = 0.1", 'Ts = "fast"'), "Ts"),
    "C keyword": (FUSER.replace('"frame"]', '"int"]'), "C keyword"),
    "duplicate mode": (FUSER.replace('name = "off"', 'name = "standby"'), "unique"),
    "dimension": (FUSER.replace("C = [67.8, 85.9, 610.0]", "C = [67.8, 85.9]"), "2 entries for 3 nodes"),
    "comment marker": (FUSER.replace('prefix = "fuser_obs"', 'prefix = "a*/b"'), "c.prefix"),
    "include in name": (FUSER.replace('name = "fuser unit, 3 nodes + thermistor"', 'name = "x */ #include"'), "name"),
    "non-ascii": (FUSER.replace('prefix = "fuser_obs"', 'prefix = "fus\u00e9r"'), "c.prefix"),
    "newline name": (FUSER.replace('name = "fuser unit, 3 nodes + thermistor"', 'name = "a\\nb"'), "name"),
    "unknown override": (FUSER.replace("loss = { roller = 1.435 }", "loss = { rollerx = 1.435 }"), "rollerx"),
    "no modes": (FUSER.split("# Mode ids")[0] + FUSER.split('heater_gain = { lamp = 0.0 }       # lamp relay open')[1], "modes"),
    "bad region": (FUSER.replace("ra = 0.36", "ra = -1"), "region.ra"),
    "region type": (FUSER.replace('type = "ellipse"', 'type = "blob"'), "region"),
    "heater node": (FUSER.replace('node = "roller"', 'node = "lamp"'), "unknown node"),
    "raw A shape": (RAW.replace("A = [[-0.1, 0.0], [0.25, -0.25]]", "A = [[-0.1, 0.0]]"), "A must be 2 x 2"),
    "raw B shape": (RAW.replace("B = [[0.01], [0.0]]", "B = [[0.01, 1.0], [0.0, 0.0]]"), "B must be 2 x 1"),
    "raw thermal override": (RAW.replace('name = "one"', 'name = "one"\nloss = { a = 1.0 }'), "thermal"),
    "both kinds": (FUSER + RAW.split("Ts = 0.1")[1].split("[[modes]]")[0], "exactly one"),
    "missing sensor lag": (FUSER.replace("T = 3.94 ", "# "), "sensor.T"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_spec_one_line(case):
    text, needle = BAD[case]
    with pytest.raises(DesignError) as e:
        spec.parse(text, "x.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("x.toml: ")
    assert needle in msg, msg


def test_examples_parse_and_build():
    s = spec.parse(FUSER)
    m = model.build(s)
    assert m.n_states == 4 and m.n_modes == 5 and m.n_inputs == 1
    assert m.mode_names == ("warmup", "standby", "rotation", "feeding", "off")
    assert m.ambient_runtime
    # Thermal network: Metzler, stable, sensor row is the first-order lag.
    for A in m.A:
        off = A - np.diag(np.diag(A))
        assert np.all(off >= 0) and np.all(np.linalg.eigvals(A).real < 0)
        assert A[-1, 0] == pytest.approx(1 / 3.94) and A[-1, -1] == pytest.approx(-1 / 3.94)
    assert np.all(m.B[4] == 0)  # lamp relay open in "off"
    t = model.build(spec.parse(TOY))
    np.testing.assert_allclose(t.A[0], [[-1.1 / 2.5, 0], [0.2, -0.2]])
    np.testing.assert_allclose(t.B[0], [[1 / 2.5], [0]])


def test_raw_statespace():
    m = model.build(spec.parse(RAW))
    assert m.state_names == ("a", "s") and m.estimate_index == 0
    np.testing.assert_allclose(m.C, [[0, 1]])


def test_per_mode_override_applies():
    m = model.build(spec.parse(FUSER))
    # feeding: roller loss 1.435 W/K, nip 1.82 W/K; standby: 0.419 and 0.445.
    assert m.A[3][0, 0] == pytest.approx(-(1.435 + 1.82) / 67.8)
    assert m.A[1][0, 0] == pytest.approx(-(0.419 + 0.445) / 67.8)
    assert m.A[3][0, 1] == pytest.approx(1.82 / 67.8)


def test_sampling_too_slow():
    with pytest.raises(DesignError, match="Ts"):
        model.build(spec.parse(TOY.replace("Ts = 0.02", "Ts = 30.0")))
