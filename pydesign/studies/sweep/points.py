"""One sweep point: design per speed (:func:`design_group`), quantize and
certify (:func:`quantize_point`; :func:`quantize_only` without the
certificate), then measure on the trajectories
(:func:`run_chunk`, the worker task) -- pole displacement, roundoff
(measured vs the Mullis-Roberts prediction, :func:`roundoff_per_mode`),
sensor-noise gain, settling, and optionally the target costs.

``design_group`` and ``run_chunk`` are what the executor runs: process pools
and Dask pickle them by this module path."""
from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import DesignError
from .batch import simulate_batch
from .datasets import Trajectories, int_inputs
from .grid import FIELDS, Grid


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
    from ...core import pipeline as _pipeline
    from ...core import quantize as _quantize
    from ...core import spec as _spec

    t0 = time.perf_counter()
    spec = _spec.parse(spec_text, spec_name)
    label = region_label(spec, speed)
    try:
        sp = speed_spec(spec, speed)
        _, sampled, des = _pipeline.design_stage(sp)     # as generate designs it
    except DesignError as e:
        return Group(speed, label, False, error=str(e), seconds=time.perf_counter() - t0)
    bound = _quantize.state_bounds(sampled, des, sp.fixed_point.state_bound)
    return Group(speed, label, True, sampled=sampled, design=des, bound=bound,
                 seconds=time.perf_counter() - t0)


def quantize_only(spec, group: Group, realization: str, coef_bits: int, state_bits: int):
    """Quantize one point of a feasible group, without the certificate.
    Returns ``(Quantized, scaled spec)`` or ``(None, reason)`` if
    quantization fails. For callers that only simulate a point the sweep
    has already certified (the trace figure, engine tests): the certificate
    (exact check, error bounds, adversarial search) is most of a point's
    cost."""
    from ...core import quantize as _quantize

    sp = speed_spec(spec, group.speed, coef_bits=int(coef_bits), state_bits=int(state_bits),
                    realization=realization)
    sampled, des = group.sampled, group.design
    heater_bits = [h.frac_bits for h in sp.thermal.heaters] if sp.thermal else \
        [s.frac_bits for s in sp.statespace.inputs]
    try:
        q = _quantize.quantize(sampled, des, sp.fixed_point, heater_bits, state_bound=group.bound)
    except DesignError as e:
        return None, str(e)
    return q, sp


def quantize_point(spec, group: Group, realization: str, coef_bits: int, state_bits: int):
    """Quantize + exactly certify one point of a feasible group. Returns
    ``(PipelineResult, None)`` or ``(None, reason)`` if quantization fails."""
    from ...core import certify as _certify
    from ...core import pipeline as _pipeline
    from ...core import quantize as _quantize

    q, sp_or_why = quantize_only(spec, group, realization, coef_bits, state_bits)
    if q is None:
        return None, sp_or_why
    sp = sp_or_why
    sampled, des = group.sampled, group.design
    mdl = sampled.model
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
    """Flash bytes (text + rodata, libgcc helpers linked in), mean and
    worst-case instructions per step (500 emulated in-range steps and the
    saturating path) on ``cpu`` (``pydesign.verify.target``), and the
    project goals those figures can show (``target.point_goals``: the M4
    instruction bound; for 16-bit coefficients the flash goal on every
    fixed-point CPU, cross-built for each; on the M0+ fixed vs double),
    PASS/MISS in ``goals``. A point whose C does not cross-build keeps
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
                flash = {}
                if int(res.quantized.coef_width) <= 16:     # the flash goal: every CPU
                    for other in target.FIXED_CPUS:
                        ob = tb if other == cpu else target.build(out, other, work_dir=Path(tmp) / other,
                                                                   harness=False)
                        flash[other] = int(target.size_report(ob, measure_stack=False).flash_linked)
            except DesignError:
                continue
            size = target.size_report(tb, measure_stack=False)
            art = tb.artifact
            y0, modes, u, y = random_trajectories(art, 500, seed=1)[0]
            modes = np.where(modes < art.n_modes, modes, 0)   # valid modes only
            pil = target.PilObserver(tb)
            cost = pil.step_cost(y0, modes, u, y).summary()
            sat = pil.step_cost(*target.saturating_trajectory(art)).summary()
            worst = int(max(cost["max"], sat["max"]))
            macs = int(target.macs_per_step(art)["max"])
            vs_double = _m0_vs_double(res, worst, Path(tmp)) if cpu == "cortex-m0plus" else None
            goals = target.point_goals(cpu, int(res.quantized.coef_width), macs, worst, flash, vs_double)
            by_point[pid] = {"code_bytes": int(size.flash), "instr_per_step": float(cost["mean"]),
                             "instr_max": worst,
                             "cycles_max": int(max(cost["cycles_max"], sat["cycles_max"])),
                             "flash_linked": int(size.flash_linked), "state_bytes": size.state_size,
                             "macs": macs, **{f"flash_{k.replace('cortex-', '')}": flash.get(k)
                                              for k in target.FIXED_CPUS},
                             "goals_met": all(g["ok"] for g in goals),
                             "goals": "; ".join(f"{'PASS' if g['ok'] else 'MISS'} {g['text']}" for g in goals)}
    for row in rows:
        c = by_point.get(row["point"])
        if c:
            row.update(c)


def _m0_vs_double(res, fixed_worst: int, tmp: Path) -> float | None:
    """Cortex-M0+ fixed (worst case) / double (mean) instructions per step:
    the straightforward double build of the same design (``emit`` backend
    "double", soft-float), emulated on the cost trajectory (None if it does
    not build)."""
    from ...codegen import emit
    from ...verify import target

    try:
        d = emit.write(res, tmp / "double", allow_uncertified=True, backend="double")
        tb = target.build(d, "cortex-m0plus", work_dir=tmp / "tgt_double")
    except DesignError:
        return None
    pil = target.PilObserver(tb)
    c = pil.step_cost(*target.cost_trajectory(tb.artifact, 300, real=pil.dtype.type)).summary()
    return fixed_worst / c["mean"]


