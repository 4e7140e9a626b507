"""End-to-end properties of the pipeline: unbiasedness, fixed-vs-float
bound, exact certificate (passing and failing), continuous vs discrete."""
import json
from pathlib import Path

import numpy as np
import pytest

from pydesign.core import discretize, pipeline, reference
from pydesign.studies import plant as _plant
from pydesign.studies.data import to_int

ROOT = Path(__file__).resolve().parent.parent
FUSER = ROOT / "examples" / "fuser.toml"
TOY = ROOT / "examples" / "toy.toml"


def plant(sampled, x0, modes, u):
    """Exact sampled plant (``plant.run``), ambient 0: (x (N+1, n), y (N,))."""
    run = _plant.run(sampled.Phi, sampled.Gamma, modes, x0, u, c=sampled.C[0])
    return run.x, run.y


def schedule(rng, n_steps, n_modes, dwell=(20, 400)):
    out = []
    while len(out) < n_steps:
        out += [int(rng.integers(n_modes))] * int(rng.integers(*dwell))
    return np.array(out[:n_steps])


def controlled_run(r, rng, n_steps, amb=24.0, setpoint=180.0):
    """Plant under an on/off lamp controller (keeps y in the declared range),
    from ambient; absolute temperatures [degC]; the reading carries the
    model's sensor offset (``[sensor] offset``, 0 if none), which the
    observer subtracts."""
    s = r.sampled
    off = float(r.model.sensor_offset)
    modes = schedule(rng, n_steps, r.model.n_modes)
    run = _plant.run(s.Phi, s.Gamma, modes, np.zeros(s.Phi.shape[1]), c=s.C[0],
                     policy=lambda k, x, y: [750.0 if y + amb < setpoint else 0.0])
    return modes, run.u, run.y + amb + off, np.full(n_steps, amb), run.x + amb


@pytest.fixture(scope="module")
def fuser():
    return pipeline.build(FUSER)


def test_float_observer_converges_on_exact_plant_toy():
    r = pipeline.build(TOY)
    rng = np.random.default_rng(1)
    N = 2500
    modes = np.zeros(N, dtype=int)
    u = rng.uniform(0, 250, (N, 1))
    a = np.zeros(N)
    xs, y = plant(r.sampled, [60.0, 10.0], modes, u)
    est, xo = reference.run_float(r.quantized, y[0], modes, u, y, a)
    err = np.abs(xo[:N] - xs[:N])
    assert err[0].max() > 10  # started wrong ...
    assert err[-500:].max() < 1e-9  # ... and converged to the sampled plant exactly


def test_float_observer_unbiased_fuser_and_zoh_of_ode_is_biased(fuser):
    """From a consistent start the error stays at rounding level for any
    mode sequence; ZOH of the continuous observer ODE does not."""
    rng = np.random.default_rng(2)
    modes, u, y, a, xs = controlled_run(fuser, rng, 6000)
    est, xo = reference.run_float(fuser.quantized, y[0], modes, u, y, a)
    assert np.abs(xo[:-1] - xs[:-1]).max() < 1e-9
    # The paper's continuous gains realized by ZOH of the observer ODE.
    cd = fuser.design.continuous
    m = fuser.model
    xb = xs[0] - a[0]
    worst = 0.0
    for k in range(len(modes)):
        F, G = discretize.biased_zoh_observer(m.A[modes[k]], m.B[modes[k]], m.C, cd.L[modes[k]], m.Ts)
        xb = F @ xb + G @ np.concatenate([u[k], [y[k] - a[k]]])
        worst = max(worst, abs(xb[0] + a[k] - xs[k + 1][0]))
    assert worst > 1e-3, worst


@pytest.mark.parametrize("coef_bits,realization", [(32, "shift"), (16, "delta"), (32, "delta")])
def test_fixed_point_within_bound_on_plant_data(coef_bits, realization):
    r = pipeline.build(FUSER, coef_bits=coef_bits, realization=realization)
    assert r.certificate.certified
    q = r.quantized
    rng = np.random.default_rng(3)
    modes, u, y, a, xs = controlled_run(r, rng, 20000)
    ui = np.column_stack([to_int(u, q.f_u), to_int(a, q.f_T)])
    yi = to_int(y, q.f_T)
    tr = reference.run_fixed(q, int(yi[0]), modes, ui, yi)
    est_fix = np.ldexp(tr.est.astype(float), -q.f_T)
    # The float reference sees the same (quantized) inputs as the fixed one.
    uq = np.ldexp(to_int(u, q.f_u).astype(float), -q.f_u)
    est_flt, xo = reference.run_float(q, np.ldexp(float(yi[0]), -q.f_T), modes, uq,
                                      np.ldexp(yi.astype(float), -q.f_T), np.ldexp(to_int(a, q.f_T).astype(float), -q.f_T))
    dev = np.abs(est_fix - est_flt).max()
    assert dev <= r.certificate.estimate_error_bound
    xf = np.ldexp(tr.x.astype(float), -q.f_x)
    assert np.all(np.abs(xf - xo).max(axis=0) <= r.certificate.error_bound)
    assert tr.sat_count == 0
    # Against the true temperature: float error ~ input quantization, fixed within its bound.
    assert np.abs(est_fix - xs[:-1, 0]).max() <= r.certificate.estimate_error_bound + 1e-3


def test_fixed_vs_float_bound_random_inputs(fuser):
    q, c = fuser.quantized, fuser.certificate
    rng = np.random.default_rng(4)
    N = 20000
    modes = schedule(rng, N, q.n_modes, (1, 200))
    u = rng.uniform(0, 750, (N, 1))
    y = rng.uniform(-20, 300, N)
    a = rng.uniform(0, 45, N)
    u[::97] = 750.0
    y[::89] = 300.0
    y[::83] = -20.0
    ui = np.column_stack([to_int(u, q.f_u), to_int(a, q.f_T)])
    yi = to_int(y, q.f_T)
    tr = reference.run_fixed(q, int(yi[0]), modes, ui, yi)
    deq = lambda v, f: np.ldexp(np.asarray(v, float), -np.asarray(f))
    est_flt, xo = reference.run_float(q, deq(yi[0], q.f_T), modes, deq(ui[:, :1], q.f_u),
                                      deq(yi, q.f_T), deq(ui[:, 1], q.f_T))
    dev = np.abs(np.ldexp(tr.est.astype(float), -q.f_T) - est_flt).max()
    assert 0 < dev <= c.estimate_error_bound
    assert np.all(np.abs(xo).max(axis=0) <= q.state_bound)


def test_exact_certificate_fails_for_too_coarse_quantization():
    r = pipeline.build(FUSER, coef_bits=8, realization="shift")      # (8-bit delta certifies)
    c = r.certificate
    assert not c.certified and c.reasons
    assert not all(m.passed for m in c.modes)


def test_exact_certificate_is_exact_not_float(fuser):
    """The rational rho2 really certifies the rational matrices."""
    from fractions import Fraction

    from pydesign.core.certify import is_posdef

    c, q = fuser.certificate, fuser.quantized
    P = [[Fraction(float(x)) for x in row] for row in c.P_hat]
    assert c.rho2_exact < 1
    for k in range(q.n_modes):
        F = q.exact_F(k)
        FtPF = [[sum(F[t][i] * P[t][s] * F[s][j] for t in range(len(F)) for s in range(len(F)))
                 for j in range(len(F))] for i in range(len(F))]
        gap = [[c.rho2_exact * P[i][j] - FtPF[i][j] for j in range(len(F))] for i in range(len(F))]
        assert is_posdef(gap)[0]
        # and a slightly smaller rho2 is not enough for at least one mode or
        # is still fine -- but 1 - rho2 can't be beaten by 10x:
    smaller = 1 - 10 * (1 - c.rho2_exact)
    assert not all(is_posdef([[smaller * P[i][j] - sum(q.exact_F(k)[t][i] * P[t][s] * q.exact_F(k)[s][j]
                                for t in range(len(P)) for s in range(len(P)))
                               for j in range(len(P))] for i in range(len(P))])[0] for k in range(q.n_modes))


def test_continuous_and_discrete_designs_verified(fuser):
    d = fuser.design
    assert d.method == "discrete"
    assert all(ch.passed for ch in d.checks)
    cd = d.continuous
    assert cd is not None and all(ch.passed for ch in cd.checks)
    for k in range(fuser.model.n_modes):
        assert all(d.region.contains(complex(l)) for l in cd.eig[k])
        assert all(d.z_region.contains(complex(z)) for z in d.eig[k])
        # independent: eigenvalues recomputed here
        F = fuser.sampled.Phi[k] - d.L[k] @ fuser.model.C
        assert np.max(np.abs(np.linalg.eigvals(F))) < 1
        Acl = fuser.model.A[k] - cd.L[k] @ fuser.model.C
        assert np.all(np.linalg.eigvals(Acl).real < 0)
    # continuous method (the paper's LMI; objective min_gain, "h2" is discrete-only):
    # mapped gains, discrete certificate still exact
    r = pipeline.run(*_with(FUSER, design={"method": "continuous", "objective": "min_gain"}))
    assert r.design.method == "continuous" and r.certificate.certified


def _with(path, **sections):
    """The design file with keys of its sections replaced (``design={...}``)."""
    from pydesign.core import spec

    raw = spec.load(path)[0].model_dump(exclude_none=True)
    for sec, kv in sections.items():
        raw[sec] = {**raw.get(sec, {}), **kv}
        if sec == "design" and kv.get("objective") != "h2":
            for k in ("process_noise", "sensor_noise", "h2_aggregate"):
                raw[sec].pop(k, None)
    return spec.validate(raw), "h"


def test_delta_form_beats_shift_form_at_low_word_length():
    """At 14-bit coefficients the delta form (F - I stored finely) is both
    better bounded and measurably closer to float on a real log."""
    from pydesign.studies import data

    log = data.load_log(ROOT / "examples" / "data" / "public_train_1.csv")
    res = {}
    for real in ("shift", "delta"):
        r = pipeline.build(FUSER, coef_bits=14, realization=real)
        q = r.quantized
        u, y = data.api_inputs(q, log)
        tr = reference.run_fixed(q, int(y[0]), log.mode, u, y)
        ef, _ = reference.run_float(q, log.y[0], log.mode, log.u, log.y, log.ambient)
        res[real] = (r.certificate.estimate_error_bound, np.abs(np.ldexp(tr.est.astype(float), -q.f_T) - ef).max())
    assert res["delta"][0] < res["shift"][0] / 2, res
    assert res["delta"][1] < res["shift"][1] / 3, res


@pytest.mark.parametrize("case, certified", [(97, True), (138, None)])
def test_format_search_skips_formats_that_cannot_hold_a_coefficient(tmp_path, case, certified):
    """Corpus cases with 8-bit coefficients and 32-bit states: with the
    most state fraction bits the bound allows, an input coefficient does
    not fit the word even at shift 1, and fewer fraction bits scale the
    input columns down. The format search skips such formats (case 97 is
    certified with fewer fraction bits; it used to stop); only when none of
    them fits is it an error (case 138)."""
    import corpus

    from pydesign.core import quantize
    from pydesign.errors import DesignError

    spec = tmp_path / f"c{case}.toml"
    spec.write_text(corpus.case(case, 20240606).toml)
    if certified is None:
        with pytest.raises(DesignError, match="coefficient is too large"):
            pipeline.build(spec)
        return
    r = pipeline.build(spec)
    q = r.quantized
    assert r.certificate.certified is certified
    f_max = np.array([quantize._frac_bits_for(b, q.state_width, 1) for b in q.state_bound])
    assert np.all(q.f_x < f_max)                 # the most-fraction-bit format was skipped


@pytest.mark.parametrize("real", ["delta", "shift"])
def test_fixed_vs_float_bound_is_tight_and_exact_plant_error_small(real):
    """Issue 12 at 16-bit coefficients: the certified fixed-vs-float
    estimate bound (error system, any switching) is above what the
    adversarial search reaches through the integer model and within 4x of
    it; on an exact sampled plant (no mismatch, no noise) the fixed-point
    estimate stays close to the float one after start-up, and the quantized
    observer amplifies sensor noise as the float design does (H2, per mode)."""
    from pydesign.studies import sweep

    r = pipeline.build(FUSER, coef_bits=16, realization=real)
    q, c = r.quantized, r.certificate
    assert c.certified and c.estimate_error_method == "ellipsoid"
    assert c.adversarial_error <= c.estimate_error_bound <= 4 * c.adversarial_error, c
    assert max(c.mode_error) <= c.estimate_error_bound
    worst = sweep.exact_plant_error(r)
    assert worst <= c.estimate_error_bound
    assert worst <= (0.04 if real == "delta" else 0.5), worst       # measured 0.025 / 0.36
    m = q.n_heaters
    ratio = sweep.noise_gain_per_mode(q.F_hat, q.G_hat[:, :, m], q.estimate_index) / \
        sweep.noise_gain_per_mode(q.F, q.G[:, :, m], q.estimate_index)
    assert np.all(np.abs(ratio - 1) <= 0.1), ratio


def test_structured_ellipsoid_bound_matches_cvxpy_and_holds(monkeypatch):
    """From ``quantize.STRUCTURED_ELLIPSOID_MIN_STATES`` states on, the
    invariant-ellipsoid state bound is solved by the structured primal-dual
    solver (``quantize.structured_ellipsoid``; cvxpy + CLARABEL needed more
    than 3 GB at 40 states). On a 10-state, 3-mode switched system it is
    verified (the same eigvalsh check), within 5 % of the cvxpy path's bound
    (five decay rates; the structured path tries two or three), and no
    random switching trajectory exceeds it."""
    from pydesign.core import quantize

    rng = np.random.default_rng(5)
    n = 10
    F, G = [], []
    for _ in range(3):
        B = rng.standard_normal((n, n))
        F.append(np.eye(n) - 0.02 * (B @ B.T / n + 0.2 * np.eye(n)))
        G.append(np.column_stack([0.01 * rng.random(n), 0.02 * rng.random(n),
                                  0.01 * rng.random(n)]))
    F, G = np.array(F), np.array(G)
    rho = max(float(np.linalg.norm(f, 2)) for f in F)
    lo, hi = np.array([0.0, -20.0, 0.0]), np.array([750.0, 300.0, 45.0])
    assert n >= quantize.STRUCTURED_ELLIPSOID_MIN_STATES
    Xs = quantize.ellipsoid_bound(F, G, lo, hi, -20.0, 300.0, rho)
    monkeypatch.setattr(quantize, "STRUCTURED_ELLIPSOID_MIN_STATES", 10 ** 6)
    Xc = quantize.ellipsoid_bound(F, G, lo, hi, -20.0, 300.0, rho)
    assert Xs is not None and Xc is not None
    assert np.all(Xs <= 1.05 * Xc), Xs / Xc
    worst = np.zeros(n)
    for _ in range(10):
        x = np.full(n, rng.uniform(-20, 300))
        for _ in range(400):
            k = rng.integers(3)
            x = F[k] @ x + G[k] @ np.where(rng.random(3) < 0.5, lo, hi)
            worst = np.maximum(worst, np.abs(x))
    assert np.all(worst <= Xs)


def test_memoised_rebuild_equals_a_fresh_build():
    """core/memo.py: a rebuild served from the per-process memo (state
    bounds, format pick, error-system bounds) gives what a build with the
    memo cleared gives, and changing a returned array does not leak into a
    later build."""
    from pydesign.core import memo

    first = pipeline.build(TOY, coef_bits=16)
    first.quantized.state_bound[:] = -1.0                  # a caller scribbling on its result
    hit = pipeline.build(TOY, coef_bits=16)
    memo.clear()
    fresh = pipeline.build(TOY, coef_bits=16)
    for f in ("coef", "shift", "f_x", "f_u", "state_bound", "F_hat", "G_hat"):
        a, b = getattr(hit.quantized, f), getattr(fresh.quantized, f)
        assert a.dtype == b.dtype and a.strides == b.strides and np.array_equal(a, b), f
    assert np.all(hit.quantized.state_bound > 0)
    for f in ("estimate_error_bound", "mode_error", "adversarial_error", "estimate_error_method"):
        assert getattr(hit.certificate, f) == getattr(fresh.certificate, f), f
    # exact keys: -0.0 and 0.0 (equal as floats) are different inputs
    assert memo.key(np.array([0.0])) != memo.key(np.array([-0.0])) and memo.key(0.0) != memo.key(-0.0)


def test_dc_rounding_matches_float_dc_gain_at_no_step_cost(tmp_path):
    """Issue 12, item 1 (``fixed_point.rounding = "dc"``): on the shipped
    example at 16-bit coefficients (delta), the integers chosen by the
    lattice search give the float design's DC gain from (u, y, ambient) to
    the estimate within 1 LSB of the estimate in every mode (round to
    nearest: 600-1200 LSB), with the same shifts, zero pattern and step
    plan (so the same generated step: no instruction more), an exact
    certificate, a bound within 4x of the adversarial search, the float
    design's noise gain, and C bit-exact with the integer reference. The
    exact-plant figure is recorded at its measured level (0.023 degC; issue
    12's goal 0.02 is not met: the DC constraint costs dynamic accuracy)."""
    import pydesign
    from pydesign.codegen import emit
    from pydesign.core import quantize
    from pydesign.studies import sweep

    from pydesign.core import spec as _spec

    r = pipeline.build(FUSER, coef_bits=16, realization="delta", rounding="dc")
    fp = _spec.load(FUSER)[0].fixed_point.model_copy(update=dict(coef_bits=16, realization="delta"))
    q0 = quantize.quantize(r.sampled, r.design, fp)         # the same formats, rounded to nearest
    q, c = r.quantized, r.certificate
    lo, hi = quantize.input_box(r.model)
    assert q.rounding == "dc" and q0.rounding == "nearest"
    assert np.all(quantize.dc_error_lsb(q0, lo, hi) > 100)
    dc = quantize.dc_error_lsb(q, lo, hi)
    assert np.all(dc <= 1.0), dc
    # the cost: same shifts, same multiplied coefficients, same row forms
    assert np.array_equal(q.shift, q0.shift) and np.array_equal(q.coef != 0, q0.coef != 0)
    assert not np.array_equal(q.coef, q0.coef)
    def shape(plan):      # the code's structure (the offsets W / init are literals either way)
        keys = ("index", "terms", "shift", "fast", "split", "form", "xa32")
        return plan["n_coef"], plan["used"].tolist(), [tuple(rw[k] for k in keys) for rw in plan["rows"]]

    assert shape(emit.step_plan(q)) == shape(emit.step_plan(q0))
    assert c.certified and c.adversarial_error <= c.estimate_error_bound <= 4 * c.adversarial_error, c
    m = q.n_heaters
    ratio = sweep.noise_gain_per_mode(q.F_hat, q.G_hat[:, :, m], q.estimate_index) / \
        sweep.noise_gain_per_mode(q.F, q.G[:, :, m], q.estimate_index)
    assert np.all(ratio <= 1.1), ratio
    worst = sweep.exact_plant_error(r)
    assert worst <= min(c.estimate_error_bound, 0.03), worst
    out = pydesign.write(r, tmp_path / "dc")
    assert pydesign.check(out, n_random=500).verdict.startswith("PASS")
    assert "DC-preserving coefficients" in (out / "fuser_obs.h").read_text()
    assert json.loads((out / "design.json").read_text())["quantized"]["rounding"] == "dc"


def test_lattice_reduction_is_unimodular_and_nearest_plane_is_close():
    """``quantize._lll`` returns ``B_red = U B`` with ``U`` unimodular (the
    same lattice) and a reduced first vector; ``_babai`` finds the exact
    lattice point of a target that is one, and a point within the
    nearest-plane radius of a perturbed target."""
    from pydesign.core import quantize

    rng = np.random.default_rng(3)
    B = np.hstack([np.eye(8), 1e3 * rng.standard_normal((8, 2))])
    Bred, U = quantize._lll(B)
    assert np.allclose(U @ B, Bred) and abs(round(np.linalg.det(U.astype(float)))) == 1
    assert np.linalg.norm(Bred[0]) < np.linalg.norm(B, axis=1).min()
    x = rng.integers(-5, 6, 8)
    assert np.array_equal(quantize._babai(Bred, U, x @ B), x)
    t = x @ B + 0.2 * rng.standard_normal(10)
    got = quantize._babai(Bred, U, t)
    R = np.abs(np.diag(np.linalg.qr(Bred.T)[1]))
    assert np.linalg.norm(got @ B - t) <= 0.5 * np.sqrt(np.sum(R ** 2)) + 1e-9
