"""``[sensor] T2``: a second sensor pole in series (``T ds/dt = gain dtheta -
s``, ``T2 dy/dt = s - y``): schema, model, the pipeline and the generated C
bit for bit, fit's sensor helpers, and fit's choice of the sensor model by
held-out validation (two poles only where the logs show them)."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
from scipy.linalg import expm

from pydesign.codegen import emit
from pydesign.core import model as _model, pipeline, spec as _spec
from pydesign.errors import DesignError
from pydesign.studies import fit
from pydesign.studies import identify as _identify
from pydesign.studies.data import Log
from pydesign.verify import check
from synthetic import FUSER_TOML

T2 = 1.7   # s


def _with_T2(text: str, T2=T2) -> str:
    """The design text with ``[sensor] T2``; an "h2" design's process noise
    gets an entry for the second sensor state (the first one's value)."""
    text = text.replace("[sensor]\n", f"[sensor]\nT2 = {T2}\n", 1)
    if "process_noise = [" in text:
        head, rest = text.split("process_noise = [", 1)
        vals, tail = rest.split("]", 1)
        text = f"{head}process_noise = [{vals}, {vals.split(',')[-1].strip()}]{tail}"
    return text


def test_spec_and_model_with_a_second_sensor_pole():
    text = FUSER_TOML.read_text()
    sp0, sp = _spec.parse(text, "fuser.toml"), _spec.parse(_with_T2(text), "t2.toml")
    assert sp.sensor.T2 == T2 and sp0.sensor.T2 is None
    assert "T2" not in sp0.model_dump()["sensor"]          # existing hashes stay
    m0, m = _model.build(sp0), _model.build(sp)
    N = len(sp.thermal.nodes)
    assert m.n_states == m0.n_states + 1 == N + 2
    assert m.state_names == m0.state_names[:N] + (_model.SENSOR_STAGE1, "sensor")
    assert np.array_equal(m.C[0], np.eye(N + 2)[N + 1]) and m.estimate_index == 0
    # the first stage is the old sensor row; the second reads the first
    assert np.array_equal(m.A[:, :N + 1, :N + 1], m0.A)
    assert np.all(m.A[:, N + 1, N] == 1.0 / T2) and np.all(m.A[:, N + 1, N + 1] == -1.0 / T2)
    assert not np.any(m.A[:, N + 1, :N]) and not np.any(m.A[:, :N + 1, N + 1]) and not np.any(m.B[:, N + 1])
    # with the disturbance state: it comes last, its column feeds node 0
    spd = _spec.parse(_with_T2(text) + '\n[disturbance]\nnode = "%s"\n' % sp.thermal.nodes[0], "d.toml")
    md = _model.build(spd)
    assert md.state_names[-1] == f"{sp.thermal.nodes[0]}_flux" and md.n_states == N + 3
    assert np.all(md.A[:, 0, -1] > 0) and not np.any(md.A[:, N:, -1])
    for bad in ("0", "-1.0", "nan"):
        with pytest.raises(DesignError, match="T2"):
            _spec.parse(_with_T2(text, bad), "bad.toml")
    with pytest.raises(DesignError, match="T2"):
        _identify.identify([], sp)   # the network fit's sensor has one lag


def test_statespace_rejects_T2():
    ss = (FUSER_TOML.parents[1] / "templates" / "init_statespace.toml").read_text()
    assert "[sensor]" in ss and "[statespace]" in ss
    with pytest.raises(DesignError, match="T2"):
        _spec.parse(_with_T2(ss), "toy.toml")


@pytest.fixture(scope="module")
def two_pole_result():
    text = _with_T2(FUSER_TOML.read_text())
    sp = _spec.parse(text, "t2.toml")
    return pipeline.run(sp, hashlib.sha256(text.encode()).hexdigest(), "t2.toml")


def test_pipeline_with_two_poles_certifies_and_c_is_bit_exact(two_pole_result, tmp_path):
    res = two_pole_result
    assert res.certificate.certified and res.quantized.n_states == res.model.n_states
    out = emit.write(res, tmp_path / "o")
    hdr = (out / f"{res.prefix}.h").read_text()
    assert _model.SENSOR_STAGE1 in hdr
    rep = check.check(out, n_random=20_000)
    assert rep.ok and rep.mismatches == 0, rep.verdict


# --------------------------------------------------------------- fit's helpers

def _two_stage_exact(theta_dev, mode, T1, T2, g, Ts, x0):
    """Reference: exact ZOH (expm) of the two-stage sensor, one step at a time."""
    x = np.array([x0, x0], float)
    out = np.empty(len(theta_dev))
    Es = {}
    for t1 in set(float(T1[k]) for k in np.unique(mode)):
        M = np.zeros((3, 3))
        M[:2, :2] = [[-1 / t1, 0.0], [1 / T2, -1 / T2]]
        M[0, 2] = g / t1
        Es[t1] = expm(M * Ts)
    for k, d in enumerate(theta_dev):
        out[k] = x[1]
        E = Es[float(T1[mode[k]])]
        x = E[:2, :2] @ x + E[:2, 2] * d
    return out


def test_sensor_pred_two_poles_is_the_exact_discretization():
    rng = np.random.default_rng(2)
    n, Ts = 400, 0.1
    mode = np.repeat(rng.integers(0, 3, n // 40), 40)
    amb = np.full(n, 22.0)
    theta = amb + 80 + np.cumsum(rng.normal(0, 1, n))
    lg = Log(name="x", t=np.arange(n) * Ts, mode=mode, u=np.zeros((n, 1)), y=np.full(n, 30.0),
             ambient=amb, theta_true=theta, columns=())
    Tm, g, off = np.array([3.0, 4.5, T2]), 0.93, -0.8     # mode 2: both stages equal (limit case)
    want = _two_stage_exact(theta - amb, mode, Tm, T2, g, Ts, 30.0 - 22.0 - off) + amb + off
    assert np.max(np.abs(fit.sensor_pred_modes(Tm, g, off, lg, Ts, T2) - want)) < 1e-9
    want1 = _two_stage_exact(theta - amb, np.zeros(n, int), [3.0], T2, g, Ts, 30.0 - 22.0 - off)
    assert np.max(np.abs(fit.sensor_pred_modes(np.full(3, 3.0), g, off, lg, Ts, T2) - want1 - amb - off)) < 1e-9
    # corrected: a noise-free two-pole reading becomes the one-lag reading of its first stage
    lg2 = Log(name="x", t=lg.t, mode=mode, u=lg.u, y=want, ambient=amb, theta_true=theta, columns=())
    c = fit.corrected(lg2, g, off, T2, Tm, Ts)
    one = fit.sensor_pred_modes(Tm, 1.0, 0.0, Log(name="x", t=lg.t, mode=mode, u=lg.u,
                                                 y=amb + (want - amb - off) / g, ambient=amb,
                                                 theta_true=theta, columns=()), Ts)
    assert np.max(np.abs(c.y - one)) < 1e-9
    assert fit.corrected(lg2, g, off).y == pytest.approx(amb + (want - amb - off) / g)


def _sensor_logs(T2, seed: int, n: int = 6000, Ts: float = 0.1, T=3.0, g: float = 0.95,
                 off: float = 0.0):
    """Two synthetic logs, two modes alternating every 60 s, thermocouple
    steps at several levels; reading ``ambient + off`` + the sensor (one lag
    ``T``, or with ``T2`` a second stage, exact expm steps) + white noise,
    quantized to 1/8 K."""
    rng = np.random.default_rng(seed)
    logs = []
    for i in range(2):
        lev = np.repeat(rng.uniform(40.0, 160.0, size=n // 300 + 1), 300)[:n]
        lev = lev + np.cumsum(rng.normal(0, 0.3, n))
        mode = (np.arange(n) // 600 % 2).astype(np.int64)
        amb = np.full(n, 22.0)
        if T2 is None:
            A, B = np.array([[-1 / T]]), np.array([g / T])
        else:
            A, B = np.array([[-1 / T, 0.0], [1 / T2, -1 / T2]]), np.array([g / T, 0.0])
        M = np.zeros((len(A) + 1, len(A) + 1))
        M[:-1, :-1], M[:-1, -1] = A, B
        E = expm(M * Ts)
        Phi, Gam = E[:-1, :-1], E[:-1, -1]
        x = np.full(len(A), g * lev[0])
        d = np.empty(n)
        for j in range(n):
            d[j] = x[-1]
            x = Phi @ x + Gam * lev[j]
        y = np.round((amb + off + d + rng.normal(0, 0.2, n)) / 0.125) * 0.125
        logs.append(Log(name=f"s{seed}_{i}", t=np.arange(n) * Ts, mode=mode, u=np.zeros((n, 1)),
                        y=y, ambient=amb, theta_true=amb + lev, columns=()))
    return logs


def test_fit_takes_the_second_pole_only_when_validation_wants_it():
    logs = _sensor_logs(1.5, seed=4)
    _, fls = fit.folds(logs, 2)
    s = fit.select_sensor(logs, fls, 0.1, 4.0, 2)
    assert s["model"] == "two_pole", s
    assert sorted([s["T_s"], s["T2_s"]]) == [pytest.approx(1.5, abs=0.15), pytest.approx(3.0, abs=0.15)]
    assert s["gain"] == pytest.approx(0.95, abs=0.01) and s["offset"] == 0.0 and s["T_modes"] is None
    one = min(v for k, v in s["validation_rms"].items() if "two_pole" not in k)
    assert s["validation_rms"]["two_pole"] < 0.5 * one
    assert fit.compensator_lag(s) == (s["fit"]["T"], s["fit"]["g"])   # G2 inverts one lag
    # one pole in the data: the one-pole model is kept (the second pole does not pay)
    logs1 = _sensor_logs(None, seed=4)
    s1 = fit.select_sensor(logs1, fit.folds(logs1, 2)[1], 0.1, 4.0, 2)
    assert s1["model"] == "gain" and s1["T2_s"] is None, s1
    assert s1["T_s"] == pytest.approx(3.0, abs=0.1) and fit.compensator_lag(s1) == (s1["T_s"], s1["gain"])


@pytest.mark.parametrize("disturbance", [False, True])
def test_observer_spec_with_two_poles_sizes_the_h2_noise(disturbance):
    """fit's observer spec: ``[sensor] T2`` set, one process-noise entry per
    state (two sensor states, the disturbance last); the design solves."""
    from types import SimpleNamespace

    sp = _spec.parse(FUSER_TOML.read_text(), "fuser.toml")
    ir = SimpleNamespace(spec=sp)
    reg = fit.region_from(0.4 / 5.0, 8.0 / 5.0)
    lv = {"sensor": 0.2, "node": 0.01}
    o = fit.observer_spec(sp, ir, 3.4, 0.97, disturbance, reg, "h2", lv, 1.0, offset=-0.5, T2=T2)
    m = _model.build(o)
    N = len(sp.thermal.nodes)
    assert o.sensor.T2 == T2 and o.sensor.offset == -0.5 and m.n_states == N + 2 + disturbance
    assert len(o.design.process_noise) == m.n_states
    assert o.design.process_noise[N] == o.design.process_noise[N + 1] < o.design.process_noise[0]
    o1 = fit.observer_spec(sp, ir, 3.4, 0.97, disturbance, reg, "h2", lv, 1.0)
    assert o1.sensor.T2 is None and len(o1.design.process_noise) == m.n_states - 1
    if not disturbance:
        F, G, e = fit.float_observer(o)
        assert F.shape[1:] == (N + 2, N + 2) and e == 0


def test_fit_two_poles_with_offset_reports_that_fits_lags():
    logs = _sensor_logs(1.5, seed=6, off=1.5)
    s = fit.select_sensor(logs, fit.folds(logs, 2)[1], 0.1, 4.0, 2,
                          models=("gain", "offset", "two_pole", "two_pole+offset"))
    assert s["model"] == "two_pole+offset" and s["offset"] == pytest.approx(1.5, abs=0.2), s
    assert sorted([s["T_s"], s["T2_s"]]) == [pytest.approx(1.5, abs=0.15), pytest.approx(3.0, abs=0.15)]
