"""A variant fuser unit for robustness checks of ``pydesign fit``: derived
from the public logs (``examples/data``) by a *different sensor*.

Issue 11 asks for a fit that works on a third fuser nobody here has seen.
This script makes a stand-in whose thermistor is not a single lag: the
public reading is passed through an extra first-order lag ``--lag`` [s]
(a two-pole sensor, e.g. a thermistor inside a housing), scaled by a DC
gain ``--gain`` about ambient, shifted by ``--offset`` [K], given extra
white noise ``--noise`` [K std] and rounded to an ADC step ``--adc`` [K].
Mode sequence, heater powers, ambient and thermocouple stay the public
unit's, so the roller is the same and only the sensor differs. Every
``public_*.csv`` becomes ``<prefix>_*.csv`` in OUT (JSON sidecars copied),
so ``bench/bench_fit.py OUT`` fits ``<prefix>_train_*`` and scores
``<prefix>_set*``.

    .venv/bin/python bench/make_variant_unit.py /tmp/unitc            # the defaults below
    .venv/bin/python bench/make_variant_unit.py /tmp/unitc --lag 2.5 --gain 0.94 --offset -1.8 \\
        --noise 0.15 --adc 0.25 --seed 7 --prefix unitc
    .venv/bin/python bench/bench_fit.py /tmp/unitc --out build/bench_fit_unitc

The defaults reproduce the variant used for the README's figures (bit for
bit: the same filter, noise stream and rounding).
"""
from __future__ import annotations

import argparse
import glob
import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

ROOT = Path(__file__).resolve().parents[1]


def variant_reading(y: np.ndarray, ambient: np.ndarray, lag: float, gain: float, offset: float,
                    noise: float, adc: float, Ts: float, rng) -> np.ndarray:
    """The variant's reading [degC] (L,) from the public one ``y`` (L,):
    ``ambient + gain * lag_T(y - ambient) + offset + noise``, rounded to
    ``adc`` K (0: no rounding); ``lag_T`` a first-order lag (``lag`` [s],
    sampled at ``Ts`` [s], started at rest at the first deviation; 0: no
    extra lag)."""
    d = y - ambient
    if lag > 0:
        al = math.exp(-Ts / lag)
        d = lfilter([1 - al], [1, -al], d, zi=[al * d[0]])[0]
    out = ambient + gain * d + offset + (rng.normal(0, noise, len(y)) if noise > 0 else 0.0)
    return np.round(out / adc) * adc if adc > 0 else out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="folder to write the variant's logs into (created)")
    ap.add_argument("--src", default=str(ROOT / "examples" / "data"), help="the public logs")
    ap.add_argument("--prefix", default="unitc", help="file-name prefix replacing 'public'")
    ap.add_argument("--lag", type=float, default=2.5, help="extra sensor lag in series [s] (0: none)")
    ap.add_argument("--gain", type=float, default=0.94, help="DC gain of the reading about ambient")
    ap.add_argument("--offset", type=float, default=-1.8, help="offset of the reading [K]")
    ap.add_argument("--noise", type=float, default=0.15, help="extra white noise std [K]")
    ap.add_argument("--adc", type=float, default=0.25, help="ADC step [K] (0: none)")
    ap.add_argument("--Ts", type=float, default=0.1, help="sampling period of the logs [s]")
    ap.add_argument("--seed", type=int, default=7, help="noise seed (one stream over all logs)")
    a = ap.parse_args(argv)
    src = sorted(glob.glob(os.path.join(a.src, "public_*.csv")))
    if not src:
        print(f"no public_*.csv in {a.src}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    for p in src:
        tab = np.genfromtxt(p, delimiter=",", names=True)
        tab["y_sensor_c"] = variant_reading(tab["y_sensor_c"], tab["ambient_c"], a.lag, a.gain,
                                            a.offset, a.noise, a.adc, a.Ts, rng)
        name = os.path.basename(p).replace("public_", f"{a.prefix}_")
        with open(out / name, "w") as f:
            f.write(",".join(tab.dtype.names) + "\n")
            for row in tab:
                f.write(",".join(repr(float(v)) if k != "mode" else str(int(v))
                                 for k, v in zip(tab.dtype.names, row)) + "\n")
        side = p[:-4] + ".json"
        if os.path.exists(side):
            shutil.copy(side, out / (name[:-4] + ".json"))
    print(f"wrote {len(src)} logs to {out} (lag {a.lag:g} s, gain {a.gain:g}, offset {a.offset:+g} K, "
          f"noise {a.noise:g} K, ADC {a.adc:g} K, seed {a.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
