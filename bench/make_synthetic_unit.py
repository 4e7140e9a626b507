"""Synthetic fuser units whose *thermal plant and heater control* differ from
the public unit and unit B, for robustness checks of ``pydesign fit``.

Issue 11's third fuser is not in this repository; ``make_variant_unit.py``
only changes the public unit's sensor. This script simulates whole units
from scratch, with the public logs' columns, sampling (0.1 s), mode ids
(0 warmup, 1 standby, 2 rotation, 3 feeding, 4 off), JSON sidecars and
schedules (two PRBS training logs, eight typical evaluation logs):

* **plant**: a distributed roller -- ``AXIAL`` axial segments (centre under
  the sensor, two ends), each a thin surface layer on a core -- heated by a
  lamp with an axial profile, a pressure roller in contact while rotating,
  a heavy frame weakly coupled to the roller ends; convection that grows
  with temperature, T^4 radiation, a cooling fan in ``off``, a pulsed paper
  load per sheet in ``feeding`` (thick paper: more);
* **control**: on/off with hysteresis on the sensor reading, or a PI
  controller with quantised power levels; warm-up at full power until the
  reading reaches its target;
* **sensor**: a thermistor with one long lag (6-10 s) and a second short
  one, a DC gain below 1, an offset, white noise and an ADC step.

Units (``--unit``): ``dist`` (distributed plant, hysteresis, 9 s lag),
``slow`` (heavy roller, ~150 s cold warm-up, hysteresis, gain 0.93, offset),
``fastlong`` (light roller, fast warm-up, PI control, every log 2x longer).
Deterministic (one seed per unit and log).

    .venv/bin/python bench/make_synthetic_unit.py /tmp/unit_dist --unit dist
    .venv/bin/python bench/bench_fit.py /tmp/unit_dist
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.linalg import expm

TS = 0.1
SIGMA = 5.670e-8
MODE_NAMES = {"0": "warmup", "1": "standby", "2": "rotation", "3": "feeding", "4": "off"}
SP_PRINT, SP_STANDBY = 180.0, 155.0

UNITS = {
    "dist": dict(C_roller=150.0, surf_frac=0.2, axial_w=(0.5, 0.25, 0.25), lamp=700.0,
                 lamp_profile=(0.44, 0.28, 0.28), g_sc=5.0, g_ax=0.6, h_still=0.9, h_rot=1.6,
                 h_tcoef=0.003, eps_A=0.015, C_press=250.0, g_nip=2.2, h_press=0.3, C_frame=2500.0,
                 g_frame=0.04, h_frame=0.6, fan=0.8, g_paper=0.9, thick=2.0, ctrl="hyst", band=1.0,
                 T1=9.0, T2=0.8, gain=0.97, offset=1.2, noise=0.08, adc=0.4, dur_scale=1.0, seed=101),
    "slow": dict(C_roller=520.0, surf_frac=0.15, axial_w=(0.5, 0.25, 0.25), lamp=900.0,
                 lamp_profile=(0.40, 0.30, 0.30), g_sc=8.0, g_ax=1.2, h_still=1.1, h_rot=1.8,
                 h_tcoef=0.004, eps_A=0.02, C_press=400.0, g_nip=3.0, h_press=0.4, C_frame=4000.0,
                 g_frame=0.03, h_frame=0.8, fan=0.5, g_paper=1.8, thick=2.0, ctrl="hyst", band=1.5,
                 T1=6.0, T2=2.0, gain=0.93, offset=-2.5, noise=0.1, adc=0.5, dur_scale=1.0, seed=202),
    "fastlong": dict(C_roller=60.0, surf_frac=0.35, axial_w=(0.5, 0.25, 0.25), lamp=600.0,
                     lamp_profile=(0.46, 0.27, 0.27), g_sc=3.0, g_ax=0.25, h_still=0.6, h_rot=1.2,
                     h_tcoef=0.002, eps_A=0.03, C_press=120.0, g_nip=1.5, h_press=0.25, C_frame=1500.0,
                     g_frame=0.06, h_frame=0.5, fan=1.0, g_paper=0.7, thick=1.8, ctrl="pi", band=0.0,
                     T1=7.0, T2=1.0, gain=0.98, offset=0.0, noise=0.12, adc=0.25, dur_scale=2.0, kp=0.03, ki=0.0006,
                     lead=10.0,
                     seed=303),
}


class Unit:
    """The continuous plant of one unit. State (n = 2 AXIAL + 2): surface
    and core of each axial segment, pressure roller, frame; temperatures as
    deviations from ambient [K]. Node 0 is the centre surface (the
    thermocouple and the thermistor's spot)."""

    def __init__(self, p: dict, dt: float):
        self.p, self.dt = p, dt
        nax = len(p["axial_w"])
        self.nax = nax
        self.n = 2 * nax + 2
        self.ip, self.ifr = 2 * nax, 2 * nax + 1
        C = np.zeros(self.n)
        for i, w in enumerate(p["axial_w"]):
            C[2 * i] = p["C_roller"] * w * p["surf_frac"]
            C[2 * i + 1] = p["C_roller"] * w * (1 - p["surf_frac"])
        C[self.ip], C[self.ifr] = p["C_press"], p["C_frame"]
        self.C = C
        self.b = np.zeros(self.n)
        for i, w in enumerate(p["lamp_profile"]):
            self.b[2 * i + 1] = w                       # lamp heats the cores
        self._cache = {}

    def _G(self, mode: int) -> np.ndarray:
        p, n, nax = self.p, self.n, self.nax
        G = np.zeros((n, n))

        def link(a, b, g):
            G[a, b] -= g
            G[b, a] -= g
            G[a, a] += g
            G[b, b] += g
        for i, w in enumerate(p["axial_w"]):
            link(2 * i, 2 * i + 1, p["g_sc"] * w * 2)
        for i in range(1, nax):
            link(1, 2 * i + 1, p["g_ax"])                # centre core to each end core
            link(0, 2 * i, p["g_ax"] * 0.2)              # thin surface layers conduct little
        for i in range(1, nax):
            link(2 * i + 1, self.ifr, p["g_frame"])      # ends on the frame's bearings
        rot = mode in (2, 3)
        if rot:
            for i, w in enumerate(p["axial_w"]):
                link(2 * i, self.ip, p["g_nip"] * w)
        h = p["h_rot"] if rot else p["h_still"]
        if mode == 4:
            h += p["fan"]
        for i, w in enumerate(p["axial_w"]):
            G[2 * i, 2 * i] += h * w
        G[self.ip, self.ip] += p["h_press"] * (2.0 if rot else 1.0)
        G[self.ifr, self.ifr] += p["h_frame"]
        return G

    def step_mats(self, mode: int):
        if mode not in self._cache:
            A = -self._G(mode) / self.C[:, None]
            n = self.n
            M = np.zeros((n + 1, n + 1))
            M[:n, :n] = A
            M[:n, n] = 1.0
            E = expm(M * self.dt)
            self._cache[mode] = (E[:n, :n], E[:n, n])  # x+ = F x + Gam * (per-node forcing / C)
        return self._cache[mode]

    def nonlinear(self, x: np.ndarray, amb: float, mode: int, paper_g: float) -> np.ndarray:
        """Heat flows [W] (n,) not in the linear network: temperature-dependent
        part of convection, radiation, paper load."""
        p = self.p
        q = np.zeros(self.n)
        for i, w in enumerate(p["axial_w"]):
            xs = x[2 * i]
            ta = amb + 273.15
            rad = p["eps_A"] * w * SIGMA * ((ta + xs) ** 4 - ta ** 4)
            conv = p["h_tcoef"] * xs * (p["h_rot"] if mode in (2, 3) else p["h_still"]) * w * xs
            pw = (0.6, 0.2, 0.2)[i] if self.nax == 3 else w
            q[2 * i] -= rad + conv + paper_g * pw * xs
        return q


class Sim:
    """Closed-loop simulation of a unit at TS with substeps; records a log."""

    def __init__(self, p: dict, rng, ambient: float, sub: int = 5):
        self.p, self.rng, self.sub = p, rng, sub
        self.unit = Unit(p, TS / sub)
        self.x = np.zeros(self.unit.n)
        self.ys1 = 0.0                                   # thermistor lag states [K]
        self.ys2 = 0.0
        self.amb0 = ambient
        self.t = 0.0
        self.rows = []
        self.sched = []
        self.heat_on = False
        self.integ = 0.0
        self.record = True
        self.reading = ambient

    # -- sensor
    def _sensor_step(self):
        p = self.p
        th = self.x[0]
        a2 = math.exp(-TS / p["T2"])
        a1 = math.exp(-TS / p["T1"])
        self.ys2 = a2 * self.ys2 + (1 - a2) * th
        self.ys1 = a1 * self.ys1 + (1 - a1) * self.ys2

    def _read(self, amb):
        p = self.p
        r = amb + p["gain"] * self.ys1 + p["offset"] + self.rng.normal(0, p["noise"])
        return float(np.round(r / p["adc"]) * p["adc"])

    def ambient(self):
        return self.amb0 + 0.15 * math.sin(2 * math.pi * self.t / 1800.0)

    # -- controllers: u for the next period from the reading
    def ctrl(self, sp: float) -> float:
        p, r = self.p, self.reading
        if p["ctrl"] == "hyst":
            if r < sp - p["band"]:
                self.heat_on = True
            elif r > sp + p["band"]:
                self.heat_on = False
            return p["lamp"] if self.heat_on else 0.0
        e = sp - r
        kp, ki = p["kp"], p["ki"]                        # fraction of full power per K, per K s
        v = kp * e + self.integ
        if 0.0 < v < 1.0 or (v >= 1.0 and e < 0) or (v <= 0.0 and e > 0):
            self.integ += ki * e * TS
        v = min(max(kp * e + self.integ, 0.0), 1.0)
        return p["lamp"] * round(v * 8) / 8               # phase-control levels of 1/8

    # -- one period
    def step(self, mode: int, u: float, paper_g: float = 0.0):
        amb = self.ambient()
        if self.record:
            self.rows.append((round(self.t, 1), mode, u, self.reading, amb + self.x[0], amb))
        F, Gm = self.unit.step_mats(mode)
        for _ in range(self.sub):
            q = self.unit.b * u + self.unit.nonlinear(self.x, amb, mode, paper_g)
            self.x = F @ self.x + Gm * (q / self.unit.C)
        self._sensor_step()
        self.t += TS
        self.reading = self._read(self.ambient())

    def _seg(self, mode, t0, extra=None):
        if self.record:
            d = {"mode": mode, "mode_name": MODE_NAMES[str(mode)], "t_start_s": round(t0, 1),
                 "t_end_s": round(self.t, 1)}
            d.update(extra or {})
            self.sched.append(d)

    # -- program items
    def warmup(self, target):
        sp = SP_PRINT if target == "print" else SP_STANDBY
        t0 = self.t
        self.integ = 0.3
        hist = [self.reading] * 11
        # the firmware anticipates its thermistor's lag: the reading's slope over 1 s, projected
        lead = self.p.get("lead", 0.8 * self.p["T1"])
        while hist[-1] + lead * (hist[-1] - hist[0]) < sp and self.t - t0 < 600:
            self.step(0, self.p["lamp"])
            hist = hist[1:] + [self.reading]
        self._seg(0, t0, {"setpoint_c": sp})

    def hold(self, mode, dur, sp, paper_g=0.0, extra=None):
        t0 = self.t
        for _ in range(int(round(dur / TS))):
            self.step(mode, self.ctrl(sp) if mode != 4 else 0.0, paper_g)
        self._seg(mode, t0, dict(extra or {}, **({"setpoint_c": sp} if mode != 4 else {})))

    def job(self, sheets, paper="plain", ppm=25.0):
        info = {"job": {"sheets": sheets, "ppm": ppm, "paper": paper}}
        self.hold(2, 14.0, SP_PRINT, extra=dict(info, phase="pre-rotation"))
        t0, period = self.t, 60.0 / ppm
        gp = self.p["g_paper"] * (self.p["thick"] if paper == "thick" else 1.0)
        for _ in range(int(round(sheets * period / TS))):
            inside = ((self.t - t0) % period) < 0.65 * period
            self.step(3, self.ctrl(SP_PRINT), gp if inside else 0.0)
        self._seg(3, t0, dict(info, setpoint_c=SP_PRINT, phase="feeding"))
        self.hold(2, 4.0, SP_PRINT, extra=dict(info, phase="post-rotation"))

    def prbs(self, mode, dur, paper="plain"):
        """Random-duty on/off heater (open loop), cut off outside 120..215 C."""
        t0, p = self.t, self.p
        gp = p["g_paper"] * (p["thick"] if paper == "thick" else 1.0) if mode == 3 else 0.0
        on, left = False, 0.0
        lo, hi = 120.0, 215.0
        period = 2.4
        for _ in range(int(round(dur / TS))):
            if left <= 0:
                on = not on
                left = float(self.rng.choice([1, 1, 2, 2, 3, 4, 5, 7, 9, 13, 16])) * (
                    1.0 if on else 1.3)
            left -= TS
            u = p["lamp"] if on else 0.0
            if self.reading > hi:
                u = 0.0
            elif self.reading < lo:
                u = p["lamp"]
            inside = ((self.t - t0) % period) < 0.65 * period
            self.step(mode, u, gp if inside else 0.0)
        self._seg(mode, t0, {"controller": "random-duty PRBS (open loop)"})

    def run(self, program, until: float | None = None):
        for it in program:
            ty = it["type"]
            if ty == "warmup":
                self.warmup(it["target"])
            elif ty == "standby":
                self.hold(1, (until - self.t) if it["dur"] == "until end" else it["dur"], SP_STANDBY)
            elif ty == "job":
                self.job(it["sheets"], it.get("paper", "plain"))
            elif ty == "rotate":
                self.hold(2, it["dur"], SP_PRINT)
            elif ty == "off":
                self.hold(4, it["dur"], 0.0)
            elif ty == "prbs":
                d = (until - self.t) if it["dur"] == "until end" else it["dur"]
                self.prbs(it["mode"], d, it.get("paper", "plain"))
            if until is not None and self.t >= until - 1e-9:
                break


def programs(rng, s: float) -> list:
    """(name, title, duration [s], hot-start history or None, program) of
    the two training and eight evaluation logs; ``s`` scales durations."""
    def jobs(n, lo, hi, slo, shi):
        out = []
        for _ in range(n):
            out += [{"type": "job", "sheets": int(rng.integers(lo, hi))},
                    {"type": "standby", "dur": round(float(rng.uniform(slo, shi)) * s, 1)}]
        return out
    hist = [{"type": "warmup", "target": "print"}, {"type": "job", "sheets": 25},
            {"type": "standby", "dur": 240.0}, {"type": "off", "dur": 45.0}]
    until = {"type": "standby", "dur": "until end"}
    return [
        ("train_1", "training: cold start, random-duty PRBS heater in each mode", 960 * s, None,
         [{"type": "warmup", "target": "print"}, {"type": "standby", "dur": 30.0},
          {"type": "prbs", "mode": 1, "dur": 210.0 * s}, {"type": "prbs", "mode": 2, "dur": 240.0 * s},
          {"type": "prbs", "mode": 3, "dur": 240.0 * s}, {"type": "prbs", "mode": 1, "dur": 60.0 * s},
          {"type": "off", "dur": 120.0 * s}, {"type": "prbs", "mode": 1, "dur": "until end"}]),
        ("train_2", "training: cold start, PRBS heater, mode switching incl. thick paper", 960 * s, None,
         [{"type": "warmup", "target": "standby"}, {"type": "standby", "dur": 30.0},
          {"type": "prbs", "mode": 3, "dur": 150.0 * s}, {"type": "prbs", "mode": 1, "dur": 180.0 * s},
          {"type": "prbs", "mode": 2, "dur": 150.0 * s},
          {"type": "prbs", "mode": 3, "dur": 150.0 * s, "paper": "thick"},
          {"type": "prbs", "mode": 2, "dur": 60.0 * s}, {"type": "off", "dur": 90.0 * s},
          {"type": "prbs", "mode": 1, "dur": "until end"}]),
        ("set1", "cold start + short job", 360 * s, None,
         [{"type": "warmup", "target": "print"}, {"type": "job", "sheets": int(14 * s)}, until]),
        ("set2", "cold start + standby", 600 * s, None, [{"type": "warmup", "target": "standby"}, until]),
        ("set3", "cold start + continuous feeding (long job)", 960 * s, None,
         [{"type": "warmup", "target": "print"}, {"type": "standby", "dur": 17.5},
          {"type": "job", "sheets": int(289 * s)}, until]),
        ("set4", "hot start + continuous feeding", 900 * s, hist,
         [{"type": "warmup", "target": "print"}, {"type": "job", "sheets": int(259 * s)}, until]),
        ("set5", "hot start + intermittent jobs", 900 * s, hist,
         [{"type": "warmup", "target": "print"}] + jobs(int(12 * s), 4, 40, 35, 100) + [until]),
        ("set6", "cold start + intermittent small jobs", 720 * s, None,
         [{"type": "warmup", "target": "standby"}, {"type": "standby", "dur": 90.7}]
         + jobs(int(9 * s), 1, 4, 55, 85) + [until]),
        ("set7", "soaked standby + repeated short jobs", 600 * s, "soak",
         [{"type": "standby", "dur": 74.8}] + jobs(int(6 * s), 5, 6, 68, 75) + [until]),
        ("set8", "long mixed session with thick paper", 1200 * s, None,
         [{"type": "warmup", "target": "print"}, {"type": "job", "sheets": 34},
          {"type": "standby", "dur": 75.4}, {"type": "job", "sheets": 26, "paper": "thick"},
          {"type": "standby", "dur": 148.9}, {"type": "rotate", "dur": 22.5},
          {"type": "standby", "dur": 37.3}, {"type": "off", "dur": 184.1},
          {"type": "warmup", "target": "print"}, {"type": "job", "sheets": 58}]
         + jobs(int(3 * s), 10, 30, 40, 90) + [until]),
    ]


def make_unit(out: Path, unit: str, prefix: str | None = None) -> None:
    p = UNITS[unit]
    prefix = prefix or f"unit_{unit}"
    out.mkdir(parents=True, exist_ok=True)
    rng0 = np.random.default_rng(p["seed"])
    for i, (nm, title, dur, hist, prog) in enumerate(programs(rng0, p["dur_scale"])):
        seed = p["seed"] * 1000 + i
        rng = np.random.default_rng(seed)
        amb = float(rng.uniform(20.0, 26.0))
        sim = Sim(p, rng, amb)
        ic = {"type": "cold start", "description": "whole unit at room temperature"}
        if hist is not None:
            sim.record = False
            if hist == "soak":
                sim.run([{"type": "warmup", "target": "standby"}, {"type": "standby", "dur": 900.0}])
                ic = {"type": "hot start", "description": "soaked in standby for 900 s"}
            else:
                sim.run(hist)
                ic = {"type": "hot start", "description": "state left by an unrecorded preceding "
                      "history (same machine)", "history_program": hist}
            sim.t, sim.record = 0.0, True
        sim.run(prog, until=dur)
        n = int(round(dur / TS))
        if len(sim.rows) < n:                          # programs shorter than the log: standby
            sim.hold(1, (n - len(sim.rows)) * TS, SP_STANDBY)
        rows = sim.rows[:n]
        base = f"{prefix}_{nm}"
        with open(out / f"{base}.csv", "w") as f:
            f.write("t_s,mode,u_w,y_sensor_c,theta_true_c,ambient_c\n")
            for t, m, u, y, th, a in rows:
                f.write(f"{t:.1f},{m},{u:.1f},{y:.3f},{th:.3f},{a:.2f}\n")
        side = {"dataset": base, "parameter_set": unit, "title": title, "seed": seed,
                "source": "bench/make_synthetic_unit.py (synthetic robustness unit)", "Ts_s": TS,
                "n_samples": len(rows), "duration_s": dur, "mode_names": MODE_NAMES,
                "initial_condition": ic,
                "controller": ("on/off hysteresis controller on the sensor reading" if p["ctrl"] == "hyst"
                               else "PI controller on the sensor reading, power in 1/8 steps")
                + ("" if not nm.startswith("train") else "; random-duty PRBS (open loop) where marked"),
                "program": prog, "schedule": sim.sched}
        (out / f"{base}.json").write_text(json.dumps(side, indent=1))
        th = np.array([r[4] for r in rows])
        md = np.array([r[1] for r in rows])
        wu = np.flatnonzero(md != 0)
        print(f"{base}: {dur:g} s, theta {th.min():.0f}..{th.max():.0f} C, warm-up "
              f"{(wu[0] if len(wu) else 0) * TS:.1f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="folder to write the unit's logs into (created)")
    ap.add_argument("--unit", choices=sorted(UNITS), default="dist")
    ap.add_argument("--prefix", help="file-name prefix (default unit_<unit>)")
    a = ap.parse_args(argv)
    make_unit(Path(a.out), a.unit, a.prefix)
    return 0


if __name__ == "__main__":
    sys.exit(main())
