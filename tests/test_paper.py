"""The paper on data (issue 5): the toy result (model-free much noisier than
model-based at T = 5), the model-free filter and sensor fit, and a reduced
Table I whose ratios are computed from the generated C (checked bit for bit
against a fresh build of the emitted folder and the integer model)."""
import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

from pydesign.verify import check
from pydesign.studies import data, paper
from pydesign.core import model, reference, spec
from pydesign.errors import DesignError

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "examples" / "data"
TRAIN = [DATA / "public_train_1.csv", DATA / "public_train_2.csv"]
EVAL2 = [DATA / "public_set1.csv", DATA / "public_set2.csv"]


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


# ------------------------------------------------------------------ toy

@pytest.fixture(scope="module")
def toy():
    return paper.run_toy(seed=0)


def test_toy_model_free_much_noisier_for_T5(toy):
    b = toy.case("b").metrics        # T = 5, sigma^2 = 0.5 (Fig. 8-b)
    # the paper's claim: the model-free estimate becomes noisy, the model-based one does not
    assert b["noise_model_free"] > 10 * b["noise_model_based"]
    assert b["rms_model_free"] > 10 * b["rms_model_based"]
    # the direct feed-through T/T0 = 25 sets the model-free noise: ~ 25 * sqrt(0.5)
    assert b["noise_model_free"] == pytest.approx(25 * math.sqrt(0.5), rel=0.2)
    # a longer lag hurts the model-free estimate much more than the model-based one
    a = toy.case("a").metrics        # T = 1
    assert b["noise_model_free"] > 3 * a["noise_model_free"]
    assert b["rms_model_based"] < 0.1 * b["rms_sensor"]
    # Fig. 8-c: more noise -> the model-free estimate deteriorates even for T = 1
    c = toy.case("c").metrics
    assert c["noise_model_free"] > 2 * a["noise_model_free"]
    for T, res in toy.observers.items():
        assert res.certificate.certified


def test_toy_spec_is_the_example_file():
    ours = spec.parse(paper.TOY_TOML.format(T=5.0))
    ex, _ = spec.load(ROOT / "examples" / "toy.toml")
    m1, m2 = model.build(ours), model.build(ex)
    np.testing.assert_array_equal(m1.A, m2.A)
    np.testing.assert_array_equal(m1.B, m2.B)
    assert ours.region == ex.region and ours.Ts == ex.Ts


def test_toy_report_html(toy):
    text = paper.toy_report(toy)
    assert text.startswith("<!DOCTYPE html>") and text.count("data:image/png;base64,") == 3
    assert "Fig. 5" in text and "Fig. 8" in text and "Fig. 9" in text


def test_modelfree_inverts_the_sensor_lag():
    Ts, T, T0, g = 0.1, 4.0, 0.5, 0.97
    t = np.arange(3000) * Ts
    theta = 20 + 0.5 * t                      # ramp deviation above a 20 degC ambient
    a = math.exp(-Ts / T)
    d = theta - 20
    y = 20 + lfilter([0, (1 - a) * g], [1, -a], d, zi=[0.0])[0]
    est = paper.modelfree(y, T, T0, Ts, g, 20.0)
    # G1 G2 = 1/(T0 s + 1): a ramp comes out delayed by T0 (+ half a sample: the
    # simulated sensor holds theta over each period)
    lag = theta[-1000:] - est[-1000:]
    np.testing.assert_allclose(lag, 0.5 * (T0 + Ts / 2), rtol=1e-3)
    const = paper.modelfree(np.full(50, 80.0), T, T0, Ts, g, 20.0)
    np.testing.assert_allclose(const, 20 + 60 / g)
    with pytest.raises(DesignError):
        paper.modelfree(y, T, 0.0, Ts)


def test_fit_sensor_recovers_lag_and_gain():
    rng = np.random.default_rng(1)
    Ts, T, g = 0.1, 3.0, 0.98
    logs = []
    for k in range(2):
        n = 4000
        theta = 25 + 150 * (1 - np.exp(-np.arange(n) * Ts / 60)) + 5 * np.sin(np.arange(n) * Ts / 7)
        lg = data.Log(name=f"s{k}", t=np.arange(n) * Ts, mode=np.zeros(n, np.int64),
                      u=np.zeros((n, 1)), y=np.zeros(n), ambient=np.full(n, 25.0),
                      theta_true=theta, columns=())
        y = paper._sensor_pred(T, g, lg, Ts)
        logs.append(data.Log(**{**lg.__dict__, "y": y + rng.normal(0, 0.05, n)}))
    sf = paper.fit_sensor(logs, Ts)
    assert sf.T == pytest.approx(T, rel=0.02) and sf.g == pytest.approx(g, abs=0.002)
    assert sf.rms < 0.07 < sf.rms_unit


# ------------------------------------------------------------------ Table I (reduced)

def _table1(work):
    res = paper.run_table1(TRAIN, EVAL2, work, grid=paper.QUICK_GRID)   # fit, reduced grid
    paper.write_table1(res, work)
    return res, work


@pytest.fixture(scope="module")
def table(shared):
    return shared("paper_table1_quick", _table1)


def test_table1_ratios_come_from_the_generated_c(table):
    res, work = table
    assert [r["dataset"] for r in res.rows] == ["public_set1", "public_set2", "total"]
    assert res.bitexact
    fresh = {k: check.HostObserver(res.dirs[k]) for k in ("multi", "single")}
    pooled = {"multi": [], "single": [], "late": [], "mode": [], "raw": []}
    for path in EVAL2:
        lg = data.load_log(path)
        tr = res.traces[lg.name]
        for key in ("multi", "single"):
            q = check.load_quantized(res.dirs[key])          # from the emitted design.json
            modes = lg.mode if key == "multi" else np.zeros_like(lg.mode)
            u, y = data.api_inputs(q, lg)
            est_c, _, _, status = fresh[key].run(int(y[0]), modes, u, y)
            ref = reference.run_fixed(q, int(y[0]), modes, u, y)
            assert np.all(status == 0)
            np.testing.assert_array_equal(est_c, tr[f"{key}_q"])   # the table's numbers: the C
            np.testing.assert_array_equal(ref.est, tr[f"{key}_q"])
            pooled[key].append(np.ldexp(est_c.astype(float), -q.f_T) - lg.theta_true)
        em, es = pooled["multi"][-1], pooled["single"][-1]
        row = next(r for r in res.rows if r["dataset"] == lg.name)
        assert row["sigma_ratio"] == pytest.approx(np.std(em) / np.std(es), rel=1e-12)
        assert row["mean_ratio"] == pytest.approx(abs(np.mean(em)) / abs(np.mean(es)), rel=1e-12)
        assert row["rms_multi"] == pytest.approx(_rms(em), rel=1e-12)
        late = lg.t - lg.t[0] >= 60.0                     # after start-up: first 60 s dropped
        assert row["rms_multi_after_startup"] == pytest.approx(_rms(em[late]), rel=1e-12)
        assert row["rms_sensor_after_startup"] == pytest.approx(_rms((lg.y - lg.theta_true)[late]),
                                                                rel=1e-12)
        assert row["rms_ratio_sensor_over_multi_after_startup"] == pytest.approx(
            _rms((lg.y - lg.theta_true)[late]) / _rms(em[late]), rel=1e-12)
        assert row["rms_ratio_sensor_over_single"] == pytest.approx(_rms(lg.y - lg.theta_true) / _rms(es),
                                                                    rel=1e-12)
        pooled["late"].append(late)
        pooled["mode"].append(lg.mode)
        pooled["raw"].append(lg.y - lg.theta_true)
        assert row["max_multi"] == pytest.approx(np.max(np.abs(em)), rel=1e-12)
        assert row["rms_sensor"] == pytest.approx(_rms(lg.y - lg.theta_true), rel=1e-12)
        fl = reference.run_float(res.results["multi"].quantized, lg.y[0], lg.mode, lg.u, lg.y,
                                 lg.ambient)[0]
        assert row["rms_fixed_vs_float"] == pytest.approx(_rms(em + lg.theta_true - fl), rel=1e-9)
        assert row["rms_fixed_vs_float"] <= res.results["multi"].certificate.estimate_error_bound
    em, es = np.concatenate(pooled["multi"]), np.concatenate(pooled["single"])
    tot = res.rows[-1]                       # total: all evaluation samples pooled
    assert tot["sigma_ratio"] == pytest.approx(np.std(em) / np.std(es), rel=1e-12)
    assert tot["mean_ratio"] == pytest.approx(abs(np.mean(em)) / abs(np.mean(es)), rel=1e-12)
    # per mode, pooled, after start-up: recomputed from the generated C's estimates
    late, mode, raw = (np.concatenate(pooled[k]) for k in ("late", "mode", "raw"))
    names = res.results["multi"].model.mode_names
    assert [r["mode"] for r in res.mode_rows] == [names[k] for k in np.unique(mode)]
    for r in res.mode_rows:
        sel = (mode == names.index(r["mode"])) & late
        assert r["samples_after_startup"] == int(sel.sum())
        if not sel.any():                         # warm-up: only inside the start-up window
            assert math.isnan(r["rms_multi_after_startup"])
            continue
        assert r["rms_multi_after_startup"] == pytest.approx(_rms(em[sel]), rel=1e-12)
        assert r["rms_single_after_startup"] == pytest.approx(_rms(es[sel]), rel=1e-12)
        assert r["rms_ratio_sensor_over_multi_after_startup"] == pytest.approx(_rms(raw[sel]) / _rms(em[sel]),
                                                                              rel=1e-12)
    # the multi-mode observer beats the raw sensor on these logs, after start-up too
    assert tot["rms_multi"] < 0.5 * tot["rms_sensor"]
    assert tot["rms_ratio_sensor_over_multi_after_startup"] > 2.0
    # both observers are fit's: the multi-mode one on the template's modes, the
    # single one with every mode merged into one; each is fit's winner
    assert res.results["multi"].model.mode_names == ("warmup", "standby", "rotation", "feeding", "off")
    assert res.results["single"].model.n_modes == 1
    for key in ("multi", "single"):
        fr = res.fits[key]
        sp = spec.parse(res.toml[key])
        assert sp.thermal is not None and sp.c.prefix == f"{key}_obs"
        assert sp.region.c == pytest.approx(fr.winner.region["c"]) and sp.design.objective == fr.winner.objective
        np.testing.assert_array_equal(res.results[key].quantized.coef, fr.result.quantized.coef)


def test_table1_outputs(table):
    res, work = table
    with open(work / "table1.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == paper.CSV_COLUMNS == (
        "dataset", "sigma_ratio", "mean_ratio", "rms_sensor", "rms_modelfree", "rms_single",
        "rms_multi", "max_multi", "rms_fixed_vs_float", "rms_ratio_sensor_over_multi",
        "rms_ratio_sensor_over_single", "rms_sensor_after_startup", "rms_modelfree_after_startup",
        "rms_single_after_startup", "rms_multi_after_startup", "max_multi_after_startup",
        "rms_ratio_sensor_over_multi_after_startup", "rms_ratio_sensor_over_single_after_startup")
    assert [r[0] for r in rows[1:]] == ["public_set1", "public_set2", "total"]
    assert all(math.isfinite(float(x)) for r in rows[1:] for x in r[1:])
    with open(work / "table1_modes.csv", newline="") as fh:
        modes = list(csv.reader(fh))
    assert tuple(modes[0]) == paper.MODE_COLUMNS and [r[0] for r in modes[1:]] == [r["mode"] for r in res.mode_rows]
    html = (work / "report.html").read_text()
    assert "Table I" in html and "Figs. 15/16" in html and "MET" in html and "Per mode" in html
    assert "every mode merged into one" in html
    for key in ("multi", "single"):
        text = (work / "models" / f"{key}.toml").read_text()
        assert spec.parse(text).thermal is not None
        assert (work / f"{key}_obs" / "design.json").is_file()
    # the design files reproduce the designs (same text -> same hash and gains)
    again = paper.run_design_text(res.toml["multi"], "multi.toml")
    np.testing.assert_array_equal(again.quantized.coef, res.results["multi"].quantized.coef)


def _run(*args):
    env = dict(os.environ)
    env.pop("PYDESIGN_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "pydesign", *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=300)


def test_cli_toy(tmp_path):
    out = tmp_path / "toy"
    r = _run("paper", "toy", "--out", out)
    assert r.returncode == 0, r.stderr
    assert (out / "report.html").is_file()
    with open(out / "toy.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r_["case"] for r_ in rows] == ["a", "b", "c", "d"]


def test_cli_table1_errors(tmp_path):
    lg = (DATA / "public_set1.csv").read_text().splitlines()
    head = lg[0].split(",")
    j = head.index("theta_true_c")
    bad = tmp_path / "no_truth.csv"
    bad.write_text("\n".join(",".join(c for i, c in enumerate(l.split(",")) if i != j)
                             for l in lg) + "\n")
    out = tmp_path / "out"
    r = _run("paper", "table1", "--train", *TRAIN, "--eval", bad, "--out", out)
    assert r.returncode == 2 and "theta_true_c" in r.stderr and len(r.stderr.splitlines()) == 1
    assert not out.exists()
    r = _run("paper", "table1", "--train", *TRAIN, "--eval", TRAIN[0], "--out", out)
    assert r.returncode == 2 and "both" in r.stderr
    r = _run("paper", "table1", "--train", *TRAIN, "--eval", EVAL2[0], "--out", out,
             "--config", ROOT / "examples" / "toy.toml")       # a template of another unit (Ts, modes)
    assert r.returncode == 2 and "Ts = 0.02 s" in r.stderr and len(r.stderr.splitlines()) == 1
    r = _run("paper", "table1", "--train", "--eval", EVAL2[0], "--out", out)  # no --train: the bundled logs
    assert r.returncode == 2
    assert not out.exists()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "keep.txt").write_text("x")
    r = _run("paper", "toy", "--out", tmp_path / "mine")
    assert r.returncode == 2 and (tmp_path / "mine" / "keep.txt").is_file()
