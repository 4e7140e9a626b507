"""pydesign fit: sensor gain / disturbance in the spec, scoring, the fit command."""
from __future__ import annotations

import json
import math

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


# --------------------------------------------------------------------------
# scoring (studies/score.py)

def test_score_startup_modes_and_switches():
    from pydesign.studies import score

    t = np.arange(0, 200, 0.1)
    mode = np.where(t < 100, 0, 1)
    truth = np.full_like(t, 100.0)
    est = truth + np.where(t < 60, 10.0, 0.0) + np.where((t >= 100) & (t < 110), -2.0, 0.0)
    sc = score.score_log(t, mode, est, truth, ("a", "b"))
    assert sc["all"]["max"] == pytest.approx(10.0)
    assert sc["after_startup"]["max"] == pytest.approx(2.0)
    assert sc["after_startup"]["n"] == int(np.sum(t >= 60))
    assert sc["per_mode"]["a"]["after_startup"]["rms"] == pytest.approx(0.0)
    assert sc["per_mode"]["b"]["after_startup"]["mean"] == pytest.approx(-0.2, abs=1e-9)
    sw = sc["switches"]
    assert sw["count"] == 1 and sw["worst_abs"] == pytest.approx(2.0)
    assert sw["mean_of_means"] == pytest.approx(-2.0 / 3.0, abs=1e-9)   # 10 of the 30 s at -2 K
    pooled = score.score_logs([(t, mode, est, truth), (t, mode, truth, truth)], ("a", "b"))
    assert pooled["after_startup"]["rms"] == pytest.approx(sc["after_startup"]["rms"] / np.sqrt(2))


# --------------------------------------------------------------------------
# bad training logs: exit 2, one line naming file / line / column, nothing written

HEAD = "t_s,mode,u_w,y_sensor_c,theta_true_c,ambient_c\n"


def _log(path, n=3000, mode=None, u=None, t=None, y=None, head=HEAD):
    mode = np.arange(n) * 5 // n if mode is None else mode
    u = np.where(np.arange(n) % 200 < 100, 750.0, 0.0) if u is None else u
    t = np.arange(n) * 0.1 if t is None else t
    y = 25 + np.arange(n) * 0.01 if y is None else y
    with open(path, "w") as fh:
        fh.write(head)
        for k in range(n):
            fh.write(f"{t[k]:.1f},{int(mode[k])},{u[k]},{y[k]},{y[k] + 0.5},25.0\n")
    return path


@pytest.mark.parametrize("case, msg", [
    ("short", "too short"),
    ("constant", "column 'u_w': heater lamp never changes"),
    ("mode", "column 'mode': mode 4 (off) never occurs"),
    ("nan", "non-finite value in line 12"),
    ("time", "time t_s must increase: 0.4 s at line 7"),
    ("column", "missing column 'theta_true_c'"),
])
def test_bad_logs_exit_2(tmp_path, capsys, case, msg):
    from pydesign import cli

    p = tmp_path / "bad.csv"
    if case == "short":
        _log(p, n=500)
    elif case == "constant":
        _log(p, u=np.full(3000, 750.0))
    elif case == "mode":
        _log(p, mode=np.arange(3000) * 4 // 3000)
    elif case == "nan":
        y = 25 + np.arange(3000) * 0.01
        y[10] = np.nan
        _log(p, y=y)
    elif case == "time":
        t = np.arange(3000) * 0.1
        t[5] = t[4]
        _log(p, t=t)
    else:
        p.write_text("t_s,mode,u_w,y_sensor_c,ambient_c\n" + "".join(
            f"{k / 10:.1f},0,750,25,25\n" for k in range(3000)))
    out = tmp_path / "out"
    rc = cli.main(["fit", str(p), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and msg in err[0] and "bad.csv" in err[0]
    assert not out.exists()


# --------------------------------------------------------------------------
# a real fit on the public training logs with a small candidate grid

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
TRAIN = [ROOT / "examples" / "data" / f"public_train_{i}.csv" for i in (1, 2)]
SMALL = {"nodes": [1, 2], "overrides": ["loss0"], "layer": [False], "struct_grid": [(0.2, 8.0)],
         "alpha_T": [0.2], "fast_T": [8.0], "disturbance": [False, True], "objectives": ["min_gain", "h2"],
         "noise_scales": [1.0]}


@pytest.fixture(scope="module")
def small_fit(tmp_path_factory):
    from pydesign.studies import fit

    fr = fit.fit(TRAIN, progress=None, grid=SMALL, jobs=2)   # 2 workers (serial: the test below)
    out = tmp_path_factory.mktemp("fit")
    fit.write(fr, out)
    return fr, out


def test_fit_writes_a_design_file_generate_reproduces(small_fit, tmp_path):
    import json

    from pydesign import cli

    fr, out = small_fit
    assert fr.result.certificate.certified
    sp = _spec.parse((out / "model.toml").read_text())
    assert sp.sensor.gain == pytest.approx(fr.sensor["gain"], rel=1e-5)
    assert 0.9 < sp.sensor.gain < 1.0                      # the public thermistor reads low
    assert sp.sensor.offset == fr.sensor["offset"]         # the sensor model validation chose
    assert [m.sensor_T for m in sp.modes] == (fr.sensor["T_modes"] or [None] * len(sp.modes))
    assert fr.result.quantized.y_offset == round(sp.sensor.offset * 2 ** fr.result.quantized.f_T)
    assert cli.main(["generate", str(out / "model.toml"), "--out", str(tmp_path / "g")]) == 0
    files = [f for f in (out / fr.result.prefix).iterdir() if f.is_file()]
    assert {f.name for f in files} >= {f"{fr.result.prefix}.c", f"{fr.result.prefix}.h", "design.json"}
    for f in files:                                        # same file -> byte-identical C
        assert (tmp_path / "g" / f.name).read_bytes() == f.read_bytes()
    js = json.loads((out / "fit.json").read_text())
    tried = [c for c in js["candidates"] if c["score"] == c["score"]]
    assert len(tried) >= 3 and js["winner"]["score"] == min(c["score"] for c in tried)
    assert js["folds"] == "time-blocked halves"
    html = (out / "report.html").read_text()
    assert "Every candidate tried" in html and "<img" in html


def test_fit_in_workers_is_byte_identical_to_serial(small_fit, tmp_path, monkeypatch):
    """The small fit in 2 forked workers (the fixture) and serially: the same
    model.toml, generated C, fit.json (but its timings) and candidate order."""
    import json

    from pydesign.studies import fit

    fr, out = small_fit
    lines = []
    fs = fit.fit(TRAIN, progress=lines.append, grid=SMALL, jobs=1)
    fit.write(fs, tmp_path)
    assert (tmp_path / "model.toml").read_bytes() == (out / "model.toml").read_bytes()
    for f in (out / fr.result.prefix).rglob("*"):
        if f.is_file():
            assert (tmp_path / f.relative_to(out)).read_bytes() == f.read_bytes()
    js = [json.loads((d / "fit.json").read_text()) for d in (out, tmp_path)]
    for j in js:
        j.pop("timings_s")
    assert json.dumps(js[0]) == json.dumps(js[1])          # as text: NaN scores compare equal
    assert [c.label() for c in fs.candidates] == [c.label() for c in fr.candidates]
    assert fs.notes == fr.notes and len(fs.candidates) >= 4
    assert not any("worker processes" in m for m in lines)    # jobs=1: no pool
    monkeypatch.setenv(fit.JOBS_ENV, "1")
    assert fit.fit_jobs() == 1 and fit.fit_jobs(3) == 3
    monkeypatch.setenv(fit.JOBS_ENV, "two")
    with pytest.raises(DesignError, match="PYDESIGN_JOBS"):
        fit.fit_jobs()


def test_fit_observer_beats_raw_sensor_on_an_eval_log(small_fit):
    from pydesign.studies import data, score
    from pydesign.verify import check

    fr, out = small_fit
    q = fr.result.quantized
    lg = data.load_log(ROOT / "examples" / "data" / "public_set2.csv")
    u, y = data.api_inputs(q, lg)
    est, _, _, status = check.HostObserver(out / fr.result.prefix).run(int(y[0]), lg.mode, u, y)
    assert np.all(status == 0)
    sc = score.score_log(lg.t, lg.mode, np.ldexp(est.astype(float), -q.f_T), lg.theta_true)
    raw = score.score_log(lg.t, lg.mode, lg.y, lg.theta_true)
    assert sc["after_startup"]["rms"] < 0.6 * raw["after_startup"]["rms"]


def test_simulate_score_prints_after_startup_and_modes(tmp_path, capsys):
    from pydesign import cli

    data = ROOT / "examples" / "data" / "public_set1.csv"
    rc = cli.main(["simulate", str(ROOT / "examples" / "fuser.toml"), "--data", str(data),
                   "--backend", "fixed", "--out", str(tmp_path / "e.csv"), "--score"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "after 60 s" in out and "raw sensor: after 60 s" in out and "mode standby" in out
    assert "mode switches: worst |e| within 30 s" in out
    ratio = float(out.split("estimate / raw = ")[1].split(")")[0])
    assert ratio < 0.5                                  # the fitted example beats the raw sensor


def test_modes_seen_only_in_startup_share_the_base_parameters(small_fit):
    """Warm-up occurs only in the first ~30 s of the public training logs
    (inside the start-up window): it gets no thermal override of its own
    (an override fitted there went to 0 loss and ran high in later warm-ups)."""
    from pydesign.studies import fit

    from pydesign.resources import example

    template, _ = _spec.load(example(fit.DEFAULT_TEMPLATE))   # the bundled default
    logs = fit.load_training(TRAIN, template)
    sec = fit.mode_seconds(logs, len(template.modes))
    assert sec[0] == 0.0 and np.all(sec[1:] >= fit.MIN_MODE_S)
    assert fit.sparse_modes(template, logs) == ["warmup"]
    t = fit._override_template(template, "template", ["warmup"])
    assert (t.modes[0].loss, t.modes[0].couplings) == ({}, [])
    assert t.modes[2].loss == template.modes[2].loss and t.modes[2].couplings == template.modes[2].couplings
    t = fit._override_template(template, "loss0", ["warmup"])
    assert t.modes[0].loss == {} and t.modes[3].loss == {"roller": 1.4} and t.modes[3].couplings == []
    assert t.modes[4].heater_gain == {"lamp": 0.0}
    fr, out = small_fit
    sp = _spec.parse((out / "model.toml").read_text())
    assert sp.modes[0].loss == {} and sp.modes[0].couplings == [] and sp.modes[0].C == {}
    assert any("share the base parameters: warmup" in n for n in fr.notes)


def test_surface_layer_template_and_region_scale():
    """The surface-layer structure: a thin sensed node 0 ahead of the
    template's heated node 0 (heater stays there), the template's per-mode
    node-0 losses and contacts on the layer; its fast pole scales the
    region grid up."""
    from pydesign.resources import example
    from pydesign.studies import fit

    template, _ = _spec.load(example(fit.DEFAULT_TEMPLATE))
    T = 4.0
    t = fit.layer_template(template, T)
    th = t.thermal
    assert list(th.nodes) == [
        "surface", "roller", "pressure", "frame"]
    assert th.C[0] == pytest.approx(template.thermal.C[0] / 10) and th.C[1:] == template.thermal.C
    assert th.heaters[0].node == "roller" and th.loss[0] == 0.0 and th.loss[1:] == template.thermal.loss
    g = th.couplings[0]
    assert (g.a, g.b) == ("surface", "roller") and th.C[0] / g.g == pytest.approx(T / 8, rel=1e-3)
    assert t.modes[2].loss == {"surface": 0.7} and t.modes[2].couplings == template.modes[2].couplings
    # contacts=True: a mode's contact (the nip: a coupling of node 0 only in that mode) acts on
    # the surface; the base couplings (conduction inside the unit) stay on the body
    tc = fit.layer_template(template, T, contacts=True)
    nip = template.modes[2].couplings[0]
    assert (nip.a, nip.b) == ("roller", "pressure")
    assert [(c.a, c.b, c.g) for c in tc.modes[2].couplings] == [("surface", "pressure", nip.g)]
    assert tc.thermal == th and tc.modes[2].loss == {"surface": 0.7}
    assert tc != t
    mdl = _model.build(t)
    assert mdl.state_names[0] == "surface" and mdl.C[0, 4] == 1.0 and mdl.estimate_index == 0
    assert fit.region_scale(template, T) == 1.0        # the sensor lag is the fastest scale
    fast = max(np.max(np.abs(np.linalg.eigvals(a))) for a in mdl.A)
    s = fit.region_scale(t, T)
    assert s > 1 and s * max(fit.FAST_T) / T == pytest.approx(1.5 * fast)
    # a template whose node 0 is already called "surface" gets a distinct name
    t2 = fit.layer_template(fit._paper._with(template, thermal={
        **template.thermal.model_dump(exclude_none=True), "nodes": ["surface", "pressure", "frame"],
        "couplings": [{"a": "surface", "b": "pressure", "g": 0.5}],
        "heaters": [{"name": "lamp", "node": "surface", "gain": 0.85, "max": 750.0}]},
        modes=[{"name": m.name} for m in template.modes]), T)
    assert list(t2.thermal.nodes)[:2] == ["surface_", "surface"]


def test_structures_try_the_contacts_on_the_layer_only_where_there_is_one():
    """Step 4's structures: the contacts variant for the layered structures
    with the template's overrides only; none for a template whose modes have
    no coupling of node 0 (nothing to move)."""
    from pydesign.resources import example
    from pydesign.studies import fit

    template, _ = _spec.load(example(fit.DEFAULT_TEMPLATE))

    def tmpl_of(t):
        return {(False, False): t, (True, False): fit.layer_template(t, 4.0),
                (True, True): fit.layer_template(t, 4.0, contacts=True)}

    st = fit.structures(tmpl_of(template), [1, 2], ["template", "loss0"])
    assert st == [(False, 1, "template", False), (False, 2, "template", False),
                  (False, 2, "loss0", False),
                  (True, 2, "template", False), (True, 2, "template", True), (True, 2, "loss0", False),
                  (True, 3, "template", False), (True, 3, "template", True), (True, 3, "loss0", False)]
    plain = fit._paper._with(template, modes=[{"name": m.name, "loss": dict(m.loss)}
                                              for m in template.modes])
    st = fit.structures(tmpl_of(plain), [1, 2], ["template", "loss0"])
    assert not any(ct for *_, ct in st) and (True, 2, "template", False) in st


def test_fold_fit_keeps_a_refused_fit_as_it_stands():
    """A fold too short for the strict fit: ``keep_refused`` returns the refused
    solution (parameters as fitted, pruning kept) instead of solving it again;
    without it the same fit raises."""
    from pydesign.resources import example
    from pydesign.studies import fit

    template, _ = _spec.load(example(fit.DEFAULT_TEMPLATE))
    lg = fit.load_training([TRAIN[0]], template)[0]
    short = fit._slice(lg, 0, 3000, "[300 s]")         # warm-up + standby + a little rotation
    with pytest.raises(DesignError, match="cannot identify") as ei:
        fit.fit_network(template, [short], 2, "loss0", strict=True)
    prob, x = ei.value.fit[:2]
    ir = fit.fit_network(template, [short], 2, "loss0", strict=True, keep_refused=True)
    want = dict(zip(prob.net.names, prob.phys(x)))
    assert ir.params == pytest.approx(want, rel=1e-12)
    assert max(ir.rel_std.values()) > fit._identify.REL_STD_MAX   # what strict refused
    _model.build(ir.spec)                                         # a usable fold model


def test_observer_settings_ranked_on_the_final_model_too():
    """Within the winning structure, a setting that validated best on the fold
    models but is poor with the final model (on the training logs) loses to
    one good on both; no training figure sorts last; near-ties prefer no
    disturbance, then the lower mean of both figures."""
    from pydesign.studies import fit

    reg = fit.region_from(0.05, 2.0)

    def cand(val, train, dist=False):
        return fit.Candidate(4, "template", dist, reg, "min_gain", score=val, train_score=train,
                             layer=True)

    a, b, c = cand(1.00, 1.50), cand(1.10, 1.05), cand(0.90, float("nan"))
    d = cand(1.099, 1.04, dist=True)                 # within PARSIMONY of b's 1.10: b (simpler) first
    group = [a, b, c, d]
    assert sorted(group, key=fit.robust_cost(group)) == [b, d, a, c]
    f = cand(1.00, 1.10)                             # ties b on the worse figure, better on the other
    assert sorted([b, f], key=fit.robust_cost([b, f])) == [f, b]
    e = cand(1.2, 1.0, dist=True)                    # clearly better than the rest: wins despite dist
    e.score, e.train_score = 0.95, 0.96
    group.append(e)
    assert sorted(group, key=fit.robust_cost(group))[0] is e


def test_candidates_record_validation_and_training_peak(small_fit):
    """Every validated candidate records its validation max |error| (>= its RMS);
    the winner's matches the winner's validation score, and its final-model
    training max is recorded (>= its training RMS); both reach fit.json."""
    fr, out = small_fit
    ok = [c for c in fr.candidates if math.isfinite(c.score)]
    assert ok and all(c.val_max >= c.score for c in ok)
    w = fr.winner
    assert w.val_max == pytest.approx(fr.validation["score"]["after_startup"]["max"], rel=1e-9)
    assert math.isfinite(w.train_max) and w.train_max >= w.train_score
    js = json.loads((out / "fit.json").read_text())
    assert js["winner"]["val_max"] == pytest.approx(w.val_max)


def test_final_fit_refused_for_one_parameter_keeps_the_structure():
    """The final fit of a validated structure is made as its fold models were:
    a strict fit refused for an unidentifiable parameter (what lost a third
    unit its best structures) gives the refused fit as it stands, connected,
    with a note -- instead of the structure being dropped."""
    from pydesign.resources import example
    from pydesign.studies import fit

    template, _ = _spec.load(example(fit.DEFAULT_TEMPLATE))
    lg = fit.load_training([TRAIN[0]], template)[0]
    short = fit._slice(lg, 0, 4000, "[400 s]")        # the frame coupling is not determined
    notes = []
    ir = fit.final_network(template, [short], 3, "loss0", notes=notes)
    assert len(notes) == 1 and "strict fit refused (the logs cannot identify" in notes[0]
    assert "kept as fitted" in notes[0]
    assert fit.connected(ir.spec) and len(ir.spec.thermal.nodes) == 3
    assert max(ir.rel_std.values()) > fit._identify.REL_STD_MAX
    _model.build(ir.spec)


FAST_NODE = """
name = "fast node"
Ts = 0.1
[thermal]
nodes = ["a", "b"]
C = [50.0, %s]
loss = [0.3, 0.2]
couplings = [{ a = "a", b = "b", g = 2.0 }]
heaters = [{ name = "h", node = "b", gain = 1.0, max = 100.0 }]
[[modes]]
name = "on"
[[modes]]
name = "run"
loss = { b = 0.6 }
[sensor]
T = 4.0
[region]
type = "ellipse"
c = 0.4
ra = 0.36
rb = 0.4
"""


def _fast_node_log(n=4000):
    """A step-and-switch log of the FAST_NODE plant with an almost massless
    heated node b (C = 0.02 J/K: poles near 110-130 rad/s, |lambda| Ts > 2)."""
    import tomllib

    from pydesign.studies import data, identify

    truth = _spec.Spec.model_validate(tomllib.loads(FAST_NODE % "0.02"))
    t = np.arange(n) * 0.1
    u = np.where((t // 60) % 2 == 0, 60.0, 10.0)[:, None]
    mode = ((t // 90) % 2).astype(int)
    amb = np.full(n, 25.0)
    lg = data.Log(name="fast", t=t, mode=mode, u=u, y=amb.copy(), ambient=amb, theta_true=amb.copy(),
                  columns=("t_s", "mode", "u_w", "y_c", "ambient_c", "theta_true_c"))
    th, y = identify.simulate(truth, lg, x0="cold")
    return truth, data.Log(name="fast", t=t, mode=mode, u=u, y=y, ambient=amb, theta_true=th,
                           columns=lg.columns)


def test_fast_node_is_capped_at_the_sampling_limit():
    """A node with almost no heat capacity (its pole past model.build's
    |lambda| Ts rule) is made quasi-static at the sampling limit: capacity
    raised, every pole then within the rule; a model already within it is
    returned as it is."""
    import tomllib

    from pydesign.studies import fit, identify

    def ir_of(cb):
        sp = _spec.Spec.model_validate(tomllib.loads(FAST_NODE % cb))
        return identify.IdentResult(params={"C.a": 50.0, "C.b": float(cb)}, std={}, rel_std={},
                                    rms_per_log={}, rms_per_mode={}, nodes=2, messages=(), spec=sp)

    ok = ir_of("30.0")
    assert fit.cap_fast_nodes(ok) == (ok, ())
    ir = ir_of("0.02")
    with pytest.raises(DesignError, match="too long for the fastest plant pole"):
        _model.build(ir.spec)
    new, capped = fit.cap_fast_nodes(ir)
    assert capped == ("C.b",)
    # b's own rate in the faster mode ("run": loss 0.6 + g 2.0) sits at MAX_POLE_TS / 2 / Ts
    assert new.spec.thermal.C == pytest.approx([50.0, 2.0 * 2.6 * 0.1 / _model.MAX_POLE_TS])
    assert new.params["C.b"] == new.spec.thermal.C[1] and "quasi-static: C.b" in new.messages[-1]
    fast = max(np.max(np.abs(np.linalg.eigvals(a))) for a in _model.build(new.spec).A)
    assert 0.5 * _model.MAX_POLE_TS < fast * 0.1 <= _model.MAX_POLE_TS
    assert new.spec.thermal.couplings == ir.spec.thermal.couplings


def test_fit_network_keeps_a_structure_with_a_massless_node():
    """fit_network on a plant whose heated node is almost massless: the fit
    drives that capacity towards 0; the result is capped, builds, and still
    tracks the plant."""
    import tomllib

    from pydesign.studies import fit, identify

    truth, lg = _fast_node_log()
    tmpl = _spec.Spec.model_validate(tomllib.loads(FAST_NODE % "5.0"))
    ir = fit.fit_network(tmpl, [lg], 2, "template", strict=False)
    assert any("quasi-static" in m for m in ir.messages)
    mdl = _model.build(ir.spec)
    fast = max(np.max(np.abs(np.linalg.eigvals(a))) for a in mdl.A)
    assert fast * 0.1 <= _model.MAX_POLE_TS
    th, _ = identify.simulate(ir.spec, lg, x0="cold")
    assert float(np.sqrt(np.mean((th - lg.theta_true) ** 2))) < 0.5
