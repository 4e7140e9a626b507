"""Stage 0 -- identify: gray-box fit of the thermal RC network to logs.

The paper (section IV-A) picks the number of nodes N by trial and error and
then fits the physical parameters of eq. (4)-(5) to measured data. This
module does that with ``scipy.optimize.least_squares``:

* parameters: capacities C_i [J/K], losses R_ii [W/K], conductances R_ij
  [W/K], heater gains [1], sensor lag T [s] and per-mode overrides of chosen
  ones; all positive, fitted as logarithms within bounds (x1e-3 .. x1e3 of
  the start); hot-start logs add their initial node deviations [K];
* simulation: exact ZOH per mode on the log's mode/u sequence, in modal
  coordinates of the symmetrizable network (``Cap^-1/2 K Cap^-1/2``), so
  each segment of constant mode is N+1 first-order IIR filters
  (``scipy.signal.lfilter``), sampled in closed form (no expm): a few ms
  per evaluation for 2 x 10^4 samples, a 3-node fit in seconds;
* residuals [K]: the thermocouple ``theta_true_c`` against node 0 and the
  thermistor ``y_sensor_c`` against the sensor state (``use_truth=False``:
  the sensor only);
* uncertainty: ``cov = s^2 (J^T J)^-1`` in the log-parameters (relative
  std); a parameter the data cannot pin down is refused (DesignError),
  except a loss/conductance fitted to ~0, which is fixed at 0 ("pruned").

Scale: from temperatures alone only ``gain/C`` is visible (scaling all C, R
and gains by one factor leaves the outputs unchanged), so the heater gains
of the template are kept fixed by default and set the energy scale.

Parameter names: ``C.<node>``, ``loss.<node>``, ``g.<a>-<b>``,
``gain.<heater>``, ``T`` and per-mode overrides ``<mode>.C.<node>``,
``<mode>.loss.<node>``, ``<mode>.g.<a>-<b>``, ``<mode>.gain.<heater>``.
"""
from __future__ import annotations

import contextlib
import ctypes
import math
import os
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from scipy.optimize import least_squares

from ..core import model as _model, spec as _spec
from ..atomic import atomic_file
from . import plant as _plant
from .data import Log, load_log
from .toml_writer import document as _toml
from ..errors import DesignError

REL_STD_MAX = 0.5        # refuse a parameter whose relative 1-sigma exceeds this
COLD_TOL_K = 5.0         # |first reading - ambient| below this: cold start
MAX_AUTO_NODES = 4
X0_FIT_S = 120.0         # simulate(): hot-start states fitted to the first 120 s of y
PARSIMONY = 0.02         # nodes="auto": a smaller N within 2 % of the best validation RMS wins
_FACTOR = math.log(1e3)  # log-parameter bounds: start x 1e-3 .. x 1e3
_X0_BOUNDS = (-100.0, 600.0)


@contextlib.contextmanager
def _blas_single_thread():
    """Run the fit with single-threaded OpenBLAS (as threadpoolctl would):
    least_squares factorizes tall (10^4 x P) Jacobians every iteration and
    multi-threaded BLAS is several times slower for those on a loaded
    machine. Restores the previous setting; a no-op where unsupported."""
    libs = []
    try:
        with open("/proc/self/maps") as fh:
            paths = {ln.split()[-1] for ln in fh
                     if "openblas" in ln.lower() and ln.rstrip().endswith(".so")}
        for path in sorted(paths):
            lib = ctypes.CDLL(path)
            for pre, suf in (("scipy_openblas", "64_"), ("scipy_openblas", ""),
                             ("openblas", "64_"), ("openblas", "")):
                get, set_ = f"{pre}_get_num_threads{suf}", f"{pre}_set_num_threads{suf}"
                if hasattr(lib, get) and hasattr(lib, set_):
                    libs.append((getattr(lib, set_), int(getattr(lib, get)())))
                    break
        for set_, _ in libs:
            set_(1)
    except Exception:  # pragma: no cover - platform without /proc or symbols
        pass
    try:
        yield
    finally:
        for set_, old in libs:
            try:
                set_(old)
            except Exception:  # pragma: no cover
                pass


@dataclass(frozen=True)
class IdentResult:
    """Result of :func:`identify`.

    params : name -> value of every network parameter (fitted or fixed), in
        the units of the TOML schema (J/K, W/K, 1, s).
    std : name -> absolute 1-sigma std of the fitted parameters (same unit),
        from ``cov = s^2 (J^T J)^-1``; optimistic when residuals are
        correlated (see ``messages``).
    rel_std : name -> relative 1-sigma std (std / value) of the fitted ones.
    rms_per_log : log name -> {"theta": K or nan, "y": K} open-loop RMS.
    rms_per_mode : mode name -> {"theta": K or nan, "y": K, "samples": n}.
    nodes : int, N thermal nodes (states are N + sensor).
    messages : tuple of str, report lines (fit, scale, quality caveats).
    spec : the fitted :class:`pydesign.core.spec.Spec` (other sections from the
        template); :func:`write_toml` writes it.
    free : tuple of the fitted parameter names.
    x0 : log name -> (N + 1,) initial deviations from ambient [K] used.
    use_truth : bool, whether theta_true_c was fitted.
    validation : nodes="auto" only: N -> validation theta (or y) RMS [K]
        of the identifiable candidates.
    pruned : losses/conductances fitted to ~0 and fixed at 0.
    """

    params: dict
    std: dict
    rel_std: dict
    rms_per_log: dict
    rms_per_mode: dict
    nodes: int
    messages: tuple
    spec: object = None
    free: tuple = ()
    x0: dict = field(default_factory=dict)
    use_truth: bool = True
    validation: dict = field(default_factory=dict)
    pruned: tuple = ()


# --------------------------------------------------------------------------
# network structure and parametrization

@dataclass
class _Net:
    """The parametrized network: parameter names/values and, per mode, which
    parameter gives each C, loss, conductance and heater gain."""

    nodes: list
    heaters: list            # spec.Heater objects (template order)
    heater_node: np.ndarray  # (m,) node index of each heater
    modes: list              # mode names
    names: list              # parameter names, len P
    values: np.ndarray       # (P,) physical start values
    c_idx: np.ndarray        # (M, N) parameter index
    l_idx: np.ndarray        # (M, N)
    h_idx: np.ndarray        # (M, m)
    g_idx: list              # per mode: list of (i, j, parameter index)
    t_idx: int
    t_mode: tuple = ()       # per mode a fixed sensor lag [s] ([[modes]] sensor_T) or None: T

    def index(self, name: str) -> int:
        return self.names.index(name)


def _pair(nodes, a, b) -> str:
    i, j = sorted((nodes.index(a), nodes.index(b)))
    return f"{nodes[i]}-{nodes[j]}"


def _template_net(template, N: int):
    """Node list, base values and per-mode overrides for N nodes from the
    template. Dropped nodes are lumped into the kept nodes' losses (as if
    they sat at ambient); extra nodes ``n<k>`` hang on node 0."""
    th = template.thermal
    tn = list(th.nodes)
    if N < 1 or N > 16:
        raise DesignError(f"nodes must be 1..16, not {N}")
    extra = []
    for k in range(len(tn), N):
        nm = f"n{k}"
        while nm in tn:
            nm += "x"
        extra.append(nm)
    nodes = tn[:N] + extra
    kept = set(nodes)
    base = {}
    for i, nm in enumerate(nodes):
        if nm in tn:
            base[f"C.{nm}"] = th.C[tn.index(nm)]
            base[f"loss.{nm}"] = th.loss[tn.index(nm)]
        else:
            base[f"C.{nm}"] = th.C[0]
            base[f"loss.{nm}"] = 0.1 * float(np.mean(th.loss)) or 0.05
            base[f"g.{_pair(nodes, nodes[0], nm)}"] = 1.0
    for c in th.couplings:
        if c.a in kept and c.b in kept:
            base[f"g.{_pair(nodes, c.a, c.b)}"] = c.g
        else:  # lumped: the dropped node is taken to sit at ambient
            for x in (c.a, c.b):
                if x in kept:
                    base[f"loss.{x}"] += c.g
    for h in th.heaters:
        if h.node not in kept:
            raise DesignError(f"heater {h.name} heats node {h.node!r}, which N = {N} nodes drop; "
                              f"use at least {tn.index(h.node) + 1} nodes")
        base[f"gain.{h.name}"] = h.gain
    base["T"] = template.sensor.T
    lumped_base = {nm: 0.0 for nm in nodes}   # base couplings to dropped nodes
    for c in th.couplings:
        if not (c.a in kept and c.b in kept):
            for x in (c.a, c.b):
                if x in kept:
                    lumped_base[x] += c.g
    over = {}
    for m in template.modes:
        eff = {frozenset((c.a, c.b)): c for c in th.couplings}
        eff.update({frozenset((c.a, c.b)): c for c in m.couplings})  # mode entries replace base
        lumped = {nm: 0.0 for nm in nodes}
        for c in eff.values():
            if c.a in kept and c.b in kept:
                if any(c is mc for mc in m.couplings):
                    over[f"{m.name}.g.{_pair(nodes, c.a, c.b)}"] = c.g
            else:
                for x in (c.a, c.b):
                    if x in kept:
                        lumped[x] += c.g
        for nm in nodes:
            if nm in m.loss or lumped[nm] != lumped_base[nm]:
                raw = m.loss.get(nm, th.loss[tn.index(nm)] if nm in tn else base[f"loss.{nm}"])
                over[f"{m.name}.loss.{nm}"] = raw + lumped[nm]
        for nm, v in m.C.items():
            if nm in kept:
                over[f"{m.name}.C.{nm}"] = v
        for hn, v in m.heater_gain.items():
            over[f"{m.name}.gain.{hn}"] = v
    return nodes, base, over


def _make_net(template, N: int, free, logs, fix=()) -> tuple[_Net, list]:
    """Build the parametrization and the list of free parameter indices
    (``fix``: names taken out of the free set, kept at their start value)."""
    nodes, base, over = _template_net(template, N)
    modes = [m.name for m in template.modes]
    vals = dict(base)
    vals.update(over)
    if free is None or free == "default":
        free_names = [k for k, v in base.items() if not k.startswith("gain.") and v > 0]
        free_names += [k for k, v in over.items() if v > 0]  # zeros (relay open) stay fixed
        if not over and len(modes) > 1 and logs:
            # No overrides in the template: per-mode loss of node 0 and its
            # coupling to the first neighbour, relative to the mode most
            # present in the logs (the base mode).
            counts = np.bincount(np.concatenate([lg.mode for lg in logs]), minlength=len(modes))
            ref = int(np.argmax(counts[:len(modes)]))
            nb = [k for k in base if k.startswith("g.") and nodes[0] in k[2:].split("-")]
            for k, mn in enumerate(modes):
                if k == ref:
                    continue
                for key in [f"loss.{nodes[0]}"] + nb[:1]:
                    vals[f"{mn}.{key}"] = base[key]
                    free_names.append(f"{mn}.{key}")
    else:
        free_names = []
        for nm in free:
            parts = str(nm).split(".")
            if parts[-2:-1] == ["g"] and len(parts) in (2, 3):  # normalize the pair order
                ab = parts[-1].split("-")
                if len(ab) != 2 or not all(x in nodes for x in ab) or ab[0] == ab[1]:
                    raise DesignError(f"free parameter {nm!r}: {parts[-1]!r} is not a node pair a-b")
                parts[-1] = _pair(nodes, *ab)
                nm = ".".join(parts)
            free_names.append(nm)
            if nm in vals:
                continue
            if len(parts) == 3 and parts[0] in modes and f"{parts[1]}.{parts[2]}" in base:
                vals[nm] = base[f"{parts[1]}.{parts[2]}"]   # new override, starts at the base value
            elif len(parts) == 3 and parts[0] in modes and parts[1] == "g":
                vals[nm] = 1.0                                 # a coupling only this mode has
            else:
                known = ", ".join(sorted(vals))
                raise DesignError(f"unknown free parameter {nm!r} (known: {known}; per-mode "
                                  f"overrides are <mode>.C|loss|gain|g.<name>)")
        if len(set(free_names)) != len(free_names):
            raise DesignError("free parameters are listed twice")
    fix = list(fix or ())
    for nm in fix:
        if nm not in vals:
            raise DesignError(f"cannot fix unknown parameter {nm!r} (known: {', '.join(sorted(vals))})")
    free_names = [k for k in free_names if k not in fix]
    for nm in free_names:
        if not vals[nm] > 0:
            raise DesignError(f"free parameter {nm!r} starts at {vals[nm]:g}; positive parameters "
                              f"are fitted as logarithms -- give it a positive start or keep it fixed")
    names = list(vals)
    values = np.array([float(vals[k]) for k in names])
    idx = {k: i for i, k in enumerate(names)}
    M, n = len(modes), len(nodes)
    heaters = list(template.thermal.heaters)
    c_idx = np.zeros((M, n), int)
    l_idx = np.zeros((M, n), int)
    h_idx = np.zeros((M, len(heaters)), int)
    g_idx = []
    base_pairs = [k[2:] for k in names if k.startswith("g.")]
    for k, mn in enumerate(modes):
        for i, nm in enumerate(nodes):
            c_idx[k, i] = idx.get(f"{mn}.C.{nm}", idx[f"C.{nm}"])
            l_idx[k, i] = idx.get(f"{mn}.loss.{nm}", idx[f"loss.{nm}"])
        for h_i, h in enumerate(heaters):
            h_idx[k, h_i] = idx.get(f"{mn}.gain.{h.name}", idx[f"gain.{h.name}"])
        pairs = {p: idx[f"g.{p}"] for p in base_pairs}
        for key in names:
            if key.startswith(f"{mn}.g."):
                pairs[key[len(mn) + 3:]] = idx[key]
        g_idx.append([(nodes.index(p.split("-")[0]), nodes.index(p.split("-")[1]), j)
                      for p, j in pairs.items()])
    net = _Net(nodes=nodes, heaters=heaters,
               heater_node=np.array([nodes.index(h.node) for h in heaters]),
               modes=modes, names=names, values=values, c_idx=c_idx, l_idx=l_idx, h_idx=h_idx,
               g_idx=g_idx, t_idx=idx["T"],
               t_mode=tuple(m.sensor_T for m in template.modes)
               if any(m.sensor_T is not None for m in template.modes) else ())
    return net, [idx[k] for k in free_names]


def _mode_parts(net: _Net, p: np.ndarray, k: int):
    """Mode k: capacities (N,), symmetric conductance matrix K = G - diag(..)
    (N, N) [W/K], heater columns (N, m) [W/W]."""
    n = len(net.nodes)
    G = np.zeros((n, n))
    for i, j, q in net.g_idx[k]:
        G[i, j] = G[j, i] = p[q]
    K, Bw = _model.rc_network(G, p[net.l_idx[k]], net.heater_node, p[net.h_idx[k]])
    return p[net.c_idx[k]], K, Bw


def _continuous(net: _Net, p: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(A (N+1, N+1) [1/s], B (N+1, m)) of mode k, same layout as model.build."""
    cap, K, Bw = _mode_parts(net, p, k)
    return _model.thermal_ab(cap, K, Bw, _sensor_T(net, p, k))


def _sampled_modal(net: _Net, p: np.ndarray, k: int, Ts: float):
    """Exact ZOH of mode k in modal form, in closed form (no expm):
    plant ``z = Tz x_p``, ``z+ = mu * z + Gz u``, ``x_p = Tx z``; sensor
    ``y+ = a y + phi . x_p + gam . u``. Same numbers as
    ``discretize.zoh`` of ``_continuous`` (tested)."""
    cap, K, Bw = _mode_parts(net, p, k)
    return _plant.modal_zoh(cap, K, Bw, _sensor_T(net, p, k), Ts)


def _sensor_T(net: _Net, p: np.ndarray, k: int) -> float:
    """Sensor lag of mode k: its fixed ``sensor_T`` if the template gives
    one, else the (fitted or fixed) parameter ``T``."""
    if net.t_mode and net.t_mode[k] is not None:
        return float(net.t_mode[k])
    return p[net.t_idx]


@dataclass
class _LogData:
    name: str
    seg: list            # (start, end, mode) with constant mode
    u: np.ndarray        # (L, m)
    amb: np.ndarray      # (L,)
    y: np.ndarray        # (L,) [degC]
    theta: np.ndarray | None
    mode: np.ndarray
    cold: bool
    x0: np.ndarray       # (N+1,) start deviations [K] (cold value or free start)


def _segments(mode: np.ndarray) -> list:
    return _plant.segments(mode)


def _simulate(net: _Net, p: np.ndarray, ld: _LogData, x0: np.ndarray, Ts: float, cache=None):
    """Open-loop run: node-0 and sensor deviations from ambient [K], (L,) each."""
    cache = {} if cache is None else cache

    def mode(k):
        if k not in cache:
            cache[k] = _sampled_modal(net, p, k, Ts)
        return cache[k]
    return _plant.run_modal(mode, ld.seg, ld.u, x0)


# --------------------------------------------------------------------------
# logs

def _prepare(logs: Sequence[Log], template, N: int, x0_mode: str) -> list:
    M = len(template.modes)
    m = len(template.thermal.heaters)
    out = []
    for lg in logs:
        if len(lg.t) < 10:
            raise DesignError(f"log {lg.name}: too short ({len(lg.t)} samples) to identify anything")
        dt = np.diff(lg.t)
        if np.max(np.abs(dt - template.Ts)) > 1e-3 * template.Ts + 1e-9:
            raise DesignError(f"log {lg.name}: sample period {float(np.median(dt)):g} s is not the "
                              f"template's Ts = {template.Ts:g} s (or has gaps)")
        if lg.mode.max() >= M:
            raise DesignError(f"log {lg.name}: mode id {int(lg.mode.max())} is not declared "
                              f"(the template has {M} modes, ids 0..{M - 1})")
        if lg.u.shape[1] != m:
            raise DesignError(f"log {lg.name}: {lg.u.shape[1]} input columns for {m} heaters")
        y0 = float(np.median(lg.y[:5])) - float(lg.ambient[0])
        if x0_mode == "cold":
            cold = True
        elif x0_mode == "free":
            cold = False
        elif x0_mode == "auto":
            cold = abs(y0) < COLD_TOL_K and (lg.theta_true is None
                                             or abs(lg.theta_true[0] - lg.ambient[0]) < COLD_TOL_K)
        else:
            raise DesignError(f"x0 must be 'auto', 'cold' or 'free', not {x0_mode!r}")
        x0 = np.full(N + 1, y0 if cold else float(lg.y[0] - lg.ambient[0]))
        out.append(_LogData(name=lg.name, seg=_segments(lg.mode), u=np.asarray(lg.u, float),
                            amb=np.asarray(lg.ambient, float), y=np.asarray(lg.y, float),
                            theta=None if lg.theta_true is None else np.asarray(lg.theta_true, float),
                            mode=lg.mode, cold=cold, x0=x0))
    return out


def _precheck(net: _Net, free: list, lds: list) -> None:
    """Refuse clearly before fitting what the data cannot show."""
    used = np.zeros(len(net.modes), bool)
    on = np.zeros((len(net.modes), len(net.heaters)), bool)
    for ld in lds:
        used[np.unique(ld.mode)] = True
        for h in range(len(net.heaters)):
            on[np.unique(ld.mode[ld.u[:, h] != 0]), h] = True
    for h_i, h in enumerate(net.heaters):
        if not on[:, h_i].any():
            raise DesignError(f"heater {h.name} is never on in the logs: with no power input the "
                              f"capacities and conductances cannot be identified (only their "
                              f"ratios); supply logs with heater steps")
    for q in free:
        nm = net.names[q]
        parts = nm.split(".")
        if len(parts) == 3 and parts[0] in net.modes:
            k = net.modes.index(parts[0])
            if not used[k]:
                raise DesignError(f"mode {parts[0]} never occurs in the logs: its override {nm} "
                                  f"cannot be identified; keep it fixed or supply a log with that mode")
            if parts[1] == "gain" and not on[k, [h.name for h in net.heaters].index(parts[2])]:
                raise DesignError(f"heater {parts[2]} is never on in mode {parts[0]}: {nm} cannot "
                                  f"be identified; keep it fixed or supply a log with heater steps")


# --------------------------------------------------------------------------
# the fit

class _Problem:
    """Residual function over log-parameters (+ free initial states)."""

    def __init__(self, net, free, lds, Ts, use_truth, w_theta=1.0, w_y=1.0):
        self.net, self.free, self.lds, self.Ts = net, list(free), lds, Ts
        self.use_truth = use_truth
        self.w_theta, self.w_y = w_theta, w_y
        n1 = len(net.nodes) + 1
        self.x0_slices = []
        off = len(self.free)
        for ld in lds:
            if ld.cold:
                self.x0_slices.append(None)
            else:
                self.x0_slices.append(slice(off, off + n1))
                off += n1
        self.size = off

    def start(self) -> np.ndarray:
        x = [np.log(self.net.values[self.free])]
        for ld, sl in zip(self.lds, self.x0_slices):
            if sl is not None:
                x.append(ld.x0)
        return np.concatenate(x)

    def bounds(self, x0: np.ndarray):
        lo = np.full(self.size, _X0_BOUNDS[0])
        hi = np.full(self.size, _X0_BOUNDS[1])
        nf = len(self.free)
        lo[:nf], hi[:nf] = x0[:nf] - _FACTOR, x0[:nf] + _FACTOR
        if self.net.t_idx in self.free:  # sensor lag of at least one period
            j = self.free.index(self.net.t_idx)
            lo[j] = max(lo[j], math.log(self.Ts))
            hi[j] = max(hi[j], lo[j] + 1.0)
        return lo, hi

    def phys(self, x: np.ndarray) -> np.ndarray:
        p = self.net.values.copy()
        p[self.free] = np.exp(x[:len(self.free)])
        return p

    def x0_of(self, x, i) -> np.ndarray:
        sl = self.x0_slices[i]
        return self.lds[i].x0 if sl is None else x[sl]

    def runs(self, x):
        p = self.phys(x)
        cache = {}
        return [_simulate(self.net, p, ld, self.x0_of(x, i), self.Ts, cache)
                for i, ld in enumerate(self.lds)]

    def residuals(self, x) -> np.ndarray:
        out = []
        for ld, (th, ys) in zip(self.lds, self.runs(x)):
            if self.use_truth and ld.theta is not None:
                out.append(self.w_theta * (th + ld.amb - ld.theta))
            out.append(self.w_y * (ys + ld.amb - ld.y))
        r = np.concatenate(out)
        if not np.all(np.isfinite(r)):
            return np.full_like(r, 1e6)
        return r


def _physical_start(net: _Net, free: list, lds: list, use_truth: bool, Ts: float) -> None:
    """Refine the template start from the data: node-0 capacity (if free)
    from the initial warm-up slope of cold starts (losses still negligible
    there: C_0 = gain * u / (d theta / dt))."""
    ests, idx = [], set()
    for ld in lds:
        if not ld.cold:
            continue
        s, e, k = ld.seg[0]
        n0 = min(e, int(round(3.0 / Ts)))
        if n0 < 10 or not np.all(ld.u[:n0] > 0):
            continue
        gain = np.zeros(len(net.heaters))
        gain[:] = net.values[net.h_idx[k]]
        power = float(np.mean(ld.u[:n0] @ (gain * (net.heater_node == 0))))
        if power <= 0:
            continue
        if use_truth and ld.theta is not None:
            t = np.arange(n0) * Ts
            slope = np.polyfit(t[n0 // 3:], ld.theta[n0 // 3:n0], 1)[0]
        else:  # a ramp through a first-order lag: same slope after ~2 T
            T = net.values[net.t_idx]
            a, b = int(round(2 * T / Ts)), int(round(4 * T / Ts))
            if b >= e or not np.all(ld.u[:b] > 0):
                continue
            t = np.arange(a, b) * Ts
            slope = np.polyfit(t, ld.y[a:b], 1)[0]
        if slope > 0:
            ests.append(power / slope)
            idx.add(int(net.c_idx[k, 0]))
    if ests and len(idx) == 1 and next(iter(idx)) in free:
        i = idx.pop()
        c = float(np.median(ests))
        if 0.1 < c / net.values[i] < 10:  # else the template knows better than a noisy slope
            net.values[i] = c


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _uncertainty(prob: "_Problem", x: np.ndarray, r: np.ndarray):
    """Relative std of the log-parameters (absolute std of the x0 ones)
    from a central-difference Jacobian; inf where J^T J is singular."""
    n = prob.size
    J = np.empty((len(r), n))
    for j in range(n):
        h = 1e-5 if j < len(prob.free) else 1e-3
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (prob.residuals(xp) - prob.residuals(xm)) / (2 * h)
    dof = max(len(r) - n, 1)
    s2 = float(r @ r) / dof
    colnorm = np.linalg.norm(J, axis=0)
    scale = np.where(colnorm > 0, colnorm, 1.0)
    Js = J / scale
    U, sv, Vt = np.linalg.svd(Js, full_matrices=False)
    tol = sv[0] * 1e-10 if sv.size and sv[0] > 0 else 1.0
    good = sv > tol
    inv = (Vt[good].T / sv[good] ** 2) @ Vt[good]
    var = s2 * np.diag(inv) / scale ** 2
    if np.any(~good):  # a direction the data cannot see: its parameters are unbounded
        bad = np.sum(np.abs(Vt[~good]), axis=0) > 1e-6
        var = np.where(bad, np.inf, var)
    var = np.where(colnorm <= 1e-12 * max(colnorm.max(), 1e-300), np.inf, var)
    return np.sqrt(var), colnorm


def _solve(prob: _Problem, starts: list, ftol: float = 1e-8):
    """Best least-squares solution over the starts (log-parameter bounds
    around the problem's start values); ``ftol`` as in least_squares."""
    lo, hi = prob.bounds(prob.start())
    best = None
    for xs in starts:
        xs = np.clip(xs, lo + 1e-12, hi - 1e-12)
        sol = least_squares(prob.residuals, xs, bounds=(lo, hi), x_scale="jac", method="trf",
                            max_nfev=100 * (prob.size + 1), ftol=ftol)
        if best is None or sol.cost < best.cost:
            best = sol
    return best


def _refusal(net, prob, bad, rel, colnorm, at_bound, N, rel_std_max) -> DesignError:
    """One line naming the worst unidentifiable parameter (and the others)."""
    def is_gain(i):
        n = net.names[prob.free[i]]
        return n.startswith("gain.") or ".gain." in n

    # worst first; a heater gain leads (the usual culprit of a scale confounding)
    bad = sorted(bad, key=lambda i: (not is_gain(i), -rel[i] if np.isfinite(rel[i]) else -math.inf))
    j = bad[0]
    nm = net.names[prob.free[j]]
    if at_bound[j]:
        why = f"ran to its bound (x{'1e3' if at_bound[j] > 0 else '1e-3'} of the start)"
    elif colnorm[j] <= 1e-12 * max(colnorm.max(), 1e-300):
        why = "has no influence on the fitted signals"
    elif not np.isfinite(rel[j]):
        why = "is confounded with other parameters (J^T J singular)"
    else:
        why = f"has relative std {rel[j]:.3g} > {rel_std_max:g}"
    names = [net.names[prob.free[i]] for i in bad]
    also = f" (also {', '.join(names[1:4])}{', ...' if len(names) > 4 else ''})" if len(bad) > 1 else ""
    hint = ("; temperatures only show gain/C: keep the heater gains fixed as the energy scale"
            if any(is_gain(i) for i in bad) else "")
    return DesignError(f"the logs cannot identify {nm} with N = {N} nodes: it {why}{also}{hint}; "
                       f"fix it, use fewer nodes or supply more exciting logs")


def _fit(template, logs, N, free, use_truth, x0_mode, n_starts, seed, rel_std_max, prune=True,
         fix=(), ftol=1e-8):
    """One fit with N nodes. Returns (problem, x, residuals, std, info);
    ``std`` (size of x) is relative for the log-parameters.

    Identifiability: a free parameter whose relative std exceeds
    ``rel_std_max`` is refused (DesignError) -- unless ``prune`` and it is
    a loss or conductance the fit drove to ~0 (below 1 % of its start):
    the data then say it is negligible, so it is fixed at 0 and the fit
    repeated (reported in the messages)."""
    net, free_idx = _make_net(template, N, free, logs, fix)
    lds = _prepare(logs, template, N, x0_mode)
    if use_truth and not any(ld.theta is not None for ld in lds):
        use_truth = False
    _precheck(net, free_idx, lds)
    Ts = template.Ts
    _physical_start(net, free_idx, lds, use_truth, Ts)
    prob = _Problem(net, free_idx, lds, Ts, use_truth)
    x_start = prob.start()
    starts = [x_start]
    rng = np.random.default_rng(seed)
    nf = len(free_idx)
    for _ in range(max(n_starts, 1) - 1):
        xs = x_start.copy()
        xs[:nf] += rng.normal(0.0, math.log(2.0), nf)  # factor-of-2 spread
        starts.append(xs)
    t0 = time.perf_counter()
    best = _solve(prob, starts, ftol)
    nfev, x, pruned = best.nfev, best.x, []
    while True:
        r = prob.residuals(x)
        sd, colnorm = _uncertainty(prob, x, r)
        nf = len(prob.free)
        rel = sd[:nf]
        # an estimate on its bound has no meaningful std: the data want it further out
        lo, hi = prob.bounds(prob.start())
        at_bound = np.zeros(nf, int)
        if math.isfinite(rel_std_max):
            at_bound[x[:nf] <= lo[:nf] + 1e-6] = -1
            at_bound[x[:nf] >= hi[:nf] - 1e-6] = 1
        bad = [j for j in range(nf) if not rel[j] <= rel_std_max or at_bound[j]]
        if not bad:
            break
        kind = [(net.names[prob.free[j]].split(".")[-2:][0]) for j in range(nf)]
        gone = [j for j in bad if prune and kind[j] in ("loss", "g") and at_bound[j] <= 0
                and math.exp(x[j]) < 1e-2 * net.values[prob.free[j]]]
        if not gone:
            err = _refusal(net, prob, bad, rel, colnorm, at_bound, N, rel_std_max)
            err.fit = (prob, x, r, sd, dict(nfev=nfev, elapsed=time.perf_counter() - t0,
                                            cost=float(0.5 * r @ r), starts=len(starts),
                                            use_truth=use_truth, pruned=tuple(pruned)))
            raise err
        for j in gone:
            net.values[prob.free[j]] = 0.0
            pruned.append(net.names[prob.free[j]])
        keep = [j for j in range(nf) if j not in gone]
        x = np.concatenate([x[keep], x[nf:]])
        prob = _Problem(net, [prob.free[j] for j in keep], lds, Ts, use_truth)
        sol = _solve(prob, [x], ftol)
        x, nfev = sol.x, nfev + sol.nfev
    info = dict(nfev=nfev, elapsed=time.perf_counter() - t0, cost=float(0.5 * r @ r),
                starts=len(starts), use_truth=use_truth, pruned=tuple(pruned))
    return prob, x, r, sd, info


def _apply(template, net: _Net, p: np.ndarray):
    """The template with the fitted network (thermal, modes, sensor.T)."""
    th = template.thermal
    nodes = net.nodes
    pd = dict(zip(net.names, map(float, p)))
    couplings = [{"a": k[2:].split("-")[0], "b": k[2:].split("-")[1], "g": pd[k]}
                 for k in net.names if k.startswith("g.")]
    heaters = []
    for h in th.heaters:
        d = h.model_dump(exclude_none=True)
        d["gain"] = pd[f"gain.{h.name}"]
        heaters.append(d)
    modes = []
    for m in template.modes:
        d = {"name": m.name}
        for key, kind in (("C", "C"), ("loss", "loss"), ("heater_gain", "gain")):
            sub = {k.split(".")[2]: v for k, v in pd.items()
                   if k.startswith(f"{m.name}.{kind}.")}
            if sub:
                d[key] = sub
        cp = [{"a": k.split(".")[2].split("-")[0], "b": k.split(".")[2].split("-")[1], "g": v}
              for k, v in pd.items() if k.startswith(f"{m.name}.g.")]
        if cp:
            d["couplings"] = cp
        if m.sensor_T is not None:
            d["sensor_T"] = m.sensor_T
        modes.append(d)
    raw = template.model_dump(exclude_none=True)
    raw["thermal"] = {"nodes": list(nodes), "C": [pd[f"C.{x}"] for x in nodes],
                      "loss": [pd[f"loss.{x}"] for x in nodes], "couplings": couplings,
                      "heaters": heaters}
    raw["modes"] = modes
    raw["sensor"] = dict(raw["sensor"], T=pd["T"])
    return raw


def _result(template, prob: _Problem, x, r, sd, info, N, messages=(), validation=None):
    net = prob.net
    p = prob.phys(x)
    nf = len(prob.free)
    params = dict(zip(net.names, map(float, p)))
    rel = {net.names[q]: float(sd[j]) for j, q in enumerate(prob.free)}
    std = {k: v * params[k] for k, v in rel.items()}
    raw = _apply(template, net, p)
    try:
        fitted = _spec.Spec.model_validate(raw)
    except Exception as e:  # pydantic ValidationError: name the problem
        raise DesignError(f"the fitted model is not a valid design file: {e}".splitlines()[0]) from None
    runs = prob.runs(x)
    per_log, per_mode = {}, {}
    acc = {k: {"theta": [], "y": []} for k in range(len(net.modes))}
    x0s = {}
    for i, (ld, (th, ys)) in enumerate(zip(prob.lds, runs)):
        et = None if ld.theta is None else th + ld.amb - ld.theta
        ey = ys + ld.amb - ld.y
        per_log[ld.name] = {"theta": _rms(et) if et is not None else float("nan"), "y": _rms(ey)}
        for k in np.unique(ld.mode):
            sel = ld.mode == k
            if et is not None:
                acc[k]["theta"].append(et[sel])
            acc[k]["y"].append(ey[sel])
        x0s[ld.name] = tuple(float(v) for v in prob.x0_of(x, i))
    for k, mn in enumerate(net.modes):
        ys = np.concatenate(acc[k]["y"]) if acc[k]["y"] else np.zeros(0)
        ts = np.concatenate(acc[k]["theta"]) if acc[k]["theta"] else np.zeros(0)
        per_mode[mn] = {"theta": _rms(ts), "y": _rms(ys), "samples": int(len(ys))}
    # residual correlation: the Jacobian std assume white residuals
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if len(r) > 3 and np.std(r) > 0 else 0.0
    infl = math.sqrt((1 + rho) / (1 - rho)) if -1 < rho < 1 else float("inf")
    gains = ", ".join(f"{h.name} = {params[f'gain.{h.name}']:g}" for h in net.heaters
                      if f"gain.{h.name}" not in rel)
    msgs = [f"fit: N = {N} nodes, {nf} parameters + {prob.size - nf} initial states, "
            f"{len(prob.lds)} logs, {len(r)} residuals, {info['nfev']} evaluations, "
            f"{info['elapsed']:.1f} s ({info['starts']} start(s))",
            "residuals: " + ("thermocouple theta_true_c + sensor y" if info["use_truth"]
                             else "sensor y only") + f"; overall RMS {_rms(r):.3f} K",
            f"uncertainty: Jacobian std assume white residuals; lag-1 correlation {rho:.3f} "
            f"-> realistic std about x{infl:.0f} larger"]
    if gains:
        msgs.append(f"scale: heater gain(s) {gains} kept fixed (only gain/C is observable)")
    if info.get("pruned"):
        msgs.append(f"pruned: {', '.join(info['pruned'])} fitted to ~0 (not significant) and "
                    f"fixed at 0")
    if not info["use_truth"]:
        ets = [th + ld.amb - ld.theta for ld, (th, _) in zip(prob.lds, runs) if ld.theta is not None]
        msgs.append("quality: fitted from the sensor alone -- the roller temperature is inferred "
                    "through the assumed first-order sensor lag; expect a larger theta error than "
                    "with the thermocouple" + (f" (unfitted theta RMS on these logs: "
                                               f"{_rms(np.concatenate(ets)):.3f} K)" if ets else ""))
    msgs += list(messages)
    return IdentResult(params=params, std=std, rel_std=rel, rms_per_log=per_log,
                       rms_per_mode=per_mode, nodes=N, messages=tuple(msgs), spec=fitted,
                       free=tuple(net.names[q] for q in prob.free), x0=x0s,
                       use_truth=info["use_truth"], validation=dict(validation or {}),
                       pruned=tuple(info.get("pruned", ())))


# --------------------------------------------------------------------------
# public API

def simulate(spec, log: Log, x0: str | np.ndarray = "auto"):
    """Open-loop simulation of a thermal design ``spec`` on ``log``'s mode
    and heater sequence (exact ZOH, deviations from the log's ambient).

    x0 : "auto" (cold start at the first readings, else the initial node
        states are fitted to the sensor reading -- never the thermocouple --
        over the first ``X0_FIT_S`` s with the parameters fixed), "cold",
        "free", or an explicit (N + 1,) array of deviations [K].
    Returns ``(theta (L,), y (L,))`` predicted node-0 and sensor
    temperatures [degC]."""
    if spec.thermal is None:
        raise DesignError("simulate needs a [thermal] design")
    if spec.sensor.T2 is not None:
        raise DesignError("the open-loop simulation models a one-lag sensor ([sensor] T2 is set)")
    N = len(spec.thermal.nodes)
    net, _ = _make_net(spec, N, [], [log])
    explicit = not isinstance(x0, str)
    lds = _prepare([log], spec, N, "cold" if explicit else x0)
    if explicit:
        lds[0].x0 = np.asarray(x0, float).reshape(N + 1)
    prob = _Problem(net, [], lds, spec.Ts, use_truth=False)
    x = prob.start()
    if prob.size:  # hot start: initial states from the sensor over the first X0_FIT_S seconds
        ld = lds[0]
        n = min(len(ld.u), max(int(round(X0_FIT_S / spec.Ts)), 10))
        head = _LogData(name=ld.name, seg=_segments(ld.mode[:n]), u=ld.u[:n], amb=ld.amb[:n],
                        y=ld.y[:n], theta=None, mode=ld.mode[:n], cold=False, x0=ld.x0)
        hp = _Problem(net, [], [head], spec.Ts, use_truth=False)
        lo, hi = hp.bounds(x)
        x = least_squares(hp.residuals, x, bounds=(lo, hi), x_scale="jac").x
    th, ys = prob.runs(x)[0]
    return th + lds[0].amb, ys + lds[0].amb


def identify(logs: Sequence[Log], template, nodes: int | str | None = None, free=None,
             use_truth: bool = True, x0: str = "auto", validation: Log | None = None,
             n_starts: int = 1, seed: int = 0, rel_std_max: float = REL_STD_MAX,
             max_nodes: int = MAX_AUTO_NODES, fix: Iterable[str] = (),
             prune: bool = True, ftol: float = 1e-8) -> IdentResult:
    """Gray-box fit of the template's thermal network to operation logs.

    logs : list of :class:`pydesign.studies.data.Log` (Ts of the template; mode ids
        index ``template.modes``; ``u`` (L, m) heater powers [W]).
    template : validated thermal :class:`pydesign.core.spec.Spec`; gives the
        structure, the start values and every non-thermal section.
    nodes : N thermal nodes (default: the template's); fewer drop the last
        template nodes (lumped into the losses), more add nodes ``n<k>``
        coupled to node 0; "auto" fits N = 1..max_nodes on all logs but the
        validation log (default: the last log) and picks the lowest
        validation RMS (smaller N within 2 %), then refits on all logs.
    free : None (default: all base C, loss, conductances, sensor T and the
        template's non-zero per-mode overrides; heater gains fixed) or the
        list of parameter names to fit (others stay at the template value).
    use_truth : fit theta_true_c (when present) as well as y_sensor_c.
    x0 : initial states, "auto" (cold start when the first readings are
        within 5 K of ambient: all nodes at the first sensor reading minus
        ambient; else fitted per log), "cold" or "free".
    n_starts : 1 = physical start only; more adds random factor-of-2 starts.
    rel_std_max : refuse (DesignError) when a fitted parameter's relative
        1-sigma exceeds this, or it has no influence on the residuals.
    fix : names to keep at the template value (taken out of ``free``).
    prune : a loss/conductance the fit drives below 1 % of its start with
        relative std > rel_std_max is fixed at 0 and the fit repeated
        (reported) instead of refused; False refuses it too.
    ftol : relative cost tolerance of least_squares (a coarser one, e.g.
        1e-5, for the many fits of a validation).

    Raises DesignError (one line) on unusable logs and on parameters the
    data cannot identify (mode absent, heater never on, confounded or
    uninfluential parameters).
    """
    if template.thermal is None:
        raise DesignError("identify needs a [thermal] template (a [statespace] model has no "
                          "physical parameters to fit)")
    if template.sensor.T2 is not None:
        raise DesignError("identify fits a one-lag sensor: remove [sensor] T2 from the template "
                          "(pydesign fit chooses a second sensor pole by validation)")
    logs = list(logs)
    if not logs:
        raise DesignError("identify needs at least one log")
    if nodes is None:
        nodes = len(template.thermal.nodes)
    if isinstance(nodes, str):
        if nodes != "auto":
            try:
                nodes = int(nodes)
            except ValueError:
                raise DesignError(f"nodes must be an integer or 'auto', not {nodes!r}") from None
    with _blas_single_thread():
        if nodes == "auto":
            return _identify_auto(logs, template, free, use_truth, x0, validation, n_starts, seed,
                                  rel_std_max, max_nodes, fix, prune)
        if isinstance(nodes, bool) or not isinstance(nodes, (int, np.integer)):
            raise DesignError(f"nodes must be an integer or 'auto', not {nodes!r}")
        prob, x, r, sd, info = _fit(template, logs, int(nodes), free, use_truth, x0, n_starts,
                                    seed, rel_std_max, prune, fix, ftol)
        return _result(template, prob, x, r, sd, info, int(nodes))


def _val_rms(spec, log: Log, use_truth: bool) -> float:
    th, ys = simulate(spec, log)
    if use_truth and log.theta_true is not None:
        return _rms(th - log.theta_true)
    return _rms(ys - log.y)


def _identify_auto(logs, template, free, use_truth, x0, validation, n_starts, seed, rel_std_max,
                   max_nodes, fix, prune):
    if free not in (None, "default"):
        raise DesignError("nodes='auto' uses the default free parameters (names depend on N)")
    if validation is None:
        if len(logs) < 2:
            raise DesignError("nodes='auto' needs a validation log: give two or more logs "
                              "(the last is held back) or validation=")
        fit_logs, val = logs[:-1], logs[-1]
    else:
        fit_logs, val = logs, validation
    scores, unident, notes = {}, {}, []
    for N in range(1, max_nodes + 1):
        try:
            prob, x, r, sd, info = _fit(template, fit_logs, N, None, use_truth, x0, n_starts, seed,
                                        rel_std_max, prune, fix)
        except DesignError as e:
            notes.append(f"auto: N = {N} not identifiable: {e}")
            if not hasattr(e, "fit"):
                continue
            prob, x, r, sd, info = e.fit  # scored for the report only
            unident[N] = _val_rms(_result(template, prob, x, r, sd, info, N).spec, val, use_truth)
            continue
        scores[N] = _val_rms(_result(template, prob, x, r, sd, info, N).spec, val, use_truth)
    if not scores:
        raise DesignError(f"nodes='auto': no N in 1..{max_nodes} is identifiable from these logs "
                          f"({notes[0].split(': ', 2)[-1] if notes else ''})")
    best = min(scores.values())
    chosen = min(N for N, s in scores.items() if s <= best * (1 + PARSIMONY))
    kind = "theta" if use_truth and val.theta_true is not None else "y"
    allv = sorted({**scores, **unident}.items())
    notes.append(f"auto: validation {kind} RMS on {val.name}: "
                 + ", ".join(f"N={N}: {s:.3f} K" + ("" if N in scores else " (not identifiable)")
                             for N, s in allv)
                 + f" -> N = {chosen}")
    prob, x, r, sd, info = _fit(template, logs, chosen, None, use_truth, x0, n_starts, seed,
                                rel_std_max, prune, fix)
    return _result(template, prob, x, r, sd, info, chosen, notes, scores)


# --------------------------------------------------------------------------
# TOML output (the writer: toml_writer.py)

def write_toml(result: IdentResult, template, path: str | Path) -> str:
    """Write a complete design TOML for the fitted model (atomically).

    template : the template Spec or its TOML text; its non-thermal sections
        (name, Ts, ambient, sensor range, region, design, fixed_point, c) are
        kept, ``[thermal]``, ``[[modes]]`` and ``sensor.T`` are replaced.
    The written text is re-parsed and built (``model.build``) before it is
    moved into place. Returns the text."""
    from ..core import model as _model

    if isinstance(template, str):
        try:
            raw = tomllib.loads(template)
        except tomllib.TOMLDecodeError as e:
            raise DesignError(f"template: TOML syntax error: {e}") from None
    else:
        raw = template.model_dump(exclude_none=True)
    fitted = result.spec.model_dump(exclude_none=True)
    th = {k: fitted["thermal"][k] for k in ("nodes", "C", "loss", "couplings", "heaters")
          if fitted["thermal"].get(k) not in (None, [])}
    modes = [{k: v for k, v in m.items() if v not in ({}, [])} for m in fitted["modes"]]
    doc = {k: v for k, v in raw.items() if not isinstance(v, (dict, list))}
    doc["thermal"] = th
    doc["modes"] = modes
    for k, v in raw.items():
        if isinstance(v, dict) and k not in ("thermal", "statespace"):
            doc[k] = dict(v)
    doc["sensor"] = dict(doc.get("sensor", {}), T=fitted["sensor"]["T"])
    src = "thermocouple + sensor" if result.use_truth else "sensor only"
    header = [f"Identified by pydesign identify: N = {result.nodes} nodes, fitted on "
              f"{', '.join(result.rms_per_log)} ({src}).",
              "Open-loop fit RMS [K] per log (theta = roller vs thermocouple, y = sensor):"]
    header += [f"  {k}: theta {v['theta']:.3f}, y {v['y']:.3f}"
               for k, v in result.rms_per_log.items()]
    worst = sorted(result.rel_std.items(), key=lambda kv: -kv[1])[:4]
    header += ["Largest relative 1-sigma (Jacobian, white residuals, optimistic): "
               + ", ".join(f"{k} {v:.1%}" for k, v in worst)]
    fixed = [k for k in result.params if k not in result.rel_std and k not in result.pruned]
    if fixed:
        header += [f"Kept at the template value: {', '.join(fixed)}"]
    if result.pruned:
        header += [f"Fitted to ~0 and fixed at 0: {', '.join(result.pruned)}"]
    text = _toml(doc, header)
    parsed = _spec.parse(text, str(path))
    _model.build(parsed)
    with atomic_file(path) as tmp:
        Path(tmp).write_text(text)
        os.chmod(tmp, 0o644)  # a design file, not a secret (mkstemp makes 0600)
    return text


# --------------------------------------------------------------------------
# command line

def report_lines(result: IdentResult) -> list[str]:
    """A short report table for the CLI."""
    lines = list(result.messages)
    lines.append(f"{'log':<20} {'theta RMS [K]':>14} {'y RMS [K]':>10}")
    for k, v in result.rms_per_log.items():
        lines.append(f"{k:<20} {v['theta']:>14.3f} {v['y']:>10.3f}")
    lines.append(f"{'mode':<20} {'theta RMS [K]':>14} {'y RMS [K]':>10} {'samples':>8}")
    for k, v in result.rms_per_mode.items():
        if v["samples"]:
            lines.append(f"{k:<20} {v['theta']:>14.3f} {v['y']:>10.3f} {v['samples']:>8d}")
    lines.append(f"{'parameter':<24} {'value':>11} {'rel std':>8}")
    for k, v in result.params.items():
        rs = result.rel_std.get(k)
        tag = ("%.2f%%" % (100 * rs)) if rs is not None else "pruned" if k in result.pruned else "fixed"
        lines.append(f"{k:<24} {v:>11.5g} {tag:>8}")
    return lines


def cli_identify(args) -> int:
    """``pydesign identify LOG.csv ... --config T.toml --out M.toml
    [--nodes N|auto] [--no-truth]``: fit, write the design file, print the
    report. ``args``: .logs (list of paths), .config, .out, .nodes (None,
    int, "N" or "auto"), .no_truth (bool); optional .free / .fix (lists of
    parameter names, e.g. ``--fix feeding.loss.roller``). Errors raise
    DesignError."""
    template, _ = _spec.load(args.config)
    text = Path(args.config).read_text()
    if template.thermal is None:
        raise DesignError(f"{args.config}: identify needs a [thermal] template")
    names = tuple(h.name for h in template.thermal.heaters)
    logs = [load_log(p, input_names=names, default_ambient=template.ambient.value) for p in args.logs]
    nodes = getattr(args, "nodes", None)
    res = identify(logs, template, nodes=nodes, use_truth=not getattr(args, "no_truth", False),
                   free=getattr(args, "free", None) or None, fix=getattr(args, "fix", None) or ())
    write_toml(res, text, args.out)
    for line in report_lines(res):
        print(line)
    print(f"wrote: {args.out}")
    return 0
