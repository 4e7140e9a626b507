"""What a sweep varies and what it measures: the :class:`Grid` of points
and conditions, the result row schema (:data:`FIELDS`) and the thresholds
the report applies to the measured roundoff."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...errors import DesignError

#: realizations in grid order
REALIZATIONS = ("shift", "delta")
#: measured/predicted roundoff agreement the tests check (and the report
#: states) on the points where the white-noise model applies
ROUNDOFF_FACTOR = 2.0
#: ... namely where the sensor noise moves every state by >= this many LSBs
#: per step (``dither`` column: min_i |L_i| sigma_y / LSB_i, mode-averaged)
DITHER_MIN = 2.0


# Row fields, in CSV column order. Units in the names (_c = degC, _s = s).
FIELDS = (
    "point", "speed", "region", "realization", "coef_bits", "state_bits", "noise_c", "adc_bits",
    "status", "certified", "reason", "rho_design", "rho_hat", "spectral_radius", "pole_disp_max",
    "poles_in_region", "gain_max", "shift_mean", "error_bound_c", "sat_count", "overflow_count",
    "rms_c", "max_c", "rms_worst_set_c", "settle_mean_s", "settle_max_s", "unsettled", "switches",
    "ff_rms_c", "ff_max_c", "roundoff_pred_c", "roundoff_pred_worst_mode_c", "roundoff_meas_c",
    "roundoff_ratio", "dither", "noise_gain", "log_rms_c", "log_max_c", "log_ff_max_c",
    "code_bytes", "instr_per_step", "instr_max", "cycles_max", "flash_linked", "state_bytes",
    "adversarial_c", "macs", "flash_m0plus", "flash_m3", "flash_m4", "goals_met", "goals",
)



@dataclass(frozen=True)
class Grid:
    """What to sweep and how to measure.

    coef_bits, state_bits : word lengths [bits].
    speeds : factors applied to the configured region (all its poles scaled).
    realizations : subset of ("shift", "delta").
    noise : sensor noise standard deviations [degC] (white, Gaussian).
    adc_bits : ADC resolutions over the sensor range [bits]; 0 = none.
    datasets : simulated data sets per condition; steps : steps per set.
    mismatch : relative model error of the simulated plant (each unmeasured
        state's row of ``A_k``, ``B_k`` scaled by ``1 + U(-m, m)`` per mode:
        a heat-capacity error per node and mode).
    seed : master seed (data sets, noise).
    target_rms : [degC] the recommendation's error target.
    settle_band : [degC], settle_window_s : [s] settling: the moving
        average of the error over the window stays inside the band.
    dwell_s : (min, max) [s] of the simulated mode dwell times.
    chunk : points per task (one speed per task).
    cpu : Cortex-M target (cortex-m0plus | cortex-m3 | cortex-m4) for code
        size and emulated instructions per step (``pydesign.verify.target``; needs
        arm-none-eabi-gcc and unicorn, else a DesignError).
    """

    coef_bits: tuple = (8, 10, 12, 14, 16, 20, 24, 32)
    state_bits: tuple = (16, 24, 32)
    speeds: tuple = (0.25, 0.5, 1.0, 1.5, 2.0)
    realizations: tuple = REALIZATIONS
    noise: tuple = (0.1, 0.5)
    adc_bits: tuple = (10, 12)
    datasets: int = 3
    steps: int = 10_000
    mismatch: float = 0.05
    seed: int = 0
    target_rms: float = 1.0
    settle_band: float = 1.0
    settle_window_s: float = 2.0
    dwell_s: tuple = (20.0, 120.0)
    chunk: int = 16
    cpu: str | None = None

    def validate(self) -> "Grid":
        def ints(name, vals, lo, hi, zero=False):
            if not vals:
                raise DesignError(f"--{name}: empty list")
            for v in vals:
                if not isinstance(v, (int, np.integer)) or not (lo <= v <= hi or (zero and v == 0)):
                    raise DesignError(f"--{name}: {v} outside {lo}..{hi}" + (" (or 0)" if zero else ""))
            if len(set(vals)) != len(vals):
                raise DesignError(f"--{name}: repeated values {list(vals)}")

        def floats(name, vals, positive):
            if not vals:
                raise DesignError(f"--{name}: empty list")
            for v in vals:
                if not math.isfinite(v) or (v <= 0 if positive else v < 0) or v > 1e6:
                    raise DesignError(f"--{name}: {v} must be a finite number {'> 0' if positive else '>= 0'}")
            if len(set(vals)) != len(vals):
                raise DesignError(f"--{name}: repeated values {list(vals)}")

        ints("coef-bits", self.coef_bits, 4, 32)
        ints("state-bits", self.state_bits, 8, 32)
        ints("adc-bits", self.adc_bits, 2, 24, zero=True)
        floats("speeds", self.speeds, True)
        floats("noise", self.noise, False)
        bad = [r for r in self.realizations if r not in REALIZATIONS]
        if bad or not self.realizations or len(set(self.realizations)) != len(self.realizations):
            raise DesignError(f"--realizations: expected a list of {', '.join(REALIZATIONS)}, got "
                              f"{','.join(self.realizations)}")
        if not (isinstance(self.datasets, int) and 0 <= self.datasets <= 100):
            raise DesignError(f"--datasets: {self.datasets} outside 0..100")
        if not (isinstance(self.steps, int) and 100 <= self.steps <= 10_000_000):
            raise DesignError(f"--steps: {self.steps} outside 100..10000000")
        for name, v, lo, hi in (("mismatch", self.mismatch, 0.0, 0.9), ("target-rms", self.target_rms, 1e-9, 1e6),
                                ("settle-band", self.settle_band, 1e-9, 1e6),
                                ("settle-window", self.settle_window_s, 0.0, 1e6)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise DesignError(f"--{name}: {v} outside [{lo:g}, {hi:g}]")
        a, b = self.dwell_s
        if not (0 < a <= b < 1e7):
            raise DesignError(f"--dwell: need 0 < min <= max, got {a:g}, {b:g}")
        if not (isinstance(self.chunk, int) and 1 <= self.chunk <= 4096):
            raise DesignError(f"--chunk: {self.chunk} outside 1..4096")
        return self

    def points(self) -> list[tuple]:
        """All (speed, realization, coef_bits, state_bits) in grid order."""
        return [(s, r, c, w) for s in self.speeds for r in self.realizations
                for c in self.coef_bits for w in self.state_bits]

    def conditions(self) -> list[tuple]:
        """All (noise, adc_bits) in grid order."""
        return [(nz, a) for nz in self.noise for a in self.adc_bits]


def parse_list(text: str, kind=float, what: str = "list") -> tuple:
    """``"8,10,12"`` or ``"8:32:4"`` (inclusive range, ints) -> tuple."""
    try:
        if ":" in text:
            parts = [int(p) for p in text.split(":")]
            if len(parts) == 2:
                parts.append(1)
            a, b, st = parts
            if st <= 0 or b < a:
                raise ValueError
            return tuple(range(a, b + 1, st))
        return tuple(kind(p) for p in text.split(",") if p.strip() != "")
    except ValueError:
        raise DesignError(f"--{what}: cannot parse {text!r} (expected e.g. 8,12,16 or 8:32:4)") from None


