"""The paper on data (issue 5): the toy problem of section III-A and Table I.

``pydesign paper toy --out DIR``
    Fig. 5 (step responses, C = 2.5, R = 1.1, T = 1 and 5), Fig. 8 (the
    model-based observer vs the model-free lead compensator
    ``G2(s) = (T s + 1)/(T0 s + 1)``, ``T0 = 0.2``, white noise of variance
    0.5 and 2.5), Fig. 9 (gains of G1, G2, G1 G2) and a table of RMS errors.
    The model-based estimate is the fixed-point observer produced by the
    pipeline for ``examples/toy.toml`` (with T = 1 or 5), run through the
    bit-exact integer model of its generated C (``reference.run_fixed``).

``pydesign paper table1 --train LOGS --eval LOGS --out DIR``
    Makes, from the training logs only, a multi-mode observer and a
    single-model observer (all modes merged into one), both with
    ``pydesign fit`` (``studies/fit.py``), emits and compiles their
    fixed-point C and runs the *generated C* (one cffi call per log) on
    every evaluation log; the paper's Table I ratios and RMS/max errors of
    the raw sensor, the model-free compensator, both observers and
    fixed-vs-float, over all samples and after start-up, pooled and per
    mode, with the RMS ratios raw sensor / observer; figures like Figs.
    14-16, ``DIR/table1.csv``, ``DIR/table1_modes.csv``, ``DIR/table1.json``,
    ``DIR/report.html``.

How the Table I observers are obtained (every choice from the training logs):

1. Multi-mode: ``fit`` with its defaults on the template (``--config``,
   default fit's bundled 5-mode template): sensor lag and DC gain, node
   count, surface layer, per-mode overrides, region and objective chosen by
   validation on held-out blocks of the training logs.
2. Single model: the same ``fit`` with every mode merged into one
   (``fit.merged``: one mode with the base parameters, every log's mode ids
   set to 0), its own validated structure and observer settings.
3. Both design files (``[c] prefix`` multi_obs / single_obs) are written to
   ``DIR/models`` and run through the ordinary pipeline.
4. Model-free compensator: ``G2`` with the multi-mode fit's sensor ``T``
   (and ``1/g``), Tustin-discretized; ``T0`` picked from a grid by RMS on
   the training logs.

Definitions: ``e = estimate - theta_true_c`` at every sample of a log
(including the start-up transient); ``sigma`` its standard deviation,
``mean`` its mean; "total" = the same statistics over all evaluation
samples pooled (not an average of the per-set ratios); "after start-up"
drops the first 60 s of each log (``score.py``); per mode = pooled over
the evaluation logs by the logs' own mode ids. Estimates follow the
trajectory convention of ``reference.py``: the observer's value at ``t_k``
uses data up to ``t_{k-1}``; the model-free filter uses ``y`` up to ``t_k``.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter, lfilter_zi

from . import data as _data
from . import plant as _plant
from . import score as _score
from ..core import pipeline as _pipeline
from ..core import reference as _reference
from ..core import spec as _spec
from ..atomic import atomic_dir
from ..errors import DesignError

# --------------------------------------------------------------------------
# toy problem (section III-A)

#: examples/toy.toml with the sensor lag as a parameter (the test checks
#: that T = 5 gives the same model and region as the example file).
TOY_TOML = """# The paper's toy problem (section III-A), sensor lag T = {T!r} s.
name = "paper toy problem"
Ts = 0.02

[thermal]
nodes = ["body"]
C = [2.5]
loss = [1.1]
heaters = [{{ name = "heat", node = "body", gain = 1.0, min = 0.0, max = 250.0 }}]

[[modes]]
name = "on"

[sensor]
T = {T!r}
min = -50.0
max = 300.0

[ambient]
source = "constant"
value = 0.0
min = 0.0
max = 0.0

[region]
type = "ellipse"
c = 3.0
ra = 2.0
rb = 5.0

[c]
prefix = "toy_obs"
"""
TOY_U = 200.0          # heater step [W]: dtheta -> u / R = 182 K
TOY_T_END = 20.0       # [s]
TOY_T0 = 0.2           # model-free compensator G2 = (T s + 1) / (T0 s + 1)
#: (label, sensor lag T [s], noise variance sigma^2 [K^2]); a-c are Fig. 8
TOY_CASES = (("a", 1.0, 0.5), ("b", 5.0, 0.5), ("c", 1.0, 2.5), ("d", 5.0, 2.5))


def _rms(x) -> float:
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def modelfree(y, T: float, T0: float, Ts: float, g: float = 1.0, ambient=0.0) -> np.ndarray:
    """Model-free estimate: the lead compensator ``G2(s) = (T s + 1)/(T0 s + 1)``
    (paper Fig. 7) applied to the reading's deviation ``d = y - ambient``,
    divided by the sensor DC gain ``g``. Tustin (bilinear) discretization,
    ``s = (2/Ts)(z - 1)/(z + 1)``: it keeps G2's DC gain 1, its low-frequency
    lead ``T - T0`` and its high-frequency gain ``T/T0`` (the noise
    amplification of eq. 3) -- a step-invariant (ZOH) version would
    over-compensate by ``(T/T0 - 1) Ts/2`` because ``y`` is a sampled, not a
    held, signal. Starts in steady state at the first reading; ``est[k]``
    uses ``y`` up to ``k``."""
    if not (T > 0 and T0 > 0 and Ts > 0 and g > 0):
        raise DesignError(f"model-free compensator needs T, T0, Ts, g > 0 (got {T}, {T0}, {Ts}, {g})")
    amb = np.broadcast_to(np.asarray(ambient, float), np.shape(y))
    d = np.asarray(y, float) - amb
    if d.size == 0:
        return d
    K = 2.0 / Ts
    b = np.array([T * K + 1.0, 1.0 - T * K]) / (T0 * K + 1.0)
    a = np.array([1.0, (1.0 - T0 * K) / (T0 * K + 1.0)])
    x = lfilter(b, a, d, zi=lfilter_zi(b, a) * d[0])[0]
    return amb + x / g


def toy_pipeline(T: float):
    """Pipeline result (design, quantized, certificate) of the toy problem."""
    text = TOY_TOML.format(T=float(T))
    sp = _spec.parse(text, f"toy(T={T:g})")
    return _pipeline.run(sp, hashlib.sha256(text.encode()).hexdigest(), "toy.toml")


@dataclass(frozen=True)
class ToyCase:
    """One case of Fig. 8. Arrays (N,) at the sample times ``t``.

    theta : true deviation; y_clean / y : sensor without / with noise;
    mb, mf : model-based (fixed-point observer) / model-free estimates from
    the noisy y; mb_clean, mf_clean : the same from the noise-free y.
    metrics : rms_sensor, rms_model_based, rms_model_free (vs theta) and
    noise_model_based / noise_model_free = RMS of (noisy - noise-free
    estimate), the part of the error the noise causes [K]."""

    label: str
    T: float
    sigma2: float
    t: np.ndarray
    theta: np.ndarray
    y_clean: np.ndarray
    y: np.ndarray
    mb: np.ndarray
    mf: np.ndarray
    mb_clean: np.ndarray
    mf_clean: np.ndarray
    metrics: dict


@dataclass(frozen=True)
class ToyResult:
    cases: tuple
    observers: dict      # T -> PipelineResult
    seed: int

    def case(self, label: str) -> ToyCase:
        return next(c for c in self.cases if c.label == label)


def _toy_observer_run(res, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    q = res.quantized
    ui = _data.to_int(u.reshape(-1, 1), q.f_u)
    yi = _data.to_int(y, q.f_T)
    tr = _reference.run_fixed(q, int(yi[0]), np.zeros(len(y), np.int64), ui, yi)
    if np.any(tr.status != 0):
        raise DesignError("toy observer rejected a step")  # pragma: no cover - mode 0 always valid
    return np.ldexp(tr.est.astype(float), -q.f_T)


def run_toy(seed: int = 0, cases=TOY_CASES) -> ToyResult:
    """Simulate every case: the plant (exact ZOH of eqs. 1-2, heater step
    ``TOY_U`` at t = 0, from rest), white Gaussian noise of variance sigma^2
    added to each sensor sample, both estimators."""
    observers = {}
    out = []
    for i, (label, T, s2) in enumerate(cases):
        if T not in observers:
            observers[T] = toy_pipeline(T)
        res = observers[T]
        Ts = res.model.Ts
        N = int(round(TOY_T_END / Ts)) + 1
        u = np.full(N, TOY_U)
        X = _plant.run(res.sampled.Phi, res.sampled.Gamma, np.zeros(N, np.int64), np.zeros(2), u[:, None]).x
        theta, yc = X[:-1, 0], X[:-1, 1]
        rng = np.random.default_rng(seed + i)
        y = yc + rng.normal(0.0, math.sqrt(s2), N)
        mb, mbc = _toy_observer_run(res, u, y), _toy_observer_run(res, u, yc)
        mf, mfc = modelfree(y, T, TOY_T0, Ts), modelfree(yc, T, TOY_T0, Ts)
        met = {"rms_sensor": _rms(y - theta), "rms_model_based": _rms(mb - theta),
               "rms_model_free": _rms(mf - theta), "noise_model_based": _rms(mb - mbc),
               "noise_model_free": _rms(mf - mfc)}
        out.append(ToyCase(label=label, T=T, sigma2=s2, t=np.arange(N) * Ts, theta=theta,
                           y_clean=yc, y=y, mb=mb, mf=mf, mb_clean=mbc, mf_clean=mfc, metrics=met))
    return ToyResult(cases=tuple(out), observers=observers, seed=seed)


TOY_COLUMNS = ("case", "T", "sigma2", "rms_sensor", "rms_model_based", "rms_model_free",
               "noise_model_based", "noise_model_free")


def toy_rows(res: ToyResult) -> list:
    return [[c.label, c.T, c.sigma2] + [c.metrics[k] for k in TOY_COLUMNS[3:]] for c in res.cases]


def _noise_gain_mb(res, w: np.ndarray) -> np.ndarray:
    """|H(e^{jwTs})| from sensor noise to the observer estimate (float F, L)."""
    q = res.quantized
    F, L = q.F[0], q.G[0][:, q.n_heaters]
    e = np.zeros(q.n_states)
    e[q.estimate_index] = 1.0
    z = np.exp(1j * w * res.model.Ts)
    return np.array([abs(e @ np.linalg.solve(zk * np.eye(len(F)) - F, L)) for zk in z])


def _noise_gain_mf(T: float, T0: float, Ts: float, w: np.ndarray) -> np.ndarray:
    """|G2(z)| of the Tustin-discretized compensator at z = e^{jwTs}."""
    z = np.exp(1j * w * Ts)
    s = (2.0 / Ts) * (z - 1) / (z + 1)
    return np.abs((T * s + 1) / (T0 * s + 1))


def toy_report(res: ToyResult) -> str:
    """Self-contained HTML of the toy problem."""
    from . import report as _report
    import matplotlib.pyplot as plt

    rep = _report.Report("Paper section III-A: toy problem, model-based vs model-free")
    obs = res.observers
    r5 = obs.get(5.0) or next(iter(obs.values()))
    rep.text(f"Plant: C = 2.5 J/K, R = 1.1 W/K (eq. 1), sensor lag T ds/dt + y = dtheta (eq. 2) with "
             f"T = 1 s and 5 s; heater step u = {TOY_U:g} W at t = 0, from rest; Ts = "
             f"{r5.model.Ts:g} s. Model-based: the certified fixed-point observer the pipeline "
             f"generates for examples/toy.toml (region {r5.design.region.label()}, objective "
             f"{r5.design.solver.get('objective')}), run through the bit-exact integer model of its C. "
             f"Model-free: G2(s) = (Ts+1)/(T0 s+1), T0 = {TOY_T0:g} s, Tustin-discretized. Noise: white "
             f"Gaussian, variance sigma^2 per sample, added to the sensor; seed {res.seed}.")
    c_b = res.case("b") if any(c.label == "b" for c in res.cases) else res.cases[0]
    ratio = c_b.metrics["noise_model_free"] / c_b.metrics["noise_model_based"]
    rep.text(f"Result (paper: 'for larger time delay (T = 5), the estimate of the model-free approach "
             f"becomes noisy, while the behavior of the model-based approach remains almost the "
             f"same'): case ({c_b.label}) T = {c_b.T:g}, sigma^2 = {c_b.sigma2:g}: noise in the "
             f"model-free estimate {c_b.metrics['noise_model_free']:.3g} K RMS vs "
             f"{c_b.metrics['noise_model_based']:.3g} K model-based (x{ratio:.1f}).",
             cls="good" if ratio > 3 else "bad")
    rep.heading("RMS errors per case [K]")
    rep.table(["case", "T [s]", "sigma^2", "raw sensor", "model-based", "model-free",
               "noise part, model-based", "noise part, model-free"], toy_rows(res), fmt="{:.3f}")
    rep.text("'noise part' = RMS of (estimate from the noisy y - estimate from the noise-free y). "
             "Case (d) is not in the paper.")
    for T, o in sorted(obs.items()):
        rep.text(f"Observer T = {T:g} s: gains L = {np.round(o.design.L[0][:, 0], 5).tolist()} per "
                 f"step, closed-loop poles {np.round(np.log(o.design.eig[0].astype(complex)) / o.model.Ts, 3).tolist()} "
                 f"rad/s, rho = {o.design.rho:.5f}; certificate: "
                 f"{'CERTIFIED' if o.certificate.certified else 'NOT CERTIFIED'}.")

    # Fig. 5
    fig, ax = plt.subplots(figsize=(7, 3.6))
    c1 = next(c for c in res.cases if c.T == 1.0)
    c5 = next(c for c in res.cases if c.T == 5.0)
    ax.plot(c1.t, c1.theta, "b", label="dtheta")
    ax.plot(c1.t, c1.y_clean, "g", label="y (T=1)")
    ax.plot(c5.t, c5.y_clean, "g--", label="y (T=5)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("temperature [K]")
    ax.legend()
    ax.grid(alpha=0.3)
    rep.heading("Fig. 5: step response")
    rep.figure(fig, "Fig. 5: step response of eqs. 1-2 (C = 2.5, R = 1.1), T = 1 and 5 s")

    # Fig. 8
    fig8 = [c for c in res.cases if c.label in "abcd"]
    fig, axs = plt.subplots(len(fig8), 2, figsize=(11, 2.8 * len(fig8)), sharex=True, squeeze=False)
    for i, c in enumerate(fig8):
        for j, (est, name) in enumerate(((c.mb, "model-based"), (c.mf, "model-free"))):
            a = axs[i, j]
            a.plot(c.t, c.y, color="0.6", lw=0.6, label=f"y (sigma^2={c.sigma2:g})")
            a.plot(c.t, c.theta, "b", label="dtheta")
            a.plot(c.t, est, "r", lw=0.8, label=f"{name} estimate")
            a.set_ylim(-50, 200)
            a.set_title(f"({c.label}) T={c.T:g}, sigma^2={c.sigma2:g}: {name}, RMS "
                        f"{_rms(est - c.theta):.2f} K", fontsize=9)
            a.grid(alpha=0.3)
            if i == 0:
                a.legend(fontsize=7, loc="lower right")
    for a in axs[-1]:
        a.set_xlabel("time [s]")
    fig.tight_layout()
    rep.heading("Fig. 8: anti-noise performance")
    rep.figure(fig, "Fig. 8: model-based (left) and model-free (right) estimation; (a) T=1, "
                    "sigma^2=0.5; (b) T=5, sigma^2=0.5; (c) T=1, sigma^2=2.5; (d) T=5, sigma^2=2.5")

    # Fig. 9 (+ noise gains of both estimators)
    w = np.logspace(-2, 3, 400)
    fig, axs = plt.subplots(2, 2, figsize=(11, 7))
    for T, col in ((1.0, "k"), (5.0, "r")):
        s = 1j * w
        g1 = 1 / (T * s + 1)
        g2 = (T * s + 1) / (TOY_T0 * s + 1)
        for a, gv in zip(axs.flat[:3], (g1, g2, g1 * g2)):
            a.semilogx(w, 20 * np.log10(np.abs(gv)), col, label=f"T={T:g}")
        if T in obs:
            Ts = obs[T].model.Ts
            wd = w[w < math.pi / Ts]
            axs[1, 1].semilogx(wd, 20 * np.log10(_noise_gain_mf(T, TOY_T0, Ts, wd)), col + "--",
                               label=f"model-free, T={T:g}")
            axs[1, 1].semilogx(wd, 20 * np.log10(_noise_gain_mb(obs[T], wd)), col,
                               label=f"model-based, T={T:g}")
    for a, t in zip(axs.flat, ("(a) G1", "(b) G2", "(c) G1 G2 (= 1/(T0 s+1) for any T)",
                               "(d) sensor noise -> estimate (sampled, ours)")):
        a.set_title(t, fontsize=9)
        a.set_xlabel("frequency [rad/s]")
        a.set_ylabel("gain [dB]")
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7)
    fig.tight_layout()
    rep.heading("Fig. 9: gain characteristics")
    rep.figure(fig, "Fig. 9: gains of G1, G2 and G1 G2 for T = 1 (black) and T = 5 (red); (d) adds "
                    "the gain from sensor noise to each estimate (up to the Nyquist frequency)")
    return rep.html()


def write_toy(res: ToyResult, folder: Path) -> None:
    folder = Path(folder)
    with open(folder / "toy.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TOY_COLUMNS)
        for r in toy_rows(res):
            w.writerow([r[0]] + [f"{v:.6g}" for v in r[1:]])
    (folder / "report.html").write_text(toy_report(res), encoding="utf-8")


# --------------------------------------------------------------------------
# Table I: sensor, identification, design files

#: The paper's Table I, for comparison in the report.
PAPER_TABLE1 = {"sigma_ratio": [0.964, 1.29, 0.598, 0.726, 0.744, 0.846, 0.846, 0.865, 0.752],
                "mean_ratio": [1.052, 1.144, 0.457, 0.236, 0.412, 0.0318, 0.201, 0.201, 0.568]}
TARGETS = {"sigma_ratio": 0.75, "mean_ratio": 0.57, "sensor_over_multi": 2.0}
CSV_COLUMNS = ("dataset", "sigma_ratio", "mean_ratio", "rms_sensor", "rms_modelfree", "rms_single",
               "rms_multi", "max_multi", "rms_fixed_vs_float", "rms_ratio_sensor_over_multi",
               "rms_ratio_sensor_over_single",
               "rms_sensor_after_startup", "rms_modelfree_after_startup",
               "rms_single_after_startup", "rms_multi_after_startup", "max_multi_after_startup",
               "rms_ratio_sensor_over_multi_after_startup", "rms_ratio_sensor_over_single_after_startup")
#: table1_modes.csv: one row per mode, pooled over the evaluation logs
MODE_COLUMNS = ("mode", "samples", "samples_after_startup",
                "rms_sensor", "rms_modelfree", "rms_single", "rms_multi", "mean_multi",
                "rms_ratio_sensor_over_multi",
                "rms_sensor_after_startup", "rms_modelfree_after_startup", "rms_single_after_startup",
                "rms_multi_after_startup", "mean_multi_after_startup",
                "rms_ratio_sensor_over_multi_after_startup")

T0_GRID = (0.1, 0.2, 0.5, 1.0, 2.0)


@dataclass(frozen=True)
class SensorFit:
    """Thermocouple -> thermistor fit of ``T dy/dt = g (theta - a) - (y - a)``.

    T, g : lag [s] and DC gain; rms : residual [K] of y.
    T_unit, rms_unit : the same fit with g = 1 (the paper's eq. 5).
    samples : number of residuals."""

    T: float
    g: float
    rms: float
    T_unit: float
    rms_unit: float
    samples: int


def _sensor_pred(T: float, g: float, lg, Ts: float, off: float = 0.0) -> np.ndarray:
    """Reading predicted from the thermocouple: ``T dy/dt = g dtheta - y``
    (deviations from ambient, theta held over each period, exact
    discretization), ``reading = ambient + y + off``, started at the first
    reading [degC] (L,)."""
    d = lg.theta_true - lg.ambient
    a = math.exp(-Ts / T)
    y0 = float(lg.y[0] - lg.ambient[0] - off)
    return lfilter([0.0, (1.0 - a) * g], [1.0, -a], d, zi=[y0])[0] + lg.ambient + off


def fit_sensor(logs, Ts: float, T_start: float = 4.0) -> SensorFit:
    """Least-squares sensor fit on logs with ``theta_true_c`` (theta held
    over each period, exact discretization, started at the first reading)."""
    for lg in logs:
        if lg.theta_true is None:
            raise DesignError(f"{lg.name}: table1 needs the thermocouple column theta_true_c in "
                              f"the training logs (to fit the sensor and to score)")

    def res(p, unit):
        T, g = math.exp(p[0]), (1.0 if unit else p[1])
        return np.concatenate([_sensor_pred(T, g, lg, Ts) - lg.y for lg in logs])

    lo_T = math.log(Ts)
    s1 = least_squares(lambda p: res(p, True), [math.log(T_start)], bounds=([lo_T], [math.log(1e4)]))
    s2 = least_squares(lambda p: res(p, False), [s1.x[0], 1.0],
                       bounds=([lo_T, 0.5], [math.log(1e4), 1.5]))
    return SensorFit(T=float(math.exp(s2.x[0])), g=float(s2.x[1]), rms=_rms(res(s2.x, False)),
                     T_unit=float(math.exp(s1.x[0])), rms_unit=_rms(res(s1.x, True)),
                     samples=int(sum(len(lg.y) for lg in logs)))


def _corrected(lg, g: float, off: float = 0.0):
    """The log with the reading mapped back to the roller's scale:
    ``ambient + (y - ambient - off) / g`` (sensor DC gain ``g``, offset
    ``off`` [K]; the network fit's sensor model has unit gain, no offset)."""
    if g == 1.0 and off == 0.0:
        return lg
    return dataclasses.replace(lg, y=lg.ambient + (lg.y - lg.ambient - off) / g)


def _merged(lg):
    return dataclasses.replace(lg, mode=np.zeros_like(lg.mode))


def _with(sp, **updates):
    raw = sp.model_dump(exclude_none=True)
    for k, v in updates.items():
        if isinstance(v, dict) and isinstance(raw.get(k), dict):
            raw[k] = {**raw[k], **v}
        else:
            raw[k] = v
    return _spec.Spec.model_validate(raw)


def run_design_text(text: str, source: str):
    """Parse a design file's text and run the pipeline (hash = sha256 of text)."""
    sp = _spec.parse(text, source)
    return _pipeline.run(sp, hashlib.sha256(text.encode()).hexdigest(), source)


def choose_T0(train, T: float, g: float, Ts: float, grid=T0_GRID) -> tuple[float, dict]:
    """T0 of the model-free compensator with the smallest RMS on the
    training logs (pooled). Returns (T0, {T0: rms})."""
    scores = {}
    for T0 in grid:
        e = np.concatenate([modelfree(lg.y, T, T0, Ts, g, lg.ambient) - lg.theta_true for lg in train])
        scores[float(T0)] = _rms(e)
    return min(scores, key=scores.get), scores


# --------------------------------------------------------------------------
# Table I: running and scoring

@dataclass
class Table1Result:
    """Everything the Table I report shows.

    rows : CSV rows (dicts with ``CSV_COLUMNS``), one per eval log + total.
    mode_rows : per-mode rows (dicts with ``MODE_COLUMNS``), pooled over the
        evaluation logs.
    stats : dataset -> estimator -> {mean, std, rms, max} [K].
    scores : estimator -> ``score.score_logs`` of the pooled evaluation logs
        (all samples / after start-up, per mode, after switches).
    traces : dataset -> arrays (t, mode, theta, y, multi, single, modelfree,
        multi_float, single_float) [degC] and multi_q / single_q (int64,
        Q(f_T), exactly what the generated C returned).
    fits : "multi"/"single" -> ``fit.FitResult`` (the single one: every mode
        merged into one); results : -> PipelineResult; dirs : -> generated C
        folder; toml : -> design file text.
    T, g : sensor lag [s] and DC gain of the multi-mode fit (model-free G2).
    T0, T0_scores : model-free compensator choice on the training logs.
    targets : list of (name, value, op, target, ok).
    bitexact : generated C == reference.run_fixed on every eval sample.
    """

    rows: list
    mode_rows: list
    stats: dict
    scores: dict
    traces: dict
    fits: dict
    results: dict
    dirs: dict
    toml: dict
    T: float
    g: float
    T0: float
    T0_scores: dict
    targets: list
    bitexact: bool
    saturations: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    train_names: tuple = ()
    grid: str = "default"


def _check_logs(logs, Ts: float, what: str) -> None:
    for lg in logs:
        if lg.theta_true is None:
            raise DesignError(f"{lg.name}: {what} logs need the thermocouple column theta_true_c")
        dt = np.diff(lg.t)
        if dt.size and np.max(np.abs(dt - Ts)) > 1e-3 * Ts + 1e-9:
            raise DesignError(f"{lg.name}: sample period {float(np.median(dt)):g} s is not the "
                              f"model's Ts = {Ts:g} s (or the log has gaps)")


def _stats(e: np.ndarray) -> dict:
    return {"mean": float(np.mean(e)), "std": float(np.std(e)), "rms": _rms(e),
            "max": float(np.max(np.abs(e)))}


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("inf")


def _row(name: str, st: dict, dff: np.ndarray, late: dict) -> dict:
    """One CSV row; ``late`` : estimator -> score.py statistics after start-up."""
    m, s = st["multi"], st["single"]
    return {"dataset": name,
            "rms_ratio_sensor_over_multi": _ratio(st["sensor"]["rms"], m["rms"]),
            "rms_ratio_sensor_over_single": _ratio(st["sensor"]["rms"], s["rms"]),
            "rms_sensor_after_startup": late["sensor"]["rms"],
            "rms_modelfree_after_startup": late["modelfree"]["rms"],
            "rms_single_after_startup": late["single"]["rms"],
            "rms_multi_after_startup": late["multi"]["rms"],
            "max_multi_after_startup": late["multi"]["max"],
            "rms_ratio_sensor_over_multi_after_startup": _ratio(late["sensor"]["rms"], late["multi"]["rms"]),
            "rms_ratio_sensor_over_single_after_startup": _ratio(late["sensor"]["rms"],
                                                                 late["single"]["rms"]),
            "sigma_ratio": _ratio(m["std"], s["std"]),
            "mean_ratio": _ratio(abs(m["mean"]), abs(s["mean"])),
            "rms_sensor": st["sensor"]["rms"], "rms_modelfree": st["modelfree"]["rms"],
            "rms_single": s["rms"], "rms_multi": m["rms"], "max_multi": m["max"],
            "rms_fixed_vs_float": _rms(dff)}


def _mode_rows(scores: dict) -> list:
    """Per-mode rows (``MODE_COLUMNS``) of the pooled evaluation scores."""
    rows = []
    for nm, sm in scores["sensor"]["per_mode"].items():
        r = {"mode": nm, "samples": sm["all"]["n"], "samples_after_startup": sm["after_startup"]["n"]}
        for part, suffix in (("all", ""), ("after_startup", "_after_startup")):
            for k in ("sensor", "modelfree", "single", "multi"):
                r[f"rms_{k}{suffix}"] = scores[k]["per_mode"][nm][part]["rms"]
            r[f"mean_multi{suffix}"] = scores["multi"]["per_mode"][nm][part]["mean"]
            r[f"rms_ratio_sensor_over_multi{suffix}"] = _ratio(r[f"rms_sensor{suffix}"], r[f"rms_multi{suffix}"])
        rows.append(r)
    return rows


def _load(paths, template) -> list:
    names = tuple(h.name for h in template.thermal.heaters)
    logs = [_data.load_log(p, input_names=names, default_ambient=template.ambient.value)
            for p in paths]
    seen = set()
    for lg in logs:
        if lg.name in seen:
            raise DesignError(f"log name {lg.name!r} given twice")
        seen.add(lg.name)
    return logs


def default_template() -> Path:
    """The template of ``pydesign fit`` without --config (bundled)."""
    from ..resources import example
    from .fit import DEFAULT_TEMPLATE

    p = example(DEFAULT_TEMPLATE)
    if not p.is_file():
        raise DesignError(f"no template: give --config TEMPLATE.toml (examples/{DEFAULT_TEMPLATE} not found)")
    return p


def _with_prefix(text: str, prefix: str) -> str:
    """A design file's text with its ``[c] prefix`` replaced (both observers
    get their own C names)."""
    out, sec, done = [], "", False
    for line in text.splitlines():
        t = line.strip()
        if t.startswith("["):
            sec = t.strip("[]").strip()
        if sec == "c" and t.startswith("prefix") and "=" in t:
            line, done = f'prefix = "{prefix}"', True
        out.append(line)
    if not done:
        out += ["", "[c]", f'prefix = "{prefix}"']
    return "\n".join(out) + "\n"


#: ``--quick``: a reduced candidate grid of ``fit`` (seconds instead of
#: minutes per model; for smoke tests -- the default grid is fit's own)
QUICK_GRID = {"nodes": [1, 2], "overrides": ["loss0"], "layer": [False], "struct_grid": [(0.2, 8.0)],
              "alpha_T": [0.2], "fast_T": [8.0], "disturbance": [False], "objectives": ["h2"],
              "noise_scales": [1.0]}


def run_table1(train_paths, eval_paths, work: str | Path, config: str | Path | None = None,
               grid: dict | None = None, progress=None) -> Table1Result:
    """Fit both observers on the training logs (``pydesign fit``: the
    multi-mode one with fit's defaults, the single-model one with every mode
    merged into one), emit the C into ``work/<prefix>``, run the generated C
    on every eval log and score (see module doc).

    config : fit's template (default: fit's bundled 5-mode template).
    grid : fit's candidate grid overrides (``fit.fit(grid=...)``; None = fit's
        own grid; :data:`QUICK_GRID` for smoke tests).
    progress : callable(str) or None, fit's progress lines.
    """
    from ..verify import check as _check
    from ..codegen import emit as _emit
    from . import fit as _fit

    work = Path(work)
    t_start = time.perf_counter()
    timings = {}
    cfg = Path(config) if config else default_template()
    template, _ = _spec.load(cfg)
    if template.thermal is None:
        raise DesignError("table1 needs a [thermal] template (--config)")
    if not train_paths or not eval_paths:
        raise DesignError("table1 needs --train and --eval logs")
    train, evals = _load(train_paths, template), _load(eval_paths, template)
    overlap = {lg.name for lg in train} & {lg.name for lg in evals}
    if overlap:
        raise DesignError(f"log(s) {sorted(overlap)} given both for training and evaluation")
    _check_logs(train, template.Ts, "training")
    _check_logs(evals, template.Ts, "evaluation")
    M = len(template.modes)
    for lg in evals:
        if lg.mode.max() >= M:
            raise DesignError(f"{lg.name}: mode id {int(lg.mode.max())} not in the template "
                              f"(0..{M - 1})")

    fits, results, dirs, toml, hosts, sats = {}, {}, {}, {}, {}, {}
    for key in ("multi", "single"):
        t0 = time.perf_counter()
        say = (lambda m, k=key: progress(f"{k}: {m}")) if progress else None
        g = grid
        if grid is not None and key == "single" and "overrides" in grid:
            g = {**grid, "overrides": ["template"]}   # one mode: no per-mode overrides to choose
        fr = _fit.fit(train_paths, config=cfg, progress=say, grid=g, merge_modes=key == "single")
        timings[f"fit_{key}_s"] = time.perf_counter() - t0
        prefix = f"{key}_obs"
        what = "multi-mode" if key == "multi" else "single-model (every mode merged into one)"
        text = (f"# Table I ({what} observer): made by pydesign fit"
                f"{' with every mode merged into one' if key == 'single' else ''}, C prefix {prefix}.\n"
                + _with_prefix(fr.text, prefix))
        fits[key] = fr
        toml[key] = text
        results[key] = run_design_text(text, f"{key}.toml")
        dirs[key] = _emit.write(results[key], work / prefix, allow_uncertified=False)
        hosts[key] = _check.HostObserver(dirs[key])

    T, g = _fit.compensator_lag(fits["multi"].sensor)
    T0, T0_scores = choose_T0(train, T, g, template.Ts)
    t0 = time.perf_counter()
    stats, traces, rows = {}, {}, []
    pool = {k: [] for k in ("multi", "single", "sensor", "modelfree")}
    pool_runs = {k: [] for k in pool}
    pool_dff = []
    bitexact = True
    for lg in evals:
        tr = {"t": lg.t, "mode": lg.mode, "theta": lg.theta_true, "y": lg.y}
        for key in ("multi", "single"):
            q = results[key].quantized
            modes = lg.mode if key == "multi" else np.zeros_like(lg.mode)
            u, y = _data.api_inputs(q, lg)
            est_q, _, sat, status = hosts[key].run(int(y[0]), modes, u, y)
            if np.any(status != 0):
                raise DesignError(f"{lg.name}: the generated {key} observer rejected "
                                  f"{int(np.sum(status != 0))} steps")
            ref = _reference.run_fixed(q, int(y[0]), modes, u, y)
            bitexact &= bool(np.array_equal(ref.est, est_q) and ref.sat_count == sat)
            sats[(lg.name, key)] = sat
            tr[f"{key}_q"] = est_q
            tr[key] = np.ldexp(est_q.astype(float), -q.f_T)
            tr[f"{key}_float"] = _reference.run_float(q, float(lg.y[0]), modes, lg.u, lg.y,
                                                      lg.ambient)[0]
        tr["modelfree"] = modelfree(lg.y, T, T0, template.Ts, g, lg.ambient)
        errs = {"multi": tr["multi"] - lg.theta_true, "single": tr["single"] - lg.theta_true,
                "sensor": lg.y - lg.theta_true, "modelfree": tr["modelfree"] - lg.theta_true}
        st = {k: _stats(e) for k, e in errs.items()}
        dff = tr["multi"] - tr["multi_float"]
        late = {}
        for k in pool:
            pool[k].append(errs[k])
            run = (lg.t, lg.mode, errs[k], np.zeros_like(errs[k]))   # scored on the log's own modes
            pool_runs[k].append(run)
            late[k] = _score.score_logs([run])["after_startup"]
        pool_dff.append(dff)
        stats[lg.name] = st
        traces[lg.name] = tr
        rows.append(_row(lg.name, st, dff, late))
    st = {k: _stats(np.concatenate(v)) for k, v in pool.items()}
    stats["total"] = st
    mnames = [m.name for m in template.modes]
    scores = {k: _score.score_logs(v, mnames) for k, v in pool_runs.items()}
    rows.append(_row("total", st, np.concatenate(pool_dff),
                     {k: v["after_startup"] for k, v in scores.items()}))
    timings["run_score_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start

    tot = rows[-1]
    targets = [("total sigma ratio (sigma_e)_m/(sigma_e)_s", tot["sigma_ratio"], "<=",
                TARGETS["sigma_ratio"], tot["sigma_ratio"] <= TARGETS["sigma_ratio"]),
               ("total mean ratio |e_m|/|e_s|", tot["mean_ratio"], "<=", TARGETS["mean_ratio"],
                tot["mean_ratio"] <= TARGETS["mean_ratio"]),
               ("total RMS raw sensor / RMS multi-mode", tot["rms_ratio_sensor_over_multi"], ">=",
                TARGETS["sensor_over_multi"],
                tot["rms_ratio_sensor_over_multi"] >= TARGETS["sensor_over_multi"])]
    notes = []
    for key in ("multi", "single"):
        notes += [f"{key} fit: {n}" for n in fits[key].notes]
        notes += [f"{key} design warning: {w}" for w in results[key].design.warnings]
    return Table1Result(rows=rows, mode_rows=_mode_rows(scores), stats=stats, scores=scores,
                        traces=traces, fits=fits, results=results, dirs=dirs, toml=toml, T=T, g=g,
                        T0=T0, T0_scores=T0_scores, targets=targets, bitexact=bitexact,
                        saturations=sats, notes=notes, timings=timings,
                        train_names=tuple(lg.name for lg in train),
                        grid="default" if grid is None else "reduced")


# --------------------------------------------------------------------------
# Table I: outputs

def write_csv(res: Table1Result, path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for r in res.rows:
            w.writerow([r["dataset"]] + [f"{r[c]:.6g}" for c in CSV_COLUMNS[1:]])


def write_mode_csv(res: Table1Result, path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MODE_COLUMNS)
        for r in res.mode_rows:
            w.writerow([r["mode"]] + [r[c] if isinstance(r[c], int) else f"{r[c]:.6g}"
                                      for c in MODE_COLUMNS[1:]])


def _jsonable(res: Table1Result) -> dict:
    fits = {}
    for key, fr in res.fits.items():
        r = res.results[key]
        fits[key] = {"winner": fr.winner.label(), "validation_rms_K": fr.winner.score,
                     "sensor": fr.sensor, "nodes": fr.winner.nodes,
                     "modes": list(r.model.mode_names), "states": list(r.model.state_names),
                     "region": r.design.region.label(), "objective": fr.winner.objective,
                     "rho": r.design.rho, "certified": bool(r.certificate.certified),
                     "rho_hat": float(r.certificate.rho_hat),
                     "estimate_error_bound_degC": float(r.certificate.estimate_error_bound),
                     "folder": f"{key}_obs", "warnings": list(r.design.warnings),
                     "timings_s": fr.timings}
    return {"format": "pydesign-table1/2",
            "definition": "e = estimate - theta_true_c at every sample; sigma = std(e), mean = "
                          "mean(e); 'total' pools all evaluation samples; 'after_startup' drops the "
                          "first 60 s of each log; per mode: pooled over the evaluation logs",
            "columns": list(CSV_COLUMNS), "rows": res.rows,
            "mode_columns": list(MODE_COLUMNS), "mode_rows": res.mode_rows,
            "stats": res.stats, "scores": res.scores,
            "targets": [{"name": n, "value": v, "op": op, "target": t, "ok": bool(ok)}
                        for n, v, op, t, ok in res.targets],
            "paper_table1": PAPER_TABLE1, "train": list(res.train_names), "fit_grid": res.grid,
            "sensor": {"T_s": res.T, "g": res.g},
            "modelfree": {"T0_s": res.T0, "T0_scores_train_rms": res.T0_scores},
            "fits": fits, "bitexact_c_vs_integer_model": res.bitexact,
            "notes": res.notes, "timings_s": res.timings}


def _fig_bars(res: Table1Result, plt):
    names = [r["dataset"] for r in res.rows]
    labels = [n.replace("public_set", "#") for n in names]
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for a, key, title in ((axs[0], "multi", "Fig. 15: multiple modes"),
                          (axs[1], "single", "Fig. 16: single model")):
        m = [res.stats[n][key]["mean"] for n in names]
        s = [res.stats[n][key]["std"] for n in names]
        a.errorbar(range(len(names)), m, yerr=s, fmt="o", capsize=4, color="C0" if key == "multi"
                   else "C3")
        a.axhline(0, color="0.5", lw=0.8)
        a.set_xticks(range(len(names)), labels)
        a.set_title(title + " (mean +- sigma of the estimation error)", fontsize=9)
        a.set_ylabel("estimation error [K]")
        a.grid(alpha=0.3)
    return fig


def _fig_rms(res: Table1Result, plt):
    names = [r["dataset"] for r in res.rows]
    labels = [n.replace("public_set", "#") for n in names]
    keys = (("rms_sensor", "raw sensor"), ("rms_modelfree", f"model-free (T0={res.T0:g} s)"),
            ("rms_single", "single-model observer"), ("rms_multi", "multi-mode observer"))
    fig, ax = plt.subplots(figsize=(11, 3.8))
    wd = 0.2
    x = np.arange(len(names))
    for i, (k, lab) in enumerate(keys):
        ax.bar(x + (i - 1.5) * wd, [r[k] for r in res.rows], wd, label=lab)
    ax.set_xticks(x, labels)
    ax.set_ylabel("RMS error [K]")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y", which="both")
    return fig


def _fig_trace(res: Table1Result, name: str, plt):
    tr = res.traces[name]
    fig, axs = plt.subplots(3, 1, figsize=(11, 6.5), sharex=True,
                            gridspec_kw={"height_ratios": [3, 2, 0.8]})
    t = tr["t"]
    axs[0].plot(t, tr["theta"], "k", lw=1.0, label="theta (thermocouple)")
    axs[0].plot(t, tr["y"], color="0.6", lw=0.8, label="raw sensor")
    axs[0].plot(t, tr["single"], "C3", lw=0.7, label="single-model observer")
    axs[0].plot(t, tr["multi"], "C0", lw=0.8, label="multi-mode observer (generated C)")
    axs[0].set_ylabel("temperature [degC]")
    axs[0].legend(fontsize=7, ncol=2)
    for k, col, lab in (("y", "0.6", "raw sensor"), ("modelfree", "C2", "model-free"),
                        ("single", "C3", "single"), ("multi", "C0", "multi")):
        axs[1].plot(t, tr[k] - tr["theta"], color=col, lw=0.6, label=lab)
    axs[1].axhline(0, color="k", lw=0.5)
    e = tr["multi"] - tr["theta"]
    lim = max(4 * float(np.std(e)) + abs(float(np.mean(e))), 3 * float(np.std(tr["y"] - tr["theta"])),
              2.0)
    axs[1].set_ylim(-lim, lim)
    axs[1].set_ylabel("error [K]")
    axs[1].legend(fontsize=7, ncol=4)
    axs[2].step(t, tr["mode"], where="post", color="k", lw=0.8)
    axs[2].set_yticks(range(len(res.results["multi"].model.mode_names)),
                      res.results["multi"].model.mode_names, fontsize=7)
    axs[2].set_xlabel("time [s]")
    for a in axs:
        a.grid(alpha=0.3)
    return fig


def table1_report(res: Table1Result) -> str:
    """Self-contained HTML for Table I."""
    from . import report as _report
    import matplotlib.pyplot as plt

    rep = _report.Report("Paper Table I on data: multi-mode vs single-model observer")
    tot = res.rows[-1]
    n_eval = len(res.rows) - 1
    n_samples = sum(len(tr["t"]) for tr in res.traces.values())
    rep.text(f"Training logs (identification, every choice): {', '.join(res.train_names)}. "
             f"Evaluation logs ({n_eval}, {n_samples} samples, used only for scoring): "
             f"{', '.join(r['dataset'] for r in res.rows[:-1])}. Estimates of both observers are "
             f"the outputs of the generated fixed-point C (cffi, one call per log).")
    rep.heading("Targets")
    for nm, v, op, t, ok in res.targets:
        rep.text(f"{'MET' if ok else 'MISSED'}: {nm} = {v:.3f} (target {op} {t:g})",
                 cls="good" if ok else "bad")
    rep.text(f"Bit-exactness: the generated C and the Python integer model agree on every "
             f"evaluation sample of both observers: {'yes' if res.bitexact else 'NO'}.",
             cls="good" if res.bitexact else "bad")

    rep.heading("Table I: relative improvement of estimation precision")
    hdr = ["data set"] + [r["dataset"].replace("public_set", "#") for r in res.rows]
    rep.table(hdr, [["(sigma_e)_m/(sigma_e)_s (ours)"] + [r["sigma_ratio"] for r in res.rows],
                    ["|mean e_m|/|mean e_s| (ours)"] + [r["mean_ratio"] for r in res.rows]],
              fmt="{:.3f}")
    if n_eval == 8:
        rep.table(hdr, [["(sigma_e)_m/(sigma_e)_s (paper)"] + PAPER_TABLE1["sigma_ratio"],
                        ["|mean e_m|/|mean e_s| (paper)"] + PAPER_TABLE1["mean_ratio"]], fmt="{:.3g}")
        rep.text("The paper's data sets are its own experiments; ours are eight operating conditions "
                 "of the public virtual fuser -- only the totals and the tendency are comparable.")
    small = [r for r in res.rows if r["mean_ratio"] > 1]
    if small:
        rep.text("The mean ratio divides by |mean e_s|: where the single model's mean error happens "
                 "to be near zero the ratio is large although the multi-mode mean error is small ("
                 + "; ".join(f"{r['dataset']}: mean e_m = {res.stats[r['dataset']]['multi']['mean']:+.3f} K, "
                             f"mean e_s = {res.stats[r['dataset']]['single']['mean']:+.3f} K"
                             for r in small) + ").")
    rep.text("'total' = statistics over all evaluation samples pooled (as the paper's total "
             "column), not an average of the per-set ratios. e = estimate - theta_true_c at every "
             "sample, start-up transient included.")

    rep.heading("Errors per data set [K]")
    cols = ["data set", "RMS sensor", "RMS model-free", "RMS single", "RMS multi", "max multi",
            "mean multi", "sigma multi", "mean single", "sigma single", "max single",
            "RMS fixed-vs-float"]
    rows = []
    for r in res.rows:
        s = res.stats[r["dataset"]]
        rows.append([r["dataset"], r["rms_sensor"], r["rms_modelfree"], r["rms_single"],
                     r["rms_multi"], r["max_multi"], s["multi"]["mean"], s["multi"]["std"],
                     s["single"]["mean"], s["single"]["std"], s["single"]["max"],
                     r["rms_fixed_vs_float"]])
    rep.table(cols, rows, fmt="{:.3g}")
    rep.text(f"Total: multi-mode RMS {tot['rms_multi']:.2f} K vs raw sensor {tot['rms_sensor']:.2f} K "
             f"(x{tot['rms_sensor'] / tot['rms_multi']:.2f}), model-free {tot['rms_modelfree']:.2f} K, "
             f"single model {tot['rms_single']:.2f} K. Fixed-vs-float: RMS "
             f"{tot['rms_fixed_vs_float']:.2g} K (certified bound "
             f"{res.results['multi'].certificate.estimate_error_bound:.2g} K). After start-up "
             f"(first 60 s of each log dropped, score.py): multi-mode {tot['rms_multi_after_startup']:.2f} K "
             f"vs raw sensor {tot['rms_sensor_after_startup']:.2f} K (x"
             f"{tot['rms_sensor_after_startup'] / tot['rms_multi_after_startup']:.2f}), model-free "
             f"{tot['rms_modelfree_after_startup']:.2f} K, single model "
             f"{tot['rms_single_after_startup']:.2f} K.")
    rep.heading("All samples and after start-up: RMS error and ratio raw sensor / observer [K]")
    rep.table(["data set", "RMS sensor", "RMS single", "RMS multi", "sensor/single", "sensor/multi",
               "RMS sensor (after start-up)", "RMS model-free (after)", "RMS single (after)",
               "RMS multi (after)", "sensor/single (after)", "sensor/multi (after)"],
              [[r["dataset"], r["rms_sensor"], r["rms_single"], r["rms_multi"],
                r["rms_ratio_sensor_over_single"], r["rms_ratio_sensor_over_multi"],
                r["rms_sensor_after_startup"], r["rms_modelfree_after_startup"],
                r["rms_single_after_startup"], r["rms_multi_after_startup"],
                r["rms_ratio_sensor_over_single_after_startup"],
                r["rms_ratio_sensor_over_multi_after_startup"]] for r in res.rows], fmt="{:.3g}")
    rep.heading("Per mode, pooled over the evaluation logs [K]")
    rep.table(["mode", "samples", "RMS sensor", "RMS model-free", "RMS single", "RMS multi",
               "mean multi", "sensor/multi", "RMS sensor (after start-up)", "RMS model-free (after)",
               "RMS single (after)", "RMS multi (after)", "mean multi (after)", "sensor/multi (after)"],
              [[r["mode"], str(r["samples"]), r["rms_sensor"], r["rms_modelfree"], r["rms_single"],
                r["rms_multi"], r["mean_multi"], r["rms_ratio_sensor_over_multi"],
                r["rms_sensor_after_startup"], r["rms_modelfree_after_startup"],
                r["rms_single_after_startup"], r["rms_multi_after_startup"],
                r["mean_multi_after_startup"], r["rms_ratio_sensor_over_multi_after_startup"]]
               for r in res.mode_rows], fmt="{:.3g}")
    sw = res.scores["multi"]["switches"]
    if sw["count"]:
        rep.text(f"Multi-mode observer within {res.scores['multi']['switch_window_s']:g} s after the "
                 f"{sw['count']} mode switches (after start-up): worst |e| {sw['worst_abs']:.2f} K, "
                 f"mean e {sw['mean_of_means']:+.3f} K (worst |mean| {sw['worst_abs_mean']:.2f} K).")
    rep.figure(_fig_bars(res, plt), "Figs. 15/16: mean and standard deviation of the estimation "
                                    "error per data set (same axis)")
    rep.figure(_fig_rms(res, plt), "RMS error per data set and estimator (log scale)")

    rep.heading("How the observers were obtained (training logs only)")
    rep.text("Both observers are made by pydesign fit on the training logs"
             + (" (with a reduced candidate grid, --quick)" if res.grid != "default" else "")
             + ": the multi-mode one with fit's defaults, the single-model one with every mode "
               "merged into one (one mode, base parameters, mode ids set to 0). Structure, sensor "
               "DC gain, region and objective are chosen by fit's validation on held-out blocks of "
               "the training logs; the evaluation logs are only scored.")
    for key in ("multi", "single"):
        fr = res.fits[key]
        r = res.results[key]
        rep.heading(f"{key}: {fr.winner.label()}", 3)
        s = fr.sensor
        rep.text(f"Sensor: T = {s['T_s']:.4g} s, DC gain {s['gain']:.4g} ({s['model']}); validation RMS "
                 f"{fr.winner.score:.3f} K (after start-up, held-out folds).")
        rep.table(["log", "theta RMS [K]", "y RMS [K]"],
                  [[k, v["theta"], v["y"]] for k, v in fr.ident.rms_per_log.items()], fmt="{:.3f}")
        d, c = r.design, r.certificate
        rep.text(f"Observer {r.prefix}: states {', '.join(r.model.state_names)}; region "
                 f"{d.region.label()}, objective {fr.winner.objective}, {d.method} design, rho = "
                 f"{d.rho:.6f} per step, certificate {'CERTIFIED' if c.certified else 'NOT CERTIFIED'} "
                 f"(rho_hat = {c.rho_hat:.6f}), fixed-vs-float bound {c.estimate_error_bound:.3g} K; C in "
                 f"{r.prefix}/, design file models/{key}.toml.")
    for n in res.notes:
        rep.text(n)
    rep.text(f"Model-free compensator: G2(s) = (T s + 1)/(T0 s + 1) with the multi-mode fit's sensor "
             f"T = {res.T:.3f} s (and 1/g, g = {res.g:.4f}), Tustin-discretized, using y up to the "
             f"current sample; T0 = {res.T0:g} s, the best on the training logs of "
             + ", ".join(f"{k:g} s: {v:.2f} K" for k, v in res.T0_scores.items()) + " (RMS).")

    rep.heading("Fig. 14: estimates vs truth per data set")
    for name in res.traces:
        st = res.stats[name]
        rep.figure(_fig_trace(res, name, plt),
                   f"{name}: RMS multi {st['multi']['rms']:.2f} K, single {st['single']['rms']:.2f} K, "
                   f"sensor {st['sensor']['rms']:.2f} K, model-free {st['modelfree']['rms']:.2f} K")
    return rep.html()


def write_table1(res: Table1Result, folder: Path) -> None:
    folder = Path(folder)
    write_csv(res, folder / "table1.csv")
    write_mode_csv(res, folder / "table1_modes.csv")
    (folder / "table1.json").write_text(json.dumps(_jsonable(res), indent=1, default=float) + "\n")
    (folder / "models").mkdir(exist_ok=True)
    for key, text in res.toml.items():
        (folder / "models" / f"{key}.toml").write_text(text)
    (folder / "report.html").write_text(table1_report(res), encoding="utf-8")


#: summary_lines: (heading, key) of the printed columns; "/" = RMS ratio raw sensor / observer
_SUMMARY = (("sigma_m/s", "sigma_ratio"), ("|mean|m/s", "mean_ratio"), ("sensor", "rms_sensor"),
            ("modelfree", "rms_modelfree"), ("single", "rms_single"), ("multi", "rms_multi"),
            ("sens/multi", "rms_ratio_sensor_over_multi"), ("| sensor", "rms_sensor_after_startup"),
            ("modelfree", "rms_modelfree_after_startup"), ("single", "rms_single_after_startup"),
            ("multi", "rms_multi_after_startup"), ("sens/single", "rms_ratio_sensor_over_single_after_startup"),
            ("sens/multi", "rms_ratio_sensor_over_multi_after_startup"))


def summary_lines(res: Table1Result) -> list:
    """The console table: per data set and pooled, RMS [K] over all samples,
    then after start-up (after the '|'), and the RMS ratios raw sensor /
    observer; then per mode (pooled) and the targets."""
    w = {k: max(9, len(h) + 1) for h, k in _SUMMARY}
    lines = [f"{'':<14}{'RMS error [K], all samples':<{sum(w[k] for _, k in _SUMMARY[:7])}}"
             f"| after the first 60 s of each log",
             f"{'dataset':<14}" + "".join(f"{h:>{w[k]}}" for h, k in _SUMMARY)]
    for r in res.rows:
        lines.append(f"{r['dataset']:<14}" + "".join(f"{r[k]:>{w[k]}.4g}" for _, k in _SUMMARY))
    lines.append("per mode (pooled), after start-up: RMS sensor / model-free / single / multi [K], "
                 "mean multi [K], ratio sensor / multi")
    for r in res.mode_rows:
        lines.append(f"  {r['mode']:<12}{r['rms_sensor_after_startup']:>8.3f}"
                     f"{r['rms_modelfree_after_startup']:>8.3f}{r['rms_single_after_startup']:>8.3f}"
                     f"{r['rms_multi_after_startup']:>8.3f}{r['mean_multi_after_startup']:>+8.3f}"
                     f"{r['rms_ratio_sensor_over_multi_after_startup']:>8.2f}")
    for nm, v, op, t, ok in res.targets:
        lines.append(f"target {'MET   ' if ok else 'MISSED'}: {nm} = {v:.3f} ({op} {t:g})")
    for key in ("multi", "single"):
        lines.append(f"{key}: {res.fits[key].winner.label()}")
    lines.append(f"generated C == integer model on every eval sample: {res.bitexact}; "
                 f"time {res.timings.get('total_s', 0):.1f} s")
    return lines


# --------------------------------------------------------------------------
# command line

def _check_out(out: Path, markers: Sequence[str]) -> None:
    if out.exists() and (not out.is_dir() or (any(out.iterdir())
                                              and not any((out / m).exists() for m in markers))):
        raise DesignError(f"{out} exists and is not a previous paper output; refusing to replace it")


def _progress(msg: str) -> None:
    print(f"table1: {msg}", file=sys.stderr, flush=True)


def _plain_mode(folder: Path) -> None:
    """mkdtemp makes 0700; an output folder is an ordinary folder."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(folder, 0o777 & ~mask)


def cli_paper(args) -> int:
    """``pydesign paper toy --out DIR`` / ``pydesign paper table1 --train
    LOGS --eval LOGS --out DIR [--config TEMPLATE.toml] [--quick]``."""
    out = Path(args.out)
    if args.paper_cmd == "toy":
        _check_out(out, ("toy.csv",))
        res = run_toy(seed=args.seed)
        with atomic_dir(out) as tmp:
            _plain_mode(tmp)
            write_toy(res, tmp)
        for row in toy_rows(res):
            print(f"case ({row[0]}) T={row[1]:g} sigma^2={row[2]:g}: RMS sensor {row[3]:.3f}, "
                  f"model-based {row[4]:.3f}, model-free {row[5]:.3f} K (noise part "
                  f"{row[6]:.3f} vs {row[7]:.3f} K)")
        print(f"wrote: {out}/report.html, {out}/toy.csv")
        return 0
    _check_out(out, ("table1.csv",))
    with atomic_dir(out) as tmp:
        _plain_mode(tmp)
        res = run_table1(args.train, args.eval, tmp, config=args.config,
                         grid=QUICK_GRID if args.quick else None, progress=_progress)
        write_table1(res, tmp)
    for line in summary_lines(res):
        print(line)
    print(f"wrote: {out}/table1.csv, table1_modes.csv, table1.json, report.html, models/, multi_obs/, "
          f"single_obs/")
    return 0
