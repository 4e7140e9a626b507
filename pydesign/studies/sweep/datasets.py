"""The sweep's input trajectories: data sets simulated from the model
(:func:`simulate_plant`, the plant of ``studies/plant.py`` under a
thermostat, then :func:`measure`) and the CSV logs, stacked into
:class:`Trajectories`, and their integer operands for the C API
(:func:`int_inputs`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import plant as _plant
from .grid import Grid

@dataclass(frozen=True)
class Truth:
    """One simulated (noise-free) data set: ``modes`` (K,), ``u`` (K, m)
    heater powers, ``y_clean`` (K,) sensor state, ``theta`` (K,) true
    temperature of the estimated node, ``ambient`` (K,) [degC]."""

    name: str
    modes: np.ndarray
    u: np.ndarray
    y_clean: np.ndarray
    theta: np.ndarray
    ambient: np.ndarray
    start: str


def simulate_plant(model, n_steps: int, seed: int, index: int, mismatch: float = 0.05,
                   dwell_s=(20.0, 120.0)) -> Truth:
    """A data set from the model: random modes held for ``dwell_s`` [s],
    heaters driven by a thermostat on the (noise-free) sensor around a random
    set point in the upper half of the sensor range (hysteresis +-2 degC),
    cold start (even ``index``: everything at ambient) or warm start (odd:
    after an idle period, every node near one random temperature between
    ambient and the set point, +-10 % per node, so the unmeasured nodes start
    a few degC from the observer's uniform guess). The
    plant is the model with a per-mode relative error ``mismatch`` on the
    rows of the unmeasured states (see :class:`Grid`)."""
    from ...core.discretize import zoh

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1, int(index)]))
    M, n = model.n_modes, model.n_states
    C = model.C[0]
    free = C == 0
    Phi, Gam = [], []
    for k in range(M):
        fac = np.where(free, 1.0 + mismatch * rng.uniform(-1, 1, n), 1.0)
        P_, G_, _ = zoh(model.A[k] * fac[:, None], model.B[k] * fac[:, None], model.Ts)
        Phi.append(P_)
        Gam.append(G_)
    amb_lo, amb_hi = model.ambient.lo, model.ambient.hi
    amb = float(np.clip(model.ambient_value + rng.uniform(-3, 3), amb_lo, amb_hi)) if model.ambient_runtime \
        else float(model.ambient_value)
    s_hi = model.sensor.hi
    sp = amb + rng.uniform(0.45, 0.65) * (s_hi - amb)
    x = np.zeros(n)
    start = "cold"
    if index % 2 == 1:  # warm after an idle period: near-uniform, +-10 % spread per node
        x = rng.uniform(0.3, 0.9) * (sp - amb) * rng.uniform(0.9, 1.1, n)
        start = "warm"
    u_on = np.array([s.hi for s in model.inputs])
    u_off = np.array([s.lo for s in model.inputs])
    Ts = model.Ts
    lo_d, hi_d = max(1, int(round(dwell_s[0] / Ts))), max(1, int(round(dwell_s[1] / Ts)))
    modes = np.empty(n_steps, dtype=np.int64)
    k, mk = 0, int(rng.integers(M))
    while k < n_steps:
        d = int(rng.integers(lo_d, hi_d + 1))
        modes[k:k + d] = mk
        k += d
        if M > 1:
            mk = int((mk + rng.integers(1, M)) % M)
    on = True

    def thermostat(k, x, y):
        nonlocal on
        y = y + amb
        if y < sp - 2.0:
            on = True
        elif y > sp + 2.0:
            on = False
        return u_on if on else u_off

    run = _plant.run(np.array(Phi), np.array(Gam), modes, x, policy=thermostat, c=C)
    # the reading carries the sensor offset ([sensor] offset; 0.0 leaves it bit for bit)
    return Truth(name=f"sim{index}", modes=modes, u=run.u, y_clean=run.y + amb + model.sensor_offset,
                 theta=run.x[:-1, model.estimate_index] + amb, ambient=np.full(n_steps, amb), start=start)


def measure(truth: Truth, noise: float, adc_bits: int, sensor_lo: float, sensor_hi: float,
            seed: int, index: int, noise_index: int) -> np.ndarray:
    """Sensor reading: ``y_clean + noise * N(0, 1)``, then an ideal ADC of
    ``adc_bits`` over ``[sensor_lo, sensor_hi]`` (rounding to the nearest
    code, clipping at the ends; 0 = no ADC). The noise sample depends on
    (seed, data set, noise level) only, so every ADC sees the same noise."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2, int(index), int(noise_index)]))
    y = truth.y_clean + noise * rng.standard_normal(len(truth.y_clean))
    if adc_bits:
        lsb = (sensor_hi - sensor_lo) / 2.0 ** adc_bits
        code = np.clip(np.floor((y - sensor_lo) / lsb + 0.5), 0, 2 ** adc_bits - 1)
        y = sensor_lo + code * lsb
    return y


@dataclass(frozen=True)
class Trajectories:
    """B input trajectories padded to K steps (last sample repeated).

    kind : ("sim" | "log",) * B;  name : data set names;  cond : (B,)
        index into ``Grid.conditions()`` (-1 for logs);  dataset : (B,) index.
    modes (B, K) int;  u (B, K, m) [input units];  y (B, K) measured [degC];
    ambient (B, K) [degC];  theta (B, K) truth [degC] (nan if unknown);
    length (B,) valid steps.
    """

    kind: tuple
    name: tuple
    cond: np.ndarray
    dataset: np.ndarray
    modes: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ambient: np.ndarray
    theta: np.ndarray
    length: np.ndarray

    @property
    def B(self) -> int:
        return self.modes.shape[0]

    @property
    def K(self) -> int:
        return self.modes.shape[1]

    def select(self, idx) -> "Trajectories":
        idx = np.asarray(idx, dtype=int)
        return Trajectories(tuple(self.kind[i] for i in idx), tuple(self.name[i] for i in idx),
                            self.cond[idx], self.dataset[idx], self.modes[idx], self.u[idx],
                            self.y[idx], self.ambient[idx], self.theta[idx], self.length[idx])


def _pad(a: np.ndarray, K: int) -> np.ndarray:
    if len(a) >= K:
        return a[:K]
    return np.concatenate([a, np.repeat(a[-1:], K - len(a), axis=0)], axis=0)


def _stack(rows: list) -> Trajectories:
    K = max(r[9] for r in rows)
    st = lambda i: np.stack([_pad(np.asarray(r[i]), K) for r in rows])  # noqa: E731
    return Trajectories(kind=tuple(r[0] for r in rows), name=tuple(r[1] for r in rows),
                        cond=np.array([r[2] for r in rows]), dataset=np.array([r[3] for r in rows]),
                        modes=st(4).astype(np.int64), u=st(5).astype(float).reshape(len(rows), K, -1),
                        y=st(6).astype(float), ambient=st(7).astype(float), theta=st(8).astype(float),
                        length=np.array([r[9] for r in rows]))


def make_trajectories(model, grid: Grid, seed: int | None = None) -> Trajectories | None:
    """Every simulated data set under every (noise, ADC) condition, in the
    order data set, then condition (None without data sets)."""
    seed = grid.seed if seed is None else seed
    truths = [simulate_plant(model, grid.steps, seed, d, grid.mismatch, grid.dwell_s)
              for d in range(grid.datasets)]
    rows = []
    for d, tr in enumerate(truths):
        for ci, (nz, adc) in enumerate(grid.conditions()):
            ni = list(grid.noise).index(nz)
            y = measure(tr, nz, adc, model.sensor.lo, model.sensor.hi, seed, d, ni)
            rows.append(("sim", tr.name, ci, d, tr.modes, tr.u, y, tr.ambient, tr.theta, len(y)))
    return _stack(rows) if rows else None


def log_trajectories(logs) -> Trajectories | None:
    """The CSV logs as recorded (``data.Log``), padded to the longest."""
    rows = []
    for j, lg in enumerate(logs):
        th = lg.theta_true if lg.theta_true is not None else np.full(len(lg.t), np.nan)
        rows.append(("log", lg.name, -1, j, lg.mode, lg.u, lg.y, lg.ambient, th, len(lg.t)))
    return _stack(rows) if rows else None


def int_inputs(q, traj: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    """Integer operand inputs ``w = [u, y, a]`` (B, K, m + 2) in the formats
    of ``q`` (ambient = the constant when it is not a runtime input) and the
    first reading ``y0`` (B,) in Q(f_T): exactly what the C API receives."""
    from ..data import to_int

    u = to_int(traj.u, q.f_u)
    y = to_int(traj.y, q.f_T)
    a = to_int(traj.ambient, q.f_T) if q.ambient_runtime else np.full(traj.y.shape, q.ambient_const, np.int64)
    return np.concatenate([u, y[..., None], a[..., None]], axis=2), y[:, 0].copy()




def exact_plant_error(result, seeds: int = 2, n_steps: int = 4000, skip: int = 600) -> float:
    """Largest ``|fixed - float|`` estimate [degC] after ``skip`` steps on
    the exact sampled plant (:func:`simulate_plant`, no mismatch, noise-free
    reading), the fixed point through ``reference.run_fixed`` and the float
    design through ``reference.run_float`` on the same inputs; ``seeds``
    data sets of ``n_steps`` steps. ``result``: a ``PipelineResult``. The
    issue-12 figure of quantization alone (no model error, no noise)."""
    from ...core import reference
    from ..data import to_int

    q, worst = result.quantized, 0.0
    for idx in range(seeds):
        tr = simulate_plant(result.model, n_steps, 7, idx, mismatch=0.0)
        ui, ai = to_int(tr.u, q.f_u), to_int(tr.ambient.reshape(-1, 1), np.array([q.f_T]))
        yi = to_int(tr.y_clean.reshape(-1, 1), np.array([q.f_T]))[:, 0]
        U = np.column_stack([ui, ai]) if q.ambient_runtime else ui
        fx = reference.run_fixed(q, int(yi[0]), tr.modes, U, yi)
        fl, _ = reference.run_float(q, tr.y_clean[0], tr.modes, tr.u, tr.y_clean, tr.ambient)
        worst = max(worst, float(np.abs(fx.est * 2.0 ** -q.f_T - fl)[skip:].max()))
    return worst
