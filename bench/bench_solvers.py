"""CLARABEL vs SCS on the observer LMI, every answer checked by the verifier.

Run:  .venv/bin/python bench/bench_solvers.py [--seeds 2] [--quick] [--tight]

(about 1 minute; ``--tight`` adds SCS with eps = 1e-7, which takes 30-110 s
per min_gain solve here and still fails verification on some chains).

For each model it solves the shipped problem -- the discrete (delta-plane)
common-P region LMI of ``pydesign.core.design`` for ``z_image(region, Ts)`` --
with each solver configuration, then re-checks the returned ``(P, L)`` with
``verify_discrete`` (eigvalsh of every region LMI, eigenvalues in the
z-region, Lyapunov decrease, rho < 1). Columns:

  wall [s]   cvxpy compile + solve (min_gain: both stages)
  solver [s] time the solver itself reported
  worst LMI  largest max-eigenvalue over all region LMIs (must be <= -margin/2)
  eig        largest region value over the closed-loop eigenvalues (< 0 inside)
  rho        verified contraction per step
  accepted   the verifier's verdict (the solver status is NOT trusted)

Models: a fuser-like 5-state 5-mode network (heat roller, pressure roller,
lamp, frame, sensor; modes off/standby/warmup/rotation/printing) and seeded
random thermal RC chains with n = 10 states (9 nodes + sensor), M = 4 modes.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pydesign.core.design import solve_region_lmi, verify_discrete  # noqa: E402
from pydesign.core.discretize import discretize  # noqa: E402
from pydesign.core.model import SignalRange, SwitchedModel  # noqa: E402
from pydesign.core.regions import ellipse, z_image  # noqa: E402

MARGIN = 1e-6


def make_model(As, Bs, C, Ts, names) -> SwitchedModel:
    As, Bs = np.asarray(As, float), np.asarray(Bs, float)
    n, m = As.shape[1], Bs.shape[2]
    return SwitchedModel(
        mode_names=tuple(names), state_names=tuple(f"x{i}" for i in range(n)), A=As, B=Bs,
        C=np.asarray(C, float), Ts=Ts,
        inputs=tuple(SignalRange(f"u{i}", "W", 0.0, 1000.0) for i in range(m)),
        sensor=SignalRange("T", "degC", 0.0, 250.0), ambient=SignalRange("amb", "degC", 0.0, 45.0),
        ambient_runtime=False, ambient_value=25.0)


def fuser_model(Ts=0.1) -> SwitchedModel:
    """Capacities [J/K] roller 150, pressure roller 250, lamp 20, frame 1500;
    links [W/K] lamp-roller 3, nip 0.2 (idle) / 4 (rotating), frame 0.5;
    losses [W/K] air 0.3-0.9, paper 8 (roller) + 3 (pressure roller) when
    printing; sensor lag 5 s on the heat roller."""
    cap = np.array([150.0, 250.0, 20.0, 1500.0])
    modes = {"off": (0.2, 0.3, 0, 0), "standby": (0.2, 0.35, 0, 0), "warmup": (4, 0.9, 0, 0),
             "rotation": (4, 0.9, 0, 0), "printing": (4, 0.9, 8, 3)}
    As, Bs = [], []
    for gnip, gair, gp1, gp2 in modes.values():
        G = np.zeros((4, 4))
        for i, j, g in ((0, 2, 3.0), (0, 1, gnip), (0, 3, 0.5), (1, 3, 0.5)):
            G[i, j] += g
            G[j, i] += g
        amb = np.array([gair + gp1, 0.2 + gp2, 0.05, 2.0])
        A = np.zeros((5, 5))
        for i in range(4):
            A[i, :4] = G[i] / cap[i]
            A[i, i] = -(G[i].sum() + amb[i]) / cap[i]
        A[4, 0], A[4, 4] = 1 / 5.0, -1 / 5.0
        B = np.zeros((5, 1))
        B[2, 0] = 1 / cap[2]
        As.append(A)
        Bs.append(B)
    C = np.zeros((1, 5))
    C[0, 4] = 1.0
    return make_model(As, Bs, C, Ts, modes)


def rc_chain(seed, N=9, M=4, T=2.0, Ts=0.1, spread=0.2) -> SwitchedModel:
    """Random RC chain, N nodes + sensor (n = N + 1 states), M modes."""
    rng = np.random.default_rng(seed)
    cap = rng.uniform(1, 5, N)
    G0, Ga0 = rng.uniform(0.5, 2.0, N - 1), rng.uniform(0.05, 0.3, N)
    As, Bs = [], []
    for _ in range(M):
        G = G0 * rng.uniform(1 - spread, 1 + spread, N - 1)
        Ga = Ga0 * rng.uniform(1 - spread, 1 + spread, N)
        K = np.diag(-Ga)
        for i in range(N - 1):
            K[i, i] -= G[i]
            K[i + 1, i + 1] -= G[i]
            K[i, i + 1] += G[i]
            K[i + 1, i] += G[i]
        A = np.zeros((N + 1, N + 1))
        A[:N, :N] = K / cap[:, None]
        A[N, 0], A[N, N] = 1 / T, -1 / T
        B = np.zeros((N + 1, 1))
        B[0, 0] = 1 / cap[0]
        As.append(A)
        Bs.append(B)
    C = np.zeros((1, N + 1))
    C[0, N] = 1.0
    return make_model(As, Bs, C, Ts, [f"m{k}" for k in range(M)])


def plant_region(model: SwitchedModel, slow_factor=1.3, fast_factor=1.2):
    """An ellipse tied to the plant's time scale: real extent from
    ``slow_factor`` x the slowest pole rate to ``fast_factor`` x the fastest."""
    ev = np.concatenate([np.linalg.eigvals(a) for a in model.A])
    lo, hi = fast_factor * np.max(-ev.real), slow_factor * np.min(-ev.real)
    c, ra = 0.5 * (lo + hi), 0.5 * (lo - hi)
    return ellipse(c, ra, ra)


CONFIGS = [
    ("CLARABEL", "CLARABEL", {}),
    ("SCS (default eps)", "SCS", {}),
    ("SCS eps=1e-7", "SCS", {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 100000}),
]


def bench_case(label, model, region, objectives, configs):
    sd = discretize(model)
    Ts = model.Ts
    zr = z_image(region, Ts)
    wr = zr.delta(Ts)
    drifts = np.array([model.A[k] @ sd.Psi[k] / Ts for k in range(model.n_modes)])
    rows = []
    for obj in objectives:
        for cname, solver, opts in configs:
            t0 = time.perf_counter()
            sol = solve_region_lmi(drifts, model.C, wr, MARGIN, obj, solver, opts)
            wall = time.perf_counter() - t0
            if not sol.ok:
                rows.append((label, obj, cname, sol.status, wall, sol.solver_time_s,
                             float("nan"), float("nan"), float("nan"), False))
                continue
            ver = verify_discrete(sd, zr, sol.P, sol.L * Ts, MARGIN)
            worst = max(c.max_eig for c in ver.checks if c.name.startswith("region["))
            eigv = max(c.max_eig for c in ver.checks if c.name.startswith("eig["))
            rows.append((label, obj, cname, sol.status, wall, sol.solver_time_s, worst, eigv,
                         ver.rho, ver.passed))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2, help="random RC chains (n=10, M=4)")
    ap.add_argument("--quick", action="store_true", help="min_gain only")
    ap.add_argument("--tight", action="store_true", help="also SCS with eps = 1e-7 (slow)")
    a = ap.parse_args(argv)
    objectives = ("min_gain",) if a.quick else ("min_gain", "feasibility")
    configs = CONFIGS if a.tight else CONFIGS[:2]
    cases = [("fuser 5x5", fuser_model(), ellipse(0.15, 0.148, 0.1))]
    for s in range(a.seeds):
        m = rc_chain(s)
        cases.append((f"rc n=10 M=4 s{s}", m, plant_region(m)))
    # warm-up: imports and first compile are not the solver's fault
    solve_region_lmi(np.array([[[-1.0, 0.0], [1.0, -1.0]]]), np.array([[0.0, 1.0]]),
                     ellipse(2.0, 1.0, 1.0), MARGIN, "feasibility", "CLARABEL")
    hdr = (f"{'model':<18} {'objective':<11} {'solver':<18} {'status':<19} {'wall[s]':>8} "
           f"{'solver[s]':>9} {'worst LMI':>10} {'eig':>10} {'rho':>10} accepted")
    print(f"margin {MARGIN:g}; LMI verified <= -margin/2 = {-MARGIN / 2:g}; region per model:")
    for label, m, r in cases:
        print(f"  {label:<18} {r.label()}")
    print(hdr)
    print("-" * len(hdr))
    for label, m, r in cases:
        for row in bench_case(label, m, r, objectives, configs):
            lab, obj, cname, st, wall, stime, worst, eigv, rho, ok = row
            print(f"{lab:<18} {obj:<11} {cname:<18} {st[:19]:<19} {wall:8.3f} {stime:9.3f} "
                  f"{worst:10.2e} {eigv:10.2e} {rho:10.7f} {'yes' if ok else 'NO'}")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
