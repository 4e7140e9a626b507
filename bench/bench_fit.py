"""Acceptance run of ``pydesign fit`` (issue 11): fit with default options on
a unit's training logs, then score the *generated C* on its evaluation logs
(after start-up, pooled and per mode) against the raw sensor and the
gain-corrected model-free compensator (``paper.modelfree`` with the fitted
lag and gain, ``T0`` chosen on the training logs).

    .venv/bin/python bench/bench_fit.py public
    .venv/bin/python bench/bench_fit.py b            # /work/shared/data/fuser_machine_b
    .venv/bin/python bench/bench_fit.py DIR          # any folder with *train_*.csv and *set*.csv
    ... --reuse OUT                                  # score an existing fit output folder

The evaluation logs are only scored.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pydesign.core import pipeline, spec as _spec  # noqa: E402
from pydesign.studies import data, fit, paper, score  # noqa: E402
from pydesign.verify import check  # noqa: E402

UNITS = {"public": ROOT / "examples" / "data", "b": Path("/work/shared/data/fuser_machine_b")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("unit", help="public, b, or a folder with *train_*.csv and *set*.csv")
    ap.add_argument("--reuse", help="score this existing fit output folder instead of fitting")
    ap.add_argument("--out", help="fit output folder (default build/bench_fit_<unit>)")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--config", help="template for fit (default: its built-in fuser template)")
    ap.add_argument("--jobs", type=int, help="fit's worker processes (default: its own, min(2, CPUs))")
    a = ap.parse_args(argv)
    folder = UNITS.get(a.unit.lower(), Path(a.unit))
    train = sorted(glob.glob(str(folder / "*train_*.csv")))
    evals = sorted(glob.glob(str(folder / "*set*.csv")))
    if not train or not evals:
        print(f"no *train_*.csv / *set*.csv in {folder}", file=sys.stderr)
        return 2
    out = Path(a.reuse or a.out or ROOT / "build" / f"bench_fit_{Path(folder).name}")
    t_fit = cpu_fit = None
    if not a.reuse:
        t0 = time.perf_counter()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([sys.executable, "-m", "pydesign.cli", "fit", *train, "--out", str(out)]
                       + (["--config", a.config] if a.config else [])
                       + (["--jobs", str(a.jobs)] if a.jobs else []),
                       check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        t_fit = time.perf_counter() - t0
        # CPU seconds of the fit, its worker processes included: unlike wall time not
        # inflated by other jobs' load (with 2 workers, wall ~ CPU / 2 on an idle machine)
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu_fit = ru.ru_utime + ru.ru_stime - ru0.ru_utime - ru0.ru_stime
    sp, h = _spec.load(out / "model.toml")
    res = pipeline.run(sp, h, "model.toml")
    host = check.HostObserver(out / res.prefix)
    q = res.quantized
    names = res.model.mode_names
    heaters = [s.name for s in res.model.inputs]
    tr_logs = [data.load_log(p, heaters, res.model.ambient_value) for p in train]
    fj = json.loads((out / "fit.json").read_text())
    T, g = fit.compensator_lag(fj["sensor"])   # G2 inverts one lag (a two-pole model: the one-lag fit)
    T0, _ = paper.choose_T0(tr_logs, T, g, sp.Ts)
    runs = {"observer (C)": [], "raw sensor": [], "model-free G2": []}
    for p in evals:
        lg = data.load_log(p, heaters, res.model.ambient_value)
        u, y = data.api_inputs(q, lg)
        est, _, _, status = host.run(int(y[0]), lg.mode, u, y)
        if np.any(status != 0):
            raise SystemExit(f"{lg.name}: the generated observer rejected steps")
        e = np.ldexp(est.astype(float), -q.f_T)
        runs["observer (C)"].append((lg.t, lg.mode, e, lg.theta_true))
        runs["raw sensor"].append((lg.t, lg.mode, lg.y, lg.theta_true))
        runs["model-free G2"].append((lg.t, lg.mode, paper.modelfree(lg.y, T, T0, sp.Ts, g, lg.ambient),
                                      lg.theta_true))
    sc = {k: score.score_logs(v, names) for k, v in runs.items()}
    obs, raw, g2 = (sc[k]["after_startup"] for k in ("observer (C)", "raw sensor", "model-free G2"))
    print(f"unit {a.unit}: fit of {', '.join(Path(p).stem for p in train)}; scored on {len(evals)} "
          f"evaluation logs through the generated C ({res.prefix}, certified "
          f"{res.certificate.certified}); winner: {fj['winner']['label']}")
    print(f"after start-up, pooled: observer RMS {obs['rms']:.3f} K, raw {raw['rms']:.3f} K "
          f"(raw / observer = {raw['rms'] / obs['rms']:.2f}, target >= 3.5), model-free G2 (T0 = "
          f"{T0:g} s) {g2['rms']:.3f} K (observer / G2 = {obs['rms'] / g2['rms']:.2f}, target <= "
          f"0.5); max |e| {obs['max']:.2f} K (target <= 8); mean {obs['mean']:+.3f} K")
    print(f"{'mode':<10} {'RMS':>7} {'mean':>7} {'max':>7} {'raw RMS':>8}  ok")
    allok = raw["rms"] / obs["rms"] >= 3.5 and obs["rms"] <= 0.5 * g2["rms"] and obs["max"] <= 8
    for nm, st in sc["observer (C)"]["per_mode"].items():
        s, r = st["after_startup"], sc["raw sensor"]["per_mode"][nm]["after_startup"]
        ok = s["rms"] <= r["rms"] and abs(s["mean"]) <= 1.0
        allok &= ok
        print(f"{nm:<10} {s['rms']:7.3f} {s['mean']:+7.3f} {s['max']:7.2f} {r['rms']:8.3f}  "
              f"{'yes' if ok else 'NO'}")
    sw = sc["observer (C)"]["switches"]
    print(f"30 s after {sw['count']} switches: worst |e| {sw['worst_abs']:.2f} K, mean "
          f"{sw['mean_of_means']:+.3f} K, worst |mean| {sw['worst_abs_mean']:.2f} K")
    print(f"all samples: observer RMS {sc['observer (C)']['all']['rms']:.3f} K, raw "
          f"{sc['raw sensor']['all']['rms']:.3f} K")
    print(f"fit time: {'-' if t_fit is None else f'{t_fit:.0f} s wall, {cpu_fit:.0f} s CPU'} (fit.json: "
          f"{fj['timings_s']['total_s']:.0f} s); load {os.getloadavg()[0]:.1f}; acceptance "
          f"{'MET' if allok else 'NOT MET'}")
    if a.json:
        Path(a.json).write_text(json.dumps({"scores": sc, "T0": T0, "fit_s": t_fit, "fit_cpu_s": cpu_fit}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
