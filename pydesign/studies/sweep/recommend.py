"""Sweep recommendation: configurations over the noise levels, the cheapest one
that meets the target, its error budget and its re-simulation through the
generated C (:func:`verify_recommendation`)."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from .batch import simulate_batch
from .datasets import int_inputs, make_trajectories
from .engine import SweepResult
from .grid import Grid
from .points import quantize_point


# ======================================================== recommendation
CONFIG_KEYS = ("speed", "realization", "coef_bits", "state_bits", "adc_bits")


def configs(rows: list) -> list[dict]:
    """Rows grouped by configuration (speed, realization, coef_bits,
    state_bits, adc_bits) over the noise levels: worst-case figures."""
    by = {}
    for r in rows:
        by.setdefault(tuple(r[k] for k in CONFIG_KEYS), []).append(r)
    out = []
    for key, rs in by.items():
        rms = [r["rms_c"] if r["rms_c"] is not None or r["log_rms_c"] is None else r["log_rms_c"] for r in rs]
        ok = all(r["certified"] for r in rs) and all(v is not None for v in rms)
        worst = max(rms) if ok else None
        out.append({**dict(zip(CONFIG_KEYS, key)), "certified": all(r["certified"] for r in rs),
                    "status": rs[0]["status"], "reason": rs[0]["reason"],
                    "rms_worst_c": worst,
                    "rms_by_noise": {str(r["noise_c"]): v for r, v in zip(rs, rms)},
                    "sat_count": sum(r["sat_count"] or 0 for r in rs),
                    "overflow_count": sum(r["overflow_count"] or 0 for r in rs),
                    "instr_per_step": rs[0].get("instr_per_step"),
                    **{k: rs[0].get(k) for k in ("instr_max", "cycles_max", "flash_linked", "state_bytes",
                                                   "error_bound_c", "adversarial_c", "macs", "flash_m0plus",
                                                   "flash_m3", "flash_m4", "goals_met", "goals")},
                    "point": rs[0]["point"]})
    return out


def cost_key(c: dict) -> tuple:
    """Cheapest first: a configuration that meets the project's target
    goals (``goals_met``, measured with ``--cpu``: the Cortex-M4
    instruction bound, flash <= 1.5 KB on every CPU for 16-bit
    coefficients, M0+ vs double) before one that misses one; then
    worst-case instructions per step (in-range and saturating paths, when
    measured on a CPU), flash, coefficient bits (flash, multiply width),
    state bits (RAM, arithmetic width), ADC bits (hardware), shift before
    delta (one add per row less)."""
    ins = c.get("instr_max") if c.get("instr_max") is not None else c.get("instr_per_step")
    adc = c["adc_bits"] if c["adc_bits"] else 64  # "no ADC" = ideal, the most expensive
    fl = c.get("flash_linked")
    return (c.get("goals_met") is False, ins if ins is not None else math.inf, fl if fl is not None else 0,
            c["coef_bits"], c["state_bits"], adc, c["realization"] == "delta")


def meets(c: dict, target: float) -> bool:
    return bool(c["certified"] and c["rms_worst_c"] is not None and c["rms_worst_c"] <= target
                and c["sat_count"] == 0 and c["overflow_count"] == 0)


def recommend(rows: list, grid: Grid) -> dict:
    """The cheapest configuration (:func:`cost_key`) that is certified, never
    saturates and meets ``grid.target_rms`` on the simulated data sets at
    every noise level of the grid (ties: the lower worst-case RMS), and why
    the next cheaper ones do not."""
    cs = configs(rows)
    target = grid.target_rms
    good = sorted([c for c in cs if meets(c, target)], key=lambda c: (cost_key(c), c["rms_worst_c"]))
    out = {"target_rms_c": target, "candidates": [dict(c) for c in good[:5]], "config": None}
    if not good:
        cert = [c for c in cs if c["certified"] and c["rms_worst_c"] is not None]
        best = min(cert, key=lambda c: c["rms_worst_c"]) if cert else None
        out["why"] = (f"no configuration meets RMS <= {target:g} degC at every noise level; "
                      + (f"the best certified one reaches {best['rms_worst_c']:.3g} degC "
                         f"({_cfg_text(best)})" if best else "no point is certified"))
        out["best"] = best
        return out
    rec = good[0]
    out["config"] = rec
    cheaper = sorted({c["coef_bits"] for c in cs if c["coef_bits"] < rec["coef_bits"]})
    reasons = []
    for cb in cheaper[-2:]:
        cand = [c for c in cs if c["coef_bits"] == cb]
        cert = [c for c in cand if c["certified"]]
        if not cert:
            reasons.append(f"{cb}-bit coefficients: no speed/realization is certified "
                           f"({_short(cand[0]['reason']) if cand else ''})")
        else:
            b = min(cert, key=lambda c: c["rms_worst_c"] if c["rms_worst_c"] is not None else 1e300)
            reasons.append(f"{cb}-bit coefficients: best certified {_cfg_text(b)} reaches "
                           f"{b['rms_worst_c']:.3g} degC" if b["rms_worst_c"] is not None else
                           f"{cb}-bit coefficients: no usable result")
    sp = sorted({c["speed"] for c in good if (c["coef_bits"], c["state_bits"], c["adc_bits"], c["realization"]) ==
                 (rec["coef_bits"], rec["state_bits"], rec["adc_bits"], rec["realization"])})
    rule = ("meeting the target goals first, then fewest instructions per step on " + str(grid.cpu)
            + ", flash, coefficient bits, state bits, ADC bits"
            if rec.get("instr_per_step") is not None else
            "fewest coefficient bits, then state bits, then ADC bits")
    out["why"] = (f"cheapest configuration ({rule}) "
                  f"that is certified exactly, never saturates and keeps the RMS error "
                  f"<= {target:g} degC at every noise level ({', '.join(f'{k} degC: {v:.3g}' for k, v in rec['rms_by_noise'].items())}); "
                  f"speeds meeting the target with this word length: {', '.join(f'{s:g}' for s in sp)}; "
                  f"the lowest worst-case RMS among them is speed {rec['speed']:g}")
    out["cheaper"] = reasons
    if rec.get("goals"):
        n_ok = sum(1 for c in good if c.get("goals_met"))
        out["goals"] = (f"Target goals on {grid.cpu}: {rec['goals']}" + (
            f" ({n_ok} of the {len(good)} configurations meeting the RMS target meet every goal)"
            if rec.get("goals_met") else
            f" -- none of the {len(good)} configurations meeting the RMS target meets every goal"))
    out["error_budget"] = error_budget(rows, rec)
    return out


def error_budget(rows: list, cfg: dict) -> list[str]:
    """Which error term dominates at the recommended point, per data source:
    quantization (RMS of fixed - float on the same inputs; on the logs the
    max), sensor noise (the observer's noise gain x sigma) and the rest,
    attributed to model mismatch and transients (what the float observer
    itself gets wrong: sqrt(total^2 - quantization^2 - noise^2))."""
    mine = [r for r in rows if r["point"] == cfg["point"] and r["adc_bits"] == cfg["adc_bits"]]
    out = []
    for r in mine:
        tot, q, ng = r.get("rms_c"), r.get("ff_rms_c"), r.get("noise_gain")
        if tot is None or q is None:
            continue
        nz = (ng or 0.0) * float(r["noise_c"])
        rest = math.sqrt(max(0.0, tot ** 2 - q ** 2 - nz ** 2))
        terms = {"quantization": q, "sensor noise": nz, "model mismatch / transients": rest}
        dom = max(terms, key=terms.get)
        out.append(f"Error budget, simulated sets at noise {r['noise_c']:g} degC: RMS {tot:.3g} degC = "
                   f"quantization {q:.2g} + sensor noise {nz:.2g} + model mismatch / transients {rest:.2g} "
                   f"(root sum of squares): {dom} dominates.")
    r = next((r for r in mine if r.get("log_rms_c") is not None), None)
    if r is not None:
        tot, q = r["log_rms_c"], r.get("log_ff_max_c") or 0.0
        dom = "quantization" if q >= 0.5 * tot else "model mismatch and the real sensor (not quantization)"
        out.append(f"Error budget, the --data logs: RMS {tot:.3g} degC against the reference, of which "
                   f"quantization is at most {q:.2g} degC (max |fixed - float|): {dom} dominates.")
    return out


def _short(text: str, n: int = 140) -> str:
    """``text`` cut at a word boundary to at most ``n`` characters."""
    text = " ".join(str(text).split())
    if len(text) <= n:
        return text
    return text[:n].rsplit(" ", 1)[0] + " ..."


def _cfg_short(c: dict) -> str:
    adc = f"ADC {c['adc_bits']}" if c["adc_bits"] else "no ADC"
    return f"speed {c['speed']:g} {c['realization']} {c['coef_bits']}/{c['state_bits']} bits, {adc}"


def _cfg_text(c: dict) -> str:
    adc = f"{c['adc_bits']}-bit ADC" if c["adc_bits"] else "no ADC"
    return (f"speed {c['speed']:g}, {c['realization']}, {c['coef_bits']}-bit coefficients, "
            f"{c['state_bits']}-bit states, {adc}")


def verify_recommendation(res: SweepResult, seed_offset: int = 1000, tries: int = 3) -> dict:
    """Re-simulate the recommendation (and, if it misses, the next
    candidates) through the *generated C* (cffi, one call per trajectory) on
    fresh data sets (seed + ``seed_offset``), and check the batch model
    against the C bit for bit on the same data."""
    import tempfile

    from ...verify import check
    from ...codegen import emit
    from ...verify.check import compiler

    grid = res.grid
    import shutil

    if not shutil.which(compiler()):
        return {"skipped": f"no C compiler ({compiler()}) for the re-simulation"}
    if grid.datasets == 0:
        return {"skipped": "no simulated data sets (--datasets 0): nothing to re-simulate"}
    from ...core import spec as _spec

    spec = _spec.parse(res.spec_text, res.spec_name)
    cands = res.recommendation.get("candidates", [])[:tries]
    fresh = replace(grid, seed=grid.seed + seed_offset, noise=grid.noise)
    out = {"seed": fresh.seed, "datasets": grid.datasets, "steps": grid.steps, "tried": []}
    for c in cands:
        g = res.groups[c["speed"]]
        r, why = quantize_point(spec, g, c["realization"], c["coef_bits"], c["state_bits"])
        if r is None:   # cannot happen for a certified candidate; never crash on it
            out["tried"].append({"config": {k: c[k] for k in CONFIG_KEYS}, "error": why, "meets": False})
            continue
        g2 = replace(fresh, adc_bits=(c["adc_bits"],))
        traj = make_trajectories(res.model, g2)
        with tempfile.TemporaryDirectory() as tmp:
            emit.write(r, Path(tmp) / "obs", allow_uncertified=False)
            host = check.HostObserver(Path(tmp) / "obs")
            q = r.quantized
            w, y0 = int_inputs(q, traj)
            m = q.n_api_inputs
            u_api = w[:, :, :q.n_heaters] if not q.ambient_runtime else \
                np.concatenate([w[:, :, :q.n_heaters], w[:, :, -1:]], axis=2)
            est_c = np.stack([host.run(int(y0[b]), traj.modes[b], u_api[b].reshape(-1, m), w[b, :, q.n_heaters])[0]
                              for b in range(traj.B)])
        batch = simulate_batch([q], traj.modes, w, y0)
        err = np.ldexp(est_c.astype(float), -q.f_T) - traj.theta
        by_noise = {}
        for ci, (nz, adc) in enumerate(g2.conditions()):
            bs = traj.cond == ci
            by_noise[str(nz)] = float(np.sqrt(np.mean(err[bs] ** 2)))
        worst = max(by_noise.values())
        entry = {"config": {k: c[k] for k in CONFIG_KEYS}, "rms_by_noise": by_noise, "rms_worst_c": worst,
                 "meets": bool(worst <= grid.target_rms), "bit_exact": bool(np.array_equal(batch.est[0], est_c)),
                 "steps": int(traj.length.sum())}
        out["tried"].append(entry)
        if entry["meets"]:
            out.update(entry)
            if c is not cands[0]:  # the cheaper candidates missed on the fresh data
                res.recommendation["config_before_verification"] = cands[0]
                res.recommendation["config"] = c
                res.recommendation["why"] += (" (the cheaper candidates missed the target on the fresh "
                                              "re-simulation)")
            return out
    out.update({"meets": False, "config": None})
    return out
