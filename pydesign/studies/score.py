"""Scoring of an estimate against the thermocouple: the one definition used
by ``simulate --score``, ``fit`` (validation and report), ``paper table1``
and ``demo``.

For every log, ``e = estimate - theta_true_c`` at each sample. Statistics
(``rms``, ``mean``, ``std``, ``max`` = max |e| [K], ``n`` samples) are given

* over all samples ("all") and after start-up ("after_startup": samples
  with ``t - t_0 >= STARTUP_S`` of their own log -- the first 60 s of each
  log, where every estimator starts from the first reading, are excluded);
* pooled over the logs (statistics of the concatenated errors, not an
  average of per-log figures) and per mode (mode id -> name);
* after mode switches: for each switch (after start-up), the worst |e| and
  the mean e within ``SWITCH_WINDOW_S`` after it; reported as the worst of
  the worst and the mean of the means (and the largest |mean|).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

STARTUP_S = 60.0
SWITCH_WINDOW_S = 30.0


def stats(e: np.ndarray) -> dict:
    """``{rms, mean, std, max, n}`` of errors ``e`` [K] (nan when empty)."""
    e = np.asarray(e, float)
    if e.size == 0:
        return {"rms": float("nan"), "mean": float("nan"), "std": float("nan"),
                "max": float("nan"), "n": 0}
    return {"rms": float(np.sqrt(np.mean(e * e))), "mean": float(np.mean(e)),
            "std": float(np.std(e)), "max": float(np.max(np.abs(e))), "n": int(e.size)}


def _switch_windows(t: np.ndarray, mode: np.ndarray, e: np.ndarray, startup: float,
                    window: float) -> list:
    """(worst |e|, mean e) in the window after each switch past start-up."""
    out = []
    cut = np.flatnonzero(np.diff(mode)) + 1
    for i in cut:
        if t[i] - t[0] < startup:
            continue
        sel = (t >= t[i]) & (t < t[i] + window)
        if np.any(sel):
            out.append((float(np.max(np.abs(e[sel]))), float(np.mean(e[sel]))))
    return out


def score_logs(runs: Sequence[tuple], mode_names: Sequence[str] = (), startup: float = STARTUP_S,
               window: float = SWITCH_WINDOW_S) -> dict:
    """Pooled scores of several logs.

    runs : sequence of ``(t (L,) [s], mode (L,) int, estimate (L,) [degC],
        truth (L,) [degC])``, one per log.
    mode_names : names of the mode ids (missing ids are named by number).
    Returns ``{"all": stats, "after_startup": stats, "per_mode": {name:
    {"all": stats, "after_startup": stats}}, "switches": {"count", "worst_abs",
    "mean_of_means", "worst_abs_mean"}}``.
    """
    es, ms, late = [], [], []
    sw = []
    for t, mode, est, truth in runs:
        t = np.asarray(t, float)
        mode = np.asarray(mode, np.int64)
        e = np.asarray(est, float) - np.asarray(truth, float)
        es.append(e)
        ms.append(mode)
        late.append(t - t[0] >= startup if t.size else np.zeros(0, bool))
        sw += _switch_windows(t, mode, e, startup, window)
    e = np.concatenate(es) if es else np.zeros(0)
    m = np.concatenate(ms) if ms else np.zeros(0, np.int64)
    lt = np.concatenate(late) if late else np.zeros(0, bool)
    names = list(mode_names)
    per = {}
    for k in np.unique(m):
        nm = names[k] if k < len(names) else str(int(k))
        per[nm] = {"all": stats(e[m == k]), "after_startup": stats(e[(m == k) & lt])}
    sws = {"count": len(sw),
           "worst_abs": max((w for w, _ in sw), default=float("nan")),
           "mean_of_means": float(np.mean([mm for _, mm in sw])) if sw else float("nan"),
           "worst_abs_mean": max((abs(mm) for _, mm in sw), default=float("nan"))}
    return {"all": stats(e), "after_startup": stats(e[lt]), "per_mode": per, "switches": sws,
            "startup_s": startup, "switch_window_s": window}


def score_log(t, mode, est, truth, mode_names=(), **kw) -> dict:
    """:func:`score_logs` of one log."""
    return score_logs([(t, mode, est, truth)], mode_names, **kw)


def lines(sc: dict, label: str = "estimate", raw: dict | None = None) -> list:
    """Human-readable table of a score (and of the raw sensor's, if given)."""
    def f(s):
        return f"RMS {s['rms']:6.3f}  mean {s['mean']:+6.3f}  max {s['max']:6.2f}"

    out = [f"{label}: all samples {f(sc['all'])}",
           f"{label}: after {sc['startup_s']:g} s {f(sc['after_startup'])}"]
    if raw is not None:
        r = raw["after_startup"]["rms"]
        out.append(f"raw sensor: after {sc['startup_s']:g} s RMS {r:6.3f} "
                   f"(estimate / raw = {sc['after_startup']['rms'] / r:.3f})")
    for nm, s in sc["per_mode"].items():
        extra = ""
        if raw is not None and nm in raw["per_mode"]:
            extra = f"  (raw RMS {raw['per_mode'][nm]['after_startup']['rms']:6.3f})"
        out.append(f"  mode {nm:<12} after start-up {f(s['after_startup'])}{extra}")
    sw = sc["switches"]
    if sw["count"]:
        out.append(f"  {sw['count']} mode switches: worst |e| within {sc['switch_window_s']:g} s "
                   f"{sw['worst_abs']:.2f}, mean e {sw['mean_of_means']:+.3f} "
                   f"(worst |mean| {sw['worst_abs_mean']:.3f})")
    return out
