"""pydesign fit: sensor gain / disturbance in the spec, scoring, the fit command."""
from __future__ import annotations

import numpy as np
import pytest

from pydesign.core import model as _model
from pydesign.core import spec as _spec
from pydesign.errors import DesignError

THERMAL = """
name = "two nodes"
Ts = 0.1
[thermal]
nodes = ["a", "b"]
C = [50.0, 200.0]
loss = [0.3, 0.1]
couplings = [{ a = "a", b = "b", g = 0.5 }]
heaters = [{ name = "h", node = "a", gain = 1.0, max = 500.0 }]
[[modes]]
name = "on"
[sensor]
T = 4.0
%s
[region]
type = "ellipse"
c = 0.4
ra = 0.36
rb = 0.4
"""


def test_sensor_gain_and_disturbance_in_model():
    base = _model.build(_spec.parse(THERMAL % ""))
    g = _model.build(_spec.parse(THERMAL % "gain = 0.9"))
    assert base.A[0, 2, 0] == 1.0 / 4.0           # gain 1: the old expression, bit for bit
    assert g.A[0, 2, 0] == pytest.approx(0.9 / 4.0)
    d = _model.build(_spec.parse(THERMAL % '[disturbance]\nnode = "a"'))
    assert d.state_names == ("a", "b", "sensor", "a_flux")
    assert d.C.tolist() == [[0.0, 0.0, 1.0, 0.0]]
    assert d.A[0, 0, 3] == pytest.approx((0.3 + 0.5) / 50.0)   # G0 / C of node a
    assert not np.any(d.A[0, 3])                                  # dw/dt = 0
    np.testing.assert_array_equal(d.A[0, :3, :3], base.A[0])


@pytest.mark.parametrize("extra, msg", [
    ("gain = 0.1", "sensor.gain"),
    ('[disturbance]\nnode = "zz"', "not a declared node"),
])
def test_sensor_gain_and_disturbance_refused(extra, msg):
    with pytest.raises(DesignError, match=msg):
        _spec.parse(THERMAL % extra)
