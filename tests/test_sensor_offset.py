"""``[sensor] offset``: schema, model, the integer / float references, the
generated C (fixed and float32) bit for bit, design.json, and fit's choice
of the sensor model by held-out validation."""
from __future__ import annotations

import dataclasses
import hashlib
import tomllib

import numpy as np
import pytest

from pydesign.codegen import emit
from pydesign.core import model as _model, pipeline, spec as _spec
from pydesign.core.fixedpoint import INT32_MAX, to_fixed
from pydesign.core.reference import run_fixed, run_float
from pydesign.errors import DesignError

import example_text
from pydesign.studies import fit
from pydesign.studies.data import Log
from pydesign.verify import check
from pydesign.verify.check import load_quantized
from synthetic import FUSER_TOML, synthetic_result

OFF = 1.37   # K, not on the Q16 grid: the model rounds it


def _with_offset(text: str, off) -> str:
    return text.replace("[sensor]\n", f"[sensor]\noffset = {off}\n", 1)


def test_spec_accepts_offset_and_model_rounds_it_to_q_fT():
    text = FUSER_TOML.read_text()
    sp = _spec.parse(_with_offset(text, OFF), "off.toml")
    assert sp.sensor.offset == OFF
    mdl = _model.build(sp)
    f = sp.fixed_point.temperature_frac_bits
    assert mdl.sensor_offset == to_fixed(OFF, f) * 2.0 ** -f != OFF
    assert abs(mdl.sensor_offset - OFF) <= 2.0 ** -(f + 1)
    # absent / 0: no key in the canonical dump, so existing hashes stay
    sp0 = _spec.parse(text, "fuser.toml")
    assert "offset" not in sp0.model_dump()["sensor"] and _model.build(sp0).sensor_offset == 0.0
    assert _spec.parse(_with_offset(text, 0.0), "z.toml").model_dump() == sp0.model_dump()


@pytest.mark.parametrize("bad", ["60.0", "-50.5", "nan", "inf", '"1.0"'])
def test_spec_rejects_bad_offset(bad):
    with pytest.raises(DesignError, match="offset"):
        _spec.parse(_with_offset(FUSER_TOML.read_text(), bad), "bad.toml")


def test_reference_offset_is_a_shift_of_the_reading():
    """run_fixed / run_float with y_offset k on readings y + k equal the
    offset-free observer on y (no saturation in range); an int32 extreme
    minus the offset saturates and is counted."""
    q = synthetic_result(coef_width=16).quantized
    k = to_fixed(OFF, q.f_T)
    qk = dataclasses.replace(q, y_offset=k)
    rng = np.random.default_rng(3)
    N = 400
    modes = rng.integers(0, q.n_modes, size=N)
    u = rng.integers(0, 300 << q.f_u[0], size=(N, q.n_api_inputs))
    y = rng.integers(20 << q.f_T, 200 << q.f_T, size=N)
    y0 = int(y[0])
    a, b = run_fixed(q, y0, modes, u, y), run_fixed(qk, y0 + k, modes, u, y + k)
    assert np.array_equal(a.est, b.est) and np.array_equal(a.x, b.x) and a.sat_count == b.sat_count
    uf, yf = u * 2.0 ** -q.f_u[0], y * 2.0 ** -q.f_T
    fa, _ = run_float(q, yf[0], modes, uf, yf, 25.0)
    fb, _ = run_float(qk, yf[0] + k * 2.0 ** -q.f_T, modes, uf, yf + k * 2.0 ** -q.f_T, 25.0)
    assert np.allclose(fa, fb, rtol=0, atol=1e-9)
    neg = dataclasses.replace(q, y_offset=-k)
    tr = run_fixed(neg, INT32_MAX, modes[:3], u[:3], np.full(3, INT32_MAX))
    tr0 = run_fixed(q, INT32_MAX, modes[:3], u[:3], np.full(3, INT32_MAX))
    assert tr.sat_count == tr0.sat_count + 4      # init + three steps: INT32_MAX + k saturates


@pytest.fixture(scope="module")
def offset_result():
    text = _with_offset(FUSER_TOML.read_text(), OFF)
    sp = _spec.parse(text, "off.toml")
    return pipeline.run(sp, hashlib.sha256(text.encode()).hexdigest(), "off.toml")


def test_pipeline_with_offset_certifies_and_shifts_the_input_box(offset_result):
    res = offset_result
    q = res.quantized
    assert res.certificate.certified and q.y_offset == to_fixed(OFF, q.f_T) != 0
    from pydesign.core.quantize import input_box
    lo, hi = input_box(res.model)
    m = res.model.n_inputs
    assert (lo[m], hi[m]) == (res.model.sensor.lo - res.model.sensor_offset,
                              res.model.sensor.hi - res.model.sensor_offset)


@pytest.mark.parametrize("backend", ["fixed", "float32"])
def test_generated_c_with_offset_is_bit_exact(offset_result, tmp_path, backend):
    out = emit.write(offset_result, tmp_path / "o", backend=backend)
    hdr = (out / f"{offset_result.prefix}.h").read_text()
    src = (out / f"{offset_result.prefix}.c").read_text()
    if backend == "fixed":
        assert f"_Y_OFFSET ((int32_t){offset_result.quantized.y_offset})" in hdr
        assert load_quantized(out).y_offset == offset_result.quantized.y_offset
    else:
        assert "y - " in src
    rep = check.check(out, n_random=20_000)
    assert rep.ok and rep.mismatches == 0, rep.verdict


def test_synthetic_offset_saturation_path_bit_exact(tmp_path):
    """Random tables, a large offset: sat32(y - offset) saturates on the
    int32 extremes of the check's trajectories; C == reference."""
    res = synthetic_result(coef_width=16, kind="random", state_width=24)
    k = 1 << 29
    res = dataclasses.replace(res, quantized=dataclasses.replace(res.quantized, y_offset=k),
                              model=dataclasses.replace(res.model, sensor_offset=k * 2.0 ** -16))
    out = emit.write(res, tmp_path / "o")
    rep = check.check(out, n_random=20_000)
    assert rep.ok and rep.mismatches == 0 and rep.saturations > 0, rep.verdict


# --------------------------------------------------------------- fit's choice

def _sensor_logs(off: float, seed: int, n: int = 6000, Ts: float = 0.1, T=(3.0, 3.0),
                 g: float = 0.98):
    """Two synthetic logs, two modes alternating every 60 s: a thermocouple
    with steps at several levels and the reading ``ambient + off + lag(g
    dtheta)`` (lag ``T[mode]``) + white noise, quantized to 1/8 K."""
    rng = np.random.default_rng(seed)
    logs = []
    for i in range(2):
        t = np.arange(n) * Ts
        lev = np.repeat(rng.uniform(40.0, 160.0, size=n // 300 + 1), 300)[:n]
        mode = (np.arange(n) // 600 % 2).astype(np.int64)
        amb = np.full(n, 22.0)
        theta = amb + lev
        d = np.empty(n)
        d[0] = g * lev[0]
        for j in range(1, n):
            a = np.exp(-Ts / T[mode[j - 1]])
            d[j] = a * d[j - 1] + (1 - a) * g * lev[j - 1]
        y = np.round((amb + off + d + rng.normal(0, 0.3, n)) / 0.125) * 0.125
        logs.append(Log(name=f"s{seed}_{i}", t=t, mode=mode, u=np.zeros((n, 1)),
                        y=y, ambient=amb, theta_true=theta, columns=()))
    return logs


@pytest.mark.parametrize("off,want", [(1.5, "offset"), (0.0, "gain")])
def test_fit_keeps_the_offset_only_when_validation_wants_it(off, want):
    logs = _sensor_logs(off, seed=5)
    _, fls = fit.folds(logs, 2)
    s = fit.select_sensor(logs, fls, 0.1, 4.0, 2)
    assert s["model"] == want, s
    if want == "offset":
        assert abs(s["offset"] - off) < 0.3 and abs(s["T_s"] - 3.0) < 0.2
        assert s["validation_rms_offset"] < s["validation_rms_gain"]
    else:
        assert s["offset"] == 0.0 and s["validation_rms_offset"] >= s["validation_rms_gain"]


@pytest.mark.parametrize("T,off,want", [((2.5, 4.0), 0.0, "mode_lag"), ((2.5, 4.0), 1.5, "mode_lag+offset")])
def test_fit_takes_a_lag_per_mode_when_validation_wants_it(T, off, want):
    logs = _sensor_logs(off, seed=9, T=T)
    _, fls = fit.folds(logs, 2)
    s = fit.select_sensor(logs, fls, 0.1, 4.0, 2)
    assert s["model"] == want, s
    assert s["T_modes"] == [pytest.approx(T[0], abs=0.2), pytest.approx(T[1], abs=0.2)]
    assert s["validation_rms"][want] < min(v for k, v in s["validation_rms"].items() if k != want)


def test_mode_sensor_T_in_spec_and_model():
    text = FUSER_TOML.read_text()
    sp0 = _spec.parse(text, "fuser.toml")
    name = sp0.modes[1].name
    t2 = text.replace(f'name = "{name}"\n', f'name = "{name}"\nsensor_T = 5.5\n', 1)
    sp = _spec.parse(t2, "t.toml")
    assert sp.modes[1].sensor_T == 5.5 and sp.modes[0].sensor_T is None
    assert "sensor_T" not in sp0.model_dump()["modes"][1]
    m0, m = _model.build(sp0), _model.build(sp)
    N = len(sp.thermal.nodes)
    assert m.A[1, N, N] == -1.0 / 5.5 and m.A[0, N, N] == m0.A[0, N, N] == -1.0 / sp.sensor.T
    assert np.array_equal(np.delete(m.A, 1, axis=0), np.delete(m0.A, 1, axis=0))
    with pytest.raises(DesignError, match="sensor_T"):
        _spec.parse(t2.replace("sensor_T = 5.5", "sensor_T = -1"), "bad.toml")


def test_sweep_batch_with_offset_equals_run_fixed():
    from pydesign.studies.sweep.batch import simulate_batch

    q = dataclasses.replace(synthetic_result(coef_width=16).quantized, y_offset=89787)
    rng = np.random.default_rng(1)
    B, K = 3, 300
    modes = rng.integers(0, q.n_modes, size=(B, K))
    u = rng.integers(0, 300 << 16, size=(B, K, 1))
    y = rng.integers(20 << 16, 200 << 16, size=(B, K))
    w = np.concatenate([u, y[..., None], np.full((B, K, 1), q.ambient_const)], axis=2)
    r = simulate_batch([q], modes, w, y[:, 0].copy())
    for b in range(B):
        t = run_fixed(q, int(y[b, 0]), modes[b], u[b], y[b])
        assert np.array_equal(t.est, r.est[0, b]) and t.sat_count == r.sat[0, b]


def test_identify_uses_the_per_mode_sensor_lag():
    """identify's network (the fit's model of the logs) has the same
    per-mode sensor rows as model.build for a template with sensor_T."""
    from pydesign.studies import identify

    # identify's network models the reading up to the sensor's DC gain and
    # offset (fit divides them out of the logs first): compare at gain 1
    text = FUSER_TOML.read_text()
    text = "".join(ln for ln in text.splitlines(True) if not ln.strip().startswith("sensor_T"))
    if "gain" in tomllib.loads(text).get("sensor", {}):
        text = example_text.drop_key(text, "sensor", "gain")
    name = _spec.parse(text, "f.toml").modes[1].name
    sp = _spec.parse(text.replace(f'name = "{name}"\n', f'name = "{name}"\nsensor_T = 5.5\n', 1), "t.toml")
    N = len(sp.thermal.nodes)
    net, _ = identify._make_net(sp, N, [], [])
    A = _model.build(sp).A
    for k in range(len(sp.modes)):
        Ak, _ = identify._continuous(net, net.values, k)
        assert np.allclose(Ak, A[k], rtol=1e-12, atol=0), k
    assert identify._continuous(net, net.values, 1)[0][N, N] == -1.0 / 5.5
