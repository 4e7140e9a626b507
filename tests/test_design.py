"""Tests of pydesign.core.regions and pydesign.core.design with the real solver (no mocks).

Models are built here directly as SwitchedModel objects:
- the paper's toy problem (C = 2.5 J/K, R = 1.1 W/K, sensor lag T = 5 s),
- a seeded random 4-state (3 nodes + sensor), 3-mode thermal RC chain,
- a 5-state, 5-mode fuser-like network (performance),
- small hand-made models that are infeasible or unobservable on purpose.
"""
from __future__ import annotations


import numpy as np
import pytest

from pydesign.core.design import (ContinuousDesign, Design, design, verify_continuous,
                             verify_discrete)
from pydesign.core.discretize import discretize
from pydesign.errors import DesignError
from pydesign.core.model import SignalRange, SwitchedModel
from pydesign.core.regions import (Region, disk, ellipse, halfplane, intersection, region_from_dict,
                              region_warnings, z_image)

MARGIN = 1e-6


# ------------------------------------------------------------------ models
def make_model(A, B, C, Ts, names=None) -> SwitchedModel:
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if A.ndim == 2:
        A, B = A[None], B[None]
    M, n, _ = A.shape
    m = B.shape[2]
    names = tuple(names or (f"mode{k}" for k in range(M)))
    return SwitchedModel(
        mode_names=names, state_names=tuple(f"x{i}" for i in range(n)), A=A, B=B,
        C=np.asarray(C, float), Ts=Ts,
        inputs=tuple(SignalRange(f"u{i}", "W", 0.0, 1000.0) for i in range(m)),
        sensor=SignalRange("T", "degC", 0.0, 250.0), ambient=SignalRange("amb", "degC", 0.0, 45.0),
        ambient_runtime=False, ambient_value=25.0)


def toy_model(Ts=0.05) -> SwitchedModel:
    """Paper's example: roller (C, R) with a first-order sensor (T)."""
    Cc, R, T = 2.5, 1.1, 5.0
    return make_model([[-R / Cc, 0.0], [1 / T, -1 / T]], [[1 / Cc], [0.0]], [[0.0, 1.0]], Ts,
                      ("single",))


def rc_chain(seed=1, N=3, M=3, T=2.0, Ts=0.1, spread=0.3) -> SwitchedModel:
    """Random thermal RC chain: N nodes (capacities 1..5 J/K, links 0.5..2
    W/K, losses 0.05..0.3 W/K, +-spread per mode), sensor lag T on node 0."""
    rng = np.random.default_rng(seed)
    cap = rng.uniform(1, 5, N)
    G0, Ga0 = rng.uniform(0.5, 2.0, N - 1), rng.uniform(0.05, 0.3, N)
    As, Bs = [], []
    for _ in range(M):
        G = G0 * rng.uniform(1 - spread, 1 + spread, N - 1)
        Ga = Ga0 * rng.uniform(1 - spread, 1 + spread, N)
        K = np.diag(-Ga)
        for i in range(N - 1):
            K[i, i] -= G[i]
            K[i + 1, i + 1] -= G[i]
            K[i, i + 1] += G[i]
            K[i + 1, i] += G[i]
        A = np.zeros((N + 1, N + 1))
        A[:N, :N] = K / cap[:, None]
        A[N, 0], A[N, N] = 1 / T, -1 / T
        B = np.zeros((N + 1, 1))
        B[0, 0] = 1 / cap[0]
        As.append(A)
        Bs.append(B)
    C = np.zeros((1, N + 1))
    C[0, N] = 1.0
    return make_model(As, Bs, C, Ts, tuple(f"m{k}" for k in range(M)))


def fuser_model(Ts=0.1) -> SwitchedModel:
    """5 states (heat roller, pressure roller, lamp, frame, sensor), 5 modes."""
    cap = np.array([150.0, 250.0, 20.0, 1500.0])
    modes = {"off": (0.2, 0.3, 0, 0), "standby": (0.2, 0.35, 0, 0), "warmup": (4, 0.9, 0, 0),
             "rotation": (4, 0.9, 0, 0), "printing": (4, 0.9, 8, 3)}
    As, Bs = [], []
    for gnip, gair, gp1, gp2 in modes.values():
        G = np.zeros((4, 4))
        for i, j, g in ((0, 2, 3.0), (0, 1, gnip), (0, 3, 0.5), (1, 3, 0.5)):
            G[i, j] += g
            G[j, i] += g
        amb = np.array([gair + gp1, 0.2 + gp2, 0.05, 2.0])
        A = np.zeros((5, 5))
        for i in range(4):
            A[i, :4] = G[i] / cap[i]
            A[i, i] = -(G[i].sum() + amb[i]) / cap[i]
        A[4, 0], A[4, 4] = 1 / 5.0, -1 / 5.0
        B = np.zeros((5, 1))
        B[2, 0] = 1 / cap[2]
        As.append(A)
        Bs.append(B)
    C = np.zeros((1, 5))
    C[0, 4] = 1.0
    return make_model(As, Bs, C, Ts, tuple(modes))


TOY_REGION = ellipse(3.0, 2.0, 5.0)
RC_REGION = ellipse(1.0, 0.8, 1.0)


@pytest.fixture(scope="module")
def toy():
    return discretize(toy_model())


@pytest.fixture(scope="module")
def toy_design(toy):
    return design(toy, TOY_REGION)


@pytest.fixture(scope="module")
def rc():
    return discretize(rc_chain())


@pytest.fixture(scope="module")
def rc_design(rc):
    return design(rc, RC_REGION)


# ----------------------------------------------------------------- regions
def _cloud(rng, n=4000, lo=-8.0, hi=3.0, im=7.0):
    return rng.uniform(lo, hi, n) + 1j * rng.uniform(-im, im, n)


def test_region_formulas_match_geometry():
    rng = np.random.default_rng(0)
    z = _cloud(rng)
    x, y = z.real, z.imag
    e = ((x + 3) / 2) ** 2 + (y / 5) ** 2 < 1
    assert np.array_equal(ellipse(3, 2, 5).contains(z), e)
    # disk: shifted form (in the open LHP) and plain form
    d1 = disk(-3.0, 2.0)
    assert d1.L[1, 1] == -1.0 and d1.M[0, 0] == 1.0  # shifted form was chosen
    assert np.array_equal(d1.contains(z), np.abs(z + 3) < 2)
    assert np.array_equal(disk(0.5, 2.0).contains(z), np.abs(z - 0.5) < 2)
    assert np.array_equal(halfplane(1.5).contains(z), x < -1.5)
    both = intersection(ellipse(3, 2, 5), halfplane(1.5), disk(-3.0, 2.0))
    assert both.L.shape == (5, 5) and len(both.primitives()) == 3
    assert np.array_equal(both.contains(z), e & (x < -1.5) & (np.abs(z + 3) < 2))
    # the fast closed-form value equals the eigvalsh definition
    assert np.allclose(both.value(z), np.linalg.eigvalsh(both.f(z))[..., -1], atol=1e-12)
    # membership margin
    assert ellipse(3, 2, 5).contains(-3.0, margin=0.5)
    assert not ellipse(3, 2, 5).contains(-4.99, margin=0.5)


def test_region_geometry_helpers():
    E = ellipse(3, 2, 5)
    assert E.real_interval() == pytest.approx((-5.0, -1.0))
    assert E.decay_rate() == pytest.approx(1.0)
    assert E.is_bounded() and not halfplane(1.0).is_bounded()
    b = E.boundary_points(200)
    assert len(b) == 200
    assert np.allclose(((b.real + 3) / 2) ** 2 + (b.imag / 5) ** 2, 1.0, atol=1e-12)
    assert halfplane(0.7).real_interval() == (-np.inf, pytest.approx(-0.7))
    with pytest.raises(DesignError, match="empty"):
        intersection(halfplane(5.0), disk(-1.0, 0.5)).real_interval()


def test_region_from_dict():
    r = region_from_dict({"type": "ellipse", "c": 3, "ra": 2, "rb": 5})
    assert r.kind == "ellipse" and r.param("c") == 3.0
    r = region_from_dict({"type": "intersection", "parts": [
        {"type": "ellipse", "c": 3, "ra": 2, "rb": 5}, {"type": "halfplane", "alpha": 1.5},
        {"type": "disk", "center": -3, "radius": 2}]})
    assert len(r.primitives()) == 3
    assert region_warnings(region_from_dict({"type": "ellipse", "c": 1, "ra": 2, "rb": 1}))
    assert region_warnings(r) == ()
    bad = [({"type": "disk", "center": -1, "radius": 0}, "radius"),
           ({"type": "ellipse", "c": 1, "ra": -1, "rb": 1}, "ra"),
           ({"type": "ellipse", "c": 1, "ra": 1}, "missing"),
           ({"type": "ellipse", "c": 1, "ra": 1, "rb": 1, "rc": 2}, "unknown"),
           ({"type": "ellipse", "c": "x", "ra": 1, "rb": 1}, "number"),
           ({"type": "ellipse", "c": float("nan"), "ra": 1, "rb": 1}, "finite"),
           ({"type": "square"}, "type"),
           ({"type": "halfplane", "alpha": 0.0}, "alpha"),
           ({"type": "intersection", "parts": []}, "parts"),
           ({"type": "disk", "center": 1.0, "radius": 0.5}, "stable")]
    for d, word in bad:
        with pytest.raises(DesignError, match=word) as ei:
            region_from_dict(d)
        assert "\n" not in str(ei.value)


@pytest.mark.parametrize("region,Ts", [
    (ellipse(3, 2, 5), 0.05), (ellipse(3, 2, 5), 0.2), (ellipse(0.15, 0.148, 0.1), 0.1),
    (intersection(ellipse(1, 0.5, 1), halfplane(0.8)), 0.2), (disk(-2.0, 1.5), 0.1),
    (ellipse(1, 2, 1), 0.1),  # reaches Re s >= 0: clipped
    (ellipse(10, 9, 30), 0.1),  # |Im s| Ts up to 3 (near pi)
])
def test_z_image_is_inner_approximation(region, Ts):
    Z = z_image(region, Ts)
    assert Z.plane == "z"
    # every boundary point of the z-region, and random points inside it,
    # map back through log(z)/Ts into the s-region
    bz = Z.boundary_points(2000)
    assert np.all(region.contains(np.log(bz) / Ts))
    rng = np.random.default_rng(1)
    lo, hi = Z.real_interval()
    im = np.max(np.abs(bz.imag))
    z = rng.uniform(lo, hi, 20000) + 1j * rng.uniform(-im, im, 20000)
    z = z[Z.contains(z)]
    assert z.size > 1000
    assert np.all(region.contains(np.log(z) / Ts))
    assert hi < 1.0
    # the delta-plane form is the same set
    assert np.array_equal(Z.delta(Ts).contains((z - 1) / Ts), np.ones(z.size, bool))
    zc = _cloud(rng, lo=lo - 0.1, hi=1.0, im=2 * im)
    zc = zc[np.abs(Z.value(zc)) > 1e-9]  # not on the boundary (rounding)
    assert np.array_equal(Z.delta(Ts).contains((zc - 1) / Ts), Z.contains(zc))


def test_z_image_keeps_slow_end_and_covers_most_of_image():
    region, Ts = ellipse(0.15, 0.148, 0.1), 0.1
    Z = z_image(region, Ts)
    lo, hi = Z.real_interval()
    # slow end within 1 % of the region's decay rate 0.002 rad/s
    assert -np.log(hi) / Ts == pytest.approx(0.002, rel=0.011)
    rng = np.random.default_rng(2)
    s = rng.uniform(-0.3, 0.0, 20000) + 1j * rng.uniform(-0.1, 0.1, 20000)
    s = s[region.contains(s)]
    assert Z.contains(np.exp(s * Ts)).mean() > 0.95


def test_z_image_halfplane_is_disk():
    Z = z_image(halfplane(0.5), 0.1)
    assert Z.kind == "disk" and Z.param("center") == 0.0
    assert Z.param("radius") == pytest.approx(np.exp(-0.05))
    with pytest.raises(DesignError, match="z_image"):
        z_image(intersection(halfplane(1.0), Region("custom", np.array([[0.0]]),
                                                    np.array([[0.5]]))), 0.1)


# ------------------------------------------------------- discrete design
def _assert_discrete_ok(sd, d: Design, region: Region):
    mdl = sd.model
    Ts, C = mdl.Ts, mdl.C
    assert isinstance(d, Design) and d.passed and d.checks
    assert all(c.passed for c in d.checks)
    assert d.L.shape == (mdl.n_modes, mdl.n_states, 1)
    assert 0 < d.rho < 1
    n = mdl.n_states
    # P >= I
    assert np.linalg.eigvalsh(d.P)[0] >= 1.0
    for k in range(mdl.n_modes):
        F = sd.Phi[k] - d.L[k] @ C
        assert np.allclose(F, d.F[k])
        z = np.linalg.eigvals(F)
        assert np.all(d.z_region.contains(z))
        assert np.all(region.contains(np.log(z.astype(complex)) / Ts))  # mapped s-region
        # Lyapunov: F' P F <= rho^2 P  (eigvalsh, relative to |P|)
        S = F.T @ d.P @ F - d.rho ** 2 * d.P
        assert np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-9 * np.linalg.norm(d.P, 2)
        S1 = F.T @ d.P @ F - d.P
        assert np.linalg.eigvalsh(0.5 * (S1 + S1.T))[-1] < 0
    assert np.allclose(d.eig.shape, (mdl.n_modes, n))


def test_discrete_design_toy(toy, toy_design):
    d = toy_design
    _assert_discrete_ok(toy, d, TOY_REGION)
    assert d.method == "discrete" and d.region is TOY_REGION
    assert d.solver["name"] == "CLARABEL" and d.solver["status"].startswith("optimal")
    assert d.solver["solve_time_s"] > 0
    # rho is at most the z-region disk radius exp(-(c - ra) Ts)
    assert d.rho <= np.exp(-1.0 * toy.Ts) + 1e-9
    names = [c.name for c in d.checks]
    assert "P>=I" in names and "rho<1" in names
    assert any(n.startswith("region[") for n in names)
    assert any(n.startswith("lyapunov[") for n in names)
    assert d.warnings == ()


def test_discrete_design_rc_chain(rc, rc_design):
    _assert_discrete_ok(rc, rc_design, RC_REGION)
    assert rc_design.continuous is not None


def test_min_gain_not_larger_than_feasibility(rc, rc_design):
    dfeas = design(rc, RC_REGION, objective="feasibility")
    _assert_discrete_ok(rc, dfeas, RC_REGION)

    def mu(d):  # the gain bound that min_gain minimises: max_k L_k' P L_k
        return max(float((Lk.T @ d.P @ Lk)[0, 0]) for Lk in d.L / rc.Ts)

    # min_gain's optimum is backed off by 5 % (BACKOFF) before centring
    assert mu(rc_design) <= 1.06 * mu(dfeas)


def test_halfplane_and_intersection_regions(toy):
    d = design(toy, halfplane(1.0))
    _assert_discrete_ok(toy, d, halfplane(1.0))
    reg = intersection(ellipse(3, 2, 5), halfplane(1.5))
    d = design(toy, reg)
    _assert_discrete_ok(toy, d, reg)


# ----------------------------------------------------- continuous design
def test_continuous_design_inside_s_region(toy_design, rc_design):
    for d, reg in ((toy_design, TOY_REGION), (rc_design, RC_REGION)):
        cd = d.continuous
        assert isinstance(cd, ContinuousDesign)
        assert all(c.passed for c in cd.checks)
        assert np.linalg.eigvalsh(cd.P)[0] >= 1.0
        alpha = reg.param("c") - reg.param("ra")
        # ellipse LMI with common P => P Acl + Acl' P <= -2 (c - ra) P
        assert cd.decay >= alpha * (1 - 1e-6)
        mdl_A = np.asarray(cd.eig)
        assert np.all(reg.contains(mdl_A))


def test_continuous_comparison_is_lazy(toy):
    """With the discrete method the comparison design is solved on first
    access only (nothing in the flow reads it), then cached."""
    d = design(toy, TOY_REGION)
    assert "continuous" not in vars(d) and callable(d.comparison)
    assert d.solver["continuous_solve_time_s"] == 0.0
    cd = d.continuous
    assert isinstance(cd, ContinuousDesign) and d.continuous is cd
    assert verify_continuous(toy.model.A, toy.model.C, TOY_REGION, cd.P, cd.L, MARGIN).passed


def test_continuous_design_lyapunov_decay(rc, rc_design):
    cd = rc_design.continuous
    C = rc.model.C
    for k in range(rc.model.n_modes):
        Acl = rc.model.A[k] - cd.L[k] @ C
        assert np.all(RC_REGION.contains(np.linalg.eigvals(Acl)))
        S = cd.P @ Acl + Acl.T @ cd.P + 2 * cd.decay * cd.P
        assert np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-8 * np.linalg.norm(cd.P, 2)


def test_continuous_method(rc):
    d = design(rc, RC_REGION, method="continuous")
    assert d.method == "continuous" and d.passed
    C = rc.model.C
    for k in range(rc.model.n_modes):
        assert np.allclose(d.L[k], rc.Psi[k] @ d.continuous.L[k])   # L_d = Psi L_c
        F = rc.Phi[k] - d.L[k] @ C
        S = F.T @ d.P @ F - d.rho ** 2 * d.P
        assert np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-9 * np.linalg.norm(d.P, 2)
    assert 0 < d.rho < 1
    assert np.linalg.eigvalsh(d.P)[0] >= 1.0
    assert any(c.name == "rho<1" for c in d.checks)
    assert any(c.name.startswith("region[") for c in d.checks)  # continuous LMI checks kept


# --------------------------------------------------------------- failures
def test_common_p_infeasible_names_modes():
    """ker C = e1: (P A)_11 = P11 A11 + P12 A21 must be < -alpha P11 in both
    modes; A21 = +1 / -1 forces P12 < 0 and P12 > 0 (for alpha > 0.1)."""
    A = [[[-0.1, 0.0], [1.0, -1.0]], [[-0.1, 0.0], [-1.0, -1.0]]]
    B = [[[1.0], [0.0]]] * 2
    sd = discretize(make_model(A, B, [[0.0, 1.0]], 0.05, ("heat", "cool")))
    for method in ("discrete", "continuous"):
        with pytest.raises(DesignError) as ei:
            design(sd, ellipse(1.0, 0.5, 1.0), method=method)
        msg = str(ei.value)
        assert "LMI infeasible" in msg and "heat" in msg and "cool" in msg
        assert "common" in msg and "\n" not in msg


def test_unreachable_region_names_the_mode():
    """Mode 'weak' couples its slow node (-0.001 rad/s) to the sensor by 1e-5:
    observable by the PBH test, but moving it to Re s < -0.5 is out of reach."""
    A = [[[-1.0, 1.0, 0.0], [0.5, -0.501, 0.0], [0.2, 0.0, -0.2]],
         [[-1.0, 1e-5, 0.0], [1e-5, -0.001, 0.0], [0.2, 0.0, -0.2]]]
    B = [[[1.0], [0.0], [0.0]]] * 2
    sd = discretize(make_model(A, B, [[0.0, 0.0, 1.0]], 0.1, ("good", "weak")))
    with pytest.raises(DesignError) as ei:
        design(sd, ellipse(1.0, 0.5, 1.0))
    msg = str(ei.value)
    assert "cannot be reached for modes [weak]" in msg and "good" not in msg
    assert "slowest plant pole -0.001" in msg and "try a smaller c" in msg


def test_unobservable_mode_raises():
    A = [[[-1.0, 1.0, 0.0], [0.5, -0.501, 0.0], [0.2, 0.0, -0.2]],
         [[-1.0, 0.0, 0.0], [0.0, -0.001, 0.0], [0.2, 0.0, -0.2]]]
    B = [[[1.0], [0.0], [0.0]]] * 2
    sd = discretize(make_model(A, B, [[0.0, 0.0, 1.0]], 0.1, ("good", "broken")))
    with pytest.raises(DesignError, match="mode .broken. is unobservable.*outside region"):
        design(sd, ellipse(1.0, 0.5, 1.0))


def test_bad_arguments(toy):
    for kw, word in (({"method": "euler"}, "method"), ({"objective": "fast"}, "objective"),
                     ({"margin": 0.0}, "margin"), ({"solver": "NOPE"}, "solver")):
        with pytest.raises(DesignError, match=word):
            design(toy, TOY_REGION, **kw)
    with pytest.raises(DesignError, match="s-plane"):
        design(toy, z_image(TOY_REGION, toy.Ts))


# ------------------------------------------------------------- verifier
def test_verifier_rejects_corrupted_solutions(toy, toy_design, rc, rc_design):
    d = toy_design
    ok = verify_discrete(toy, d.z_region, d.P, d.L, MARGIN)
    assert ok.passed and ok.summary() == ""
    assert ok.rho == pytest.approx(d.rho)
    # gains scaled up: eigenvalues leave the z-region
    bad = verify_discrete(toy, d.z_region, d.P, 3.0 * d.L, MARGIN)
    assert not bad.passed
    assert any(c.name.startswith("eig[") for c in bad.failures)
    assert any(c.name.startswith("region[") for c in bad.failures)
    assert "max eig" in bad.summary()
    # tiny perturbation of one gain entry of one mode of the RC chain
    L = rc_design.L.copy()
    L[1, 0, 0] += 0.2
    bad = verify_discrete(rc, rc_design.z_region, rc_design.P, L, MARGIN)
    assert not bad.passed and any("mode=m1" in c.name for c in bad.failures)
    assert not any("mode=m0" in c.name for c in bad.failures)
    # zero gain: open loop is slower than the region
    bad = verify_discrete(rc, rc_design.z_region, rc_design.P, 0 * L, MARGIN)
    assert not bad.passed
    # P not >= I
    bad = verify_discrete(toy, d.z_region, 0.5 * d.P, d.L, MARGIN)
    assert [c.name for c in bad.failures][0] == "P>=I"
    # unstable gain: rho >= 1 and the Lyapunov check fails
    bad = verify_discrete(toy, d.z_region, d.P, -40.0 * d.L, MARGIN)
    names = [c.name for c in bad.failures]
    assert "rho<1" in names and any(n.startswith("lyapunov[") for n in names)
    # continuous verifier
    cd = d.continuous
    A, C = toy.model.A, toy.model.C
    assert verify_continuous(A, C, TOY_REGION, cd.P, cd.L, MARGIN).passed
    badc = verify_continuous(A, C, TOY_REGION, cd.P, cd.L * 0.2, MARGIN)
    assert not badc.passed and any(c.name.startswith("eig[") for c in badc.failures)


# ------------------------------------------------------ warnings, timing
def test_warnings(toy):
    d = design(toy, ellipse(1.0, 2.0, 1.0))  # reaches Re s >= 0: clipped, warned
    assert any("Re s >= 0" in w for w in d.warnings)
    assert d.passed and d.rho < 1
    d = design(toy, ellipse(0.5, 0.45, 0.5))  # slower than the plant's slowest pole
    assert any("slower than the slowest plant pole" in w for w in d.warnings)
    sd = discretize(toy_model(Ts=0.2))
    d = design(sd, ellipse(3.0, 2.0, 5.0))  # |s| Ts up to ~1.1
    assert any("|s| Ts" in w for w in d.warnings)


def test_far_region_warning():
    sd = discretize(make_model([[-0.01, 0.0], [0.01, -0.02]], [[1.0], [0.0]], [[0.0, 1.0]],
                               0.01, ("slow",)))
    d = design(sd, ellipse(5.0, 2.0, 2.0))  # 3 rad/s vs plant poles 0.01, 0.02 rad/s
    assert any("far faster than the plant" in w for w in d.warnings)
    assert d.passed


def test_fuser_5x5_design_is_repeatable():
    # speed is measured by bench/bench_core.py and bench/bench_scale.py, not by a timed test
    sd = discretize(fuser_model())
    reg = ellipse(0.15, 0.148, 0.1)
    d1, d2 = design(sd, reg), design(sd, reg)
    _assert_discrete_ok(sd, d2, reg)
    assert np.array_equal(d1.L, d2.L)


# ----------------------------------------------------------- h2 objective
from pydesign.core.design import BACKOFF_H2, error_covariance, kalman_predictor  # noqa: E402

RC_LOOSE = ellipse(1.0, 0.99, 3.0)   # reaches Re s = -0.01: barely constrains the gains


def _noise(n):
    return [0.01] * n, 0.1


def test_kalman_and_lyapunov_agree(rc):
    """The DARE predictor and the Lyapunov solve are independent routes to the
    same steady covariance for the Kalman gain."""
    W, V = np.diag(np.full(rc.model.n_states, 1e-4)), 0.01
    for k in range(rc.model.n_modes):
        L, X = kalman_predictor(rc.Phi[k], rc.model.C, W, V)
        X2 = error_covariance(rc.Phi[k] - L @ rc.model.C, L, W, V)
        assert np.allclose(X, X2, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("region,tol", [(RC_LOOSE, 1.05), (RC_REGION, 1.10)])
def test_h2_design_is_verified_and_near_kalman(rc, region, tol):
    pn, sn = _noise(rc.model.n_states)
    d = design(rc, region, objective="h2", process_noise=pn, sensor_noise=sn)
    _assert_discrete_ok(rc, d, region)
    a = d.accuracy
    assert d.solver["objective"] == "h2"
    # Kalman is the unconstrained optimum of each mode: never beaten
    assert np.all(a.cost >= a.kalman * (1 - 1e-7))
    assert np.all(a.cost <= tol * a.kalman)
    # the SDP bound is an upper bound of the independently computed cost
    assert np.all(a.bound >= a.cost * (1 - 1e-6))
    # and far better than the smallest-gain design for accuracy
    g = design(rc, region, objective="min_gain", process_noise=pn, sensor_noise=sn)
    assert g.accuracy.cost.sum() > a.cost.sum() * 1.1
    assert np.all(np.isnan(g.accuracy.bound))


def test_h2_max_aggregate(rc):
    pn, sn = _noise(rc.model.n_states)
    s = design(rc, RC_REGION, objective="h2", process_noise=pn, sensor_noise=sn)
    m = design(rc, RC_REGION, objective="h2", process_noise=pn, sensor_noise=sn,
               h2_aggregate="max")
    _assert_discrete_ok(rc, m, RC_REGION)
    assert m.accuracy.aggregate == "max"
    assert m.accuracy.bound.max() <= s.accuracy.bound.max() * (1 + BACKOFF_H2) + 1e-9
    assert np.all(m.accuracy.cost >= m.accuracy.kalman * (1 - 1e-7))


def test_h2_needs_noise_and_right_length(rc):
    n = rc.model.n_states
    with pytest.raises(DesignError, match="needs design.process_noise"):
        design(rc, RC_REGION, objective="h2")
    with pytest.raises(DesignError, match=f"has {n - 1} entries but the model has {n} states"):
        design(rc, RC_REGION, objective="h2", process_noise=[0.01] * (n - 1), sensor_noise=0.1)
    with pytest.raises(DesignError, match="sensor_noise must be > 0"):
        design(rc, RC_REGION, objective="h2", process_noise=[0.01] * n, sensor_noise=0.0)
    with pytest.raises(DesignError, match="needs method 'discrete'"):
        design(rc, RC_REGION, method="continuous", objective="h2", process_noise=[0.01] * n,
               sensor_noise=0.1)


def test_h2_spec_fields():
    from pydesign.core import model as _model, pipeline, spec as _spec

    import example_text as ex

    h2 = ex.set_key(ex.FUSER, "design", "objective", '"h2"')     # the shipped example is h2 (fit's pick)
    bad = ex.drop_key(ex.drop_key(h2, "design", "process_noise"), "design", "sensor_noise")
    with pytest.raises(DesignError, match="objective 'h2' needs process_noise and sensor_noise"):
        _spec.parse(bad)
    n = _model.build(ex.SPEC).n_states
    short = ex.insert_after(bad, "design", "objective", "process_noise = [0.02, 0.01]\nsensor_noise = 0.3")
    with pytest.raises(DesignError, match=f"has 2 entries but the model has {n} states"):
        pipeline.run(_spec.parse(short), "0" * 64)
    ok = _spec.parse(ex.insert_after(bad, "design", "objective",
                                     f"process_noise = {[0.01] * n}\nsensor_noise = 0.3"))
    assert ok.design.objective == "h2" and ok.design.sensor_noise == 0.3


# -------------------------------------------------------------- scale
from pydesign.core import design as _design_mod  # noqa: E402


def test_structured_solver_chain_n10_verified():
    """n = 10 goes through the structured barrier solver (not cvxpy); the
    result passes the same independent verification."""
    sd = discretize(rc_chain(seed=4, N=9, M=3))
    ev = np.concatenate([np.linalg.eigvals(a) for a in sd.model.A])
    lo, hi = 1.2 * np.max(-ev.real), 1.3 * np.min(-ev.real)
    reg = ellipse(0.5 * (lo + hi), 0.5 * (lo - hi), 0.5 * (lo - hi))
    assert sd.model.n_states >= _design_mod.STRUCTURED_MIN_STATES
    d = design(sd, reg, objective="feasibility")
    _assert_discrete_ok(sd, d, reg)
    assert "phase I" in d.solver["status"]


def _random_structured_problem(rng, n: int = 3, N: int = 7):
    """A random ``sdp.Problem`` with two N x N LMIs in two symmetric groups
    (P, R: n x n) and two vector groups (Y: n, m: 1), strictly feasible at 0."""
    from pydesign.core import sdp

    pr = sdp.Problem()
    pr.sym_group("P", n); pr.sym_group("R", n); pr.vec_group("Y", n); pr.vec_group("m", 1)

    def terms(k):
        out = []
        for _ in range(k):
            G, H = rng.standard_normal((N, n)), rng.standard_normal((N, n))
            out += [(G, H), (H, G)]
        return out
    U, V = rng.standard_normal((n, N, 2)), rng.standard_normal((n, N, 2))
    U2, V2 = rng.standard_normal((1, N, 3)), rng.standard_normal((1, N, 3))
    pr.add(sdp.Lmi(N, 50 * np.eye(N), sym={"P": terms(2), "R": terms(1)},
                   vec={"Y": (U, V), "m": (U2, V2)}))
    pr.add(sdp.Lmi(N, 50 * np.eye(N), sym={"R": terms(1), "P": terms(1)}, vec={"m": (U2, V2)}))
    return pr


def test_structured_hessian_matches_finite_differences():
    rng = np.random.default_rng(0)
    n, N = 3, 7
    pr = _random_structured_problem(rng, n, N)
    x, c, eps = 0.1 * rng.standard_normal(pr.nx), np.zeros(pr.nx), 1e-6
    _, g, H = pr._newton(x, c, 1.0)
    E = np.eye(pr.nx)
    gn = np.array([(pr._value(x + eps * e, c, 1.0) - pr._value(x - eps * e, c, 1.0)) / (2 * eps)
                   for e in E])
    Hn = np.array([(pr._newton(x + eps * e, c, 1.0)[1] - pr._newton(x - eps * e, c, 1.0)[1])
                   / (2 * eps) for e in E])
    assert np.max(np.abs(g - gn)) < 1e-6 * np.max(np.abs(g))
    assert np.max(np.abs(H - Hn)) < 1e-6 * np.max(np.abs(H))


def test_structured_schur_matrix_primal_dual():
    """The primal-dual (HKM) Schur matrix ``<A_i, T1 A_j T2>`` with two
    different matrices equals the one from materialised ``A_i``."""
    rng = np.random.default_rng(1)
    n, N = 3, 7
    pr = _random_structured_problem(rng, n, N)
    A = [[pr.evaluate(l, e) - l.C0 for e in np.eye(pr.nx)] for l in pr.lmis]

    def spd():
        X = rng.standard_normal((N, N))
        return X @ X.T + np.eye(N)
    T1, T2 = [spd(), spd()], [spd(), spd()]
    g, H = pr._hessian(T1, T2)
    Hd = np.array([[sum(np.trace(A[j][a] @ T1[j] @ A[j][b] @ T2[j]) for j in range(2))
                    for b in range(pr.nx)] for a in range(pr.nx)])
    gd = np.array([sum(np.trace(A[j][a] @ T1[j]) for j in range(2)) for a in range(pr.nx)])
    assert np.max(np.abs(H - Hd)) < 1e-12 * np.max(np.abs(Hd))
    assert np.max(np.abs(g - gd)) < 1e-12 * np.max(np.abs(gd))


def test_primal_dual_solver_small_sdp():
    """``solve_pd`` on a small SDP with a known optimum: minimise ``-t``
    subject to ``A - t I >= 0`` (optimum ``lambda_min(A)``)."""
    from pydesign.core import sdp

    rng = np.random.default_rng(2)
    X = rng.standard_normal((6, 6))
    Am = X @ X.T + 0.5 * np.eye(6)
    pr = sdp.Problem()
    pr.vec_group("t", 1)
    I = np.eye(6)[None] / np.sqrt(2.0)
    pr.add(sdp.Lmi(6, Am, vec={"t": (I, -I)}))
    pr.add(sdp.Lmi(1, np.array([[100.0]]), vec={"t": (np.ones((1, 1, 1)) / np.sqrt(2),
                                                     np.ones((1, 1, 1)) / np.sqrt(2))}))
    r = pr.solve_pd(np.array([-1.0]), np.array([0.0]), tau0=1.0,
                    gap_tol=lambda v: 1e-7 * max(1.0, abs(v)), res_tol=1e-7)
    assert r.status == "converged", r.status
    assert abs(r.x[0] - np.linalg.eigvalsh(Am)[0]) < 1e-6


def test_detectable_mode_is_kept_and_certified():
    """An unobservable but stable eigenvalue inside the region is kept as it
    is (warning); the design is still verified with one common P."""
    A = [[[-1.0, 1.0, 0.0], [0.5, -1.5, 0.0], [0.2, 0.0, -0.2]],
         [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.2, 0.0, -0.2]]]   # x1 unobservable in 'loose'
    B = [[[1.0], [0.0], [0.0]]] * 2
    sd = discretize(make_model(A, B, [[0.0, 0.0, 1.0]], 0.1, ("good", "loose")))
    reg = ellipse(1.0, 0.8, 1.0)
    d = design(sd, reg)
    _assert_discrete_ok(sd, d, reg)
    assert any("mode 'loose' is unobservable" in w and "kept as it is" in w for w in d.warnings)
    # ... and refused when it lies outside the region or is unstable
    with pytest.raises(DesignError, match="lies outside region"):
        design(sd, ellipse(3.0, 1.0, 1.0))
    A2 = [A[0], [[-1.0, 0.0, 0.0], [0.0, 0.01, 0.0], [0.2, 0.0, -0.2]]]
    sd2 = discretize(make_model(A2, B, [[0.0, 0.0, 1.0]], 0.1, ("good", "bad")))
    with pytest.raises(DesignError, match="not stable"):
        design(sd2, reg)


def test_spec_size_limits():
    from pydesign.core import spec as _spec

    def text(nodes, modes):
        names = [f"n{i}" for i in range(nodes)]
        cpl = ", ".join(f'{{ a = "n{i}", b = "n{i + 1}", g = 1.0 }}' for i in range(nodes - 1))
        md = "".join(f'\n[[modes]]\nname = "m{k}"\n' for k in range(modes))
        return (f'Ts = 0.1\n[thermal]\nnodes = {names!r}\nC = {[1.0] * nodes}\n'
                f'loss = {[0.1] * nodes}\ncouplings = [{cpl}]\n'
                f'heaters = [{{ name = "h", node = "n0", max = 10.0 }}]\n'
                f'[sensor]\nT = 2.0\n[region]\ntype = "ellipse"\nc = 1.0\nra = 0.5\nrb = 0.5\n'
                + md).replace("'", '"')
    assert len(_spec.parse(text(39, 16)).thermal.nodes) == 39      # 40 states, 16 modes
    with pytest.raises(DesignError, match="thermal.nodes"):
        _spec.parse(text(40, 2))
    with pytest.raises(DesignError, match="modes"):
        _spec.parse(text(3, 17))


def test_direct_clarabel_data_equals_cvxpy_canonicalization(rc):
    """The design SDP handed to CLARABEL on its own API is the very data
    cvxpy's canonicalization produces (same floats): same solver path and
    digits, so the shipped gains did not change with the faster path."""
    import cvxpy as cp
    import scipy.sparse as sps

    from pydesign.core import design as dm

    captured = {}
    orig = dm._Conic.solve

    def spy(self, obj, lin, solver, opts):
        captured.setdefault("p", (self, obj, lin))
        return orig(self, obj, lin, solver, opts)

    dm._Conic.solve = spy
    try:
        drifts = np.array([rc.model.A[k] @ rc.Psi[k] / rc.model.Ts
                           for k in range(rc.model.n_modes)])
        wreg = z_image(RC_REGION, rc.model.Ts).delta(rc.model.Ts)
        sol = dm.solve_region_lmi(drifts, rc.model.C, wreg, MARGIN, "min_gain")
    finally:
        dm._Conic.solve = orig
    assert sol.ok
    prob, obj, lin = captured["p"]
    A, b, sizes = prob._psd_data()
    v = cp.Variable(prob.nv)
    cons = []
    for idx, co, const, sign in prob.lmis:
        N = const.shape[0]
        e = cp.reshape(sps.csr_matrix(co) @ v[idx], (N, N), order="C") + const
        cons.append(e >> 0 if sign > 0 else e << 0)
    data, _, _ = cp.Problem(cp.Minimize(v[obj]), cons).get_problem_data("CLARABEL")
    assert list(data["dims"].psd) == sizes
    assert abs(data["A"] - A).max() == 0.0
    assert np.array_equal(data["b"], b)


def test_balanced_verification_is_an_exact_congruence():
    """Large models are checked after S (.) S with S powers of two: exact in
    floating point, and the P >= I / region checks keep their meaning (a P
    scaled just below the threshold fails, the design passes)."""
    from pydesign.core import design as dm

    rng = np.random.default_rng(0)
    n = 12
    Q = rng.normal(size=(n, n))
    P = 1e-3 * (Q @ Q.T * np.logspace(0, 8, n)[:, None] * np.logspace(0, 8, n)[None, :]
                + np.eye(n))
    sc = dm._pow2_scale(P)
    assert np.all(np.log2(sc) == np.round(np.log2(sc)))
    Pb = P * sc[:, None] * sc[None, :]
    assert np.array_equal(Pb / sc[:, None] / sc[None, :], P)
    Pn = dm._normalize_P(P)
    assert dm._p_check(Pn).passed
    assert not dm._p_check(Pn * 0.999).passed
    sd = discretize(rc_chain(seed=3, N=n - 1, M=2))
    ev = np.concatenate([np.linalg.eigvals(a) for a in sd.model.A])
    lo, hi = 1.2 * np.max(-ev.real), 1.3 * np.min(-ev.real)
    reg = ellipse(0.5 * (lo + hi), 0.5 * (lo - hi), 0.5 * (lo - hi))
    d = design(sd, reg, objective="feasibility")
    assert d.passed
    ver = verify_discrete(sd, d.z_region, d.P * 1e-3, d.L, MARGIN)   # P >= I violated
    assert not ver.passed and any(c.name == "P>=I" and not c.passed for c in ver.checks)


def _structured_case(seed: int, N: int, M: int):
    """Delta-plane data of a random chain with the plant-scaled ellipse."""
    from pydesign.core.regions import z_image

    sd = discretize(rc_chain(seed=seed, N=N, M=M))
    mdl = sd.model
    ev = np.concatenate([np.linalg.eigvals(a) for a in mdl.A])
    lo, hi = 1.2 * np.max(-ev.real), 1.3 * np.min(-ev.real)
    reg = ellipse(0.5 * (lo + hi), 0.5 * (lo - hi), 0.5 * (lo - hi))
    zr = z_image(reg, mdl.Ts)
    drifts = np.array([mdl.A[k] @ sd.Psi[k] / mdl.Ts for k in range(M)])
    return sd, zr, zr.delta(mdl.Ts), drifts


def test_structured_min_gain_matches_clarabel():
    """The structured primal-dual min_gain optimum agrees with cvxpy +
    CLARABEL on the same problem (``P >= I`` in the solver's scaled state
    coordinates: CLARABEL gets the scaled drifts); both verify."""
    dm = _design_mod
    sd, zr, wreg, drifts = _structured_case(3, 5, 2)
    C = sd.model.C
    Sd = dm._obs_scaling(drifts, C)

    def value(P, L):    # max_k L'PL with P >= I in the scaled coordinates
        Ps = P / Sd[:, None] / Sd[None, :]
        Ls = L * Sd[None, :, None]
        return max(float((l.T @ Ps @ l)[0, 0]) for l in Ls) / float(np.linalg.eigvalsh(Ps)[0])

    st = dm.solve_region_structured(drifts, C, wreg, 1e-6, "min_gain")
    assert st.ok and "min_gain (primal-dual)" in st.status, st.status
    ver = dm.verify_discrete(sd, zr, st.P, st.L * sd.model.Ts)
    assert ver.passed, ver.summary()
    ref = dm.solve_region_lmi(drifts * Sd[None, :, None] / Sd[None, None, :], C / Sd[None, :],
                              wreg, 1e-6, "min_gain")
    assert ref.ok
    v_st = value(st.P, st.L)
    v_ref = value(ref.P * Sd[:, None] * Sd[None, :], ref.L / Sd[None, :, None])
    # CLARABEL's answer is backed off by BACKOFF; the structured one stops
    # within BACKOFF/2 of its dual bound
    assert v_ref / (1 + dm.BACKOFF) * 0.99 <= v_st <= v_ref * 1.01, (v_st, v_ref)


def test_structured_h2_matches_clarabel():
    """The structured H2 design (mixed H2 / region LMIs) reaches the cvxpy +
    CLARABEL optimum of the same problem; the design through ``design()``
    from STRUCTURED_MIN_STATES states on uses it and verifies."""
    dm = _design_mod
    sd, zr, wreg, drifts = _structured_case(2, 5, 2)
    n, Ts = sd.model.n_states, sd.model.Ts
    h2 = {"Ts": Ts, "W": 0.01 * np.eye(n), "V": 1.0, "aggregate": "sum"}
    st = dm.solve_region_structured(drifts, sd.model.C, wreg, 1e-6, "h2", h2=h2)
    assert st.ok and "h2 (primal-dual)" in st.status, st.status
    assert dm.verify_discrete(sd, zr, st.P, st.L * Ts).passed
    ref = dm.solve_region_lmi(drifts, sd.model.C, wreg, 1e-6, "h2", h2=h2)
    b_st, b_ref = float(np.sum(st.bound)), float(np.sum(ref.bound))
    assert b_ref / (1 + BACKOFF_H2) * 0.995 <= b_st <= b_ref * 1.005, (b_st, b_ref)
    # the bound holds for the achieved cost (Lyapunov solve from L alone)
    acc = dm.accuracy(sd, st.L * Ts, h2["W"], 1.0, st.bound)
    assert np.all(acc.cost <= acc.bound * (1 + 1e-6))
    # aggregate "max" (epigraph variable t >= bound_k as 1 x 1 LMIs)
    hm = dict(h2, aggregate="max")
    st = dm.solve_region_structured(drifts, sd.model.C, wreg, 1e-6, "h2", h2=hm)
    ref = dm.solve_region_lmi(drifts, sd.model.C, wreg, 1e-6, "h2", h2=hm)
    assert st.ok and dm.verify_discrete(sd, zr, st.P, st.L * Ts).passed
    m_st, m_ref = float(np.max(st.bound)), float(np.max(ref.bound))
    assert m_ref / (1 + BACKOFF_H2) * 0.995 <= m_st <= m_ref * 1.005, (m_st, m_ref)
    # through design(): 10 states, structured, verified
    sd10 = discretize(rc_chain(seed=5, N=9, M=2))
    ev = np.concatenate([np.linalg.eigvals(a) for a in sd10.model.A])
    lo, hi = 1.2 * np.max(-ev.real), 1.3 * np.min(-ev.real)
    reg = ellipse(0.5 * (lo + hi), 0.5 * (lo - hi), 0.5 * (lo - hi))
    d = design(sd10, reg, objective="h2", process_noise=[0.01] * 10, sensor_noise=0.1)
    _assert_discrete_ok(sd10, d, reg)
    assert d.solver["name"] == "structured" and "h2 (primal-dual)" in d.solver["status"]
    assert np.all(d.accuracy.cost <= d.accuracy.bound * (1 + 1e-6))


def test_structured_h2_common_p(monkeypatch):
    """From ``H2_COMMON_P_STATES`` states on (here lowered to 6) "h2" is
    solved in the scaled coordinates with ``R_k = 0``: a valid but more
    conservative bound than the slack formulation's (never below it), the
    achieved cost below the bound, the gains verified."""
    dm = _design_mod
    sd, zr, wreg, drifts = _structured_case(2, 5, 2)
    n, Ts = sd.model.n_states, sd.model.Ts
    h2 = {"Ts": Ts, "W": 0.01 * np.eye(n), "V": 1.0, "aggregate": "sum"}
    slack = dm.solve_region_structured(drifts, sd.model.C, wreg, 1e-6, "h2", h2=h2)
    monkeypatch.setattr(dm, "H2_COMMON_P_STATES", n)
    st = dm.solve_region_structured(drifts, sd.model.C, wreg, 1e-6, "h2", h2=h2)
    assert st.ok and "h2 (primal-dual)" in st.status, st.status
    assert dm.verify_discrete(sd, zr, st.P, st.L * Ts).passed
    b_st, b_sl = float(np.sum(st.bound)), float(np.sum(slack.bound))
    assert b_st >= b_sl / (1 + BACKOFF_H2) * 0.995, (b_st, b_sl)
    acc = dm.accuracy(sd, st.L * Ts, h2["W"], 1.0, st.bound)
    assert np.all(acc.cost <= acc.bound * (1 + 1e-6))
    # and it optimises: the achieved cost well below the feasibility gains'
    fz = dm.solve_region_structured(drifts, sd.model.C, wreg, 1e-6, "feasibility")
    assert dm.accuracy(sd, fz.L * Ts, h2["W"], 1.0).cost.sum() > 1.1 * acc.cost.sum()


@pytest.fixture(scope="module")
def structured_min_gain():
    """One structured min_gain solve (6 states, 2 modes)."""
    sd, zr, wreg, drifts = _structured_case(3, 5, 2)
    st = _design_mod.solve_region_structured(drifts, sd.model.C, wreg, 1e-6, "min_gain")
    return sd, zr, st


def test_structured_retreats_verify_with_more_slack(structured_min_gain):
    """The points between a structured optimisation's end and its start
    (tried when the end point misses a margin) verify, say they are not
    optimal, and the farthest has more region slack than the end point."""
    dm = _design_mod
    sd, zr, st = structured_min_gain
    Ts = sd.model.Ts
    assert st.ok and len(st.retreats) == len(dm.RETREAT_STEPS)
    def worst(sol):
        ver = dm.verify_discrete(sd, zr, sol.P, sol.L * Ts)
        assert ver.passed, ver.summary()
        return max(c.max_eig + c.margin for c in ver.checks if c.name.startswith("region"))

    w_end = worst(st)
    w_far = [worst(a) for a in st.retreats][-1]
    assert w_far < w_end, (w_far, w_end)
    assert all(dm.NOT_OPTIMAL in a.status and "back to its start" in a.status
               for a in st.retreats)
