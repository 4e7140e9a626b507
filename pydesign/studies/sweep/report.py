"""Sweep outputs: ``results.csv``/``results.json``, ``recommended.toml`` and
the HTML report (:func:`build_report`)."""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from ...errors import DesignError
from .engine import SweepResult, _nominal, _rows
from .grid import DITHER_MIN, FIELDS, ROUNDOFF_FACTOR
from .points import scale_region
from .figures import _trace_figure
from .recommend import _cfg_text, _short, configs, cost_key, error_budget, meets


# =============================================================== outputs
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise DesignError(f"cannot write {v!r} to TOML")


def _toml_table(name: str, d: dict) -> list[str]:
    """``[name]`` with scalar keys, then ``[[name.key]]`` for lists of
    tables (an intersection's parts)."""
    out = [f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, list)]
    for k, v in d.items():
        if isinstance(v, list):
            for part in v:
                out += ["", f"[[{name}.{k}]]"] + [f"{pk} = {_toml_value(pv)}" for pk, pv in part.items()]
    return out


def recommended_toml(spec_text: str, spec_name: str, config: dict, cpu: str | None = None) -> str:
    """The design file of a sweep's pick: the swept file with its
    ``[region]`` scaled by the pick's speed and its ``[fixed_point]``
    word lengths and realization replaced (every other line kept); the
    result is re-parsed and checked to hold exactly those values, so
    ``pydesign generate`` accepts it as is. With ``cpu`` (the sweep's
    ``--cpu``) the comments state the pick's measured cost and its target
    goals, PASS / MISS."""
    from ...core import spec as _spec

    spec = _spec.parse(spec_text, spec_name)
    region = scale_region(spec.region.model_dump(), float(config["speed"]))
    fp = spec.fixed_point.model_dump()
    fp.update(realization=config["realization"], coef_bits=int(config["coef_bits"]),
              state_bits=int(config["state_bits"]))
    # the default rounding is not written: the pick's file stays as before
    written = {k: v for k, v in fp.items() if not (k == "rounding" and v == "nearest")}
    keep, skip = [], False
    for line in spec_text.splitlines():
        t = line.strip()
        if t.startswith("["):
            head = t.strip("[]").split("]")[0].strip()
            skip = head in ("region", "fixed_point") or head.startswith(("region.", "fixed_point."))
        if not skip:
            keep.append(line)
    while keep and not keep[-1].strip():
        keep.pop()
    adc = f", {config['adc_bits']}-bit ADC" if config.get("adc_bits") else ""
    cost = []
    if cpu and config.get("instr_max") is not None:
        cost.append(f"# {cpu}: {config['instr_max']} instructions/step worst case (in-range and saturating "
                    f"paths), flash {config.get('flash_linked')} B linked, state RAM {config.get('state_bytes')} B")
        cost += [f"# goal {g}" for g in (config.get("goals") or "").split("; ") if g]
    text = "\n".join(keep + [
        "", f"# pydesign sweep pick: speed {config['speed']:g} (region scaled), {config['realization']}, "
        f"{config['coef_bits']}-bit coefficients, {config['state_bits']}-bit states{adc}", *cost,
        *_toml_table("region", region), "", *_toml_table("fixed_point", written)]) + "\n"
    got = _spec.parse(text, "recommended.toml")
    if got.region.model_dump() != region or got.fixed_point.model_dump() != fp:
        raise DesignError(f"{spec_name}: could not write the recommended design file "
                          "(region or fixed_point not at top level)")
    return text


def write_outputs(res: SweepResult, out_dir) -> Path:
    """Write ``report.html``, ``results.csv``, ``results.json`` and, when
    there is a recommendation, ``recommended.toml`` (:func:`recommended_toml`)
    into ``out_dir`` atomically (all or nothing)."""
    from ...atomic import atomic_dir

    out = Path(out_dir).absolute()
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "results.json").is_file())):
        raise DesignError(f"{out} exists and is not a sweep output folder; refusing to replace it")
    html_text = build_report(res)               # every failure happens before any disk write
    rec = (res.recommendation or {}).get("config")
    rec_text = recommended_toml(res.spec_text, res.spec_name, rec, res.grid.cpu) if rec else None
    with atomic_dir(out) as tmp:
        if rec_text is not None:
            (tmp / "recommended.toml").write_text(rec_text, encoding="utf-8")
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)
        with open(tmp / "results.csv", "w", newline="", encoding="utf-8") as fh:
            wr = csv.writer(fh)
            wr.writerow(FIELDS)
            for r in res.rows:
                wr.writerow(["" if r[k] is None else (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k])
                             for k in FIELDS])
        (tmp / "results.json").write_text(json.dumps(results_doc(res), indent=1, allow_nan=False) + "\n",
                                          encoding="utf-8")
        (tmp / "report.html").write_text(html_text, encoding="utf-8")
    return out


def results_doc(res: SweepResult) -> dict:
    g = res.grid
    grid = {k: (list(v) if isinstance(v, tuple) else v) for k, v in g.__dict__.items()}
    meta = dict(res.meta)
    return {"format": "pydesign-sweep/1", "config": res.spec_name, "grid": grid, "meta": meta,
            "fields": list(FIELDS), "rows": res.rows, "points": res.points,
            "recommendation": res.recommendation, "verification": res.verification}


def comparable(doc: dict) -> dict:
    """The parts of a results document that must not depend on the executor
    (timings and executor names removed)."""
    return {"rows": doc["rows"], "points": doc["points"], "recommendation": doc["recommendation"]}


# ================================================================ report
def delta_vs_shift(res: SweepResult, speed=None) -> list:
    """Shift vs delta per coefficient word length at the nominal speed,
    state bits, ADC and noise: [(coef_bits, shift_row, delta_row)]."""
    nom = _nominal(res)
    speed = nom["speed"] if speed is None else speed
    out = []
    for cb in res.grid.coef_bits:
        pair = []
        for real in ("shift", "delta"):
            rs = _rows(res, speed=speed, realization=real, coef_bits=cb, state_bits=nom["state_bits"],
                       adc_bits=nom["adc_bits"], noise_c=nom["noise_c"])
            pair.append(rs[0] if rs else None)
        out.append((cb, *pair))
    return out


def _fmt(v, f="{:.3g}"):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f.format(v)
    return str(v)


def _per_realization(res: SweepResult, plt, height: float, curve, title: str, ylabel: str, after=None):
    """A figure with one panel per realization and one curve per speed over
    the coefficient word length (log y) at the nominal state bits, ADC and
    noise: ``curve(ax, rows, colour, speed)`` draws the rows (sorted by
    coefficient bits); ``after(ax)`` adds to each panel; ``title`` is
    formatted with the realization."""
    g, nom = res.grid, _nominal(res)
    fig, axs = plt.subplots(1, len(g.realizations), figsize=(6.2 * len(g.realizations), height), squeeze=False,
                            sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, real in zip(axs[0], g.realizations):
        for i, s in enumerate(g.speeds):
            rs = sorted(_rows(res, speed=s, realization=real, state_bits=nom["state_bits"],
                              adc_bits=nom["adc_bits"], noise_c=nom["noise_c"]), key=lambda r: r["coef_bits"])
            curve(ax, rs, cmap(i / max(1, len(g.speeds) - 1)), s)
        if after is not None:
            after(ax)
        ax.set_yscale("log")
        ax.set_xlabel("coefficient word length [bits]")
        ax.set_title(title.format(real))
        ax.grid(True, which="both", alpha=0.3)
    axs[0][0].set_ylabel(ylabel)
    axs[0][0].legend(fontsize=8)
    return fig


def build_report(res: SweepResult) -> str:
    """The self-contained HTML report (figures embedded)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import report as _report

    g, rows = res.grid, res.rows
    rep = _report.Report(f"Quantization sweep: {res.spec_name}")
    mdl = res.model
    nom = _nominal(res)
    rec = res.recommendation or {}
    cfg = rec.get("config")
    rep.text(f"Model {res.spec_name}: {mdl.n_states} states, {mdl.n_modes} modes "
             f"({', '.join(mdl.mode_names)}), Ts = {mdl.Ts:g} s. Grid: speeds {list(g.speeds)} x "
             f"realizations {list(g.realizations)} x coefficient bits {list(g.coef_bits)} x state bits "
             f"{list(g.state_bits)} = {res.meta['points']} points, each under noise "
             f"{list(g.noise)} degC x ADC {list(g.adc_bits)} bits = {res.meta['rows']} rows; "
             f"{g.datasets} simulated data sets of {g.steps} steps per condition (model mismatch "
             f"{g.mismatch:g}, seed {g.seed})" + (f" + logs {', '.join(res.meta['logs'])}" if res.meta['logs'] else "")
             + f". Executor: {res.meta['executor']}; sweep wall time {res.meta['wall_seconds_sweep']:.1f} s "
             f"({res.meta['rows'] / max(res.meta['wall_seconds_sweep'], 1e-9):.1f} rows/s).")
    rep.text("Speed = factor applied to the configured region "
             f"({res.groups[g.speeds[0]].region if g.speeds else ''} at the first speed): every "
             "observer pole of the region is multiplied by it, so the gains grow with the speed. "
             "Errors are estimate minus true temperature of the estimated node, over whole data sets "
             "(start-up included). Settling: after start-up and after each mode switch, the time until "
             f"the {g.settle_window_s:g} s moving average of the error stays within +-{g.settle_band:g} degC "
             "until the next switch.")

    # ---------------------------------------------------- recommendation
    rep.heading("Recommendation")
    if cfg:
        rep.text(f"Cheapest configuration meeting RMS <= {g.target_rms:g} degC: {_cfg_text(cfg)} "
                 f"(worst-case RMS {cfg['rms_worst_c']:.3g} degC over the noise levels).", cls="good")
        rep.text("Why: " + rec["why"] + ".")
        if rec.get("goals"):
            rep.text(rec["goals"] + ".", cls="good" if cfg.get("goals_met") else "bad")
        for line in rec.get("cheaper", []):
            rep.text("Cheaper: " + line + ".")
    else:
        rep.text(rec.get("why", "no recommendation"), cls="bad")
    if cfg:
        for line in error_budget(rows, cfg):
            rep.text(line)
    v = res.verification
    if v:
        if v.get("skipped"):
            rep.text("Re-simulation skipped: " + v["skipped"])
        else:
            for t in v["tried"]:
                if "error" in t:
                    rep.text(f"Re-simulation of {_cfg_text(t['config'])} failed: {t['error']}", cls="bad")
                    continue
                rep.text(f"Re-simulated through the generated C (cffi, {t['steps']} steps, fresh data sets, "
                         f"seed {v['seed']}): {_cfg_text(t['config'])}: RMS by noise "
                         + ", ".join(f"{k} degC: {x:.3g}" for k, x in t["rms_by_noise"].items())
                         + f" -> {'meets' if t['meets'] else 'misses'} the target; batch model == C bit for bit: "
                         f"{'yes' if t['bit_exact'] else 'NO'}.", cls="good" if t["meets"] and t["bit_exact"] else "bad")
    cs = configs(rows)
    table = []
    for nz in g.noise:
        ok = [c for c in cs if c["certified"] and c["rms_by_noise"].get(str(nz)) is not None
              and c["rms_by_noise"][str(nz)] <= g.target_rms and c["sat_count"] == 0]
        if ok:
            b = min(ok, key=lambda c: (cost_key(c), c["rms_by_noise"][str(nz)]))
            table.append([f"{nz:g}", _cfg_text(b), b["rms_by_noise"][str(nz)]])
        else:
            table.append([f"{nz:g}", "none meets the target", "-"])
    rep.text("Cheapest configuration per noise level (same rule, one noise level at a time):")
    rep.table(["noise [degC]", "configuration", "RMS [degC]"], table)

    # ---------------------------------------------------- delta vs shift
    rep.heading("Delta vs shift realization at low word lengths")
    rep.text(f"{nom['state_bits']}-bit states, ADC {nom['adc_bits']} bits, noise {nom['noise_c']:g} degC, every "
             "feasible speed, coefficient word lengths up to 16 bits. The delta form stores F - I (entries of "
             "order 1 - |z|) instead of F, so where the state coefficients set a row's shift the same word "
             "resolves the poles near z = 1 much more finely. With one shift per row that is the case for small "
             "gains (slow observers); for large gains the gain column sets the shift and both forms quantize F alike. "
             "'Mean row shift' = the rows' average right shift: the coefficients' resolution in bits.")
    trows = []
    low_bits = [cb for cb in g.coef_bits if cb <= 16] or [min(g.coef_bits)]
    for sp in g.speeds:
        if not res.groups[sp].ok:
            continue
        for cb, s, d in delta_vs_shift(res, speed=sp):
            if cb not in low_bits or s is None or d is None:
                continue
            trows.append([f"{sp:g}", str(cb), _fmt(s["certified"]) + " / " + _fmt(d["certified"]),
                          _fmt(s["shift_mean"], "{:.2f}") + " / " + _fmt(d["shift_mean"], "{:.2f}"),
                          _fmt(s["pole_disp_max"]), _fmt(d["pole_disp_max"]), _fmt(s["error_bound_c"]),
                          _fmt(d["error_bound_c"]), _fmt(s["ff_max_c"]), _fmt(d["ff_max_c"]), _fmt(s["rms_c"]),
                          _fmt(d["rms_c"])])
    rep.table(["speed", "coef bits", "certified shift / delta", "mean row shift shift / delta",
               "pole disp. shift", "pole disp. delta", "error bound shift [degC]", "delta",
               "max |fixed-float| shift [degC]", "delta", "RMS shift [degC]", "delta"], trows)

    # ---------------------------------------------------- error vs bits
    rep.heading("Error vs coefficient word length, per observer speed")

    def rms_curve(ax, rs, col, s):
        xs = [r["coef_bits"] for r in rs if r["rms_c"] is not None]
        ys = [r["rms_c"] for r in rs if r["rms_c"] is not None]
        if xs:
            ax.plot(xs, ys, "-", color=col, label=f"speed {s:g}")
        for r in rs:
            if r["rms_c"] is not None:
                ax.plot(r["coef_bits"], r["rms_c"], "o" if r["certified"] else "x", color=col,
                        mfc=col if r["certified"] else "none", ms=6)

    fig = _per_realization(res, plt, 4.2, rms_curve, "{} realization", "RMS estimation error [degC]",
                           after=lambda ax: ax.axhline(g.target_rms, color="r", ls="--", lw=1,
                                                       label=f"target {g.target_rms:g}"))
    rep.figure(fig, f"RMS error vs true temperature ({nom['state_bits']}-bit states, noise {nom['noise_c']:g} "
                    f"degC, ADC {nom['adc_bits']} bits); o certified, x not certified")

    def ff_curve(ax, rs, col, s):
        rs = [r for r in rs if r["ff_max_c"] is not None]
        if rs:
            ax.plot([r["coef_bits"] for r in rs], [max(r["ff_max_c"], 1e-9) for r in rs], "o-",
                    color=col, label=f"speed {s:g}")

    fig = _per_realization(res, plt, 4.0, ff_curve, "{}: max |fixed - float|", "degC")
    rep.figure(fig, "Fixed-point vs float64 observer (same data): the quantization's own error")

    # ---------------------------------------------------- Pareto
    rep.heading("Pareto front: error vs bits")
    cert = [c for c in cs if c["certified"] and c["rms_worst_c"] is not None and c["sat_count"] == 0]
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    if cert:
        xs = np.array([c["coef_bits"] + 0.15 * (c["state_bits"] - 24) / 8 for c in cert])
        ys = np.array([c["rms_worst_c"] for c in cert])
        sc = ax.scatter(xs, ys, c=[c["state_bits"] for c in cert], cmap="plasma", s=18, alpha=0.7)
        fig.colorbar(sc, ax=ax, label="state bits")
        front = pareto(cert, lambda c: c["coef_bits"] + c["state_bits"] / 1000.0, lambda c: c["rms_worst_c"])
        ax.step([c["coef_bits"] for c in front], [c["rms_worst_c"] for c in front], "k-", where="post",
                lw=1.5, label="Pareto front")
        for t, c in enumerate(front):      # readable: full words, alternating above / below the step
            ax.annotate(f"{c['realization']}, speed {c['speed']:g}, {c['state_bits']}-bit states",
                        (c["coef_bits"], c["rms_worst_c"]), fontsize=8, xytext=(4, 8 if t % 2 == 0 else -12),
                        textcoords="offset points",
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    ax.axhline(g.target_rms, color="r", ls="--", lw=1, label="target")
    if cfg:
        ax.plot(cfg["coef_bits"], cfg["rms_worst_c"], "r*", ms=14, label="recommendation")
    ax.set_yscale("log")
    ax.set_xlabel("coefficient word length [bits]")
    ax.set_ylabel("worst-case RMS error [degC]")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    rep.figure(fig, "Certified, saturation-free configurations (worst case over the noise levels); "
                    "front labels: realization, observer speed, state word length")
    if any(c.get("instr_per_step") for c in cert):
        fig, ax = plt.subplots(figsize=(7.5, 4.0))
        cc = [c for c in cert if c.get("instr_per_step")]
        ax.scatter([c["instr_per_step"] for c in cc], [c["rms_worst_c"] for c in cc], s=18)
        ax.set_xlabel(f"instructions per step ({g.cpu})")
        ax.set_ylabel("worst-case RMS error [degC]")
        ax.set_yscale("log")
        rep.figure(fig, "Error vs instructions per step")
    else:
        rep.text("Error vs instructions per step: not measured ("
                 + ("no --cpu given" if not g.cpu else
                    f"no point could be cross-built and emulated for {g.cpu}") + ").")

    # ---------------------------------------------------- pole maps
    rep.heading("Pole maps: region boundary, float and quantized poles")
    low = None
    for cb, s, d in delta_vs_shift(res):
        if s and d and d["certified"] and not s["certified"]:
            low = cb
            break
    if low is None:
        low = min(g.coef_bits)
    pm_speed, pm_sb = nom["speed"], nom["state_bits"]
    if cfg:            # drawn at the recommended point (issue 12)
        low, pm_speed, pm_sb = cfg["coef_bits"], cfg["speed"], cfg["state_bits"]
    grp = res.groups.get(pm_speed)
    if grp is not None and grp.ok:
        Ts = mdl.Ts
        panels = []
        bnd = grp.design.region.boundary_points(400)
        zb = grp.design.z_region.boundary_points(400)
        for real in g.realizations:
            pt = next((p for p in res.points if p["speed"] == pm_speed and p["realization"] == real
                       and p["coef_bits"] == low and p["state_bits"] == pm_sb and "poles_hat" in p), None)
            if pt is None:
                continue
            zf = np.array([complex(*z) for mode in pt["poles_float"] for z in mode])
            zh = np.array([complex(*z) for mode in pt["poles_hat"] for z in mode])
            with np.errstate(divide="ignore", invalid="ignore"):
                mark = " - recommended" if cfg and real == cfg["realization"] else ""
                panels.append((f"{real}, {low}-bit coefficients, speed {pm_speed:g} ({pt['status']}){mark}",
                               [("configured s-region", bnd), ("z-region used, mapped log(z)/Ts", np.log(zb) / Ts)],
                               [("float poles", np.log(zf.astype(complex)) / Ts, "o"),
                                ("quantized poles", np.log(zh.astype(complex)) / Ts, "x")]))
        if panels:
            fig = _report.pole_map_figure(panels, xlabel="Re s = Re log(z)/Ts [rad/s]",
                                          ylabel="Im s [rad/s]")
            rep.figure(fig, f"Speed {nom['speed']:g}: closed-loop observer poles of all modes mapped to the s-plane "
                            f"(s = log(z)/Ts), at {low} coefficient bits. A quantized pole at Re s > 0 is unstable.")
    # ---------------------------------------------------- traces (Figs 12-14)
    rep.heading("Estimation traces: high, low and balanced gain (paper Figs. 12-14)")
    fig = _trace_figure(res, nom)
    if fig is not None:
        rep.figure(fig, "High gain passes the sensor noise (and quantization) through, low gain lags behind the "
                        "model error after switches and start-up; balanced: the speed with the lowest RMS error")

    # ---------------------------------------------------- roundoff
    rep.heading("Roundoff noise: predicted (Mullis-Roberts) vs measured")
    rep.text("Predicted: " + res.meta["gramian"] + ". Measured: RMS of (fixed-point estimate - float64 run "
             "of the same quantized coefficients on the same integer inputs) after the error recursion's "
             "transient, so coefficient quantization cancels and only the rounding remains. The model assumes "
             "white rounding errors; that needs the sensor noise to move every state by at least about one "
             "LSB per step (dither = min over states of |L_i| sigma_y / LSB_i >= "
             f"{DITHER_MIN:g}, sigma_y including the ADC's LSB^2/12). Below that the states lock between "
             "rounding levels (a dead band) and the model underestimates: see the right panel. Claim (stated "
             f"and tested): measured/predicted within a factor {ROUNDOFF_FACTOR:g} on every certified, "
             f"saturation-free row with dither >= {DITHER_MIN:g}.")
    pr = [r for r in rows if r["roundoff_pred_c"] is not None and r["roundoff_meas_c"] is not None
          and r["roundoff_meas_c"] > 0]
    if pr:
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12.5, 5.0))
        xs = np.array([r["roundoff_pred_c"] for r in pr])
        ys = np.array([r["roundoff_meas_c"] for r in pr])
        cols = np.array([r["state_bits"] for r in pr])
        mk = np.array([r["certified"] for r in pr])
        dith = np.array([r["dither"] if r["dither"] is not None else np.nan for r in pr])
        sc = ax.scatter(xs[mk], ys[mk], c=cols[mk], cmap="plasma", vmin=min(g.state_bits),
                        vmax=max(g.state_bits), s=16, label="certified")
        ax.scatter(xs[~mk], ys[~mk], c=cols[~mk], cmap="plasma", vmin=min(g.state_bits),
                   vmax=max(g.state_bits), s=22, marker="x", label="uncertified")
        fig.colorbar(sc, ax=ax, label="state bits")
        lim = [min(xs.min(), ys.min()) / 2, max(xs.max(), ys.max()) * 2]
        ax.plot(lim, lim, "k-", lw=1)
        ax.plot(lim, [v * ROUNDOFF_FACTOR for v in lim], "k:", lw=1)
        ax.plot(lim, [v / ROUNDOFF_FACTOR for v in lim], "k:", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("predicted roundoff std [degC]")
        ax.set_ylabel("measured roundoff RMS [degC]")
        ax.set_title("each dot a row; dotted: factor %g" % ROUNDOFF_FACTOR, fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ok = np.isfinite(dith) & (dith > 0)
        ax2.scatter(dith[ok & mk], (ys / xs)[ok & mk], c=cols[ok & mk], cmap="plasma", vmin=min(g.state_bits),
                    vmax=max(g.state_bits), s=16)
        ax2.axvline(DITHER_MIN, color="r", ls="--", lw=1, label=f"dither = {DITHER_MIN:g}")
        ax2.axhspan(1 / ROUNDOFF_FACTOR, ROUNDOFF_FACTOR, color="g", alpha=0.1, label=f"factor {ROUNDOFF_FACTOR:g}")
        ax2.set_xscale("log")
        ax2.set_yscale("log")
        ax2.set_xlabel("dither: min_i |L_i| sigma_y / LSB_i")
        ax2.set_ylabel("measured / predicted")
        ax2.set_title("certified rows", fontsize=10)
        ax2.legend(fontsize=8)
        ax2.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        rep.figure(fig, "Roundoff noise of the estimate: Mullis-Roberts prediction vs measurement")
        rat = roundoff_agreement(res)
        rep.text(f"Rows where the model applies ({rat['n']}): measured/predicted median {_fmt(rat['median'])}, "
                 f"range [{_fmt(rat['min'])}, {_fmt(rat['max'])}]; within the factor {ROUNDOFF_FACTOR:g}: "
                 f"{rat['within']} of {rat['n']}.", cls="good" if rat["n"] and rat["within"] == rat["n"] else None)
        by_sb = []
        for sb in g.state_bits:
            rr = [r for r in pr if r["state_bits"] == sb and r["certified"]]
            if rr:
                by_sb.append([str(sb), float(np.median([r["roundoff_pred_c"] for r in rr])),
                              float(np.median([r["roundoff_meas_c"] for r in rr])),
                              float(np.median([r["dither"] for r in rr if r["dither"] is not None]))])
        rep.table(["state bits", "median predicted [degC]", "median measured [degC]", "median dither"], by_sb)

    # ---------------------------------------------------- table
    rep.heading("Best configuration per coefficient word length")
    tb = []
    for cb in g.coef_bits:
        cc = [c for c in cs if c["coef_bits"] == cb and c["certified"] and c["rms_worst_c"] is not None]
        if cc:
            b = min(cc, key=lambda c: (c["rms_worst_c"], cost_key(c)))
            r0 = max((r for r in rows if r["point"] == b["point"] and r["adc_bits"] == b["adc_bits"]),
                     key=lambda r: r["noise_c"])
            tb.append([str(cb), _cfg_text(b), b["rms_worst_c"],
                       f"{_fmt(r0['settle_mean_s'])} / {_fmt(r0['settle_max_s'])}", _fmt(r0["unsettled"]),
                       _fmt(r0["log_rms_c"]), "yes" if meets(b, g.target_rms) else "no"])
        else:
            c0 = next((c for c in cs if c["coef_bits"] == cb), None)
            tb.append([str(cb), "none certified" + (f" ({_short(c0['reason'], 90)})" if c0 and c0["reason"] else ""),
                       "-", "-", "-", "-", "no"])
    rep.table(["coef bits", "best certified configuration", "worst-case RMS [degC]", "settling mean / max [s]",
               "unsettled segments", "log RMS [degC]", "meets target"], tb)
    rep.text("Settling and log columns: the row of that configuration at the largest noise level. Log RMS: "
             "the recorded logs given with --data (real data: model error included; '-' without logs or truth).")
    allr = [r for r in rows if r["overflow_count"] is not None]
    sat = [r for r in allr if r["sat_count"]]
    cert = [r for r in allr if r["certified"]]
    rep.text(f"Checks: accumulators above their proven int64 bound: {sum(r['overflow_count'] for r in allr)} "
             f"(every row); rows with state saturations: {len(sat)} (certified: "
             f"{sum(1 for r in sat if r['certified'])}); certified rows whose measured max |fixed - float| "
             f"exceeds the certified error bound: "
             f"{sum(1 for r in cert if r['ff_max_c'] is not None and r['ff_max_c'] > r['error_bound_c'])} "
             f"of {len(cert)}.")
    fails = [grp for grp in res.groups.values() if not grp.ok]
    for grp in fails:
        rep.text(f"Speed {grp.speed:g} ({grp.region}): infeasible: {grp.error}", cls="bad")
    rep.text("Every row is in results.csv / results.json (pole lists and state formats per point in "
             "results.json).")
    return rep.html()


def roundoff_agreement(res: SweepResult) -> dict:
    """Measured/predicted roundoff ratios on the rows where the white-noise
    model applies: certified, no saturation, sensor noise > 0 and dither >=
    :data:`DITHER_MIN`."""
    rs = [r for r in res.rows if r["certified"] and r["sat_count"] == 0 and r["noise_c"] > 0
          and r["roundoff_ratio"] is not None and r["dither"] is not None and r["dither"] >= DITHER_MIN]
    rat = np.array([r["roundoff_ratio"] for r in rs])
    if not rs:
        return {"n": 0, "median": None, "min": None, "max": None, "within": 0}
    return {"n": len(rs), "median": float(np.median(rat)), "min": float(rat.min()), "max": float(rat.max()),
            "within": int(np.sum((rat <= ROUNDOFF_FACTOR) & (rat >= 1 / ROUNDOFF_FACTOR)))}


def pareto(items: list, cost, err) -> list:
    """Non-dominated items (lower cost and lower error are better), sorted by
    cost."""
    out, best = [], math.inf
    for it in sorted(items, key=lambda c: (cost(c), err(c))):
        if err(it) < best:
            out.append(it)
            best = err(it)
    return out
