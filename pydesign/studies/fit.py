"""``pydesign fit TRAIN.csv [...] --out DIR [--config TEMPLATE.toml]``: from
a machine's own training logs to a certified, generated C observer.

Every data-driven choice is made by validation on the training logs only,
never by a constant tuned on one machine:

1. **Logs** are checked first (one line naming file, line or column; nothing
   written): columns, finite values, increasing time at the template's
   ``Ts``, length, a heater that changes, every template mode visited.
2. **Sensor**: ``T dy/dt = g dtheta - y``, ``reading = ambient + y + offset``
   fitted thermocouple -> reading (:func:`select_sensor`): lag only, + DC
   gain ``g``, + ``offset``, a lag per mode (``[[modes]] sensor_T``) + DC
   gain, the same + offset, then the same with a second lag in series
   (``[sensor] T2``); a richer model is kept only when it lowers the
   reading's residual on the held-out folds (by more than ``PARSIMONY``).
3. **Folds**: leave-one-log-out when every log visits every mode, else
   time-blocked halves of every log.
4. **Structure**: for N = 1 .. (template nodes) thermal nodes, with and
   without a surface layer as the sensed node (:func:`layer_template`; with
   the template's overrides, the modes' contacts on the body or on the
   layer), and two sets of per-mode overrides (the template's, or node 0's
   loss only), the network
   is fitted (``identify.identify``, sensor fixed) on each fold's training
   part; an observer is designed for each of a few regions and scored on the
   held-out part (RMS after start-up, ``score.py``). The regions are tied
   to the unit's own time scale: guaranteed decay ``alpha`` and fastest pole
   ``fast`` as multiples of ``1/T`` (scaled up when the fitted plant has a
   faster pole, :func:`region_scale`). A mode with less than ``MIN_MODE_S``
   of training data after the start-up window (typically warm-up, seen only
   at the start of every log) gets no thermal override: it shares the base
   parameters (:func:`sparse_modes`) -- validation, which does not score
   start-up, could not judge an override fitted on those few seconds.
5. **Observer**: for the best structure, the disturbance (offset-free
   heat-flux state on node 0), the full region grid and the objectives are
   validated the same way.
6. **Winner**: the structure of the best validated candidate is refitted
   on all logs (its final model; refused or a node disconnected: the next
   structure). Its observer settings are then ranked by the worse of their
   validation RMS and the final model's float observer on the training logs
   (:func:`robust_cost`: settings chosen on the fold models need not suit
   the refitted model), and the first that passes the whole pipeline
   (observable, certified, fits the words) wins. ``fit`` never writes a
   model that ``generate`` refuses.

Outputs: ``DIR/model.toml`` (an ordinary design file), ``DIR/<prefix>/``
(the generated C), ``DIR/fit.json``, ``DIR/report.html``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from . import data as _data
from . import identify as _identify
from . import paper as _paper
from . import score as _score
from . import toml_writer as _toml_writer
from ..core import model as _model
from ..core import pipeline as _pipeline
from ..core import quantize as _quantize
from ..core import spec as _spec
from .. import resources as _resources
from ..errors import DesignError

#: The default 5-mode fuser template (mode names and ids, ranges, prefix,
#: fixed point, start values of the fit), a bundled example file;
#: ``--config`` replaces it.
DEFAULT_TEMPLATE = "fuser_template.toml"

MIN_MODE_S = 60.0          # a mode needs this much data after start-up to get its own parameters
MIN_LOG_S = 240.0          # a training log shorter than this cannot show start-up + steady modes
ALPHA_T = (0.05, 0.1, 0.2, 0.4)   # guaranteed decay alpha = x / T  [rad/s]
FAST_T = (2.0, 4.0, 8.0)          # fastest closed-loop pole c + ra = x / T  [rad/s]
STRUCT_GRID = tuple((a, f) for a in ALPHA_T for f in FAST_T)   # (alpha*T, fast*T) of step 4
OBJECTIVES = ("feasibility", "min_gain", "h2")
NOISE_SCALES = (1.0, 3.0, 10.0, 30.0)    # "h2": factors on the residual-estimated process noise
FOLD_FTOL = 1e-5           # the fold fits only rank candidates: a coarser least-squares stop
PARSIMONY = 0.01           # a simpler candidate within 1 % of the best validation RMS wins


# --------------------------------------------------------------------------
# logs

def load_training(paths: Sequence[str | Path], template) -> list:
    """Load and check training logs; one-line DesignError naming the file
    and the line or column of the first problem."""
    if not paths:
        raise DesignError("fit needs at least one training log")
    names = tuple(h.name for h in template.thermal.heaters)
    Ts = template.Ts
    logs = []
    for p in paths:
        lg = _data.load_log(p, input_names=names, default_ambient=template.ambient.value)
        if lg.theta_true is None:
            raise DesignError(f"{p}: missing column 'theta_true_c' (the thermocouple the fit "
                              f"scores against)")
        dt = np.diff(lg.t)  # load_log has refused non-increasing time
        bad = np.flatnonzero(np.abs(dt - Ts) > 1e-3 * Ts + 1e-9)
        if bad.size:
            raise DesignError(f"{p}: line {int(bad[0]) + 3}: column 't_s': step {dt[bad[0]]:g} s is "
                              f"not the template's Ts = {Ts:g} s (gap or other sampling)")
        if lg.t[-1] - lg.t[0] < MIN_LOG_S:
            raise DesignError(f"{p}: too short ({lg.t[-1] - lg.t[0]:g} s of data; a training log "
                              f"needs at least {MIN_LOG_S:g} s)")
        M = len(template.modes)
        bad = np.flatnonzero(lg.mode >= M)
        if bad.size:
            raise DesignError(f"{p}: line {int(bad[0]) + 2}: column 'mode': mode id "
                              f"{int(lg.mode[bad[0]])} is not in the template (0..{M - 1})")
        for i, h in enumerate(template.thermal.heaters):
            if np.ptp(lg.u[:, i]) == 0:
                col = "u_w" if "u_w" in lg.columns and len(names) == 1 else f"u_{h.name}"
                raise DesignError(f"{p}: column {col!r}: heater {h.name} never changes "
                                  f"({lg.u[0, i]:g} throughout); the fit needs heater steps")
        logs.append(lg)
    seen = set()
    for lg in logs:
        if lg.name in seen:
            raise DesignError(f"log name {lg.name!r} given twice")
        seen.add(lg.name)
    visited = set(np.unique(np.concatenate([lg.mode for lg in logs])).tolist())
    for k, m in enumerate(template.modes):
        if k not in visited:
            raise DesignError(f"{', '.join(str(p) for p in paths)}: column 'mode': mode {k} "
                              f"({m.name}) never occurs in the training logs")
    return logs


def _slice(lg, a: int, b: int, tag: str):
    return dataclasses.replace(lg, name=f"{lg.name}{tag}", t=lg.t[a:b], mode=lg.mode[a:b],
                               u=lg.u[a:b], y=lg.y[a:b], ambient=lg.ambient[a:b],
                               theta_true=lg.theta_true[a:b])


def folds(logs: list, n_modes: int, kind: str = "halves") -> tuple[str, list]:
    """Validation folds ``[(train logs, held-out logs)]``.

    kind : "halves" (default): two time-blocked folds -- the first halves of
        every log are fitted and the second halves held out, then the
        reverse; every log's excitation is in both folds (one log alone
        under-determines a multi-node network: its fits run to their
        bounds). "logs": leave-one-log-out (two or more logs)."""
    if kind == "logs":
        if len(logs) < 2:
            raise DesignError("leave-one-log-out validation needs two or more training logs")
        return "leave-one-log-out", [([x for x in logs if x is not lg], [lg]) for lg in logs]
    halves = [(_slice(lg, 0, len(lg.t) // 2, "[1st half]"), _slice(lg, len(lg.t) // 2, len(lg.t),
                                                                  "[2nd half]")) for lg in logs]
    return "time-blocked halves", [([h[1] for h in halves], [h[0] for h in halves]),
                                   ([h[0] for h in halves], [h[1] for h in halves])]


# --------------------------------------------------------------------------
# candidates

@dataclass
class Candidate:
    """One validated configuration (structure + observer settings)."""

    nodes: int
    overrides: str              # "template" or "loss0"
    disturbance: bool
    region: dict
    objective: str
    noise_scale: float = 1.0    # objective "h2": factor on the residual-estimated process noise
    score: float = math.nan     # validation RMS after start-up [K] (nan: failed)
    per_fold: list = field(default_factory=list)
    note: str = ""
    layer: bool = False         # a surface layer node ahead of the template's node 0 (layer_template)
    contacts: bool = False      # with the layer: the modes' contacts act on it (layer_template)
    train_score: float = math.nan   # the final model's float observer on the training logs [K]
    val_max: float = math.nan       # validation max |error| after start-up [K] (diagnostic, fit.json)
    train_max: float = math.nan     # the final model's max |error| on the training logs [K] (diagnostic)

    def label(self) -> str:
        r = self.region
        obj = self.objective + (f"(process noise x{self.noise_scale:g})" if self.objective == "h2" else "")
        return (f"N={self.nodes}{' surface-layer' if self.layer else ''}"
                f"{' contacts-on-layer' if self.contacts else ''} overrides={self.overrides} "
                f"disturbance={'yes' if self.disturbance else 'no'} "
                f"region=ellipse(c={r['c']:.4g},ra={r['ra']:.4g},rb={r['rb']:.4g}) {obj}")

    @property
    def struct(self) -> tuple:
        """The network structure: (layer, nodes, overrides, contacts)."""
        return (self.layer, self.nodes, self.overrides, self.contacts)

    def key(self) -> tuple:
        return (self.layer, self.nodes, self.overrides, self.contacts, self.disturbance,
                self.region["c"],
                self.region["ra"], self.objective, self.noise_scale)


def region_from(alpha: float, fast: float) -> dict:
    """Ellipse with guaranteed decay ``alpha = c - ra`` and fastest pole
    ``fast = c + ra`` [rad/s]; ``rb = c``."""
    c, ra = (alpha + fast) / 2, (fast - alpha) / 2
    return {"type": "ellipse", "c": float(f"{c:.6g}"), "ra": float(f"{ra:.6g}"),
            "rb": float(f"{c:.6g}")}


def layer_template(template, T: float, contacts: bool = False):
    """The template with a thin surface layer as the sensed node 0.

    Physical reading: the thermistor and the thermocouple touch the roller's
    surface, which is a thin layer on the heated body (the template's node
    0): the lamp heats the body and the surface follows it with a short lag,
    while a contact that starts with a mode (the pressure roller's nip,
    paper) cools the surface first. So the template's per-mode loss of node
    0 moves to the layer. ``contacts``: its per-mode couplings of node 0 (a
    coupling that exists only in a mode is a contact: the nip) move to the
    layer too (else they stay on the body); the base couplings (conduction
    inside the unit) stay on the body. A contact on the layer draws heat
    according to the partner's temperature: after a long print job the
    pressure roller is cool and the nip cools the surface more than after a
    short one -- with the nip on the body, unit B's observer explained that
    surface error by dragging the body's estimate, which was then wrong when
    the roller stopped (issue 11's peak). Validation decides. The layer's base loss
    is 0 (fixed: a loss of the layer and one of the body are the same to the
    data, the strict final fit refuses the pair). Start values: a tenth of
    node 0's capacity, a conductance giving a lag of ``T / 8`` (the sensor
    lag sets the time scale); the fit refines them and validation decides
    whether the layer is kept."""
    th = template.thermal
    n0 = th.nodes[0]
    name = "surface"
    while name in th.nodes:
        name += "_"
    cs = th.C[0] / 10.0
    raw = template.model_dump(exclude_none=True)
    raw["thermal"]["nodes"] = [name] + list(th.nodes)
    raw["thermal"]["C"] = [cs] + list(th.C)
    raw["thermal"]["loss"] = [0.0] + list(th.loss)   # its own base loss is the body's (confounded)
    raw["thermal"]["couplings"] = ([{"a": name, "b": n0, "g": float(f"{cs / (T / 8.0):.4g}")}]
                                   + [c.model_dump(exclude_none=True) for c in th.couplings])
    for m in raw["modes"]:
        if n0 in m.get("loss", {}):
            m["loss"] = {(name if k == n0 else k): v for k, v in m["loss"].items()}
        for c in (m.get("couplings", []) if contacts else []):   # the contact on the surface
            c.update({k: name for k in ("a", "b") if c[k] == n0})
    return _spec.Spec.model_validate(raw)


def structures(tmpl_of: dict, node_list, over_list, layer_list=(False, True),
               contact_list=(False, True)) -> list:
    """The network structures of step 4, ``(layer, N, overrides, contacts)``.

    tmpl_of : ``(layer, contacts) -> template`` for ``(False, False)``,
        ``(True, False)`` and ``(True, True)`` (:func:`layer_template`).
    N is the node count with the layer (the layer + the template's first
    ``n`` nodes). Skipped as duplicates: the contacts variant where there is
    no contact to move (no layer, node 0's loss only, or a template whose
    modes have no coupling of node 0) and "loss0" where it equals the
    template's overrides (one node, or no per-mode coupling or capacity)."""
    out = []
    for ly in layer_list:
        for n in node_list:
            for ov in over_list:
                for ct in contact_list:
                    N = n + ly
                    if ct and (not ly or ov == "loss0" or tmpl_of[True, True] == tmpl_of[True, False]):
                        continue
                    if ov == "loss0" and (N == 1 or not any(m.couplings or m.C
                                                            for m in tmpl_of[ly, ct].modes)):
                        continue
                    out.append((ly, N, ov, ct))
    return out


def region_scale(spec, T: float) -> float:
    """Factor on the region grid's fastest poles (``FAST_T / T``) so that the
    fastest grid region reaches 1.5x the plant's fastest pole (a fast,
    weakly observable pole, e.g. a surface layer, cannot be slowed down
    into a slower region); 1 when the sensor lag is the fastest scale."""
    A = _model.build(spec).A
    fast = max(float(np.max(np.abs(np.linalg.eigvals(a)))) for a in A)
    return max(1.0, 1.5 * fast * T / max(FAST_T))


def mode_seconds(logs, n_modes: int, startup: float = _score.STARTUP_S) -> np.ndarray:
    """Seconds of data per mode id after each log's start-up window, ``(n_modes,)``."""
    out = np.zeros(n_modes)
    for lg in logs:
        keep = (lg.t - lg.t[0]) >= startup
        dt = float(np.median(np.diff(lg.t))) if len(lg.t) > 1 else 0.0
        out += np.bincount(lg.mode[keep].astype(int), minlength=n_modes)[:n_modes] * dt
    return out


def sparse_modes(template, logs) -> list:
    """Modes whose own parameters the training logs cannot support: less than
    ``MIN_MODE_S`` of data after the start-up window. Physical rule, not a
    tuned one: a mode seen only inside the start-up transient (typically
    warm-up, at the beginning of every training log) has its override fitted
    on a handful of seconds where the initial-state error dominates, and
    validation cannot judge it (start-up is not scored). Such a mode shares
    the base parameters (the template's mode without overrides, e.g.
    standby) instead of an override fitted to noise -- its heater gains
    (e.g. a relay open in that mode) are kept."""
    sec = mode_seconds(logs, len(template.modes))
    return [m.name for k, m in enumerate(template.modes) if sec[k] < MIN_MODE_S]


def _override_template(template, overrides: str, shared: Sequence[str] = ()):
    """The template with only node 0's per-mode loss overridden ("loss0"):
    per-mode couplings and capacities dropped (heater gains, e.g. a relay
    that is open in a mode, are kept). Modes in ``shared`` (see
    :func:`sparse_modes`) keep no thermal override at all."""
    n0 = template.thermal.nodes[0]
    if overrides == "template" and not shared:
        return template
    modes = []
    for m in template.modes:
        d = {"name": m.name, "heater_gain": dict(m.heater_gain)}
        if m.sensor_T is not None:
            d["sensor_T"] = m.sensor_T
        if m.name in shared:
            pass
        elif overrides == "template":
            d.update(loss=dict(m.loss), C=dict(m.C),
                     couplings=[c.model_dump(exclude_none=True) for c in m.couplings])
        elif n0 in m.loss or m.couplings or m.C:
            d["loss"] = {n0: m.loss.get(n0, template.thermal.loss[0])}
        modes.append(d)
    return _paper._with(template, modes=modes)


def cap_fast_nodes(ir):
    """A fitted node with almost no heat capacity made quasi-static at the
    sampling limit, so the structure is not lost to :func:`model.build`'s
    ``|lambda| Ts <= MAX_POLE_TS`` rule.

    Only when the fitted model breaks that rule: every node ``i`` whose own
    rate ``|K_ii| / C_i`` (per mode) exceeds ``MAX_POLE_TS / (2 Ts)`` gets
    ``C_i = 2 |K_ii| Ts / MAX_POLE_TS`` (its base value and each mode's
    override, each raised to what the modes using it need). Gershgorin on
    ``C^-1 K`` (row ``i``: centre ``K_ii / C_i``, radius ``sum_j G_ij / C_i
    <= |K_ii| / C_i``) then bounds every network pole by ``max_i 2 |K_ii| /
    C_i <= MAX_POLE_TS / Ts``; the capped node's own pole sits near ``|lambda|
    Ts = MAX_POLE_TS / 2``. Conductances, losses and gains stay as fitted
    (the node was already quasi-static: its lag was below one sample).

    Parameters
    ----------
    ir : identify.IdentResult of a thermal fit.

    Returns
    -------
    ir : the same result, or a copy with the raised capacities in ``spec``
        and ``params`` and a message naming them.
    capped : tuple of str, the raised capacity parameters (``C.<node>`` or
        ``<mode>.C.<node>``).
    """
    spec = ir.spec
    th, Ts = spec.thermal, spec.Ts
    lim = _model.MAX_POLE_TS
    try:
        _model.build(spec)
        return ir, ()
    except DesignError:
        pass
    idx = {n: i for i, n in enumerate(th.nodes)}
    N = len(th.nodes)
    need = {}   # parameter name -> capacity it needs [J/K]
    for m in spec.modes:
        G = np.zeros((N, N))
        for c in list(th.couplings) + list(m.couplings):   # mode entries replace base ones
            G[idx[c.a], idx[c.b]] = G[idx[c.b], idx[c.a]] = c.g
        loss = np.array([m.loss.get(n, v) for n, v in zip(th.nodes, th.loss)], float)
        kii = G.sum(axis=1) + loss                          # |K_ii| [W/K]
        for i, n in enumerate(th.nodes):
            cap = m.C.get(n, th.C[i])
            if 2.0 * kii[i] * Ts / cap > lim:
                key = f"{m.name}.C.{n}" if n in m.C else f"C.{n}"
                need[key] = max(need.get(key, 0.0), 2.0 * kii[i] * Ts / lim)
    if not need:
        return ir, ()
    raw = spec.model_dump(exclude_none=True)
    for key, v in need.items():
        parts = key.split(".")
        if len(parts) == 2:
            raw["thermal"]["C"][idx[parts[1]]] = v
        else:
            next(d for d in raw["modes"] if d["name"] == parts[0])["C"][parts[2]] = v
    params = dict(ir.params)
    params.update(need)
    capped = tuple(sorted(need))
    msg = ("quasi-static: " + ", ".join(f"{k} {ir.params.get(k, float('nan')):.3g} -> {need[k]:.3g} J/K"
                                        for k in capped)
           + f" (raised to the sampling limit |lambda| Ts <= {lim:g}, Ts = {Ts:g} s)")
    new = dataclasses.replace(ir, spec=_spec.Spec.model_validate(raw), params=params,
                              messages=tuple(ir.messages) + (msg,))
    return new, capped


def fit_network(template, logs, N: int, overrides: str, strict: bool, ftol: float = FOLD_FTOL,
                shared: Sequence[str] = (), keep_refused: bool = False):
    """``identify`` with the sensor fixed. ``strict``: refuse parameters the
    logs cannot pin down (the final fit); else keep every parameter (folds;
    overrides of modes the fold does not visit stay at their start).
    ``shared``: modes without own thermal parameters (:func:`sparse_modes`).
    ``keep_refused`` (with ``strict``, for folds): a fit refused for an
    unidentifiable parameter is returned as it stands instead of raising
    (the pruning done so far kept; saves solving it again unpruned)."""
    template = _override_template(template, overrides, shared)
    net, idx = _identify._make_net(template, N, None, logs)
    seen = {template.modes[k].name for k in np.unique(np.concatenate([lg.mode for lg in logs]))}
    modes = {m.name for m in template.modes}
    free = [net.names[i] for i in idx if net.names[i] != "T"
            and not (net.names[i].split(".")[0] in modes and net.names[i].split(".")[0] not in seen)]
    try:
        ir = _identify.identify(logs, template, nodes=N, free=free, fix=[],
                                rel_std_max=_identify.REL_STD_MAX if strict else math.inf,
                                prune=strict, ftol=ftol)
    except DesignError as e:
        if not (keep_refused and getattr(e, "fit", None)):
            raise
        # the refused fit as it stands (parameters pruned so far at 0, the rest as
        # fitted): what a fold keeps, without solving the same problem again
        ir = _identify._result(template, *e.fit, N)
    # folds and final fit alike: what validation measured is what ships
    return cap_fast_nodes(ir)[0]


def final_network(template, logs, N: int, overrides: str, shared: Sequence[str] = (),
                  notes: list | None = None):
    """The final fit of a validated structure on all training logs, made the
    way its fold models were (step 4), so that what validation measured is
    what ships: strict first (unidentifiable parameters pruned or refused);
    if refused, the refused fit as it stands when it keeps every node
    connected, else every parameter kept (no pruning). A structure is then
    lost only when no such fit exists -- not because one parameter (e.g. a
    weak frame coupling) is poorly determined by the logs: the held-out
    folds already judged the model with it. Each fallback is noted (``notes``).

    Raises DesignError when no fit of the structure exists."""
    what = f"final fit N = {N}, overrides {overrides}"
    ir = None
    try:
        strict = fit_network(template, logs, N, overrides, strict=True, ftol=1e-8, shared=shared)
        if connected(strict.spec):
            return strict
        why = "a conductance pruned to 0 disconnects a node"
    except DesignError as e:
        why = str(e)[:160]
        if getattr(e, "fit", None):
            try:
                ir = cap_fast_nodes(_identify._result(_override_template(template, overrides, shared),
                                                      *e.fit, N))[0]
            except DesignError:
                ir = None
    if ir is not None and connected(ir.spec):
        how = "kept as fitted"
    else:
        ir = fit_network(template, logs, N, overrides, strict=False, ftol=1e-8, shared=shared)
        if not connected(ir.spec):
            raise DesignError("final fit disconnects a node (a conductance fitted to 0)")
        how = "refitted with every parameter kept"
    if notes is not None:
        notes.append(f"{what}: strict fit refused ({why}); {how}, as its fold models were")
    return ir


def connected(spec) -> bool:
    """Every node joined to node 0 through positive conductances in every mode."""
    th = spec.thermal
    idx = {n: i for i, n in enumerate(th.nodes)}
    for m in spec.modes:
        g = {frozenset((c.a, c.b)): c.g for c in th.couplings}
        g.update({frozenset((c.a, c.b)): c.g for c in m.couplings})
        seen, todo = {0}, [0]
        while todo:
            i = todo.pop()
            for pair, v in g.items():
                a, b = (idx[x] for x in pair)
                if v > 0 and i in (a, b):
                    j = b if i == a else a
                    if j not in seen:
                        seen.add(j)
                        todo.append(j)
        if len(seen) != len(th.nodes):
            return False
    return True


def robust_cost(group: Sequence[Candidate]) -> Callable:
    """Sort key for the observer settings of one structure once its final
    model (fitted on all logs) exists: the worse of the validation RMS (fold
    models, held-out blocks) and the final model's RMS on the training logs
    (``train_score``). A setting validated on the fold models can transfer
    badly to the final model (a poorly identified node moves between fits),
    and one that is poor on the logs its model was fitted to will not be
    better on new ones; neither figure alone decides. Within ``PARSIMONY`` of
    the best, a simpler setting (no disturbance) wins, then the lower mean of
    the two figures (a setting as good on one and better on the other);
    candidates without a ``train_score`` sort last."""
    def robust(c):
        return max(c.score, c.train_score) if math.isfinite(c.train_score) else math.inf

    best = min((robust(c) for c in group), default=math.inf)

    def key(c):
        r = robust(c)
        near = math.isfinite(r) and r <= best * (1 + PARSIMONY)
        return (0 if near else 1, c.disturbance if near else False,
                (c.score + c.train_score) / 2 if near else r)
    return key


def noise_levels(ir, logs, T: float, g: float, Ts: float) -> dict:
    """Noise levels for the "h2" objective from the fit residuals.

    sensor [degC]: the white part of the reading's residual to the sensor
    model driven by the thermocouple, ``std(diff(r)) / sqrt(2)``.
    node [K per step]: ``std`` of the per-step increments of node 0's
    open-loop residual (how fast the model drifts from the truth); used for
    every node (the others are not measured). sensor state: 1 % of it.
    disturbance [K per step]: the node-0 level divided by the node's
    ``A[0, w]`` Ts (the flux change that explains that drift in one step)."""
    dy, dth = [], []
    for lg in logs:
        r = _paper._sensor_pred(T, g, lg, Ts) - lg.y
        dy.append(np.diff(r))
        th, _ = _identify.simulate(ir.spec, lg)
        dth.append(np.diff(th - lg.theta_true))
    sy = float(np.std(np.concatenate(dy)) / math.sqrt(2))
    sn = float(np.std(np.concatenate(dth)))
    return {"sensor": max(sy, 1e-3), "node": max(sn, 1e-6)}


def _process_noise(sp, levels: dict, scale: float) -> list:
    mdl = _model.build(sp)
    N = len(sp.thermal.nodes)
    q = [levels["node"] * scale] * N + [levels["node"] * scale * 0.01] * (1 + (sp.sensor.T2 is not None))
    if sp.disturbance is not None:   # disturbance w [K] (the last state): dtheta_0 = A[0, w] Ts w per step
        a = float(np.max(np.abs(mdl.A[:, 0, -1]))) * sp.Ts
        q.append(levels["node"] * scale / max(a, 1e-9) * 0.1)
    return q


def observer_spec(template, ir, T: float, g: float, disturbance: bool, region: dict,
                  objective: str, levels: dict | None = None, noise_scale: float = 1.0,
                  offset: float = 0.0, T_modes: Sequence | None = None, T2: float | None = None):
    """The design-file Spec of a fitted network with the sensor (lag ``T``,
    DC gain ``g``, ``offset`` [K], per-mode lags ``T_modes`` (mode id ->
    s or None) as ``[[modes]] sensor_T``, a second pole ``T2`` [s] or
    None), disturbance and observer settings (``levels``:
    :func:`noise_levels`, for "h2")."""
    raw = ir.spec.model_dump(exclude_none=True)
    raw["modes"] = [{k: v for k, v in m.items() if v not in ({}, [])} for m in raw["modes"]]
    for k, m in enumerate(raw["modes"]):
        m.pop("sensor_T", None)
        if T_modes is not None and T_modes[k] is not None:
            m["sensor_T"] = float(T_modes[k])
    raw["sensor"] = {**raw["sensor"], "T": float(T), "gain": float(g)}
    if offset:
        raw["sensor"]["offset"] = float(offset)
    else:
        raw["sensor"].pop("offset", None)
    if T2 is not None:
        raw["sensor"]["T2"] = float(T2)
    else:
        raw["sensor"].pop("T2", None)
    if disturbance:
        raw["disturbance"] = {"node": ir.spec.thermal.nodes[0]}
    else:
        raw.pop("disturbance", None)
    raw["region"] = dict(region)
    des = {k: v for k, v in raw.get("design", {}).items()
           if k not in ("process_noise", "sensor_noise", "h2_aggregate")}
    raw["design"] = {**des, "objective": objective}
    if objective == "h2":
        sp = _spec.Spec.model_validate({**raw, "design": {**des, "objective": "feasibility"}})
        raw["design"].update(process_noise=[float(f"{v:.4g}") for v in
                                            _process_noise(sp, levels, noise_scale)],
                             sensor_noise=float(f"{levels['sensor']:.4g}"))
    return _spec.Spec.model_validate(raw)


def float_observer(sp):
    """Design only (no quantization): ``(F, G, estimate index)`` of the
    absolute-temperature observer, or DesignError."""
    mdl, sd, des = _pipeline.design_stage(sp)
    F, G = _quantize.observer_matrices(sd, des)
    return F, G, mdl.estimate_index


def run_observer(F, G, e: int, lg) -> np.ndarray:
    """Float run of ``xa+ = F xa + G [u; y; a]`` from ``xa = y0 1``; estimate
    before each step (the trajectory convention of ``reference.py``)."""
    n = F.shape[1]
    W = np.column_stack([lg.u, lg.y, lg.ambient])
    x = np.full(n, float(lg.y[0]))
    est = np.empty(len(lg.y))
    mode = lg.mode
    for k in range(len(est)):
        est[k] = x[e]
        m = mode[k]
        x = F[m] @ x + G[m] @ W[k]
    return est


def _val_rms(runs) -> float:
    return _score.score_logs(runs)["after_startup"]["rms"]


# --------------------------------------------------------------------------
# sensor model

def second_stage(s: np.ndarray, gd: np.ndarray, T1: np.ndarray, T2: float, Ts: float,
                 y0: float) -> np.ndarray:
    """The second stage of a two-pole sensor, ``T2 dy/dt = s - y``, driven
    by the first (``T1 ds/dt = g dtheta - s``, theta held over each period),
    exactly discretized: within a period ``s`` relaxes from ``s_k`` to
    ``g dtheta_k``, so ``y_{k+1} = a2 y_k + (1 - a2) g dtheta_k + kappa_k
    (s_k - g dtheta_k)`` with ``a2 = exp(-Ts/T2)`` and ``kappa = (Ts/T2) a2
    phi1(Ts (1/T2 - 1/T1))``, ``phi1(x) = (e^x - 1)/x``.

    Parameters
    ----------
    s : (L,) first-stage deviations [K] before each step; gd : (L,) its input
        ``g dtheta`` [K]; T1 : (L,) its lag in each step [s]; T2 [s];
        Ts [s]; y0 : the second stage's start [K].

    Returns
    -------
    (L,) second-stage deviations [K] before each step (the reading less
    ambient and offset). The one place of the second pole in the sensor
    fits (:func:`sensor_pred_modes`, :func:`corrected`).
    """
    a2 = math.exp(-Ts / T2)
    x = Ts * (1.0 / T2 - 1.0 / np.asarray(T1, float))
    small = np.abs(x) < 1e-8
    phi1 = np.where(small, 1.0 + x / 2.0, np.expm1(np.where(small, 1.0, x)) / np.where(small, 1.0, x))
    kappa = (Ts / T2) * a2 * phi1
    w = (1.0 - a2) * gd + kappa * (s - gd)
    return lfilter([0.0, 1.0], [1.0, -a2], w, zi=[y0])[0]


def fit_sensor_offset(logs, Ts: float, T_start: float, g_start: float = 1.0) -> tuple:
    """Least-squares ``(T, g, off)`` of :func:`paper._sensor_pred` on logs
    with the thermocouple; the offset is bounded to +-10 K (a sensor reading further
    off is a wiring or calibration fault, not a model parameter)."""
    def res(p):
        return np.concatenate([_paper._sensor_pred(math.exp(p[0]), p[1], lg, Ts, p[2]) - lg.y
                               for lg in logs])

    s = least_squares(res, [math.log(T_start), g_start, 0.0],
                      bounds=([math.log(Ts), 0.5, -10.0], [math.log(1e4), 1.5, 10.0]))
    return float(math.exp(s.x[0])), float(s.x[1]), float(s.x[2])


MIN_SENSOR_S = 10.0        # a mode needs this much training data for its own sensor lag


def sensor_pred_modes(Tm: np.ndarray, g: float, off: float, lg, Ts: float,
                      T2: float | None = None) -> np.ndarray:
    """:func:`paper._sensor_pred` with a lag per mode, ``Tm`` (M,) [s] (exact
    discretization of each sample in the mode of that sample; with ``T2``
    the first stage's) [degC] (L,)."""
    d = lg.theta_true - lg.ambient
    a = np.exp(-Ts / np.asarray(Tm, float))[lg.mode.astype(int)]
    y = np.empty(len(d))
    y[0] = float(lg.y[0] - lg.ambient[0] - off)
    # piecewise-constant mode: one IIR filter per segment
    cut = np.flatnonzero(np.diff(lg.mode)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(d)]])
    prev = y[0]
    for s0, s1 in zip(starts, ends):
        ak = float(a[s0])
        # z[j] = y[s0 + j + 1] = a y[s0 + j] + (1 - a) g d[s0 + j]
        z, _ = lfilter([1.0], [1.0, -ak], (1.0 - ak) * g * d[s0:s1], zi=[ak * prev])
        y[s0] = prev
        if s1 - s0 > 1:
            y[s0 + 1:s1] = z[:-1]
        prev = float(z[-1])
    if T2 is not None:
        y = second_stage(y, g * d, np.asarray(Tm, float)[lg.mode.astype(int)], T2, Ts, y[0])
    return y + lg.ambient + off


def _own_lag_modes(logs, Ts: float, n_modes: int) -> list:
    """Mode ids with at least ``MIN_SENSOR_S`` of data in ``logs``: the
    modes that get a sensor lag of their own."""
    sec = np.zeros(n_modes)
    for lg in logs:
        sec += np.bincount(lg.mode.astype(int), minlength=n_modes)[:n_modes] * Ts
    return [k for k in range(n_modes) if sec[k] >= MIN_SENSOR_S]


def fit_sensor_modes(logs, Ts: float, n_modes: int, T_start: float, g_start: float = 1.0,
                     with_offset: bool = False) -> tuple:
    """Least-squares per-mode sensor lags (modes with at least
    ``MIN_SENSOR_S`` of data in ``logs``), one DC gain and optionally an
    offset. A mode with less data keeps ``T_start``.
    Returns ``(Tm (n_modes,), g, off, own)`` with ``own`` the modes that got
    their own lag."""
    own = _own_lag_modes(logs, Ts, n_modes)
    Tb = float(T_start)

    def unpack(p):
        Tm = np.full(n_modes, Tb)
        Tm[own] = np.exp(p[:len(own)])
        return Tm, p[len(own)], (p[len(own) + 1] if with_offset else 0.0)

    def res(p):
        Tm, g, off = unpack(p)
        return np.concatenate([sensor_pred_modes(Tm, g, off, lg, Ts) - lg.y for lg in logs])

    x0 = [math.log(T_start)] * len(own) + [g_start] + ([0.0] if with_offset else [])
    lo = [math.log(Ts)] * len(own) + [0.5] + ([-10.0] if with_offset else [])
    hi = [math.log(1e4)] * len(own) + [1.5] + ([10.0] if with_offset else [])
    s = least_squares(res, x0, bounds=(lo, hi))
    Tm, g, off = unpack(s.x)
    return Tm, float(g), float(off), own


def fit_sensor_two(logs, Ts: float, n_modes: int, T_start: float, T2_start: float,
                   g_start: float = 1.0, per_mode: bool = False, with_offset: bool = False) -> tuple:
    """Least-squares two-pole sensor (:func:`sensor_pred_modes` with
    ``T2``): the first stage's lag (one for all modes, or per mode with
    ``per_mode``: modes with at least ``MIN_SENSOR_S`` of data, the others
    keep ``T_start``), the second stage's ``T2``, one DC gain, optionally an
    offset (+-10 K, as :func:`fit_sensor_offset`). Both lags at least one
    period. Returns ``(Tm (n_modes,), T2, g, off, own)``, ``own`` the modes
    with a lag of their own (empty without ``per_mode``)."""
    own = _own_lag_modes(logs, Ts, n_modes) if per_mode else []
    nT = len(own) if per_mode else 1

    def unpack(p):
        Tm = np.full(n_modes, float(T_start) if per_mode else math.exp(p[0]))
        if per_mode:
            Tm[own] = np.exp(p[:nT])
        return Tm, math.exp(p[nT]), p[nT + 1], (p[nT + 2] if with_offset else 0.0)

    def res(p):
        Tm, T2, g, off = unpack(p)
        return np.concatenate([sensor_pred_modes(Tm, g, off, lg, Ts, T2) - lg.y for lg in logs])

    x0 = [math.log(T_start)] * nT + [math.log(T2_start), g_start] + ([0.0] if with_offset else [])
    lo = [math.log(Ts)] * (nT + 1) + [0.5] + ([-10.0] if with_offset else [])
    hi = [math.log(1e4)] * (nT + 1) + [1.5] + ([10.0] if with_offset else [])
    x0 = np.clip(x0, lo, hi)
    s = least_squares(res, x0, bounds=(lo, hi))
    Tm, T2, g, off = unpack(s.x)
    return Tm, float(T2), float(g), float(off), own


#: Sensor models, simplest first within each family; the two-pole ones (a
#: second lag in series, ``[sensor] T2``) come after every one-pole model
SENSOR_MODELS = ("unit", "gain", "offset", "mode_lag", "mode_lag+offset",
                 "two_pole", "two_pole+offset", "mode_lag+two_pole", "mode_lag+two_pole+offset")
#: start of a two-pole fit: the one-lag fit's T split between the stages
#: (unequal: the two lags enter symmetrically, equal starts sit on a saddle)
TWO_POLE_SPLIT = (0.6, 0.4)


def _two_pole_fit(k: str, logs, Ts: float, n_modes: int, T: float, g: float, common=None) -> tuple:
    """Fit of two-pole sensor model ``k`` on ``logs`` from the one-lag fit
    ``(T, g)``; the per-mode ones start from the common two-pole fit
    ``common`` ``(Tm, T2, g, off, own)`` of the same logs."""
    off = k.endswith("+offset")
    if k.startswith("mode_lag"):
        Tc, T2c, gc = float(common[0][0]), common[1], common[2]
        return fit_sensor_two(logs, Ts, n_modes, Tc, T2c, gc, per_mode=True, with_offset=off)
    return fit_sensor_two(logs, Ts, n_modes, TWO_POLE_SPLIT[0] * T, TWO_POLE_SPLIT[1] * T, g,
                          with_offset=off)


def select_sensor(train, fls, Ts: float, T_start: float, n_modes: int | None = None,
                  models: Sequence[str] = SENSOR_MODELS) -> dict:
    """The sensor model by validation, ``models`` simplest first: lag only
    (g = 1), lag + DC gain, + offset, a lag per mode + DC gain
    (``[[modes]] sensor_T``), the same + offset, then the same with a second
    lag in series (``[sensor] T2``): two poles + DC gain, + offset, a
    first-stage lag per mode, + offset. Each is fitted on every fold's
    training part and scored by the reading's RMS residual on its held-out
    part (pooled over the folds); a richer model wins only with a held-out
    RMS more than ``PARSIMONY`` below the best simpler one's. The winner is
    refitted on all logs. Returns the ``sensor`` dict of fit.json (``T_s``
    the common lag (of the first stage with two poles), also the lag of
    modes without their own; ``T_modes`` per mode id or None, ``T2_s`` the
    second stage's lag or None, ``gain``, ``offset``, ``model``, held-out
    RMS per model)."""
    if n_modes is None:
        n_modes = int(max(int(lg.mode.max()) for lg in train)) + 1
    sf = _paper.fit_sensor(train, Ts, T_start)
    res = {k: [] for k in models}
    two = [k for k in models if "two_pole" in k]
    for tr, ho in fls:
        s = _paper.fit_sensor(tr, Ts, sf.T)
        preds = {}
        if "unit" in res:
            preds["unit"] = lambda lg: _paper._sensor_pred(s.T_unit, 1.0, lg, Ts, 0.0)
        if "gain" in res:
            preds["gain"] = lambda lg: _paper._sensor_pred(s.T, s.g, lg, Ts, 0.0)
        if "offset" in res:
            To, go, oo = fit_sensor_offset(tr, Ts, s.T, s.g)
            preds["offset"] = lambda lg, To=To, go=go, oo=oo: _paper._sensor_pred(To, go, lg, Ts, oo)
        for k in ("mode_lag", "mode_lag+offset"):
            if k in res:
                Tm, gm, om, _ = fit_sensor_modes(tr, Ts, n_modes, s.T, s.g, k.endswith("offset"))
                preds[k] = lambda lg, Tm=Tm, gm=gm, om=om: sensor_pred_modes(Tm, gm, om, lg, Ts)
        fits2 = {}
        if two:
            fits2["two_pole"] = _two_pole_fit("two_pole", tr, Ts, n_modes, s.T, s.g)
        for k in two:
            if k not in fits2:
                fits2[k] = _two_pole_fit(k, tr, Ts, n_modes, s.T, s.g, fits2["two_pole"])
            Tm, T2, gm, om, _ = fits2[k]
            preds[k] = lambda lg, Tm=Tm, T2=T2, gm=gm, om=om: sensor_pred_modes(Tm, gm, om, lg, Ts, T2)
        for lg in ho:
            for k, f in preds.items():
                res[k].append(f(lg) - lg.y)
    rms = {k: _paper._rms(np.concatenate(v)) for k, v in res.items()}
    model = models[0]
    for k in models[1:]:   # each richer model must beat the best simpler one (by PARSIMONY)
        if rms[k] < rms[model] * (1.0 - PARSIMONY):
            model = k
    T_modes, T2 = None, None
    if model == "unit":
        T, g, off = sf.T_unit, 1.0, 0.0
    elif model == "gain":
        T, g, off = sf.T, sf.g, 0.0
    elif model == "offset":
        T, g, off = fit_sensor_offset(train, Ts, sf.T, sf.g)
    elif "two_pole" in model:
        common = _two_pole_fit("two_pole", train, Ts, n_modes, sf.T, sf.g)
        Tm, T2, g, off, own = (common if model == "two_pole" else
                               _two_pole_fit(model, train, Ts, n_modes, sf.T, sf.g, common))
        # the first stage's common lag (the network fit's; that of modes without their own)
        T = float(Tm[0]) if not own else float(common[0][0])
        T2 = float(f"{T2:.5g}")
        if own:
            T_modes = [float(f"{Tm[k]:.5g}") if k in own else None for k in range(n_modes)]
    else:
        Tm, g, off, own = fit_sensor_modes(train, Ts, n_modes, sf.T, sf.g,
                                           model.endswith("offset"))
        T = sf.T   # the network fit's lag and that of modes without data of their own
        T_modes = [float(f"{Tm[k]:.5g}") if k in own else None for k in range(n_modes)]
    off = round(off, 3)   # a tidy design-file value (1 mK; the observer uses this one)
    return {"T_s": T, "gain": g, "offset": off, "T_modes": T_modes, "T2_s": T2,
            "fit": dataclasses.asdict(sf),
            "validation_rms": rms, "model": model,
            "validation_rms_unit": rms.get("unit", math.nan),
            "validation_rms_gain": rms.get("gain", math.nan),
            "validation_rms_offset": rms.get("offset", math.nan)}


def compensator_lag(sensor: dict) -> tuple:
    """``(T [s], g)`` of the one-lag model-free compensator G2 for the
    sensor model of :func:`select_sensor`: its common lag and gain, or,
    for a two-pole model, the one-lag fit's (G2 inverts one lag)."""
    if sensor.get("T2_s") is not None:
        return sensor["fit"]["T"], sensor["fit"]["g"]
    return sensor["T_s"], sensor["gain"]


def corrected(lg, g: float, off: float = 0.0, T2: float | None = None, T1=None, Ts: float | None = None):
    """The log with the reading mapped back to the roller's scale:
    ``ambient + (y - ambient - off) / g`` (the network fit's sensor model
    has unit gain, no offset and one lag). With a second sensor pole
    ``T2`` [s] (first-stage lags ``T1`` (M,) per mode id [s], period
    ``Ts``) the reading is also mapped onto the first stage: the difference
    of the one- and two-stage predictions from the thermocouple
    (:func:`sensor_pred_modes`, unit gain) is added, so the network fit's
    one-lag reading residual keeps its meaning (no differentiation of the
    noisy reading)."""
    if T2 is not None:
        T1 = np.asarray(T1, float)
        y = lg.ambient + (lg.y - lg.ambient - off) / g
        one = dataclasses.replace(lg, y=y)
        y = y + sensor_pred_modes(T1, 1.0, 0.0, one, Ts) - sensor_pred_modes(T1, 1.0, 0.0, one, Ts, T2)
        return dataclasses.replace(lg, y=y)
    return _paper._corrected(lg, g, off)


def minus_offset(lg, off: float):
    """The log with the observer's input ``y - off`` as its reading."""
    return lg if off == 0.0 else dataclasses.replace(lg, y=lg.y - off)


# --------------------------------------------------------------------------
# the fit

@dataclass
class FitResult:
    """Everything ``fit`` writes. ``winner`` : Candidate; ``text`` : the
    model.toml text; ``result`` : PipelineResult; ``candidates`` : every
    Candidate tried (validated); ``validation`` : per-mode scores and
    traces of the winner on the held-out folds."""

    winner: Candidate
    text: str
    result: object
    candidates: list
    sensor: dict
    fold_kind: str
    ident: object
    validation: dict
    train_score: dict
    timings: dict
    train_names: tuple
    notes: list



# --------------------------------------------------------------------------
# parallel orchestration: independent candidates on the machine's cores

JOBS_ENV = "PYDESIGN_JOBS"
_PMAP_FN = None   # the job of the current pool: a forked worker inherits it (no pickling of closures)


def fit_jobs(jobs: int | None = None) -> int:
    """Worker processes for :func:`fit`: ``jobs`` if given, else the env var
    ``PYDESIGN_JOBS``, else ``min(2, os.cpu_count())``; 1 (serial) where
    ``fork`` is unavailable (the workers inherit the fit's state by fork)."""
    if jobs is None:
        env = os.environ.get(JOBS_ENV, "").strip()
        try:
            jobs = int(env) if env else min(2, os.cpu_count() or 1)
        except ValueError:
            raise DesignError(f"{JOBS_ENV}={env!r}: expected a whole number of worker processes")
    if jobs < 1:
        raise DesignError(f"jobs = {jobs}: expected at least 1 worker process")
    return jobs if "fork" in multiprocessing.get_all_start_methods() else 1


def _pmap_init() -> None:
    # one BLAS thread per worker: the workers already use the cores
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)


def _pmap_call(x):
    return _PMAP_FN(x)


def pmap(fn: Callable, items: Sequence, jobs: int, cost: Callable | None = None):
    """``map(fn, items)`` in ``jobs`` forked worker processes, results in the
    order of ``items`` (never completion order: every later tie-break sees
    the serial order). ``fn`` must not rely on mutating the caller's state
    (a worker's writes are lost): it returns what it computed. Serial for
    ``jobs`` 1 or a single item. ``cost(item)``: a relative run-time
    estimate; the costliest items are submitted first (the pool's tail is
    then short), the results still come in the order of ``items``."""
    global _PMAP_FN
    items = list(items)
    if jobs <= 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    from concurrent.futures import ProcessPoolExecutor
    _PMAP_FN = fn
    try:
        with ProcessPoolExecutor(min(jobs, len(items)), mp_context=multiprocessing.get_context("fork"),
                                 initializer=_pmap_init) as ex:
            order = sorted(range(len(items)), key=lambda i: -cost(items[i])) if cost else range(len(items))
            futs = {i: ex.submit(_pmap_call, items[i]) for i in order}
            for i in range(len(items)):
                yield futs[i].result()
    finally:
        _PMAP_FN = None


def _progress(msg: str) -> None:
    print(f"fit: {msg}", file=sys.stderr, flush=True)


def merged(template, logs) -> tuple:
    """The template and logs with every mode merged into one: the paper's
    single model (``paper table1``). One mode named ``MERGED_MODE`` without
    overrides (the base parameters, every heater at its base gain) and
    every log's mode ids set to 0; the logs were checked against the
    original template first."""
    tm = _paper._with(template, modes=[{"name": MERGED_MODE}])
    return tm, [_paper._merged(lg) for lg in logs]


MERGED_MODE = "single"


def fit(train_paths: Sequence[str | Path], config: str | Path | None = None,
        progress: Callable[[str], None] | None = _progress, grid: dict | None = None,
        merge_modes: bool = False, jobs: int | None = None) -> FitResult:
    """Run the whole fit (see the module doc); nothing is written here.

    grid : optional overrides of the candidate grid, keys ``nodes`` (list of
        N), ``overrides``, ``layer`` and ``contacts`` (lists of bool: a
        surface layer; the modes' contacts on it), ``alpha_T``, ``fast_T``,
        ``struct_grid``, ``objectives``, ``disturbance`` (list of bool), ``sensor_models``
        (subset of :data:`SENSOR_MODELS`, simplest first) -- for tests.
    merge_modes : fit one model for all modes merged into one (:func:`merged`;
        the single-model observer of ``paper table1``).
    jobs : worker processes for the independent candidates (None:
        :func:`fit_jobs`); the result does not depend on it.
    """
    say = progress or (lambda m: None)
    jobs = fit_jobs(jobs)
    t_start = time.perf_counter()
    timings, notes = {}, []
    template, _ = _spec.load(config if config is not None else _resources.example(DEFAULT_TEMPLATE))
    if template.thermal is None:
        raise DesignError(f"{config}: fit needs a [thermal] template")
    train = load_training(train_paths, template)
    if merge_modes:
        template, train = merged(template, train)
    Ts = template.Ts
    M = len(template.modes)
    mode_names = [m.name for m in template.modes]
    grid = dict(grid or {})

    # 2. sensor
    t0 = time.perf_counter()
    say("sensor fit (lag, DC gain, offset)")
    fold_kind, fls = folds(train, M)
    sensor = select_sensor(train, fls, Ts, template.sensor.T or 4.0, M,
                           grid.get("sensor_models", SENSOR_MODELS))
    T, g, off, Tm = sensor["T_s"], sensor["gain"], sensor["offset"], sensor["T_modes"]
    T2 = sensor["T2_s"]
    # the regions' time scale: the sensor's whole lag (its mean delay, T + T2 for two poles)
    Tr = T + (T2 or 0.0)
    say(f"sensor: T = {T:.3f} s"
        + (" (per mode " + ", ".join(f"{mode_names[k]} {v:.3f}" for k, v in enumerate(Tm)
                                     if v is not None) + ")" if Tm else "")
        + (f", second pole T2 = {T2:.3f} s" if T2 is not None else "")
        + f", gain = {g:.4f}, offset = {off:+.3f} K (chosen: {sensor['model']}; held-out reading "
        f"RMS " + ", ".join(f"{k} {v:.3f} K" for k, v in sensor["validation_rms"].items())
        + f"); folds: {fold_kind}")
    timings["sensor_s"] = time.perf_counter() - t0
    # the network fit sees the chosen sensor lags (fixed): per mode where chosen, else T (a
    # template's own sensor_T / offset are replaced by what validation chose)
    tm = _paper._with(template, sensor={"T": T, "offset": 0.0, "T2": None},
                      modes=[{**{k: v for k, v in m.model_dump(exclude_none=True).items()
                                 if k != "sensor_T"},
                              **({"sensor_T": Tm[k]} if Tm and Tm[k] is not None else {})}
                             for k, m in enumerate(template.modes)])
    T1 = np.array([T if not Tm or Tm[k] is None else Tm[k] for k in range(M)])   # first-stage lags
    corr = lambda logs: [corrected(lg, g, off, T2, T1, Ts) for lg in logs]   # noqa: E731

    # 4. structure
    t0 = time.perf_counter()
    shared = sparse_modes(template, train)
    if shared:
        notes.append(f"modes with < {MIN_MODE_S:g} s of training data after start-up share the base "
                     f"parameters: {', '.join(shared)}")
        say(notes[-1])
    Nt = len(template.thermal.nodes)
    node_list = list(grid.get("nodes", range(1, Nt + 1)))
    over_list = list(grid.get("overrides", ("template", "loss0")))
    layer_list = list(grid.get("layer", (False, True)))
    struct_grid = grid.get("struct_grid", STRUCT_GRID)
    contact_list = list(grid.get("contacts", (False, True)))
    # (layer, contacts) -> the template of that structure
    tmpl_of = {(False, False): tm, (True, False): layer_template(tm, T),
               (True, True): layer_template(tm, T, contacts=True)}
    fold_models, fold_levels, scale = {}, {}, {}
    cands = []

    def validate(c: Candidate) -> Candidate:
        runs, per = [], []
        for f, (tr, ho) in enumerate(fls):
            ir = fold_models.get(c.struct + (f,))
            if ir is None:
                c.note = "fold fit failed"
                return c
            try:
                lv = fold_levels.get(c.struct + (f,)) if c.objective == "h2" else None
                if c.objective == "h2" and lv is None:
                    lv = fold_levels[c.struct + (f,)] = noise_levels(ir, corr(tr), T, g, Ts)
                sp = observer_spec(tmpl_of[c.layer, c.contacts], ir, T, g, c.disturbance,
                                   c.region, c.objective, lv, c.noise_scale, offset=off, T_modes=Tm, T2=T2)
                F, G, e = float_observer(sp)
            except DesignError as err:
                c.note = f"fold {f + 1}: {str(err)[:160]}"
                return c
            fr = [(lg.t, lg.mode, run_observer(F, G, e, minus_offset(lg, off)), lg.theta_true)
                  for lg in ho]
            per.append(_val_rms(fr))
            runs += fr
        sc = _score.score_logs(runs)["after_startup"]
        c.score, c.val_max = sc["rms"], sc["max"]
        c.per_fold = per
        return c

    def validate_job(c: Candidate) -> tuple:
        # a worker's noise levels go back with its candidate (the caller's cache)
        c = validate(c)
        return c, {k: v for k, v in fold_levels.items() if k[:-1] == c.struct}

    def validate_all(new: list) -> None:
        """Validate ``new`` (in workers), append them to ``cands`` in order."""
        for c, lv in pmap(validate_job, new, jobs):
            for k, v in lv.items():
                fold_levels.setdefault(k, v)
            cands.append(c)

    def fit_structure(st):
        """Fold fits and region grid of one structure: (its fold models, its
        region scale or None, its candidates, notes, progress lines); run in
        a worker, so it returns everything instead of writing the caller's
        lists (its fold models also go into this process's ``fold_models``,
        which its candidates' validation reads)."""
        out_notes, lines = [], []
        log = say if jobs == 1 else lines.append   # a worker's lines are printed in order by the caller
        mine = []
        ly, N, ov, ct = st
        tn = tmpl_of[ly, ct]
        what = (f"N = {N}{' (surface layer' + (', contacts on it)' if ct else ')') if ly else ''}, "
                f"overrides {ov}")
        ok = True
        for f, (tr, ho) in enumerate(fls):
            log(f"structure {what}: network fit on fold {f + 1}/{len(fls)}")
            # as the final fit (unidentifiable parameters pruned); a fold too
            # short for that keeps the refused fit as it stands -- unless its
            # pruning disconnects a node (a floating node is undetectable: no
            # observer) or it could not start: then every parameter is kept
            try:
                m = fit_network(tn, corr(tr), N, ov, strict=True, shared=shared, keep_refused=True)
                if not connected(m.spec):
                    raise DesignError("pruning disconnects a node")
                fold_models[st + (f,)] = m
            except DesignError:
                try:
                    fold_models[st + (f,)] = fit_network(tn, corr(tr), N, ov, strict=False,
                                                         shared=shared)
                except DesignError as e:
                    out_notes.append(f"{what}, fold {f + 1}: {e}")
                    ok = False
                    break
        models = {k: v for k, v in fold_models.items() if k[:-1] == st}
        if not ok:
            return models, None, [], out_notes, lines
        try:
            sc_st = max(region_scale(fold_models[st + (f,)].spec, Tr) for f in range(len(fls)))
        except DesignError as e:   # e.g. a fold fit with a pole too fast for Ts
            out_notes.append(f"{what}: {e}")
            return models, None, [], out_notes, lines
        for at, ft in struct_grid:
            mine.append(validate(Candidate(N, ov, False, region_from(at / Tr, sc_st * ft / Tr),
                                           "feasibility", layer=ly, contacts=ct)))
        best = min((c.score for c in mine if math.isfinite(c.score)), default=math.nan)
        log(f"structure {what}: best validation RMS {best:.3f} K")
        return models, sc_st, mine, out_notes, lines

    sts = list(structures(tmpl_of, node_list, over_list, layer_list, contact_list))
    if jobs > 1:
        say(f"structures: {len(sts)} candidate structures on {min(jobs, len(sts))} worker processes")
    # the fold fits grow with the states: N nodes (+1 for a surface layer), costliest submitted first
    for st, (models, sc_st, mine, out_notes, lines) in zip(sts, pmap(fit_structure, sts, jobs,
                                                                      cost=lambda st: st[1] + st[0])):
        fold_models.update(models)
        notes.extend(out_notes)
        for line in lines:
            say(line)
        if sc_st is not None:
            scale[st] = sc_st
            cands.extend(mine)
    timings["structure_s"] = time.perf_counter() - t0
    ok = [c for c in cands if math.isfinite(c.score)]
    if not ok:
        raise DesignError("fit: no structure gave a feasible observer on the validation folds ("
                          + (notes[-1] if notes else cands[-1].note if cands else "no candidate") + ")")

    # 5. observer settings for the best structure: disturbance and objectives
    t0 = time.perf_counter()
    ranked = sorted(ok, key=lambda c: c.score)
    structs = []
    for c in ranked:
        if c.struct not in structs:
            structs.append(c.struct)
    done = {c.key() for c in cands}
    for ly, N, ov, ct in structs[:1]:
        st = (ly, N, ov, ct)
        for dist in grid.get("disturbance", (False, True)):
            say(f"observer grid for N = {N}{' (surface layer)' if ly else ''}"
                f"{' (contacts on it)' if ct else ''}, overrides {ov}, "
                f"disturbance {'yes' if dist else 'no'}")
            new = []
            for at in grid.get("alpha_T", ALPHA_T):
                for ft in grid.get("fast_T", FAST_T):
                    c = Candidate(N, ov, dist, region_from(at / Tr, scale[st] * ft / Tr),
                                  "feasibility", layer=ly, contacts=ct)
                    if c.key() not in done:
                        done.add(c.key())
                        new.append(c)
            validate_all(new)
            okd = [c for c in cands if (c.struct, c.disturbance) == (st, dist)
                   and math.isfinite(c.score)]
            if okd:
                b = min(okd, key=lambda c: c.score)
                new = []
                for obj in grid.get("objectives", OBJECTIVES):
                    for sc in (grid.get("noise_scales", NOISE_SCALES) if obj == "h2" else (1.0,)):
                        c = Candidate(N, ov, dist, b.region, obj, sc, layer=ly, contacts=ct)
                        if c.key() not in done:
                            done.add(c.key())
                            new.append(c)
                validate_all(new)
                # the best objective setting on the next best regions too
                okd = [c for c in cands if (c.struct, c.disturbance) == (st, dist)
                       and math.isfinite(c.score)]
                top = min(okd, key=lambda c: c.score)
                regs = []
                for c in sorted(okd, key=lambda c: c.score):
                    if c.region not in regs and c.region != top.region:
                        regs.append(c.region)
                new = []
                for reg in regs[:2]:
                    c = Candidate(N, ov, dist, reg, top.objective, top.noise_scale, layer=ly,
                                  contacts=ct)
                    if c.key() not in done:
                        done.add(c.key())
                        new.append(c)
                validate_all(new)
    timings["observer_s"] = time.perf_counter() - t0

    # 6. the winner: best validated candidate passing the full pipeline
    t0 = time.perf_counter()
    ok = [c for c in cands if math.isfinite(c.score)]
    best = min(c.score for c in ok)

    def cost(c):  # simplicity breaks near-ties: fewer nodes, no disturbance, fewer overrides
        near = c.score <= best * (1 + PARSIMONY)
        return (0 if near else 1, (c.nodes, c.disturbance, c.overrides != "loss0") if near else (),
                c.score)

    winner = result = text = ident = None
    train_c = corr(train)        # the training logs with the sensor's gain and offset taken out
    structs_tried = []
    for c0 in sorted(ok, key=cost):
        st = c0.struct
        if st in structs_tried:
            continue
        structs_tried.append(st)
        group = [c for c in ok if c.struct == st]
        say(f"final network fit on all logs: N = {c0.nodes}"
            f"{' (surface layer)' if c0.layer else ''}{' (contacts on it)' if c0.contacts else ''}, "
            f"overrides {c0.overrides}")
        try:
            ir = final_network(tmpl_of[c0.layer, c0.contacts], train_c, c0.nodes, c0.overrides,
                               shared, notes)
        except DesignError as e:
            for c in group:
                c.note = f"final fit refused: {str(e)[:160]}"
            continue
        # the observer settings of this structure, on the final model: its float
        # observer on the training logs (after start-up) -- settings validated on
        # the fold models need not suit the model refitted on all logs
        lv = noise_levels(ir, train_c, T, g, Ts)
        say(f"observer settings on the final model: {len(group)} candidates on the training logs")

        final_spec = {}   # candidate key -> its design-file Spec on the final model

        def on_final(c):
            try:
                sp = final_spec[c.key()] = observer_spec(tmpl_of[c.layer, c.contacts], ir, T, g,
                                                         c.disturbance, c.region, c.objective, lv,
                                                         c.noise_scale, offset=off, T_modes=Tm, T2=T2)
                F, G, e = float_observer(sp)
                sc = _score.score_logs([(lg.t, lg.mode, run_observer(F, G, e, minus_offset(lg, off)),
                                         lg.theta_true) for lg in train])["after_startup"]
                c.train_score, c.train_max = sc["rms"], sc["max"]
            except DesignError as err:
                c.note = f"final model: {str(err)[:160]}"

        for c in group:
            on_final(c)
        # the objectives on the region that ranks first now, if step 5 did not try them there
        top = min(group, key=robust_cost(group))
        if math.isfinite(top.train_score):
            for obj in grid.get("objectives", OBJECTIVES):
                for sc in (grid.get("noise_scales", NOISE_SCALES) if obj == "h2" else (1.0,)):
                    c = Candidate(top.nodes, top.overrides, top.disturbance, top.region, obj, sc,
                                  layer=top.layer, contacts=top.contacts)
                    if c.key() not in done:
                        done.add(c.key())
                        cands.append(validate(c))
                        if math.isfinite(c.score):
                            on_final(c)
                            group.append(c)
        for c in sorted(group, key=robust_cost(group)):
            if not math.isfinite(c.train_score):
                continue
            say(f"pipeline for {c.label()}")
            try:
                txt = model_toml(final_spec[c.key()], template, c, ir, sensor, train, fold_kind)
                res = _paper.run_design_text(txt, "model.toml")
            except DesignError as e:
                c.note = f"pipeline refused: {str(e)[:160]}"
                continue
            if not res.certificate.certified:
                c.note = "not certified"
                continue
            winner, result, text, ident = c, res, txt, ir
            break
        if winner is not None:
            break
    timings["final_s"] = time.perf_counter() - t0
    if winner is None:
        raise DesignError("fit: no validated candidate passes the full pipeline ("
                          + "; ".join(sorted({c.note for c in ok if c.note}))[:300] + ")")
    say(f"winner: {winner.label()}, validation RMS {winner.score:.3f} K, final model on the "
        f"training logs {winner.train_score:.3f} K")

    # validation traces of the winner (fold models), training score of the final model
    val_runs, traces = [], {}
    for f, (tr, ho) in enumerate(fls):
        sp = observer_spec(tmpl_of[winner.layer, winner.contacts], fold_models[winner.struct + (f,)],
                           T, g, winner.disturbance, winner.region, winner.objective,
                           fold_levels.get(winner.struct + (f,)), winner.noise_scale, offset=off,
                           T_modes=Tm, T2=T2)
        F, G, e = float_observer(sp)
        for lg in ho:
            est = run_observer(F, G, e, minus_offset(lg, off))
            val_runs.append((lg.t, lg.mode, est, lg.theta_true))
            traces[lg.name] = {"t": lg.t, "mode": lg.mode, "theta": lg.theta_true, "y": lg.y,
                               "est": est}
    validation = {"score": _score.score_logs(val_runs, mode_names),
                  "raw": _score.score_logs([(lg.t, lg.mode, lg.y, lg.theta_true)
                                            for _, ho in fls for lg in ho], mode_names),
                  "traces": traces}
    from ..core import reference as _reference
    q = result.quantized
    tr_runs = [(lg.t, lg.mode, _reference.run_float(q, float(lg.y[0]), lg.mode, lg.u, lg.y,
                                                   lg.ambient)[0], lg.theta_true) for lg in train]
    timings["total_s"] = time.perf_counter() - t_start
    return FitResult(winner=winner, text=text, result=result, candidates=cands, sensor=sensor,
                     fold_kind=fold_kind, ident=ident, validation=validation,
                     train_score=_score.score_logs(tr_runs, mode_names), timings=timings,
                     train_names=tuple(lg.name for lg in train), notes=notes)


# --------------------------------------------------------------------------
# outputs

def model_toml(sp, template, c: Candidate, ir, sensor: dict, train, fold_kind: str) -> str:
    """The design file of the winner (a ``[thermal]`` file: generate,
    simulate and sweep accept it)."""
    doc = sp.model_dump(exclude_none=True)
    th = {k: doc["thermal"][k] for k in ("nodes", "C", "loss", "couplings", "heaters")
          if doc["thermal"].get(k) not in (None, [])}
    modes = [{k: v for k, v in m.items() if v not in ({}, [])} for m in doc["modes"]]
    out = {"name": template.name, "Ts": doc["Ts"], "thermal": th, "modes": modes}
    for k in ("sensor", "disturbance", "ambient", "region", "design", "fixed_point", "c"):
        if k in doc:
            out[k] = doc[k]
    header = [f"Made by pydesign fit from {', '.join(lg.name for lg in train)} (training logs only).",
              f"Sensor: T dy/dt = gain * dtheta - y, reading = ambient + y + offset, T = "
              f"{sensor['T_s']:.4g} s, gain = {sensor['gain']:.4g}, offset = "
              f"{sensor.get('offset', 0.0):.4g} K"
              + (" (per-mode lags: [[modes]] sensor_T)" if sensor.get("T_modes") else "")
              + (f", second pole in series T2 = {sensor['T2_s']:.4g} s (T ds/dt = gain * dtheta - s, "
                 f"T2 dy/dt = s - y)" if sensor.get("T2_s") is not None else "")
              + f" ({sensor['model']} chosen on held-out folds).",
              f"Chosen by validation ({fold_kind}, RMS after the first 60 s of each held-out log): "
              f"N = {c.nodes} nodes{' (node 0 a surface layer on the heated body)' if c.layer else ''}"
              f"{' (per-mode contacts on the layer)' if c.contacts else ''}, "
              f"per-mode overrides: {c.overrides}, disturbance state: "
              f"{'yes' if c.disturbance else 'no'}, objective {c.objective},",
              f"  region c - ra = {c.region['c'] - c.region['ra']:.4g} rad/s (guaranteed decay), "
              f"c + ra = {c.region['c'] + c.region['ra']:.4g} rad/s (fastest pole); "
              f"validation RMS {c.score:.3f} K.",
              "Open-loop fit RMS [K] per log (theta = node 0 vs thermocouple, y = sensor): "
              + ", ".join(f"{k} {v['theta']:.3f}/{v['y']:.3f}" for k, v in ir.rms_per_log.items())]
    shared = sparse_modes(template, train)
    if shared:
        header.append(f"Modes with < {MIN_MODE_S:g} s of training data after start-up share the base "
                      f"parameters: {', '.join(shared)}")
    if ir.pruned:
        header.append(f"Fitted to ~0 and fixed at 0: {', '.join(ir.pruned)}")
    text = _toml_writer.document(out, header)
    _model.build(_spec.parse(text, "model.toml"))
    return text


def _jsonable(fr: FitResult) -> dict:
    c = fr.winner
    r = fr.result
    return {"format": "pydesign-fit/1", "train": list(fr.train_names), "folds": fr.fold_kind,
            "sensor": fr.sensor,
            "winner": {**dataclasses.asdict(c), "label": c.label()},
            "candidates": [{**dataclasses.asdict(x), "label": x.label()} for x in fr.candidates],
            "network": {"params": fr.ident.params, "rel_std": fr.ident.rel_std,
                        "rms_per_log": fr.ident.rms_per_log, "rms_per_mode": fr.ident.rms_per_mode,
                        "pruned": list(fr.ident.pruned)},
            "validation_score": fr.validation["score"], "training_raw_score": fr.validation["raw"],
            "training_score_final_model": fr.train_score,
            "design": {"rho": r.design.rho, "certified": bool(r.certificate.certified),
                       "estimate_error_bound_degC": float(r.certificate.estimate_error_bound),
                       "states": list(r.model.state_names), "prefix": r.prefix},
            "notes": fr.notes, "timings_s": fr.timings,
            "definition": "e = estimate - theta_true_c; 'after_startup' drops the first 60 s of "
                          "each log; pooled = statistics of all samples together"}


def report_html(fr: FitResult) -> str:
    """Self-contained HTML report of the fit."""
    from . import report as _report
    import matplotlib.pyplot as plt

    rep = _report.Report("pydesign fit: from training logs to a certified observer")
    c = fr.winner
    vs = fr.validation["score"]
    raw = fr.validation["raw"]
    rep.text(f"Training logs (all choices): {', '.join(fr.train_names)}. Validation: "
             f"{fr.fold_kind}; every candidate's observer was designed on the fold's training "
             f"part and scored on its held-out part (RMS of estimate - thermocouple after the "
             f"first 60 s of each held-out log, pooled).")
    rep.heading("Winner")
    rep.text(f"{c.label()}: validation RMS {c.score:.3f} K (raw sensor: "
             f"{raw['after_startup']['rms']:.3f} K on the same held-out blocks); the final model's observer "
             f"on the training logs {c.train_score:.3f} K. Why: the structure with the lowest "
             f"validation RMS (a simpler one within {PARSIMONY:.0%} of the best is preferred) "
             f"whose final fit passes; then, among its observer settings, the lowest of the worse "
             f"of validation RMS and final-model training RMS that passes the whole pipeline.",
             cls="good")
    d, cert = fr.result.design, fr.result.certificate
    rep.text(f"Observer {fr.result.prefix}: states {', '.join(fr.result.model.state_names)}; "
             f"rho = {d.rho:.6f} per step; certificate "
             f"{'CERTIFIED' if cert.certified else 'NOT CERTIFIED'}; fixed-vs-float bound "
             f"{cert.estimate_error_bound:.3g} K.")
    s = fr.sensor
    rep.text(f"Sensor: T = {s['T_s']:.4g} s"
             + (f", second pole in series T2 = {s['T2_s']:.4g} s" if s.get("T2_s") is not None else "")
             + f", DC gain {s['gain']:.4g}, offset {s.get('offset', 0.0):+.3f} K ({s['model']}; "
             "held-out reading RMS: " + ", ".join(f"{k} {v:.3f} K" for k, v in s["validation_rms"].items())
             + f"; a richer model is kept only when it lowers the held-out RMS by more than "
             f"{PARSIMONY:.0%}).")
    rep.heading("Validation errors per mode (held-out folds, after start-up) [K]")
    rows = [["pooled", vs["after_startup"]["rms"], vs["after_startup"]["mean"],
             vs["after_startup"]["max"], raw["after_startup"]["rms"]]]
    for nm, st in vs["per_mode"].items():
        rows.append([nm, st["after_startup"]["rms"], st["after_startup"]["mean"],
                     st["after_startup"]["max"], raw["per_mode"][nm]["after_startup"]["rms"]])
    rep.table(["mode", "RMS", "mean", "max |e|", "raw sensor RMS"], rows, fmt="{:.3f}")
    sw = vs["switches"]
    rep.text(f"Within {vs['switch_window_s']:g} s after the {sw['count']} mode switches: worst |e| "
             f"{sw['worst_abs']:.2f} K, mean e {sw['mean_of_means']:+.3f} K (worst |mean| "
             f"{sw['worst_abs_mean']:.2f} K).")
    rep.heading("Network residuals per mode (open loop, final fit on all logs) [K]")
    rep.table(["mode", "theta RMS", "y RMS", "samples"],
              [[k, v["theta"], v["y"], v["samples"]] for k, v in fr.ident.rms_per_mode.items()
               if v["samples"]], fmt="{:.3f}")
    rep.table(["parameter", "value", "rel. std"],
              [[k, v, f"{fr.ident.rel_std[k]:.2%}" if k in fr.ident.rel_std else
                ("pruned" if k in fr.ident.pruned else "fixed")] for k, v in fr.ident.params.items()],
              fmt="{:.5g}")
    for name, tr in fr.validation["traces"].items():
        fig, axs = plt.subplots(3, 1, figsize=(11, 6), sharex=True,
                                gridspec_kw={"height_ratios": [3, 2, 0.8]})
        axs[0].plot(tr["t"], tr["theta"], "k", lw=1, label="thermocouple")
        axs[0].plot(tr["t"], tr["y"], color="0.6", lw=0.7, label="raw sensor")
        axs[0].plot(tr["t"], tr["est"], "C0", lw=0.8, label="estimate (validation)")
        axs[0].legend(fontsize=7)
        axs[0].set_ylabel("degC")
        axs[1].plot(tr["t"], tr["y"] - tr["theta"], color="0.6", lw=0.6, label="raw sensor")
        axs[1].plot(tr["t"], tr["est"] - tr["theta"], "C0", lw=0.7, label="estimate")
        axs[1].axhline(0, color="k", lw=0.5)
        axs[1].set_ylim(-8, 8)
        axs[1].set_ylabel("error [K]")
        axs[1].legend(fontsize=7)
        axs[2].step(tr["t"], tr["mode"], where="post", color="k", lw=0.8)
        axs[2].set_yticks(range(len(fr.result.model.mode_names)), fr.result.model.mode_names,
                          fontsize=7)
        axs[2].set_xlabel("time [s]")
        for a in axs:
            a.grid(alpha=0.3)
        rep.figure(fig, f"held-out {name}: estimate of the fold's observer vs thermocouple")
        plt.close(fig)
    rep.heading("Every candidate tried")
    rep.table(["candidate", "validation RMS [K]", "per fold", "final model, training logs [K]",
               "note"],
              [[x.label(), "-" if not math.isfinite(x.score) else f"{x.score:.3f}",
                ", ".join(f"{v:.3f}" for v in x.per_fold),
                "-" if not math.isfinite(x.train_score) else f"{x.train_score:.3f}", x.note]
               for x in sorted(fr.candidates, key=lambda x: (not math.isfinite(x.score), x.score))])
    for n in fr.notes:
        rep.text(n)
    rep.text("Timings [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in fr.timings.items()))
    return rep.html()


def write(fr: FitResult, folder: Path) -> None:
    """model.toml, the generated C folder, fit.json, report.html into ``folder``."""
    from ..codegen import emit as _emit

    folder = Path(folder)
    (folder / "model.toml").write_text(fr.text)
    _emit.write(fr.result, folder / fr.result.prefix, allow_uncertified=False)
    (folder / "fit.json").write_text(json.dumps(_jsonable(fr), indent=1, default=float) + "\n")
    (folder / "report.html").write_text(report_html(fr), encoding="utf-8")


def cli_fit(args) -> int:
    """``pydesign fit TRAIN.csv [...] --out DIR [--config TEMPLATE.toml] [--jobs N]``."""
    from ..atomic import atomic_dir

    out = Path(args.out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "fit.json").exists())):
        raise DesignError(f"{out} exists and is not a previous fit output; refusing to replace it")
    fr = fit(args.train, config=args.config, jobs=getattr(args, "jobs", None))
    with atomic_dir(out) as tmp:
        _paper._plain_mode(tmp)
        write(fr, tmp)
    vs = fr.validation["score"]["after_startup"]
    raw = fr.validation["raw"]["after_startup"]
    print(f"winner: {fr.winner.label()}")
    print(f"validation (held-out training folds, after start-up): RMS {vs['rms']:.3f} K, mean "
          f"{vs['mean']:+.3f} K, max {vs['max']:.2f} K; raw sensor {raw['rms']:.3f} K")
    print(f"certified: {fr.result.certificate.certified}; time {fr.timings['total_s']:.1f} s")
    print(f"wrote: {out}/model.toml, {out}/{fr.result.prefix}/, fit.json, report.html")
    return 0
