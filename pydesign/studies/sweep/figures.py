"""Sweep figures (matplotlib) beyond the inline report panels."""
from __future__ import annotations

import numpy as np

from .batch import simulate_batch
from .datasets import int_inputs
from .engine import SweepResult, _nominal, _rows
from .points import quantize_only


def trace_picks(res: SweepResult) -> tuple:
    """Speeds and word lengths of the three traces (paper Figs 12-14): the
    fastest feasible speed (high gain), the slowest (low gain) and the one
    with the lowest RMS (balanced) at the nominal condition, all with the
    recommended word lengths and realization (else the grid's largest and
    delta), so the gain alone differs."""
    g = res.grid
    nom = _nominal(res)
    feas = [s for s in g.speeds if res.groups[s].ok]
    rec = (res.recommendation or {}).get("config") or {}
    real = rec.get("realization", "delta" if "delta" in g.realizations else g.realizations[0])
    # the recommended word lengths (issue 12), else the grid's largest
    cb, sb = rec.get("coef_bits", max(g.coef_bits)), rec.get("state_bits", max(g.state_bits))
    rms = {}
    for s in feas:
        rs = _rows(res, speed=s, realization=real, coef_bits=cb, state_bits=sb, adc_bits=nom["adc_bits"],
                   noise_c=nom["noise_c"])
        if rs and rs[0]["rms_c"] is not None:
            rms[s] = rs[0]["rms_c"]
    if not feas:
        return (), real, cb, sb
    bal = min(rms, key=rms.get) if rms else feas[len(feas) // 2]
    return (("high gain", max(feas)), ("low gain", min(feas)), ("balanced", bal)), real, cb, sb


def _trace_figure(res: SweepResult, nom: dict):
    """Figs 12-14 (see :func:`trace_picks`) on the first simulated data set
    at the nominal noise and ADC: temperatures (left) and errors (right)."""
    import matplotlib.pyplot as plt

    from ...core import spec as _spec

    g = res.grid
    picks, real, cb, sb = trace_picks(res)
    if not picks or res.traj is None:
        return None
    ci = g.conditions().index((nom["noise_c"], nom["adc_bits"]))
    bsel = [b for b in range(res.traj.B) if res.traj.kind[b] == "sim" and res.traj.cond[b] == ci
            and res.traj.dataset[b] == 0]
    if not bsel:
        return None
    tr = res.traj.select(bsel)
    spec = _spec.parse(res.spec_text, res.spec_name)
    fig, axs = plt.subplots(3, 2, figsize=(13, 9.5), sharex=True, gridspec_kw={"width_ratios": [3, 2]})
    L = int(tr.length[0])
    t = np.arange(L) * res.model.Ts
    sw = np.flatnonzero(np.diff(tr.modes[0, :L]) != 0) + 1
    errs = []
    for (label, s), (ax, ax2) in zip(picks, axs):
        # the points were certified by the sweep; the traces need the coefficients only
        q, why = quantize_only(spec, res.groups[s], real, cb, sb)
        if q is None:
            ax.set_title(f"{label}: speed {s:g}: {why}")
            continue
        w, y0 = int_inputs(q, tr)
        run = simulate_batch([q], tr.modes, w, y0)
        est = np.ldexp(run.est[0, 0, :L].astype(float), -q.f_T)
        err = est - tr.theta[0, :L]
        errs.append(err)
        ax.plot(t, tr.y[0, :L], color="0.6", lw=0.6, label="sensor y (lagged, noisy)")
        ax.plot(t, tr.theta[0, :L], "k-", lw=1.3, label="true theta_1")
        ax.plot(t, est, "C0-", lw=0.8, label="estimate")
        ax2.plot(t, tr.y[0, :L] - tr.theta[0, :L], color="0.85", lw=0.4, label="sensor - true", zorder=1)
        ax2.plot(t, err, "C0-", lw=0.7, label="estimate - true")
        for k in sw:
            ax.axvline(t[k], color="C3", lw=0.5, alpha=0.4)
            ax2.axvline(t[k], color="C3", lw=0.5, alpha=0.4)
        ax.set_ylabel("degC")
        ax.set_title(f"{label}: speed {s:g} (max |L| = {np.max(np.abs(res.groups[s].design.L)):.3g})",
                     fontsize=10, loc="left")
        ax2.set_title(f"error: RMS {np.sqrt(np.mean(err ** 2)):.3g}, max {np.max(np.abs(err)):.3g} degC",
                      fontsize=10, loc="left")
        ax.grid(True, alpha=0.3)
        ax2.grid(True, alpha=0.3)
    if errs:
        lim = max(3 * max(float(np.sqrt(np.mean(e ** 2))) for e in errs), 0.5)
        for _, ax2 in axs:
            ax2.set_ylim(-lim, lim)
    axs[0][0].legend(fontsize=8, loc="lower right")
    axs[0][1].legend(fontsize=8, loc="lower right")
    axs[-1][0].set_xlabel("time [s] (red: mode switches)")
    axs[-1][1].set_xlabel("time [s]")
    fig.suptitle(f"{real}, {cb}-bit coefficients, {sb}-bit states, noise {nom['noise_c']:g} degC, ADC "
                 f"{nom['adc_bits']} bits, data set {tr.name[0]}", fontsize=10)
    fig.tight_layout()
    return fig
