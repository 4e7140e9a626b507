"""Quantization sweep (issue 4): end to end through the CLI, the batch
simulation engine against the bit-exact reference, the recommendation
re-simulated independently, Mullis-Roberts vs measured roundoff, delta vs
shift, Dask == local, the report in a real headless browser, bad input."""
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pydesign.core import quantize as _quantize
from pydesign.core import reference
from pydesign.studies import sweep
from pydesign.core import spec as _spec

ROOT = Path(__file__).resolve().parent.parent
FUSER = ROOT / "examples" / "fuser.toml"
LOG = ROOT / "examples" / "data" / "public_set3.csv"

# The small grid of the end-to-end run: three speeds (INFEASIBLE is out of reach
# for the fuser -- one common P cannot give its slow nodes a decay that much
# faster than fit's validated region: its rows must be results, not a crash), low and high word lengths,
# two state widths (8-bit coefficients in the shift form: uncertified rows), two noise
# levels, one simulated log.
INFEASIBLE = 30.0
GRID_ARGS = ["--coef-bits", "8,10,12,16", "--state-bits", "24,32", "--speeds", f"0.5,1,{INFEASIBLE:g}",
             "--noise", "0.1,0.5", "--adc-bits", "12", "--datasets", "2", "--steps", "3000",
             "--target-rms", "1.0", "--workers", "2", "--data", str(LOG)]
N_POINTS = 4 * 2 * 3 * 2          # coef x state x speed x realization
N_CONDS = 2


def run_cli(*args, timeout=1800):   # a guard against hangs: the grid takes ~4 min alone, 10+ at load 12
    env = dict(os.environ)
    env.pop("PYDESIGN_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "pydesign", *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=timeout, cwd=ROOT)


def _sweep_small_grid(folder):
    out = folder / "out"
    r = run_cli("sweep", FUSER, "--out", out, "--no-progress", *GRID_ARGS)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text(), parse_constant=lambda c: pytest.fail(f"JSON {c}"))
    return out, doc, r.stdout


@pytest.fixture(scope="module")
def swept(shared):
    """The small grid's sweep (a few minutes of CPU): once per test run."""
    return shared("sweep_small_grid", _sweep_small_grid)


@pytest.fixture(scope="module")
def group(shared):
    return shared("sweep_group_1", lambda _: sweep.design_group(FUSER.read_text(), FUSER.name, 1.0))


# --------------------------------------------------------------- end to end
def test_small_grid_end_to_end_writes_the_output_files(swept):
    out, doc, stdout = swept
    assert sorted(p.name for p in out.iterdir()) == ["recommended.toml", "report.html", "results.csv",
                                                     "results.json"]
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == sweep.FIELDS
    assert len(rows) - 1 == N_POINTS * N_CONDS == len(doc["rows"])
    assert len(doc["points"]) == N_POINTS
    status = {r["status"] for r in doc["rows"]}
    assert {"certified", "uncertified", "infeasible"} <= status        # failing points are rows
    inf = [r for r in doc["rows"] if r["speed"] == INFEASIBLE]
    assert inf and all(r["status"] == "infeasible" and "infeasible" in r["reason"] for r in inf)
    cert = [r for r in doc["rows"] if r["certified"]]
    for r in cert:   # every measured column is there, and the guarantees hold
        for k in ("rms_c", "max_c", "settle_mean_s", "ff_max_c", "roundoff_pred_c", "roundoff_meas_c",
                  "log_rms_c", "pole_disp_max", "rho_hat"):
            assert r[k] is not None, k
        assert r["overflow_count"] == 0 and r["sat_count"] == 0 and r["rho_hat"] < 1
        assert r["ff_max_c"] <= r["error_bound_c"]          # measured within the certified bound
        assert r["adversarial_c"] <= r["error_bound_c"]     # the adversarial search too (issue 12)
    assert all(r["overflow_count"] == 0 for r in doc["rows"] if r["overflow_count"] is not None)
    html = (out / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') >= 6 and "http://" not in html.replace(
        "http://www.w3.org", "")
    assert "recommendation:" in stdout and "coef bits" in stdout      # summary table


def test_recommendation_meets_its_target_on_resimulation(swept):
    """The sweep re-simulated its recommendation through the generated C on
    fresh data sets; here the point is rebuilt independently (fresh design
    through pipeline.run) and run on those data sets with the Python
    reference model: same numbers, target met."""
    _, doc, _ = swept
    rec, ver = doc["recommendation"], doc["verification"]
    cfg = rec["config"]
    assert cfg and cfg["certified"] and cfg["rms_worst_c"] <= rec["target_rms_c"]
    assert ver["meets"] and ver["bit_exact"] and ver["config"] == {k: cfg[k] for k in sweep.CONFIG_KEYS}
    res = sweep.build_point(FUSER, cfg["speed"], cfg["realization"], cfg["coef_bits"], cfg["state_bits"])
    assert res.certificate.certified
    q = res.quantized
    grid = sweep.Grid(noise=tuple(doc["grid"]["noise"]), adc_bits=(cfg["adc_bits"],),
                      datasets=doc["grid"]["datasets"], steps=doc["grid"]["steps"],
                      mismatch=doc["grid"]["mismatch"], seed=ver["seed"])
    tr = sweep.make_trajectories(res.model, grid)
    w, y0 = sweep.int_inputs(q, tr)
    m = q.n_heaters
    errs = {}
    for b in range(tr.B):
        u = np.concatenate([w[b, :, :m], w[b, :, -1:]], axis=1) if q.ambient_runtime else w[b, :, :m]
        est = reference.run_fixed(q, int(y0[b]), tr.modes[b], u, w[b, :, m]).est
        nz = grid.conditions()[tr.cond[b]][0]
        errs.setdefault(str(nz), []).append(np.ldexp(est.astype(float), -q.f_T) - tr.theta[b])
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in errs.items()}
    assert rms == pytest.approx(ver["rms_by_noise"], rel=1e-12)
    assert max(rms.values()) <= rec["target_rms_c"]


def test_predicted_and_measured_roundoff_agree_within_the_stated_factor(swept):
    """Claim: measured/predicted roundoff RMS within ROUNDOFF_FACTOR (2) on
    every certified, saturation-free row whose sensor noise dithers the states
    (dither >= 2). Outside that condition (coarse states, slow poles) the
    model is known not to hold; those rows are shown in the report."""
    _, doc, _ = swept
    assert sweep.ROUNDOFF_FACTOR == 2.0 and sweep.DITHER_MIN == 2.0
    rows = [r for r in doc["rows"] if r["certified"] and r["sat_count"] == 0 and r["noise_c"] > 0
            and r["dither"] is not None and r["dither"] >= sweep.DITHER_MIN]
    assert len(rows) >= 20 and {r["state_bits"] for r in rows} == {24, 32}
    ratio = np.array([r["roundoff_meas_c"] / r["roundoff_pred_c"] for r in rows])
    assert np.all(ratio <= sweep.ROUNDOFF_FACTOR) and np.all(ratio >= 1 / sweep.ROUNDOFF_FACTOR), ratio
    assert 0.8 < np.median(ratio) < 1.25


def test_delta_beats_shift_at_low_word_lengths(swept):
    """Fuser, speed 0.5, 32-bit states, noise 0.5: at 10, 12 and 16
    coefficient bits the delta form displaces the poles less, has a smaller
    certified error bound (where the Lyapunov check passes) and deviates less
    from float; at 10 and 12 bits it also estimates better. (With one shift per row the delta form
    gains only in rows whose shift the state coefficients set, i.e. for small
    gains (``shift_mean`` grows); at higher speeds the gains set the shifts.)"""
    _, doc, _ = swept

    def row(speed, real, cb):
        return next(r for r in doc["rows"] if r["speed"] == speed and r["realization"] == real
                    and r["coef_bits"] == cb and r["state_bits"] == 32 and r["noise_c"] == 0.5)

    for cb in (10, 12, 16):
        s, d = row(0.5, "shift", cb), row(0.5, "delta", cb)
        assert d["pole_disp_max"] < s["pole_disp_max"], cb
        assert d["ff_max_c"] < s["ff_max_c"], cb
        if cb <= 12:   # at 16 bits both sit near the noise/model-error floor
            assert d["rms_c"] < s["rms_c"], cb
        assert d["error_bound_c"] is not None
        assert s["error_bound_c"] is None or d["error_bound_c"] < s["error_bound_c"], cb
        assert d["shift_mean"] >= s["shift_mean"] + 1      # >= 1 bit finer coefficients
    first = {real: min(cb for cb in (8, 10, 12, 16) if row(0.5, real, cb)["certified"])
             for real in ("shift", "delta")}
    assert first["delta"] <= first["shift"], first
    assert "Delta vs shift realization at low word lengths" in (swept[0] / "report.html").read_text()


# ----------------------------------------------------------- the engine
def _extreme_trajectory(q, K, rng):
    """Integer inputs that drive 16-bit states into saturation: held range
    extremes of the heater and int32 extremes of the sensor."""
    hi_u = 750 << int(q.f_u[0])
    u = np.repeat(rng.choice([0, hi_u], size=K // 100 + 1), 100)[:K]
    y = np.repeat(rng.choice([-(1 << 31), (1 << 31) - 1, 300 << q.f_T, -(20 << q.f_T)], size=K // 150 + 1),
                  150)[:K]
    a = np.full(K, 25 << q.f_T)
    return np.stack([u, y, a], axis=1).astype(np.int64), int(y[0])


def test_batch_engine_is_bit_exact_with_the_reference_model(group):
    spec, _ = _spec.load(FUSER)
    qs = []
    for real in ("shift", "delta"):
        for cb, sb in ((10, 32), (12, 16), (16, 24), (32, 32), (16, 16)):
            q, why = sweep.quantize_only(spec, group, real, cb, sb)   # the engine needs no certificate
            assert q is not None, why
            qs.append(q)
    grid = sweep.Grid(noise=(0.5,), adc_bits=(10,), datasets=2, steps=1200)
    tr = sweep.make_trajectories(group.sampled.model, grid)
    w, y0 = sweep.int_inputs(qs[0], tr)
    rng = np.random.default_rng(3)
    wx, y0x = _extreme_trajectory(qs[0], tr.K, rng)
    # the quantizer chooses each point's heater format: inputs per point (P, B, K, nw)
    W = np.stack([np.concatenate([sweep.int_inputs(q, tr)[0], wx[None]]) for q in qs])
    assert len({tuple(q.f_u) for q in qs}) > 1
    y0 = np.append(y0, y0x)
    modes = np.concatenate([tr.modes, rng.integers(0, 5, size=(1, tr.K))])
    run = sweep.simulate_batch(qs, modes, W, y0, block=97)       # odd block: block edges covered
    m = qs[0].n_heaters
    for p, q in enumerate(qs):
        w = W[p]
        for b in range(len(y0)):
            ref = reference.run_fixed(q, int(y0[b]), modes[b], np.concatenate([w[b, :, :m], w[b, :, -1:]], 1),
                                      w[b, :, m])
            assert np.array_equal(ref.est, run.est[p, b]), (p, b)
            assert ref.sat_count == run.sat[p, b] and np.array_equal(ref.x[-1], run.x_final[p, b])
    assert run.sat[:, -1].max() > 0             # the extreme trajectory saturates some point
    assert run.overflow.sum() == 0              # accumulators never beyond their proven bound


def test_float_references_of_the_engine(group):
    spec, _ = _spec.load(FUSER)
    q, _ = sweep.quantize_only(spec, group, "delta", 32, 32)
    grid = sweep.Grid(noise=(0.1,), adc_bits=(12,), datasets=1, steps=800)
    tr = sweep.make_trajectories(group.sampled.model, grid)
    w, y0 = sweep.int_inputs(q, tr)
    wp = np.concatenate([tr.u, tr.y[..., None], tr.ambient[..., None]], axis=2)
    run = sweep.simulate_batch([q], tr.modes, w, y0, F=q.F, G=q.G, w_phys=wp, y0_phys=tr.y[:, 0])
    est_f, _ = reference.run_float(q, tr.y[0, 0], tr.modes[0], tr.u[0], tr.y[0], tr.ambient[0])
    assert np.max(np.abs(est_f - run.est_f[0])) < 1e-9
    # the float run of the quantized coefficients differs from the fixed
    # point by the rounding only (tiny at 32/32 bits)
    assert np.max(np.abs(np.ldexp(run.est[0, 0].astype(float), -q.f_T) - run.est_q[0, 0])) < 1e-3


def _row_from_62(Mrow, fxi, fv, vmax, wc):
    """The definition of quantize._row: the largest shift <= 62 whose
    coefficients fit ``wc`` bits and whose worst-case accumulator fits int64."""
    for s in range(62, 0, -1):
        c = [_quantize._round_half_up(float(m), fxi + s - int(f)) for m, f in zip(Mrow, fv)]
        if max(abs(x) for x in c) <= (1 << (wc - 1)) - 1:
            acc = sum(abs(x) * v for x, v in zip(c, vmax)) + (1 << (s - 1))
            if acc <= (1 << 63) - 1:
                return c, s, acc
    return None


def test_quantize_row_search_and_shared_bound_are_exact(group):
    """The sweep's two savings give exactly what the plain path gives: the
    row search starting at ``_row_start`` finds the shift a search from 62
    finds, and quantize() with the design's precomputed state bound equals
    quantize() computing it."""
    spec, _ = _spec.load(FUSER)
    sampled, des = group.sampled, group.design
    assert np.array_equal(group.bound, _quantize.state_bounds(sampled, des))
    cases = [("shift", 8, 32, "row"), ("delta", 10, 16, "row"), ("shift", 16, 24, "matrix"),
             ("delta", 24, 32, "matrix"), ("shift", 32, 32, "row"), ("shift", 4, 32, "row")]
    checked = 0
    for real, cb, sb, sc in cases:
        fp = spec.fixed_point.model_copy(update={"coef_bits": cb, "state_bits": sb, "realization": real,
                                                 "scaling": sc})
        try:
            shared = _quantize.quantize(sampled, des, fp, state_bound=group.bound)
        except Exception as e:  # noqa: BLE001 - the same exception must come from the plain path
            with pytest.raises(type(e)):
                _quantize.quantize(sampled, des, fp)
            continue
        plain = _quantize.quantize(sampled, des, fp)
        for k in ("coef", "shift", "f_x", "F_hat", "G_hat", "state_bound"):
            assert np.array_equal(getattr(plain, k), getattr(shared, k)), (real, cb, sb, sc, k)
        n = shared.n_states
        vmax = [1 << (sb - 1)] * n + [1 << 31] * (len(shared.fv) - n)
        W = np.concatenate([shared.F - np.eye(n) if real == "delta" else shared.F, shared.G], axis=2)
        for k in range(shared.n_modes):
            for i in range(n):
                ref = _row_from_62(W[k, i], int(shared.f_x[i]), shared.fv, vmax, cb)
                assert _quantize._row(W[k, i], int(shared.f_x[i]), shared.fv, vmax, cb) == ref
                checked += 1
    assert checked >= 4 * 5 * 4


def test_settling_times():
    Ts = 0.5
    modes = np.array([0] * 10 + [1] * 10)
    err = np.zeros((2, 20))
    err[0, 10:14] = 5.0           # settles 2 s after the switch at 10
    err[1, 0:10] = 5.0            # never settles in the first segment
    t, uns = sweep.points._settling(err, modes, Ts, band=1.0, win=1)
    assert t.tolist() == [[0.0, 2.0], [5.0, 0.0]]
    assert uns.tolist() == [[False, False], [True, False]]


# ---------------------------------------------------------------- Dask
def test_dask_cluster_gives_the_same_results_as_local(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    # one word length, one point per task: each speed still splits into several tasks
    grid = sweep.Grid(coef_bits=(16,), state_bits=(32,), speeds=(1.0, INFEASIBLE), noise=(0.5,), adc_bits=(12,),
                      datasets=1, steps=1500, chunk=1)
    local = sweep.run_sweep(FUSER, grid, workers=1, progress=False, verify=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        dask = sweep.run_sweep(FUSER, grid, scheduler=addr, progress=False, verify=False)
    assert dask.meta["executor"].startswith("dask tcp://127.0.0.1:")
    a = json.dumps(sweep.comparable(sweep.results_doc(local)), sort_keys=True)
    b = json.dumps(sweep.comparable(sweep.results_doc(dask)), sort_keys=True)
    assert a == b
    assert {r["status"] for r in dask.rows} >= {"infeasible", "certified"}


def _require(why):
    """Skip with the reason on a user's machine; in CI (CI=true) a missing
    tool is a failure: .ci/run installs it."""
    if why:
        if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
            pytest.fail(why)
        pytest.skip(why)


# ------------------------------------------------------ headless browser
def _chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_report_renders_in_headless_chromium(swept, tmp_path):
    _require(None if _chromium() else "chromium not installed (Debian package chromium)")
    out, _, _ = swept
    url = (out / "report.html").resolve().as_uri()
    base = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run",
            f"--user-data-dir={tmp_path / 'profile'}"]
    shot = tmp_path / "report.png"
    r = subprocess.run(base + [f"--screenshot={shot}", "--window-size=1200,3000", url], capture_output=True,
                       text=True, timeout=180)
    assert shot.is_file() and shot.stat().st_size > 50_000, r.stderr[-2000:]
    from PIL import Image

    im = np.asarray(Image.open(shot).convert("RGB"))
    assert im.shape[:2] == (3000, 1200)
    assert (im < 200).any(axis=2).mean() > 0.02            # not blank: text and figures are drawn
    assert len(np.unique(im.reshape(-1, 3)[::7], axis=0)) > 200   # colour plots, not just text
    dom = subprocess.run(base + ["--dump-dom", url], capture_output=True, text=True, timeout=180).stdout
    imgs = dom.count('<img alt="')
    assert imgs >= 6 and dom.count('src="data:image/png;base64,') == imgs
    assert "Recommendation" in dom and "Pareto front" in dom


# ------------------------------------------------------------- bad input
def _assert_one_line_error(r, needle):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert "Traceback" not in r.stderr and "\n" not in err, r.stderr
    assert err.startswith("pydesign: error: ") and needle in err, err


BAD = {
    "missing config": (["nope.toml"], "cannot read"),
    "coef bits range": ([str(FUSER), "--coef-bits", "8,40"], "--coef-bits: 40 outside 4..32"),
    "bad list": ([str(FUSER), "--speeds", "fast"], "--speeds: cannot parse"),
    "speed zero": ([str(FUSER), "--speeds", "0,1"], "--speeds: 0.0 must be"),
    "negative noise": ([str(FUSER), "--noise=-1"], "--noise"),
    "realization": ([str(FUSER), "--realizations", "shift,lattice"], "--realizations"),
    "scheduler url": ([str(FUSER), "--scheduler", "http://127.0.0.1:8786"], "expected tcp://"),
    "bad log": ([str(FUSER), "--data", str(ROOT / "pyproject.toml")], "missing column"),
    "nothing to simulate": ([str(FUSER), "--datasets", "0"], "nothing to simulate"),
    "steps": ([str(FUSER), "--steps", "5"], "--steps"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, tmp_path):
    args, needle = BAD[case]
    out = tmp_path / "out"
    r = run_cli("sweep", *args, "--out", out, "--no-progress", timeout=120)
    _assert_one_line_error(r, needle)
    assert not out.exists()


def test_refuses_to_replace_a_folder_that_is_not_a_sweep_output(tmp_path):
    out = tmp_path / "precious"
    out.mkdir()
    (out / "thesis.tex").write_text("x")
    r = run_cli("sweep", FUSER, "--out", out, "--no-progress")
    _assert_one_line_error(r, "not a sweep output folder")
    assert (out / "thesis.tex").read_text() == "x"


def test_unreachable_scheduler_is_a_one_line_error(monkeypatch, capsys):
    from pydesign import cli

    monkeypatch.setattr(sweep.engine, "SCHEDULER_TIMEOUT", 2)
    code = cli.main(["sweep", str(FUSER), "--out", "/nonexistent/never", "--no-progress", "--speeds", "1",
                     "--coef-bits", "16", "--state-bits", "32", "--realizations", "delta", "--noise", "0.1",
                     "--adc-bits", "12", "--datasets", "1", "--steps", "200", "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "cannot connect to the Dask scheduler" in err and "\n" not in err


# ------------------------------------------------------ --cpu cost columns
def test_sweep_cpu_measures_flash_and_instructions(tmp_path):
    """``--cpu``: every certified point gets its flash size and emulated
    instructions per step; 16-bit coefficients are cheaper than 32-bit on
    the Cortex-M0+ (split multiplies, no __aeabi_lmul per product), and
    the recommendation is ranked by instructions."""
    from pydesign.verify import target

    _require(target.toolchain_missing() or target.emulator_missing())
    out = tmp_path / "cpu"
    r = run_cli("sweep", FUSER, "--out", out, "--no-progress", "--no-verify", "--cpu", "m0+",
                "--coef-bits", "16,32", "--state-bits", "32", "--speeds", "1", "--realizations", "delta",
                "--noise", "0.1", "--adc-bits", "0", "--datasets", "1", "--steps", "1000",
                "--target-rms", "5", "--workers", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    rows = {row["coef_bits"]: row for row in doc["rows"]}
    assert set(rows) == {16, 32} and all(row["certified"] for row in rows.values())
    for row in rows.values():
        assert 300 < row["code_bytes"] < 4096 and 100 < row["instr_per_step"] < 5000, row
    assert rows[16]["instr_per_step"] < rows[32]["instr_per_step"]
    assert "instructions per step on cortex-m0plus" in doc["recommendation"]["why"]
    assert doc["recommendation"]["config"]["coef_bits"] == 16
    # the target goals (issue 12 item 6): flash on every CPU at 16 bits, M0+ vs double; stated in the files
    g16 = rows[16]["goals"]
    assert "flash <= 1536 B linked on every CPU" in g16 and "m0plus" in g16 and "m3" in g16 and "m4" in g16
    assert "Cortex-M0+ fixed / double instructions" in g16 and rows[16]["goals_met"] is True, g16
    assert all(rows[16][f"flash_{c}"] > 300 for c in ("m0plus", "m3", "m4"))
    assert rows[32]["flash_m3"] is None and "flash" not in rows[32]["goals"]
    assert "Target goals on cortex-m0plus: PASS" in doc["recommendation"]["goals"]
    assert "# goal PASS flash <= 1536 B" in (out / "recommended.toml").read_text()
    html = (out / "report.html").read_text()
    assert "instructions per step (cortex-m0plus)" in html or "Error vs instructions per step" in html


def test_goal_meeting_configuration_ranks_before_a_cheaper_miss():
    """cost_key: a configuration meeting every measured target goal comes
    before one with fewer instructions that misses a goal; without goals
    (no --cpu) the cost order alone decides."""
    from pydesign.studies.sweep.recommend import cost_key

    base = {"adc_bits": 12, "realization": "shift", "coef_bits": 16, "state_bits": 32, "flash_linked": 1000}
    miss = dict(base, instr_max=120, goals_met=False)
    meet = dict(base, instr_max=150, goals_met=True, coef_bits=32)
    assert sorted([miss, meet], key=cost_key)[0] is meet
    a, b = dict(base, instr_max=120), dict(base, instr_max=150)
    assert sorted([b, a], key=cost_key)[0] is a


@pytest.mark.parametrize("cpu,needle", [("cortex-a53", "unknown CPU"), ("cortex-m4f", "fixed-point build")])
def test_sweep_cpu_bad_choice_is_exit_2(tmp_path, cpu, needle):
    """An unknown CPU, or the FPU target (float32 only), is refused before
    any work: one line, exit 2, nothing written."""
    from pydesign.verify import target

    r = run_cli("sweep", FUSER, "--out", tmp_path / "o", "--no-progress", "--cpu", cpu, "--coef-bits", "16",
                "--state-bits", "32", "--speeds", "1", "--datasets", "1", "--steps", "500")
    assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert not (tmp_path / "o").exists()
    assert target.get_cpu("m0+").name == "cortex-m0plus"


def test_sweep_pick_ships_generate_check_target_report(tmp_path):
    """Issue 12: ``sweep --cpu`` writes ``recommended.toml``, a design file
    ``generate`` accepts as is (region scaled by the pick's speed, its word
    lengths and realization); it prints the generate command and the pick's
    instructions, cycles, flash and RAM; the generated folder passes
    ``check`` and ``target-report`` shows the worst case over both paths
    within the M4 goal; the report renders in headless Chromium."""
    from pydesign.verify import target

    _require(target.toolchain_missing() or target.emulator_missing())
    out = tmp_path / "sw"
    r = run_cli("sweep", FUSER, "--out", out, "--no-progress", "--no-verify", "--cpu", "m4",
                "--coef-bits", "16", "--state-bits", "32", "--speeds", "1", "--realizations", "delta",
                "--noise", "0.1", "--adc-bits", "0", "--datasets", "1", "--steps", "1000",
                "--target-rms", "5", "--workers", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    rec = out / "recommended.toml"
    assert rec.is_file() and f"pydesign generate {out}/recommended.toml" in r.stdout
    assert "instructions/step" in r.stdout and "flash" in r.stdout and "state RAM" in r.stdout
    assert "Error budget" in r.stdout and "dominates" in r.stdout
    doc = json.loads((out / "results.json").read_text())
    pick = doc["recommendation"]["config"]
    sp = _spec.load(rec)[0]
    base = _spec.load(FUSER)[0]
    assert sp.fixed_point.realization == pick["realization"] and sp.fixed_point.coef_bits == pick["coef_bits"]
    assert sp.region.c == pytest.approx(base.region.c * pick["speed"])
    assert sp.thermal == base.thermal and sp.modes == base.modes
    obs = tmp_path / "obs"
    g = run_cli("generate", rec, "--out", obs)
    assert g.returncode == 0, g.stderr[-2000:]
    c = run_cli("check", obs, "--steps", "2000")
    assert c.returncode == 0 and "PASS" in c.stdout, c.stdout[-2000:]
    t = run_cli("target-report", obs, "--cpu", "cortex-m4")
    assert t.returncode == 0, t.stderr[-2000:]
    assert "saturating :" in t.stdout and "worst case :" in t.stdout
    worst = int(t.stdout.split("worst case :")[1].split()[0])
    assert worst == pick["instr_max"]                       # the sweep ranked by the same figure
    assert "PASS  Cortex-M4 instr/step" in t.stdout, t.stdout
    if _chromium():
        dom = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu",
                              f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom",
                              (out / "report.html").resolve().as_uri()],
                             capture_output=True, text=True, timeout=180).stdout
        assert "Recommendation" in dom
