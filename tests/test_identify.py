"""Gray-box identification: recover known parameters from logs simulated by
our own model (``model.build`` + ``discretize``, not identify's modal code),
refuse what the data cannot identify, write a valid design file."""
import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from pydesign.studies import data, identify, plant
from pydesign.core import discretize, model, spec
from pydesign.errors import DesignError

# The truth: two nodes, three modes (rotation overrides loss and nip coupling,
# off opens the lamp relay), sensor lag 3 s.
TRUE = """
name = "sim two-node"
Ts = 0.1
[thermal]
nodes = ["roller", "pressure"]
C = [60.0, 150.0]
loss = [0.3, 0.2]
couplings = [{ a = "roller", b = "pressure", g = 0.6 }]
heaters = [{ name = "lamp", node = "roller", gain = 0.85, min = 0.0, max = 600.0 }]
[[modes]]
name = "standby"
[[modes]]
name = "rotation"
couplings = [{ a = "roller", b = "pressure", g = 2.5 }]
loss = { roller = 0.5 }
[[modes]]
name = "off"
heater_gain = { lamp = 0.0 }
[sensor]
T = 3.0
min = -20.0
max = 300.0
[ambient]
source = "runtime"
value = 25.0
min = 0.0
max = 45.0
[region]
type = "ellipse"
c = 0.3
ra = 0.25
rb = 0.3
[fixed_point]
coef_bits = 24
[c]
prefix = "sim_obs"
"""

# The template: same structure, every value 25-50 % off.
START = {"C = [60.0, 150.0]": "C = [80.0, 100.0]", "loss = [0.3, 0.2]": "loss = [0.4, 0.15]",
         "g = 0.6": "g = 0.9", "g = 2.5": "g = 1.5", "roller = 0.5": "roller = 0.8",
         "T = 3.0": "T = 4.5"}

TRUE_PARAMS = {"C.roller": 60.0, "C.pressure": 150.0, "loss.roller": 0.3, "loss.pressure": 0.2,
               "g.roller-pressure": 0.6, "T": 3.0, "rotation.loss.roller": 0.5,
               "rotation.g.roller-pressure": 2.5}


def _template(text=TRUE, changes=START):
    for a, b in changes.items():
        assert a in text
        text = text.replace(a, b)
    return text


def sim_log(sp, name, n, schedule, seed, noise=0.1, x0=None, amb=22.0, heater=True):
    """Closed-loop-ish excitation (thermostat 120..190 degC with random 2 s
    heater decisions in between) simulated with the package's own model
    (``plant.run``: the generic loop, not identify's modal form)."""
    rng = np.random.default_rng(seed)
    d = discretize.discretize(model.build(sp))
    mode = np.concatenate([np.full(int(round(s / sp.Ts)), k) for k, s in schedule])
    mode = np.concatenate([mode, np.full(max(n - len(mode), 0), mode[-1])])[:n]
    x0 = np.zeros(d.Phi.shape[1]) if x0 is None else np.array(x0, float)
    on = 1.0

    def lamp(k, x, y):
        nonlocal on
        if x[0] + amb > 190:
            on = 0.0
        elif x[0] + amb < 120:
            on = 1.0
        elif k % 20 == 0:
            on = float(rng.random() < 0.5)
        return [600.0 * on if heater else 0.0]
    run = plant.run(d.Phi, d.Gamma, mode, x0, policy=lamp)
    th, ys, u = run.x[:-1, 0], run.x[:-1, -1], run.u[:, 0]
    return data.Log(name=name, t=np.arange(n) * sp.Ts, mode=mode.astype(np.int64), u=u[:, None],
                    y=ys + amb + rng.normal(0.0, noise, n), ambient=np.full(n, amb),
                    theta_true=th + amb, columns=())


@pytest.fixture(scope="module")
def truth():
    return spec.parse(TRUE)


@pytest.fixture(scope="module")
def logs(truth):
    a = sim_log(truth, "a", 6000, [(0, 150), (1, 200), (2, 100), (0, 150)], seed=1)
    b = sim_log(truth, "b", 6000, [(1, 120), (0, 200), (1, 180), (2, 100)], seed=2)
    return [a, b]


@pytest.fixture(scope="module")
def template():
    return spec.parse(_template())


def _close(params, tol, keys=TRUE_PARAMS):
    bad = {k: (params[k], keys[k]) for k in keys if abs(params[k] / keys[k] - 1) > tol}
    assert not bad, f"outside {tol:.0%}: {bad}"


# ---------------------------------------------------------------- simulation

def test_closed_form_sampling_matches_expm(truth):
    """The modal closed-form ZOH equals discretize.zoh of model.build's A, B,
    also for a sensor lag equal to a plant time constant and a long lag."""
    rng = np.random.default_rng(0)
    m = model.build(truth)
    net, _ = identify._make_net(truth, 2, [], [])
    for T in (3.0, 0.1, 500.0, None):
        p = net.values.copy()
        if T is None:  # sensor pole exactly on a plant pole (standby)
            lam = np.linalg.eigvals(m.A[0][:2, :2])
            T = -1.0 / lam.real.min()
        p[net.t_idx] = T
        p[: net.t_idx] *= rng.uniform(0.7, 1.3, net.t_idx)
        for k in range(len(net.modes)):
            A, B = identify._continuous(net, p, k)
            Phi, Gam, _ = discretize.zoh(A, B, 0.1)
            mu, Tz, Tx, Gz, a, phi, gam = identify._sampled_modal(net, p, k, 0.1)
            np.testing.assert_allclose(Tx @ np.diag(mu) @ Tz, Phi[:2, :2], atol=1e-13)
            np.testing.assert_allclose(Tx @ Gz, Gam[:2], rtol=1e-10, atol=1e-15)
            np.testing.assert_allclose([a, *phi], Phi[2, [2, 0, 1]], rtol=1e-10, atol=1e-15)
            np.testing.assert_allclose(gam, Gam[2], rtol=1e-8, atol=1e-15)


def test_parametrization_is_the_spec_model(truth):
    """_continuous at the template values is exactly model.build's A, B."""
    m = model.build(truth)
    net, _ = identify._make_net(truth, 2, [], [])
    for k in range(3):
        A, B = identify._continuous(net, net.values, k)
        np.testing.assert_allclose(A, m.A[k], rtol=1e-14)
        np.testing.assert_allclose(B, m.B[k], rtol=1e-14)


def test_simulate_matches_model(truth, logs):
    """identify.simulate (modal, lfilter) reproduces the noise-free log."""
    th, ys = identify.simulate(truth, logs[0], x0=np.zeros(3))
    np.testing.assert_allclose(th, logs[0].theta_true, atol=1e-8)
    th_cold, _ = identify.simulate(truth, logs[0])  # cold: at the first (noisy) readings
    assert np.max(np.abs(th_cold - th)) < 0.1
    assert np.sqrt(np.mean((ys - logs[0].y) ** 2)) < 0.12  # the added 0.1 K noise
    # the generic loop runs open loop on the recorded inputs too (u xor policy)
    d = discretize.discretize(model.build(truth))
    run = plant.run(d.Phi, d.Gamma, logs[0].mode, np.zeros(3), logs[0].u)
    np.testing.assert_allclose(run.x[:-1, 0] + logs[0].ambient, th, atol=1e-8)
    with pytest.raises(ValueError, match="exactly one of u and policy"):
        plant.run(d.Phi, d.Gamma, logs[0].mode, np.zeros(3), logs[0].u, policy=lambda k, x, y: [0.0])


# --------------------------------------------------------------- recovery

def test_recovers_known_parameters(logs, template):
    r = identify.identify(logs, template)
    _close(r.params, 0.05)
    _close(r.params, 0.01)  # much better in fact: exact model structure
    assert r.params["gain.lamp"] == 0.85 and r.params["off.gain.lamp"] == 0.0  # fixed
    assert set(r.free) == set(TRUE_PARAMS)
    assert all(v < 0.01 for v in r.rel_std.values())
    for k, v in r.std.items():
        assert v == pytest.approx(r.rel_std[k] * r.params[k])
    for v in r.rms_per_log.values():
        assert v["theta"] < 0.05 and 0.08 < v["y"] < 0.12
    assert r.rms_per_mode["off"]["samples"] > 0 and r.nodes == 2
    with pytest.raises(Exception):
        r.nodes = 3  # frozen


def test_sensor_only_fit(logs, template):
    r = identify.identify(logs, template, use_truth=False)
    _close(r.params, 0.05)
    assert not r.use_truth
    assert any("sensor alone" in m for m in r.messages)
    assert all(v["theta"] < 0.2 for v in r.rms_per_log.values())  # unfitted, still good here


def test_hot_start_initial_state_is_estimated(truth, logs, template):
    hot = sim_log(truth, "hot", 4000, [(0, 100), (1, 150), (2, 150)], seed=3,
                  x0=[140.0, 90.0, 135.0])
    r = identify.identify([logs[0], hot], template)
    _close(r.params, 0.05)
    np.testing.assert_allclose(r.x0["hot"], [140.0, 90.0, 135.0], atol=1.0)
    assert r.x0["a"] == pytest.approx((r.x0["a"][0],) * 3)  # cold: all at the first reading
    assert abs(r.x0["a"][0]) < 0.5


def test_prunes_a_negligible_loss(truth):
    """True pressure loss 0: fitted to ~0 and fixed at 0 -- or refused."""
    sp = spec.parse(TRUE.replace("loss = [0.3, 0.2]", "loss = [0.3, 0.0]"))
    lg = [sim_log(sp, "a", 6000, [(0, 150), (1, 200), (2, 100), (0, 150)], seed=1),
          sim_log(sp, "b", 6000, [(1, 120), (0, 200), (1, 180), (2, 100)], seed=2)]
    r = identify.identify(lg, spec.parse(_template()))
    assert r.pruned == ("loss.pressure",) and r.params["loss.pressure"] == 0.0
    assert any("pruned" in m for m in r.messages)
    _close(r.params, 0.05, {k: v for k, v in TRUE_PARAMS.items() if k != "loss.pressure"})
    with pytest.raises(DesignError, match="loss.pressure"):
        identify.identify(lg, spec.parse(_template()), prune=False)


# --------------------------------------------------------------- refusals

def _one_line(e):
    assert "\n" not in str(e.value)


def test_refuses_heater_never_on(truth, template):
    cold = sim_log(truth, "dead", 3000, [(0, 100), (1, 200)], seed=4, heater=False,
                   x0=[100.0, 60.0, 100.0])
    with pytest.raises(DesignError, match="heater lamp is never on") as e:
        identify.identify([cold], template)
    _one_line(e)


def test_refuses_override_of_absent_mode(truth, logs):
    """A mode the template overrides but the logs never visit."""
    tm = spec.parse(_template() + '\n[[modes]]\nname = "feeding"\nloss = { roller = 2.0 }\n')
    assert [m.name for m in tm.modes][-1] == "feeding"
    with pytest.raises(DesignError, match="mode feeding never occurs") as e:
        identify.identify(logs, tm)
    _one_line(e)
    r = identify.identify(logs, tm, fix=["feeding.loss.roller"])  # kept at the template value
    assert r.params["feeding.loss.roller"] == 2.0 and "feeding.loss.roller" not in r.free
    _close(r.params, 0.05)


def test_refuses_gain_confounded_with_capacities(logs, template):
    free = list(TRUE_PARAMS) + ["gain.lamp"]
    with pytest.raises(DesignError, match="gain/C") as e:
        identify.identify(logs, template, free=free)
    _one_line(e)


def test_bad_inputs(truth, logs, template):
    with pytest.raises(DesignError, match="unknown free parameter 'C.nope'"):
        identify.identify(logs, template, free=["C.nope"])
    slow = data.Log(**{**logs[0].__dict__, "t": logs[0].t * 2})
    with pytest.raises(DesignError, match="sample period"):
        identify.identify([slow], template)
    bad = data.Log(**{**logs[0].__dict__, "mode": np.where(logs[0].mode == 2, 7, logs[0].mode)})
    with pytest.raises(DesignError, match="mode id 7"):
        identify.identify([bad], template)
    with pytest.raises(DesignError, match="validation log"):
        identify.identify(logs[:1], template, nodes="auto")
    with pytest.raises(DesignError, match="nodes"):
        identify.identify(logs, template, nodes="three")


# ------------------------------------------------------------ model order

def test_auto_picks_two_nodes(logs, template):
    r = identify.identify(logs, template, nodes="auto")
    assert r.nodes == 2
    assert any(m.startswith("auto: validation") and "-> N = 2" in m for m in r.messages)
    assert r.validation[2] < 0.1
    assert all(r.validation[2] <= v * (1 + identify.PARSIMONY) for v in r.validation.values())
    _close(r.params, 0.05)


def test_fewer_nodes_lumps_the_dropped_ones(logs, template):
    r = identify.identify(logs, template, nodes=1, rel_std_max=math.inf)  # T is not, here
    assert r.nodes == 1 and r.spec.thermal.nodes == ["roller"]
    assert "rotation.loss.roller" in r.free and not any(".g." in k for k in r.params)
    two = identify.identify(logs, template, nodes=2)
    assert r.rms_per_log["a"]["theta"] > 5 * two.rms_per_log["a"]["theta"]


# ------------------------------------------------------------------ output

def test_write_toml_roundtrip(tmp_path, logs, template):
    r = identify.identify(logs, template)
    out = tmp_path / "model.toml"
    text = identify.write_toml(r, _template(), out)
    assert out.read_text() == text and not list(tmp_path.glob(".*tmp"))
    back = spec.parse(text)
    tm = spec.parse(_template())
    for key in ("region", "fixed_point", "c", "ambient", "Ts", "name"):
        assert getattr(back, key) == getattr(tm, key)
    assert (back.sensor.min, back.sensor.max) == (tm.sensor.min, tm.sensor.max)
    assert back.fixed_point.coef_bits == 24  # a non-default value survives
    net, _ = identify._make_net(back, 2, [], [])
    for k, v in zip(net.names, net.values):
        assert v == pytest.approx(r.params[k], rel=1e-5), k
    np.testing.assert_allclose(model.build(back).A, model.build(r.spec).A, rtol=1e-5)
    # from a Spec template as well; a failing write leaves the old file
    identify.write_toml(r, tm, out)
    assert spec.parse(out.read_text()).thermal.C == back.thermal.C
    before = out.read_text()
    with pytest.raises(DesignError):
        identify.write_toml(r, "not = [valid", out)
    assert out.read_text() == before


def test_cli_identify(tmp_path, capsys, logs):
    paths = []
    for lg in logs:
        p = tmp_path / f"{lg.name}.csv"
        data.write_csv(p, {"t_s": lg.t, "mode": lg.mode, "u_w": lg.u[:, 0], "y_sensor_c": lg.y,
                           "theta_true_c": lg.theta_true, "ambient_c": lg.ambient})
        paths.append(str(p))
    cfg = tmp_path / "template.toml"
    cfg.write_text(_template())
    args = argparse.Namespace(logs=paths, config=str(cfg), out=str(tmp_path / "m.toml"),
                              nodes="2", no_truth=False)
    assert identify.cli_identify(args) == 0
    shown = capsys.readouterr().out
    assert "theta RMS" in shown and "C.roller" in shown and "wrote" in shown
    fitted = spec.parse((tmp_path / "m.toml").read_text())
    assert fitted.thermal.C[0] == pytest.approx(60.0, rel=0.05)
    args.no_truth, args.out = True, str(tmp_path / "m2.toml")
    assert identify.cli_identify(args) == 0
    assert "sensor alone" in capsys.readouterr().out


def test_toml_writer_handles_nested_region(tmp_path, logs, template):
    text = _template().replace('type = "ellipse"\nc = 0.3\nra = 0.25\nrb = 0.3',
                               'type = "intersection"\nparts = [{ type = "disk", center = -0.3, '
                               'radius = 0.25 }, { type = "halfplane", alpha = 0.01 }]')
    text = text.replace('max = 600.0 }', 'max = 600.0, frac_bits = 4 }')
    tm = spec.parse(text)
    r = identify.identify(logs[:1], tm)
    back = spec.parse(identify.write_toml(r, text, tmp_path / "m.toml"))
    assert back.region == tm.region and back.thermal.heaters[0].frac_bits == 4


# ------------------------------------------------------- the real example

ROOT = Path(__file__).resolve().parent.parent
EX = ROOT / "examples"


def test_fuser_training_logs_fit():
    """The bundled high-fidelity training logs with the fuser template (fit's
    default, roller / pressure / frame): a fast fit, an honest (not tiny)
    model error, a valid design file."""
    tm, _ = spec.load(EX / "fuser_template.toml")
    logs = [data.load_log(EX / "data" / f"public_train_{i}.csv") for i in (1, 2)]
    r = identify.identify(logs, tm)
    assert r.nodes == 3 and r.params["gain.lamp"] == 0.85
    assert all(v["theta"] < 8.0 and v["y"] < 8.0 for v in r.rms_per_log.values())
    assert 3.0 < r.params["T"] < 5.0 and 50 < r.params["C.roller"] < 90
    fitted, _ = spec.load(EX / "fuser_identified.toml")  # the committed output stays valid
    assert model.build(fitted).n_states == 4
    assert "public_train_1" in (EX / "fuser_identified.toml").read_text().splitlines()[0]
