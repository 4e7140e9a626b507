"""Issue 12 item 1 figures: 16-bit coefficients on the shipped fuser example,
both realizations, coefficients rounded to nearest or DC-preserving
(``fixed_point.rounding = "dc"``), with one shift per row (``scaling =
"row"``) or the innovation form with the model and the gain part of each
row scaled separately (``scaling = "split"``, quantize.py / pd_fixed.h
"Innovation form"), printed as a table.

Run:  .venv/bin/python bench/bench_quant16.py [--config examples/fuser.toml] [--coef-bits 16]
(about 60 s; the Cortex-M instruction counts are ``bench/bench_target.py`` /
``pydesign target-report``: the DC-preserving tables keep the shifts, the
zero pattern and the step plan, so the step is the same code; the split
scaling computes the innovation once per step and shifts the exponent
terms' mantissas).

Columns: certified fixed-vs-float estimate bound and the adversarial
search's maximum [degC] (their ratio); the largest per-mode held bound; max
|fixed - float| after start-up (t >= 60 s) on the sweep's exact sampled
plant, 2 x 4000 steps (no mismatch, no noise) [degC]; the largest ratio of
the quantized observer's sensor-noise gain to the float design's (per mode);
the DC mismatch of the estimate's gain from (u, y, ambient), largest over
the modes [LSB of the estimate]; CPU seconds of the build.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pydesign.core import pipeline, quantize  # noqa: E402
from pydesign.studies import sweep  # noqa: E402


exact_plant_max = sweep.exact_plant_error


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "examples" / "fuser.toml"))
    ap.add_argument("--coef-bits", type=int, default=16)
    a = ap.parse_args(argv)
    print("| realization | scaling | rounding | certified / adversarial [degC] | max held mode | exact-plant max | "
          "noise gain ratio | DC mismatch [LSB] | build CPU s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for real, scal, rnd in [(r, s, d) for r in ("shift", "delta") for s in ("row", "split") for d in ("nearest", "dc")]:
        if True:
            t = time.process_time()
            r = pipeline.build(a.config, coef_bits=a.coef_bits, realization=real, rounding=rnd, scaling=scal)
            t = time.process_time() - t
            q, c = r.quantized, r.certificate
            m = q.n_heaters
            ng = sweep.noise_gain_per_mode(q.F_hat, q.G_hat[:, :, m], q.estimate_index) / \
                sweep.noise_gain_per_mode(q.F, q.G[:, :, m], q.estimate_index)
            dc = quantize.dc_error_lsb(q, *quantize.input_box(r.model))
            print(f"| {real} | {scal} | {rnd} | {c.estimate_error_bound:.3g} / {c.adversarial_error:.3g} "
                  f"({c.estimate_error_bound / c.adversarial_error:.1f}x) | {max(c.mode_error):.3g} | "
                  f"{exact_plant_max(r):.3g} | {ng.max():.3f} | {dc.min():.2g}-{dc.max():.2g} | {t:.1f} |",
                  flush=True)


if __name__ == "__main__":
    main()
