"""Quantization sweep (issue 4): the paper's gain / quantization trade-off,
measured and certified.

``pydesign sweep CONFIG --out DIR`` evaluates one model over a grid of

* observer speed: the configured s-plane region scaled by a factor
  (``--speeds 0.5,1,2``: every pole of the region multiplied by it; slow =
  small gains, fast = large gains),
* realization ``shift`` / ``delta`` (``quantize.py``),
* coefficient and state word lengths,
* sensor noise level [degC] and ADC resolution [bits over the sensor range].

A *point* is one (speed, realization, coef_bits, state_bits); a *row* of
the results is a point under one (noise, ADC) condition. Per point the
observer is designed (once per speed), quantized and certified exactly
(``certify.py``); per row it is run on simulated data sets (and on the
CSV logs given with ``--data``) and measured.

Simulation is the bit-exact integer model of the generated C, vectorized
across the points of a chunk and all trajectories (:func:`simulate_batch`);
the Python loop runs over time steps only. numpy int64 is exact here because
``quantize.py`` proves for every row that ``sum |c_j| max|v_j| + 2^(s-1)``
stays below 2**63 (the run checks each accumulator against that bound and
counts violations as ``overflow_count``, which must be 0). A float64 run
with the *quantized* coefficients isolates the roundoff noise (measured
``roundoff_meas_c``); a float64 run with the unquantized coefficients gives
the fixed-vs-float error.

Predicted roundoff noise (Mullis & Roberts 1976): every narrowing rounds
state ``i`` to its LSB ``q_i = 2^-f_x[i]``, modelled as white noise of
variance ``q_i^2/12`` injected into the error recursion ``e+ = F_k e + r``
(the same for both realizations: delta rounds the increment). The estimate's
variance in mode ``k`` is ``sum_i q_i^2/12 W_k[i, i]`` with the observability
Gramian ``W_k = F_k' W_k F_k + c' c`` of the *quantized* ``F_hat_k`` (``c``
selects the estimated state), plus ``q_T^2/12`` for the read-out
requantization to Q(f_T) when ``f_x[e] > f_T``. For the switched observer
the per-mode Gramians are **averaged with the fraction of time spent in each
mode** over the measurement window (dwell-weighted per-mode Gramians; valid
when dwells are long against the observer time constant, as here); the
worst single mode is reported too.

Points run on a ``concurrent.futures`` executor (processes by default, a
Dask ``distributed`` cluster with ``--scheduler``). A failing point
(infeasible region, coefficient overflow, uncertified) is a result row.
"""
from __future__ import annotations

import contextlib
import hashlib
import math
import os
import time
from concurrent.futures import Future, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ...errors import DesignError
from ...core.fixedpoint import INT32_MAX, INT32_MIN

#: realizations in grid order
REALIZATIONS = ("shift", "delta")
#: measured/predicted roundoff agreement the tests check (and the report
#: states) on the points where the white-noise model applies
ROUNDOFF_FACTOR = 2.0
#: ... namely where the sensor noise moves every state by >= this many LSBs
#: per step (``dither`` column: min_i |L_i| sigma_y / LSB_i, mode-averaged)
DITHER_MIN = 2.0
#: seconds to wait for a Dask scheduler (--scheduler)
SCHEDULER_TIMEOUT = 10

# Row fields, in CSV column order. Units in the names (_c = degC, _s = s).
FIELDS = (
    "point", "speed", "region", "realization", "coef_bits", "state_bits", "noise_c", "adc_bits",
    "status", "certified", "reason", "rho_design", "rho_hat", "spectral_radius", "pole_disp_max",
    "poles_in_region", "gain_max", "shift_mean", "error_bound_c", "sat_count", "overflow_count",
    "rms_c", "max_c", "rms_worst_set_c", "settle_mean_s", "settle_max_s", "unsettled", "switches",
    "ff_rms_c", "ff_max_c", "roundoff_pred_c", "roundoff_pred_worst_mode_c", "roundoff_meas_c",
    "roundoff_ratio", "dither", "noise_gain", "log_rms_c", "log_max_c", "log_ff_max_c",
    "code_bytes", "instr_per_step", "instr_max", "cycles_max", "flash_linked", "state_bytes",
    "adversarial_c",
)


# ============================================================== the grid
@dataclass(frozen=True)
class Grid:
    """What to sweep and how to measure.

    coef_bits, state_bits : word lengths [bits].
    speeds : factors applied to the configured region (all its poles scaled).
    realizations : subset of ("shift", "delta").
    noise : sensor noise standard deviations [degC] (white, Gaussian).
    adc_bits : ADC resolutions over the sensor range [bits]; 0 = none.
    datasets : simulated data sets per condition; steps : steps per set.
    mismatch : relative model error of the simulated plant (each unmeasured
        state's row of ``A_k``, ``B_k`` scaled by ``1 + U(-m, m)`` per mode:
        a heat-capacity error per node and mode).
    seed : master seed (data sets, noise).
    target_rms : [degC] the recommendation's error target.
    settle_band : [degC], settle_window_s : [s] settling: the moving
        average of the error over the window stays inside the band.
    dwell_s : (min, max) [s] of the simulated mode dwell times.
    chunk : points per task (one speed per task).
    cpu : Cortex-M target (cortex-m0plus | cortex-m3 | cortex-m4) for code
        size and emulated instructions per step (``pydesign.verify.target``; needs
        arm-none-eabi-gcc and unicorn, else a DesignError).
    """

    coef_bits: tuple = (8, 10, 12, 14, 16, 20, 24, 32)
    state_bits: tuple = (16, 24, 32)
    speeds: tuple = (0.25, 0.5, 1.0, 1.5, 2.0)
    realizations: tuple = REALIZATIONS
    noise: tuple = (0.1, 0.5)
    adc_bits: tuple = (10, 12)
    datasets: int = 3
    steps: int = 10_000
    mismatch: float = 0.05
    seed: int = 0
    target_rms: float = 1.0
    settle_band: float = 1.0
    settle_window_s: float = 2.0
    dwell_s: tuple = (20.0, 120.0)
    chunk: int = 16
    cpu: str | None = None

    def validate(self) -> "Grid":
        def ints(name, vals, lo, hi, zero=False):
            if not vals:
                raise DesignError(f"--{name}: empty list")
            for v in vals:
                if not isinstance(v, (int, np.integer)) or not (lo <= v <= hi or (zero and v == 0)):
                    raise DesignError(f"--{name}: {v} outside {lo}..{hi}" + (" (or 0)" if zero else ""))
            if len(set(vals)) != len(vals):
                raise DesignError(f"--{name}: repeated values {list(vals)}")

        def floats(name, vals, positive):
            if not vals:
                raise DesignError(f"--{name}: empty list")
            for v in vals:
                if not math.isfinite(v) or (v <= 0 if positive else v < 0) or v > 1e6:
                    raise DesignError(f"--{name}: {v} must be a finite number {'> 0' if positive else '>= 0'}")
            if len(set(vals)) != len(vals):
                raise DesignError(f"--{name}: repeated values {list(vals)}")

        ints("coef-bits", self.coef_bits, 4, 32)
        ints("state-bits", self.state_bits, 8, 32)
        ints("adc-bits", self.adc_bits, 2, 24, zero=True)
        floats("speeds", self.speeds, True)
        floats("noise", self.noise, False)
        bad = [r for r in self.realizations if r not in REALIZATIONS]
        if bad or not self.realizations or len(set(self.realizations)) != len(self.realizations):
            raise DesignError(f"--realizations: expected a list of {', '.join(REALIZATIONS)}, got "
                              f"{','.join(self.realizations)}")
        if not (isinstance(self.datasets, int) and 0 <= self.datasets <= 100):
            raise DesignError(f"--datasets: {self.datasets} outside 0..100")
        if not (isinstance(self.steps, int) and 100 <= self.steps <= 10_000_000):
            raise DesignError(f"--steps: {self.steps} outside 100..10000000")
        for name, v, lo, hi in (("mismatch", self.mismatch, 0.0, 0.9), ("target-rms", self.target_rms, 1e-9, 1e6),
                                ("settle-band", self.settle_band, 1e-9, 1e6),
                                ("settle-window", self.settle_window_s, 0.0, 1e6)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise DesignError(f"--{name}: {v} outside [{lo:g}, {hi:g}]")
        a, b = self.dwell_s
        if not (0 < a <= b < 1e7):
            raise DesignError(f"--dwell: need 0 < min <= max, got {a:g}, {b:g}")
        if not (isinstance(self.chunk, int) and 1 <= self.chunk <= 4096):
            raise DesignError(f"--chunk: {self.chunk} outside 1..4096")
        return self

    def points(self) -> list[tuple]:
        """All (speed, realization, coef_bits, state_bits) in grid order."""
        return [(s, r, c, w) for s in self.speeds for r in self.realizations
                for c in self.coef_bits for w in self.state_bits]

    def conditions(self) -> list[tuple]:
        """All (noise, adc_bits) in grid order."""
        return [(nz, a) for nz in self.noise for a in self.adc_bits]


def parse_list(text: str, kind=float, what: str = "list") -> tuple:
    """``"8,10,12"`` or ``"8:32:4"`` (inclusive range, ints) -> tuple."""
    try:
        if ":" in text:
            parts = [int(p) for p in text.split(":")]
            if len(parts) == 2:
                parts.append(1)
            a, b, st = parts
            if st <= 0 or b < a:
                raise ValueError
            return tuple(range(a, b + 1, st))
        return tuple(kind(p) for p in text.split(",") if p.strip() != "")
    except ValueError:
        raise DesignError(f"--{what}: cannot parse {text!r} (expected e.g. 8,12,16 or 8:32:4)") from None


# ================================================================ model
def scale_region(region: dict, factor: float) -> dict:
    """The spec region (dict) with every pole scaled by ``factor``: ellipse
    ``c, ra, rb``, disk ``center, radius``, half plane ``alpha``, each part of
    an intersection."""
    t = region["type"]
    if t == "ellipse":
        return {"type": t, "c": region["c"] * factor, "ra": region["ra"] * factor, "rb": region["rb"] * factor}
    if t == "disk":
        return {"type": t, "center": region["center"] * factor, "radius": region["radius"] * factor}
    if t == "halfplane":
        return {"type": t, "alpha": region["alpha"] * factor}
    if t == "intersection":
        return {"type": t, "parts": [scale_region(p, factor) for p in region["parts"]]}
    raise DesignError(f"region type {t!r} cannot be scaled")


def speed_spec(spec, factor: float, **fixed_point):
    """A validated copy of ``spec`` with the region scaled and optional
    ``[fixed_point]`` overrides."""
    from ...core import spec as _spec

    d = spec.model_dump()
    d["region"] = scale_region(d["region"], float(factor))
    d["fixed_point"].update(fixed_point)
    try:
        return _spec.Spec.model_validate(d)
    except Exception as e:  # pydantic ValidationError
        raise DesignError(f"speed {factor:g}: invalid scaled design: {str(e).splitlines()[0]}") from None


def region_label(spec, factor: float) -> str:
    from ...core import regions as _regions

    return _regions.region_from_dict(scale_region(spec.region.model_dump(), factor)).name


@dataclass(frozen=True)
class Group:
    """One observer speed: the design shared by all its points.

    speed : factor; region : label; ok : design feasible; error : why not.
    sampled, design : SampledModel, Design (None if not ok).
    bound : the guaranteed state bound (n,) [degC] of ``quantize.state_bounds``
        (design-only: computed once per speed, shared by its points).
    seconds : wall time of the design task.
    """

    speed: float
    region: str
    ok: bool
    error: str = ""
    sampled: object = None
    design: object = None
    bound: object = None
    seconds: float = 0.0


def design_group(spec_text: str, spec_name: str, speed: float) -> Group:
    """Design one speed (a worker task): LMI design + the state bound SDP."""
    from ...core import design as _design
    from ...core import discretize as _discretize
    from ...core import model as _model
    from ...core import quantize as _quantize
    from ...core import regions as _regions
    from ...core import spec as _spec

    t0 = time.perf_counter()
    spec = _spec.parse(spec_text, spec_name)
    label = region_label(spec, speed)
    try:
        sp = speed_spec(spec, speed)
        mdl = _model.build(sp)
        sampled = _discretize.discretize(mdl)
        d = sp.design
        des = _design.design(sampled, _regions.region_from_dict(sp.region.model_dump()), method=d.method,
                             objective=d.objective, margin=d.margin, solver=d.solver)
    except DesignError as e:
        return Group(speed, label, False, error=str(e), seconds=time.perf_counter() - t0)
    bound = _quantize.state_bounds(sampled, des, sp.fixed_point.state_bound)
    return Group(speed, label, True, sampled=sampled, design=des, bound=bound,
                 seconds=time.perf_counter() - t0)


def quantize_point(spec, group: Group, realization: str, coef_bits: int, state_bits: int):
    """Quantize + exactly certify one point of a feasible group. Returns
    ``(PipelineResult, None)`` or ``(None, reason)`` if quantization fails."""
    from ...core import certify as _certify
    from ...core import pipeline as _pipeline
    from ...core import quantize as _quantize

    sp = speed_spec(spec, group.speed, coef_bits=int(coef_bits), state_bits=int(state_bits),
                    realization=realization)
    sampled, des = group.sampled, group.design
    mdl = sampled.model
    heater_bits = [h.frac_bits for h in sp.thermal.heaters] if sp.thermal else \
        [s.frac_bits for s in sp.statespace.inputs]
    try:
        q = _quantize.quantize(sampled, des, sp.fixed_point, heater_bits, state_bound=group.bound)
    except DesignError as e:
        return None, str(e)
    cert = _certify.certify(q, des.P, mdl.mode_names, _quantize.input_box(mdl))
    h = hashlib.sha256(sp.model_dump_json().encode()).hexdigest()
    return _pipeline.PipelineResult(spec_hash=h, spec_name=sp.name, prefix=sp.c.prefix, model=mdl,
                                    sampled=sampled, design=des, quantized=q, certificate=cert), None


def build_point(config, speed: float, realization: str, coef_bits: int, state_bits: int):
    """Independent rebuild of one sweep point from the design file through
    ``pipeline.run`` (a fresh design; used to re-check a recommendation)."""
    from ...core import pipeline as _pipeline
    from ...core import spec as _spec

    spec, h = _spec.load(config)
    sp = speed_spec(spec, speed, coef_bits=int(coef_bits), state_bits=int(state_bits),
                    realization=realization)
    return _pipeline.run(sp, hashlib.sha256((h + repr((speed, realization, coef_bits, state_bits))).encode())
                         .hexdigest(), Path(config).name)


# ============================================================= data sets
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
    from .. import plant as _plant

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
    return Truth(name=f"sim{index}", modes=modes, u=run.u, y_clean=run.y + amb,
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


# ====================================================== the batch engine
@dataclass(frozen=True)
class BatchRun:
    """Result of :func:`simulate_batch` for P points x B trajectories.

    est : (P, B, K) int64, estimates in Q(f_T) before each step (bit-exact
        with ``reference.run_fixed`` / the generated C).
    est_q : (P, B, K) float64 [degC], float64 run of the quantized
        coefficients on the same integer inputs (no rounding of states).
    est_f : (B, K) float64 [degC] or None, float64 run of the unquantized
        observer ``(F, G)`` on the physical inputs (``reference.run_float``).
    sat : (P, B) int, state saturations (init included) = the C sat_count.
    overflow : (P, B) int, accumulators above their proven bound (0).
    x_final : (P, B, n) int64, state after the last step.
    """

    est: np.ndarray
    est_q: np.ndarray
    est_f: np.ndarray | None
    sat: np.ndarray
    overflow: np.ndarray
    x_final: np.ndarray


def simulate_batch(qs, modes: np.ndarray, w: np.ndarray, y0: np.ndarray, F=None, G=None,
                   w_phys: np.ndarray | None = None, y0_phys: np.ndarray | None = None,
                   block: int = 128) -> BatchRun:
    """Bit-exact integer model of ``init`` + K ``step`` calls for every
    point ``qs[p]`` (``quantize.Quantized``, same model and input formats)
    and every trajectory ``b``, vectorized across both; the Python loop is
    over time steps only.

    modes (B, K) valid mode ids;  w (B, K, m + 2) int64 operand inputs
    ``[u, y, a]`` (:func:`int_inputs`), or (P, B, K, m + 2) when the points'
    heater formats differ;  y0 (B,) int64 first reading.
    F (M, n, n), G (M, n, m + 2), w_phys (B, K, m + 2), y0_phys (B,):
    optional unquantized float reference (physical inputs).

    Exactness: every partial sum is bounded by ``acc_bound`` < 2**63
    (``quantize.py``), so int64 products and sums equal the C's."""
    from ...core.reference import init_state

    q0 = qs[0]
    P = len(qs)
    B, K = modes.shape
    n, M = q0.n_states, q0.n_modes
    per_point = w.ndim == 4
    for q in qs:
        fu, fu0 = (() if per_point else tuple(q.f_u)), (() if per_point else tuple(q0.f_u))
        if (q.n_states, q.n_modes, q.f_T, fu, q.ambient_runtime, q.ambient_const,
                q.estimate_index) != (n, M, q0.f_T, fu0, q0.ambient_runtime, q0.ambient_const,
                                      q0.estimate_index):
            raise ValueError("simulate_batch: points must share the model and input formats")
    W4 = w if per_point else w[None]                                   # (P or 1, B, K, nw)
    if modes.size and (modes.min() < 0 or modes.max() >= M):
        raise ValueError("simulate_batch: invalid mode ids")
    coef = np.stack([q.coef for q in qs]).astype(np.int64)              # (P, M, n, nv)
    Cx, Cu = coef[..., :n], coef[..., n:]
    shift = np.stack([q.shift for q in qs]).astype(np.int64)            # (P, M, n)
    bias = np.left_shift(np.int64(1), shift - 1)
    accb = np.array([[[int(v) for v in row] for row in q.acc_bound] for q in qs], dtype=np.int64)
    dm = np.array([q.realization == "delta" for q in qs], dtype=np.int64)[:, None, None]
    dmf = dm.astype(float)
    ws = np.array([q.state_width for q in qs], dtype=np.int64)
    lo = (-(np.int64(1) << (ws - 1)))[:, None, None]
    hi = ((np.int64(1) << (ws - 1)) - 1)[:, None, None]
    # exact dyadic coefficient values (the state columns hold F - I for delta)
    Wq = np.stack([np.ldexp(q.coef.astype(float), (q.fv[None, None, :] - q.f_x[None, :, None]
                                                    - q.shift[:, :, None]).astype(np.int64)) for q in qs])
    Wqx, Wqu = Wq[..., :n], Wq[..., n:]
    fv_in = np.stack([q.fv[n:] for q in qs]) if per_point else q0.fv[n:][None]   # (P or 1, nw)
    wq = np.ldexp(W4.astype(float), -fv_in[:, None, None, :].astype(np.int64))    # exact
    nw = W4.shape[3]
    e = q0.estimate_index
    fe = np.array([int(q.f_x[e]) for q in qs], dtype=np.int64)
    dd = fe - q0.f_T
    dpos, dneg = np.maximum(dd, 0)[:, None, None], np.maximum(-dd, 0)[:, None, None]
    rb = np.where(dpos > 0, np.left_shift(np.int64(1), np.maximum(dpos - 1, 0)), 0)
    lim = np.left_shift(np.int64(1), 62 - np.minimum(dneg, 62))

    def readout(xe):                                   # requantize(x_e, f_x[e], f_T, 32)
        r = (xe + rb) >> dpos
        r = np.clip(r, -lim, lim - 1) << dneg
        return np.clip(r, INT32_MIN, INT32_MAX)

    X = np.empty((P, B, n), dtype=np.int64)
    sat0 = np.zeros((P, B), dtype=np.int64)
    for p, q in enumerate(qs):
        for b in range(B):
            X[p, b], sat0[p, b] = init_state(q, int(y0[b]))
    fx = np.stack([q.f_x for q in qs]).astype(np.int64)[:, None, :]
    Xq = np.ldexp(X.astype(float), -fx)
    xe = np.empty((K, P, B), dtype=np.int64)          # x_e before each step
    est_q = np.empty((K, P, B))
    sat = np.zeros((P, B, n), dtype=np.int64)
    ovf = np.zeros((P, B, n), dtype=np.int64)
    any_delta = bool(dm.any())
    use_f = F is not None
    if use_f:
        Xf = np.repeat(np.asarray(y0_phys, float)[:, None], n, axis=1)
        est_f = np.empty((K, B))
        F = np.asarray(F, float)
        G = np.asarray(G, float)
    # Block layout (Kb, P, B, ...): the per-step slices are contiguous.
    for k0 in range(0, K, block):
        k1 = min(K, k0 + block)
        mb = modes[:, k0:k1].T                                          # (Kb, B)
        Ax = np.ascontiguousarray(Cx.transpose(1, 0, 2, 3)[mb])          # (Kb, B, P, n, n)
        Ax = np.ascontiguousarray(Ax.transpose(0, 2, 1, 3, 4))           # (Kb, P, B, n, n)
        tp = lambda a: np.ascontiguousarray(a.transpose(1, 0, 2)[mb].transpose(0, 2, 1, 3))  # noqa: E731
        Ub = tp(bias)                                                   # (Kb, P, B, n)
        Uq = np.zeros(Ub.shape)
        wk = W4[:, :, k0:k1].transpose(2, 0, 1, 3)                      # (Kb, P or 1, B, nw)
        wqk = wq[:, :, k0:k1].transpose(2, 0, 1, 3)
        for j in range(nw):
            Ub += tp(Cu[..., j]) * wk[..., j, None]
            Uq += tp(Wqu[..., j]) * wqk[..., j, None]
        Sb = tp(shift)
        ABb = tp(accb)
        Aq = np.ascontiguousarray(Wqx.transpose(1, 0, 2, 3)[mb].transpose(0, 2, 1, 3, 4))
        if use_f:
            Af = F[mb]                                                  # (Kb, B, n, n)
            Uf = np.zeros((k1 - k0, B, n))
            wpk = w_phys[:, k0:k1].transpose(1, 0, 2)
            for j in range(nw):
                Uf += G[..., j][mb] * wpk[:, :, None, j]
        for kk in range(k1 - k0):
            k = k0 + kk
            xe[k] = X[:, :, e]
            est_q[k] = Xq[:, :, e]
            acc = np.matmul(Ax[kk], X[..., None])[..., 0]
            acc += Ub[kk]
            ovf += np.abs(acc) > ABb[kk]
            Xn = acc >> Sb[kk]
            if any_delta:
                Xn += X * dm
            X = np.minimum(np.maximum(Xn, lo), hi)
            sat += X != Xn
            Xqn = np.einsum("pbij,pbj->pbi", Aq[kk], Xq) + Uq[kk]
            if any_delta:
                Xqn += Xq * dmf
            Xq = Xqn
            if use_f:
                est_f[k] = Xf[:, e]
                Xf = np.einsum("bij,bj->bi", Af[kk], Xf) + Uf[kk]
    est = readout(xe.transpose(1, 2, 0))
    return BatchRun(est=est, est_q=est_q.transpose(1, 2, 0), est_f=est_f.T if use_f else None,
                    sat=sat0 + sat.sum(-1), overflow=ovf.sum(-1), x_final=X)


# ====================================================== point analysis
def _match_poles(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance between two pole sets, optimally paired."""
    from scipy.optimize import linear_sum_assignment

    D = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(D)
    return float(D[r, c].max())


def roundoff_per_mode(q) -> tuple[np.ndarray, float]:
    """Mullis-Roberts: predicted variance [degC^2] of the estimate from the
    state roundoff in each mode (M,) -- ``sum_i q_i^2/12 W_k[i,i]`` with the
    observability Gramian of ``(F_hat_k, c)`` -- and the read-out
    requantization variance (added to every mode). inf if ``F_hat_k`` is
    not stable."""
    from scipy.linalg import solve_discrete_lyapunov

    n, e = q.n_states, q.estimate_index
    lsb2 = np.ldexp(1.0, -2 * q.f_x.astype(int)) / 12.0
    c = np.zeros((n, n))
    c[e, e] = 1.0
    out = np.empty(q.n_modes)
    for k in range(q.n_modes):
        Fh = q.F_hat[k]
        if np.max(np.abs(np.linalg.eigvals(Fh))) >= 1.0:
            out[k] = np.inf
            continue
        W = solve_discrete_lyapunov(Fh.T, c)
        out[k] = float(lsb2 @ np.diag(W))
    ro = 2.0 ** (-2 * q.f_T) / 12.0 if q.f_x[e] > q.f_T else 0.0
    return out, ro


def noise_gain_per_mode(F: np.ndarray, Lcol: np.ndarray, e: int) -> np.ndarray:
    """Std of the estimate per unit white sensor noise, per mode (M,):
    ``sqrt(X_k[e, e])``, ``X_k = F_k X_k F_k' + L_k L_k'``."""
    from scipy.linalg import solve_discrete_lyapunov

    out = []
    for k in range(len(F)):
        Lk = Lcol[k][:, None]
        X = solve_discrete_lyapunov(F[k], Lk @ Lk.T)
        out.append(math.sqrt(max(float(X[e, e]), 0.0)))
    return np.array(out)


def _poles(A: np.ndarray) -> list:
    ev = np.linalg.eigvals(A)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    return [[float(z.real), float(z.imag)] for z in ev]


def _settling(err: np.ndarray, modes: np.ndarray, Ts: float, band: float, win: int):
    """Settling after the start and after each mode switch, vectorized over
    points. err (P, L) error [degC], modes (L,). The error is smoothed by a
    trailing moving average of ``win`` samples; a segment settles at the
    first time after which it stays within ``band`` until the segment ends.
    Returns (times (P, S) [s], unsettled (P, S) bool) for S segments."""
    P, L = err.shape
    if win > 1:
        cs = np.cumsum(np.concatenate([np.zeros((P, 1)), err], axis=1), axis=1)
        idx = np.arange(1, L + 1)
        lo = np.maximum(idx - win, 0)
        sm = (cs[:, idx] - cs[:, lo]) / (idx - lo)
    else:
        sm = err
    out = np.abs(sm) > band
    starts = np.concatenate([[0], np.flatnonzero(np.diff(modes) != 0) + 1])
    ends = np.concatenate([starts[1:], [L]])
    times = np.empty((P, len(starts)))
    uns = np.empty((P, len(starts)), dtype=bool)
    for s_i, (a, b) in enumerate(zip(starts, ends)):
        seg = out[:, a:b]
        anyo = seg.any(axis=1)
        last = (b - a) - 1 - np.argmax(seg[:, ::-1], axis=1)
        times[:, s_i] = np.where(anyo, (last + 1) * Ts, 0.0)
        uns[:, s_i] = seg[:, -1]
    return times, uns


def _finite_or_none(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def run_chunk(spec_text: str, spec_name: str, group: Group, points: list, traj: Trajectories | None,
              log_traj: Trajectories | None, grid: Grid) -> dict:
    """A worker task: quantize, certify and simulate a chunk of points of one
    speed on the simulated data sets ``traj`` and the logs ``log_traj``.
    Returns {"rows": [...], "points": [...], "seconds": float, "sim_steps": int}."""
    from ...core import spec as _spec

    t0 = time.perf_counter()
    spec = _spec.parse(spec_text, spec_name)
    conds = grid.conditions()
    rows, pinfo = [], []

    def base(pt, pid):
        s, r, c, w = pt
        return {"point": pid, "speed": s, "region": group.region, "realization": r, "coef_bits": c,
                "state_bits": w}

    def fail_rows(pt, pid, status, reason, extra=None):
        for nz, adc in conds:
            row = dict.fromkeys(FIELDS)
            row.update(base(pt, pid))
            row.update({"noise_c": nz, "adc_bits": adc, "status": status, "certified": False,
                        "reason": reason})
            row.update(extra or {})
            rows.append(row)

    if not group.ok:
        for pid, pt in points:
            fail_rows(pt, pid, "infeasible", group.error)
            pinfo.append({"point": pid, "speed": pt[0], "realization": pt[1], "coef_bits": pt[2],
                          "state_bits": pt[3], "status": "infeasible"})
        return {"rows": rows, "points": pinfo, "seconds": time.perf_counter() - t0, "sim_steps": 0}

    des, sampled = group.design, group.sampled
    mdl = sampled.model
    Ts = mdl.Ts
    ok = []
    for pid, pt in points:
        res, why = quantize_point(spec, group, pt[1], pt[2], pt[3])
        if res is None:
            fail_rows(pt, pid, "quantize_failed", why, {"rho_design": des.rho})
            pinfo.append({"point": pid, "speed": pt[0], "realization": pt[1], "coef_bits": pt[2],
                          "state_bits": pt[3], "status": "quantize_failed"})
            continue
        ok.append((pid, pt, res))
    if not ok:
        return {"rows": rows, "points": pinfo, "seconds": time.perf_counter() - t0, "sim_steps": 0}

    qs = [r.quantized for _, _, r in ok]
    fT = qs[0].f_T
    sim_steps = 0

    def run_on(tr):
        w, y0 = int_inputs(qs[0], tr)
        if any(tuple(q.f_u) != tuple(qs[0].f_u) for q in qs):   # per-point heater formats (quantize chooses them)
            w = np.stack([int_inputs(q, tr)[0] for q in qs])
        wphys = np.concatenate([tr.u, tr.y[..., None], tr.ambient[..., None]], axis=2)
        run = simulate_batch(qs, tr.modes, w, y0, F=qs[0].F, G=qs[0].G, w_phys=wphys, y0_phys=tr.y[:, 0])
        valid = np.arange(tr.K)[None, :] < tr.length[:, None]           # (B, K)
        return run, np.ldexp(run.est.astype(float), -fT), valid         # est (P, B, K) degC

    if traj is not None:
        run, est, valid = run_on(traj)
        sim_steps += len(qs) * int(traj.length.sum())
        K = traj.K
        # roundoff measurement window: the error recursion starts at 0 (same
        # initial state) and reaches its stationary variance after a few time
        # constants of rho^2
        rho = max(des.rho, 1e-9)
        skip = int(min(K // 2, math.ceil(5.0 / max(2.0 * (1.0 - rho), 1e-9))))
        win_mask = valid & (np.arange(K)[None, :] >= skip)
    if log_traj is not None:
        lrun, lest, lvalid = run_on(log_traj)
        sim_steps += len(qs) * int(log_traj.length.sum())
        lmask = lvalid & ~np.isnan(log_traj.theta)
    e_i = mdl.estimate_index
    gains = noise_gain_per_mode(qs[0].F, qs[0].G[:, :, mdl.n_inputs], e_i)
    M = mdl.n_modes
    win = max(1, int(round(grid.settle_window_s / Ts)))

    for p, (pid, pt, res) in enumerate(ok):
        q, cert = res.quantized, res.certificate
        disp, sr, inreg = 0.0, 0.0, True
        pf, ph = [], []
        for k in range(M):
            a, b = np.linalg.eigvals(q.F[k]), np.linalg.eigvals(q.F_hat[k])
            disp = max(disp, _match_poles(a, b))
            sr = max(sr, float(np.max(np.abs(b))))
            inreg = inreg and bool(np.all(des.z_region.contains(b)))
            pf.append(_poles(q.F[k]))
            ph.append(_poles(q.F_hat[k]))
        pinfo.append({"point": pid, "speed": pt[0], "realization": pt[1], "coef_bits": pt[2],
                      "state_bits": pt[3], "status": "certified" if cert.certified else "uncertified",
                      "poles_float": pf, "poles_hat": ph,
                      "f_x": [int(v) for v in q.f_x], "shift": q.shift.tolist()})
        var_k, var_ro = roundoff_per_mode(q)
        # mean right shift of the rows = their resolution in bits; the delta
        # form raises it only where the state coefficients set the shift
        shift_mean = float(np.mean(q.shift))
        # log metrics (the same for every condition)
        lg = {"log_rms_c": None, "log_max_c": None, "log_ff_max_c": None}
        if log_traj is not None:
            lerr = lest[p] - log_traj.theta
            if lmask.any():
                lg["log_rms_c"] = float(np.sqrt(np.mean(lerr[lmask] ** 2)))
                lg["log_max_c"] = float(np.max(np.abs(lerr[lmask])))
            lg["log_ff_max_c"] = float(np.max(np.abs((lest[p] - lrun.est_f)[lvalid])))
        if traj is not None:
            err = est[p] - traj.theta                                   # (B, K)
            ff = est[p] - run.est_f
            ro = est[p] - run.est_q[p]
        for ci, (nz, adc) in enumerate(conds):
            bs = np.flatnonzero(traj.cond == ci) if traj is not None else np.array([], int)
            row = dict.fromkeys(FIELDS)
            row.update(base(pt, pid))
            row.update({"noise_c": nz, "adc_bits": adc,
                        "status": "certified" if cert.certified else "uncertified",
                        "certified": bool(cert.certified), "reason": "; ".join(cert.reasons),
                        "rho_design": des.rho, "rho_hat": cert.rho_hat, "spectral_radius": sr,
                        "pole_disp_max": disp, "poles_in_region": inreg,
                        "gain_max": float(np.max(np.abs(des.L))), "shift_mean": shift_mean,
                        "error_bound_c": cert.estimate_error_bound,
                        "adversarial_c": _finite_or_none(cert.adversarial_error)})
            row.update(lg)
            if bs.size:
                vm = valid[bs]
                eb = err[bs]
                row["sat_count"] = int(run.sat[p, bs].sum())
                row["overflow_count"] = int(run.overflow[p, bs].sum())
                row["rms_c"] = float(np.sqrt(np.mean(eb[vm] ** 2)))
                row["max_c"] = float(np.max(np.abs(eb[vm])))
                row["rms_worst_set_c"] = float(max(np.sqrt(np.mean(eb[i][vm[i]] ** 2)) for i in range(len(bs))))
                tms, uns = [], []
                for i, b in enumerate(bs):
                    L_ = int(traj.length[b])
                    t_, u_ = _settling(eb[i:i + 1, :L_], traj.modes[b, :L_], Ts, grid.settle_band, win)
                    tms.append(t_[0])
                    uns.append(u_[0])
                tms, uns = np.concatenate(tms), np.concatenate(uns)
                row["settle_mean_s"] = float(np.mean(tms))
                row["settle_max_s"] = float(np.max(tms))
                row["unsettled"] = int(uns.sum())
                row["switches"] = int(len(tms))
                row["ff_rms_c"] = float(np.sqrt(np.mean(ff[bs][vm] ** 2)))
                row["ff_max_c"] = float(np.max(np.abs(ff[bs][vm])))
                wm = win_mask[bs]
                row["roundoff_meas_c"] = float(np.sqrt(np.mean(ro[bs][wm] ** 2)))
                cnt = np.bincount(traj.modes[bs][wm], minlength=M).astype(float)
                frac = cnt / cnt.sum()
                used = frac > 0
                pred = float(np.sum(frac[used] * var_k[used])) + var_ro
                row["roundoff_pred_c"] = math.sqrt(pred)
                row["roundoff_pred_worst_mode_c"] = math.sqrt(float(np.max(var_k)) + var_ro)
                row["roundoff_ratio"] = (row["roundoff_meas_c"] / row["roundoff_pred_c"]
                                         if row["roundoff_pred_c"] > 0 and math.isfinite(row["roundoff_pred_c"])
                                         else None)
                row["noise_gain"] = float(np.sqrt(np.sum(frac[used] * gains[used] ** 2)))
                # white-noise condition of the roundoff model: the sensor noise
                # (plus the ADC's LSB^2/12) moves every state by many LSBs per step
                adc_lsb = (mdl.sensor.hi - mdl.sensor.lo) / 2.0 ** adc if adc else 0.0
                sig = math.sqrt(nz ** 2 + adc_lsb ** 2 / 12.0)
                lk = np.abs(q.G[:, :, mdl.n_inputs])                        # (M, n) gains on y
                lbar = (frac[:, None] * lk).sum(0)
                row["dither"] = float(np.min(lbar * sig / np.ldexp(1.0, -q.f_x.astype(int))))
            rows.append(row)
    if grid.cpu:
        _target_costs(ok, rows, grid.cpu)
    for row in rows:
        for k, v in row.items():
            row[k] = _finite_or_none(v)
    return {"rows": rows, "points": pinfo, "seconds": time.perf_counter() - t0, "sim_steps": sim_steps}


def check_cpu(cpu: str) -> str:
    """The canonical CPU name for ``--cpu``, or DesignError (unknown CPU, or
    the cross compiler / emulator missing: asked-for figures are not
    silently left out)."""
    from ...verify import target

    c = target.get_cpu(cpu)
    if c.name not in target.FIXED_CPUS:
        raise DesignError(f"--cpu {cpu}: the sweep measures the fixed-point build; "
                          f"choose one of {', '.join(target.FIXED_CPUS)}")
    why = target.toolchain_missing() or target.emulator_missing()
    if why:
        raise DesignError(f"--cpu {cpu}: {why}")
    return c.name


def _target_costs(ok, rows, cpu: str) -> None:
    """Flash bytes (text + rodata, libgcc helpers linked in) and mean
    instructions per step (500 emulated in-range steps) on ``cpu``
    (``pydesign.verify.target``). A point whose C does not cross-build keeps
    empty cost columns (its row is still a result)."""
    import tempfile

    from ...codegen import emit
    from ...verify import target
    from ...verify.check import random_trajectories

    by_point = {}
    for pid, pt, res in ok:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "obs"
            emit.write(res, out, allow_uncertified=True)
            try:
                tb = target.build(out, cpu, work_dir=Path(tmp) / "tgt")
            except DesignError:
                continue
            size = target.size_report(tb, measure_stack=False)
            doc = tb.doc
            y0, modes, u, y = random_trajectories(doc, 500, seed=1)[0]
            modes = np.where(modes < len(doc["modes"]), modes, 0)   # valid modes only
            pil = target.PilObserver(tb)
            cost = pil.step_cost(y0, modes, u, y).summary()
            sat = pil.step_cost(*target.saturating_trajectory(doc)).summary()
            by_point[pid] = {"code_bytes": int(size.flash), "instr_per_step": float(cost["mean"]),
                             "instr_max": int(max(cost["max"], sat["max"])),
                             "cycles_max": int(max(cost["cycles_max"], sat["cycles_max"])),
                             "flash_linked": int(size.flash_linked), "state_bytes": size.state_size}
    for row in rows:
        c = by_point.get(row["point"])
        if c:
            row.update(c)


# ========================================================= orchestration
class SerialExecutor:
    """A ``concurrent.futures``-style executor that runs each task at
    submission, in this process (``--workers 1``)."""

    def submit(self, fn, *args, **kw):
        f = Future()
        try:
            f.set_result(fn(*args, **kw))
        except BaseException as e:  # noqa: BLE001 - delivered through the future
            f.set_exception(e)
        return f

    def shutdown(self, wait=True):
        pass


@contextlib.contextmanager
def executor_for(scheduler: str | None, workers: int | None):
    """Yield ``(executor, kind, put)``: a Dask client executor for
    ``tcp://HOST:PORT``, else a process pool (``workers`` processes, default
    the CPU count), or a serial in-process executor for ``workers == 1``.
    ``put(obj)`` ships a large argument once (Dask: scatter)."""
    if scheduler:
        if not scheduler.startswith(("tcp://", "tls://")):
            raise DesignError(f"--scheduler: expected tcp://HOST:PORT, got {scheduler!r}")
        try:
            from dask.distributed import Client
        except ImportError:
            raise DesignError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT, set_as_default=False)
        except Exception as e:  # OSError / TimeoutError from the comm layer
            raise DesignError(f"cannot connect to the Dask scheduler at {scheduler}: "
                              f"{type(e).__name__}: {e}") from None
        try:
            ex = client.get_executor(pure=False)
            yield ex, f"dask {scheduler} ({len(client.scheduler_info()['workers'])} workers)", \
                lambda obj: obj if obj is None else client.scatter(obj, broadcast=True)
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    if n <= 1:
        yield SerialExecutor(), "serial (in process)", lambda obj: obj
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    ex = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context(method))
    try:
        yield ex, f"{n} local processes", lambda obj: obj
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


@dataclass
class SweepResult:
    """Everything the report needs. ``rows`` and ``points`` are plain dicts
    (JSON-ready); ``groups`` maps speed -> Group."""

    config: str
    spec_text: str
    spec_name: str
    grid: Grid
    rows: list
    points: list
    groups: dict
    traj: Trajectories | None
    model: object
    log_traj: Trajectories | None = None
    meta: dict = field(default_factory=dict)
    recommendation: dict | None = None
    verification: dict | None = None


def _chunks(grid: Grid, load: int) -> list:
    """Deterministic split of the points into tasks (one speed per task):
    at most ``grid.chunk`` points and ~200 MB of traces each (``load`` =
    trajectory-steps per point); independent of the executor, so every
    executor computes the very same batches."""
    mem = max(1, int(2e8 // max(1, load * 24)))
    size = max(1, min(grid.chunk, mem))
    pts = list(enumerate(grid.points()))
    out = []
    for s in grid.speeds:
        sel = [(i, p) for i, p in pts if p[0] == s]
        for a in range(0, len(sel), size):
            out.append((s, sel[a:a + size]))
    return out


def run_sweep(config, grid: Grid, data=(), scheduler: str | None = None, workers: int | None = None,
              progress: bool = True, verify: bool = True, console=None) -> SweepResult:
    """Run the whole sweep (see the module docstring); returns a
    :class:`SweepResult` (nothing is written)."""
    from .. import data as _data
    from ...core import model as _model
    from ...core import spec as _spec

    grid.validate()
    if grid.cpu:
        grid = replace(grid, cpu=check_cpu(grid.cpu))
    t_all = time.perf_counter()
    spec, h = _spec.load(config)
    spec_text = Path(config).read_text(encoding="utf-8")
    name = Path(config).name
    mdl = _model.build(spec)
    for r in grid.realizations:  # the spec options must accept every grid value
        speed_spec(spec, 1.0, realization=r)
    logs = []
    for p in data:
        lg = _data.load_log(p, [s.name for s in mdl.inputs], mdl.ambient_value)
        bad = np.unique(lg.mode[lg.mode >= mdl.n_modes])
        if bad.size:
            raise DesignError(f"{lg.name}: mode ids {bad.tolist()} not in the model "
                              f"(0..{mdl.n_modes - 1}: {', '.join(mdl.mode_names)})")
        logs.append(lg)
    if grid.datasets == 0:
        if not logs:
            raise DesignError("nothing to simulate: --datasets 0 and no --data logs")
        grid = replace(grid, noise=(0.0,), adc_bits=(0,))   # logs carry their own noise and ADC
    traj = make_trajectories(mdl, grid)
    log_traj = log_trajectories(logs)
    load = sum(t.B * t.K for t in (traj, log_traj) if t is not None)
    n_pts = len(grid.points())
    n_rows = n_pts * len(grid.conditions())
    groups, rows, points = {}, [], []
    sim_steps, t_tasks = 0, 0.0
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = console or Console(stderr=True)
    with executor_for(scheduler, workers) as (ex, kind, put):
        tasks = _chunks(grid, load)
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, disable=not progress, transient=False) as bar:
            t_design = bar.add_task("design (one per speed)", total=len(grid.speeds))
            futs = {ex.submit(design_group, spec_text, name, s): s for s in grid.speeds}
            for f in as_completed(futs):
                g = f.result()
                groups[g.speed] = g
                bar.advance(t_design)
            t_pts = bar.add_task("points x conditions", total=n_rows)
            traj_ref, log_ref = put(traj), put(log_traj)
            futs = {ex.submit(run_chunk, spec_text, name, groups[s], pts, traj_ref, log_ref, grid): i
                    for i, (s, pts) in enumerate(tasks)}
            for f in as_completed(futs):
                out = f.result()
                rows.extend(out["rows"])
                points.extend(out["points"])
                sim_steps += out["sim_steps"]
                t_tasks += out["seconds"]
                bar.advance(t_pts, len(out["rows"]))
    rows.sort(key=lambda r: (r["point"], grid.conditions().index((r["noise_c"], r["adc_bits"]))))
    points.sort(key=lambda p: p["point"])
    wall = time.perf_counter() - t_all
    res = SweepResult(config=str(config), spec_text=spec_text, spec_name=name, grid=grid, rows=rows,
                      points=points, groups=groups, traj=traj, log_traj=log_traj, model=mdl)
    res.meta = {
        "executor": kind, "points": n_pts, "rows": n_rows,
        "trajectories": sum(t.B for t in (traj, log_traj) if t is not None),
        "steps_per_set": grid.steps, "logs": [lg.name for lg in logs], "spec_hash": h,
        "design_seconds": {str(s): groups[s].seconds for s in grid.speeds},
        "wall_seconds_sweep": wall, "task_seconds": t_tasks, "sim_steps": sim_steps,
        "gramian": "dwell-weighted per-mode observability Gramians of the quantized F_hat_k "
                   "(plus the read-out requantization)",
        "cpu": grid.cpu,
    }
    from .recommend import recommend, verify_recommendation  # noqa: the recommendation reads SweepResult

    res.recommendation = recommend(rows, grid)
    if verify and res.recommendation and res.recommendation.get("config"):
        res.verification = verify_recommendation(res)
    res.meta["wall_seconds"] = time.perf_counter() - t_all
    return res


def _nominal(res: SweepResult) -> dict:
    g = res.grid
    rec = (res.recommendation or {}).get("config") or {}
    return {"speed": rec.get("speed", 1.0 if 1.0 in g.speeds else g.speeds[len(g.speeds) // 2]),
            "state_bits": rec.get("state_bits", max(g.state_bits)),
            "adc_bits": rec.get("adc_bits", g.adc_bits[-1]),
            "noise_c": max(g.noise)}


def _rows(res, **kw):
    return [r for r in res.rows if all(r[k] == v for k, v in kw.items())]
