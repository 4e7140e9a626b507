"""Synthetic and real pipeline results shared by the emit, check and target
tests (a helper module, not a test module: pytest collects ``test_*.py``
only, and no test module imports another one -- see ``conftest.py``).

The designs are synthetic (``synthetic_result``): a 3-state fuser with 2
modes quantized here, or random integer tables; ``real_result`` runs the
pipeline on ``examples/fuser.toml``.
"""
from __future__ import annotations

import hashlib
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy.linalg import solve_discrete_lyapunov
from scipy.signal import place_poles

from pydesign.core.certify import Certificate, ModeCertificate
from pydesign.core.design import Design, LmiCheck
from pydesign.core.discretize import discretize
from pydesign.core.fixedpoint import INT64_MAX, int_range, to_fixed
from pydesign.core.model import SignalRange, SwitchedModel
from pydesign.core.pipeline import PipelineResult
from pydesign.core.quantize import Quantized
from pydesign.core.regions import Region

REPO = Path(__file__).resolve().parent.parent
FUSER_TOML = REPO / "examples" / "fuser.toml"


def _fuser_model(ambient_runtime: bool) -> SwitchedModel:
    """Roller / pressure roller / sensor lag; modes standby and printing
    (rotation couples the rollers, paper takes heat from the roller)."""
    C1, C2, g1a, g2a, tau = 250.0, 400.0, 0.8, 0.5, 3.0
    A, B = [], []
    for g12, gp in ((0.3, 0.0), (6.0, 4.0)):
        A.append([[-(g1a + g12 + gp) / C1, g12 / C1, 0.0],
                  [g12 / C2, -(g12 + g2a) / C2, 0.0],
                  [1 / tau, 0.0, -1 / tau]])
        B.append([[1 / C1], [0.0], [0.0]])
    return SwitchedModel(
        mode_names=("standby", "printing"), state_names=("roller", "pressure", "sensor"),
        A=np.array(A), B=np.array(B), C=np.array([[0.0, 0.0, 1.0]]), Ts=0.1,
        inputs=(SignalRange("lamp", "W", 0.0, 1200.0),), sensor=SignalRange("thermistor", "degC", 0.0, 250.0),
        ambient=SignalRange("ambient", "degC", 5.0, 45.0), ambient_runtime=ambient_runtime,
        ambient_value=23.0, estimate_index=0)


def _quantize_rows(Mfull, f_x, fv, width, vmax):
    """Per-row scaling as in quantize.py: largest shift whose coefficients
    fit ``width`` bits and keep the int64 accumulator provably safe."""
    n = Mfull.shape[0]
    coef = np.zeros(Mfull.shape, dtype=np.int64)
    shift = np.zeros(n, dtype=np.int64)
    lo, hi = int_range(width)
    for i in range(n):
        for s in range(62, 0, -1):
            c = np.array([int(np.floor(Mfull[i, j] * 2.0 ** (f_x[i] + s - fv[j]) + 0.5))
                          for j in range(len(fv))])
            bound = sum(abs(int(a)) * v for a, v in zip(c, vmax)) + (1 << (s - 1))
            if c.min() >= lo and c.max() <= hi and bound <= INT64_MAX:
                coef[i], shift[i] = c, s
                break
    return coef, shift


def synthetic_result(coef_width: int = 32, kind: str = "physical", ambient_runtime: bool = False,
                     certified: bool = True, state_width: int = 32, prefix: str = "fuser",
                     mode_names=None, spec_name: str = "synthetic.toml", seed: int = 1) -> PipelineResult:
    """A complete PipelineResult. kind="physical": pole-placed observer of
    the fuser model, quantized per row; kind="random": random int tables
    (shifts 20..40, extreme coefficients included) -- heavy saturation."""
    mdl = _fuser_model(ambient_runtime)
    if mode_names is not None:
        mdl = replace(mdl, mode_names=tuple(mode_names))
    smp = discretize(mdl)
    M, n, m = mdl.n_modes, mdl.n_states, mdl.n_inputs
    L = np.array([place_poles(smp.Phi[k].T, mdl.C.T, [0.90, 0.92, 0.94]).gain_matrix.T for k in range(M)])
    F = smp.Phi - L @ mdl.C
    ones = np.ones((n, 1))
    g = np.array([(np.eye(n) - smp.Phi[k]) @ ones + L[k] @ (mdl.C @ ones - 1) for k in range(M)])
    G = np.concatenate([smp.Gamma, L, g], axis=2)
    P = solve_discrete_lyapunov(F[0].T, np.eye(n))
    Pi = np.linalg.inv(np.linalg.cholesky(P))
    rho = max(np.sqrt(np.linalg.eigvalsh(Pi @ F[k].T @ P @ F[k] @ Pi.T).max()) for k in range(M))
    f_x, f_u, f_T = np.array([20, 20, 20]), np.array([16]), 16
    fv = np.concatenate([f_x, f_u, [f_T, f_T]])
    amb_q = to_fixed(mdl.ambient_value, f_T)
    vmax = [1 << (state_width - 1)] * n + [1 << 31] * (m + 1) + [1 << 31 if ambient_runtime else abs(amb_q)]
    if kind == "physical":
        tabs = [_quantize_rows(np.hstack([F[k], G[k]]), f_x, fv, coef_width, vmax) for k in range(M)]
        coef = np.array([t[0] for t in tabs])
        shift = np.array([t[1] for t in tabs])
    else:
        r = np.random.default_rng(seed)
        lo, hi = int_range(coef_width)
        shift = r.integers(20, 41, size=(M, n))
        # budget per entry keeps sum|c| * 2^31 + 2^39 < 2^63
        cap = min(hi, ((1 << 32) - 1024) // (n + m + 2))
        coef = r.integers(-cap, cap + 1, size=(M, n, n + m + 2))
        coef[0, 0, :] = 0
        coef[0, 0, 0] = lo            # the -2^(w-1) literal pitfall
        coef[0, 0, 1] = min(hi, (1 << 30))
    exact = np.ldexp(coef.astype(float), fv[None, None, :] - f_x[None, :, None] - shift[:, :, None])
    acc = np.array([[sum(abs(int(c)) * v for c, v in zip(coef[k, i], vmax)) + (1 << (int(shift[k, i]) - 1))
                     for i in range(n)] for k in range(M)], dtype=object)
    q = Quantized(state_width=state_width, coef_width=coef_width, scaling="row", f_x=f_x, f_u=f_u, f_T=f_T,
                  fv=fv, coef=coef, shift=shift, F_hat=exact[:, :, :n], G_hat=exact[:, :, n:], F=F, G=G,
                  state_bound=np.array([400.0, 300.0, 400.0]), acc_bound=acc,
                  ambient_runtime=ambient_runtime, ambient_const=0 if ambient_runtime else amb_q,
                  estimate_index=0)
    reg = Region("ellipse(c=0.5, ra=0.4, rb=0.5)", np.array([[-1.0]]), np.array([[0.5]]))
    zreg = Region("disk(q=0, r=0.95)", np.array([[-0.95]]), np.array([[1.0]]), plane="z")
    d = Design(method="discrete", region=reg, z_region=zreg, P=P, L=L, F=F, rho=float(rho),
               eig=np.array([np.linalg.eigvals(F[k]) for k in range(M)]),
               checks=(LmiCheck("lyapunov[mode=standby]", -1e-3, 1e-6, True),),
               warnings=("synthetic fixture, not a real design",), solver={"name": "none"})
    rho_hat = float(rho) * 1.001 if certified else float("inf")
    cert = Certificate(
        certified=certified, rho_hat=rho_hat, rho2_exact=Fraction(rho_hat) ** 2 if certified else None,
        P_hat=P, modes=tuple(ModeCertificate(nm, certified, 0.01, rho_hat) for nm in mdl.mode_names),
        error_bound=np.full(n, 0.01), estimate_error_bound=0.02, fits_format=True,
        reasons=() if certified else ("mode printing: rho_hat^2 P - F'PF not positive definite",))
    h = hashlib.sha256(f"{coef_width}{kind}{ambient_runtime}{state_width}{seed}".encode()).hexdigest()
    return PipelineResult(spec_hash=h, spec_name=spec_name, prefix=prefix, model=mdl, sampled=smp,
                          design=d, quantized=q, certificate=cert)


def reduced(res: PipelineResult, n_modes: int = 1, heaters: bool = True) -> PipelineResult:
    """Edge cases cut from a synthetic result: fewer modes, no heater input
    (with a constant ambient the C API then takes no u at all)."""
    k = slice(0, n_modes)
    q, mdl, smp, n, m = res.quantized, res.model, res.sampled, res.model.n_states, res.model.n_inputs
    keep = list(range(m)) if heaters else []
    cols = list(range(n)) + [n + i for i in keep] + [n + m, n + m + 1]
    g = [c - n for c in cols[n:]]
    mdl = replace(mdl, mode_names=mdl.mode_names[k], A=mdl.A[k], B=mdl.B[k][:, :, keep],
                  inputs=tuple(mdl.inputs[i] for i in keep))
    q = replace(q, coef=q.coef[k][:, :, cols], shift=q.shift[k], acc_bound=q.acc_bound[k], fv=q.fv[cols],
                f_u=q.f_u[keep], F=q.F[k], G=q.G[k][:, :, g], F_hat=q.F_hat[k], G_hat=q.G_hat[k][:, :, g])
    smp = replace(smp, model=mdl, Phi=smp.Phi[k], Gamma=smp.Gamma[k][:, :, keep], Psi=smp.Psi[k])
    d = replace(res.design, L=res.design.L[k], F=res.design.F[k], eig=res.design.eig[k])
    return replace(res, model=mdl, sampled=smp, design=d, quantized=q,
                   certificate=replace(res.certificate, modes=res.certificate.modes[k]))


_REAL = {}
#: ``share(name, compute)``: set by ``conftest.py`` for a pytest run (compute
#: once across the xdist workers); None elsewhere (bench scripts).
SHARE = None


def shared_build(config, **fixed_point):
    """``pipeline.build(config, **fixed_point)``; in a pytest run once per
    run for all workers (keyed by the file's name, bytes and the options):
    the same deterministic result, built once instead of once per worker."""
    from pydesign.core import pipeline

    if SHARE is None:
        return pipeline.build(config, **fixed_point)
    config = Path(config)
    key = hashlib.sha256(config.name.encode() + b"\0" + config.read_bytes() + b"\0"
                         + repr(sorted(fixed_point.items())).encode()).hexdigest()[:20]
    return SHARE(f"build_{config.stem}_{key}", lambda _: pipeline.build(config, **fixed_point))


def real_result(**fixed_point):
    """The pipeline on examples/fuser.toml (cached per option set)."""
    key = tuple(sorted(fixed_point.items()))
    if key not in _REAL:
        _REAL[key] = shared_build(FUSER_TOML, **fixed_point)
    return _REAL[key]


VARIANTS = {
    "phys16": dict(coef_width=16),
    "phys32": dict(coef_width=32, ambient_runtime=True),
    "rand16": dict(coef_width=16, kind="random", state_width=24),
    "rand32": dict(coef_width=32, kind="random", ambient_runtime=True),
}
EDGE = {"onemode": dict(n_modes=1), "noinput": dict(n_modes=2, heaters=False)}
