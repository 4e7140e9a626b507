"""The design layer at scale: n x M x objective -> wall, solver time, peak RSS, verified.

Run:  .venv/bin/python bench/bench_scale.py [--quick] [--generate] [--cases 20x8,40x8]
      [--objectives feasibility,min_gain,h2]

Each case runs in its own subprocess (peak RSS from ``resource.getrusage``
of that process alone): a seeded random thermal RC chain (``rc_chain`` of
bench_solvers.py, n = N + 1 states, M modes) with the plant-scaled ellipse
of ``plant_region``, through ``pydesign.core.design.design`` -- the shipped
path: the structured primal-dual solver (``sdp.Problem.solve_pd``) for all
three objectives from 9 states, cvxpy + CLARABEL below -- and its
independent verification (the design raises unless every check passes;
a min_gain / h2 solution that fails it falls back to the feasibility one,
which the status column then shows; RETREAT: the end point of the
optimisation missed a margin and a point nearer its start was verified
instead; CAPPED: stopped before its gap test, verified). ``h2``: process noise 0.01 K per step
on every state, sensor noise 0.1 degC. ``--generate`` adds the whole ``pydesign generate`` (design,
quantize, certify, emit) of thermal design files written here: a chain of
39 nodes + sensor heated and sensed at one end (8 modes; the region's slow
end at 1.3x and at 0.9x the slowest plant pole) and a 16-mode network.
Figures depend on the machine load: the script prints ``uptime``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..")

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {here!r}); sys.path.insert(0, {root!r})
import numpy as np
from bench_solvers import rc_chain, plant_region
from pydesign.core.design import design
from pydesign.core.discretize import discretize
from pydesign.errors import DesignError
n, M, obj, seed = {n}, {M}, {obj!r}, {seed}
mdl = rc_chain(seed, N=n - 1, M=M)
reg = plant_region(mdl)
sd = discretize(mdl)
design(discretize(rc_chain(1, N=2, M=1)), plant_region(rc_chain(1, N=2, M=1)))  # imports
kw = dict(process_noise=[0.01] * n, sensor_noise=0.1) if obj == "h2" else {{}}
t0 = time.perf_counter(); c0 = time.process_time()
out = dict(n=n, M=M, objective=obj, seed=seed)
try:
    d = design(sd, reg, objective=obj, **kw)
    fb = [w for w in d.warnings if "used the feasibility solution" in w]
    capped = [w for w in d.warnings if "[not optimal]" in w]
    back = "back to its start" in d.solver["status"]
    out.update(wall=time.perf_counter() - t0, solver_s=d.solver["solve_time_s"],
               verified=bool(d.passed), rho=d.rho,
               status=("FALLBACK: " if fb else "RETREAT: " if back else
                       "CAPPED: " if capped else "")
               + d.solver["status"][:200])
    if obj == "h2" and d.accuracy is not None:
        out["status"] += f"; achieved H2 cost {{float(d.accuracy.cost.sum()):.3g}}"
except DesignError as e:
    out.update(wall=time.perf_counter() - t0, solver_s=float("nan"), verified=False,
               status=str(e)[:90])
out["cpu"] = time.process_time() - c0
out["rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
print("RESULT" + json.dumps(out))
"""


def run_case(n, M, obj, timeout, seed=0):
    code = CHILD.format(here=HERE, root=ROOT, n=n, M=M, obj=obj, seed=seed)
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(n=n, M=M, objective=obj, seed=seed, wall=time.perf_counter() - t0,
                    solver_s=float("nan"), verified=False, status=f"timeout {timeout} s",
                    rss_gb=float("nan"))
    for line in p.stdout.splitlines():
        if line.startswith("RESULT"):
            return json.loads(line[6:])
    return dict(n=n, M=M, objective=obj, seed=seed, wall=time.perf_counter() - t0,
                solver_s=float("nan"),
                verified=False, status=(p.stderr.strip().splitlines() or ["?"])[-1][:90],
                rss_gb=float("nan"))


def chain_toml(nodes: int, modes: int, seed: int = 0, slow: float = 1.3) -> str:
    """A thermal chain of ``nodes`` nodes (+ the sensor), heated and sensed
    at node 0, ``modes`` modes with +-20 % losses/couplings; the region is
    scaled to the plant: from ``slow`` x the slowest plant decay rate
    (1.3: the slowest pole must be moved; 0.9: every open-loop pole is
    inside) to 1.2 x the fastest."""
    import numpy as np

    rng = np.random.default_rng(seed)
    cap = rng.uniform(20.0, 200.0, nodes)
    g = rng.uniform(0.5, 2.0, nodes - 1)
    loss = rng.uniform(0.05, 0.3, nodes)
    names = [f"n{i}" for i in range(nodes)]
    cpl = ",\n  ".join(f'{{ a = "{names[i]}", b = "{names[i + 1]}", g = {g[i]:.4f} }}'
                       for i in range(nodes - 1))
    md = []
    for k in range(modes):
        f = rng.uniform(0.8, 1.2, nodes)
        lo = ", ".join(f"{names[i]} = {loss[i] * f[i]:.4f}" for i in range(nodes))
        md.append(f'[[modes]]\nname = "m{k}"\nloss = {{ {lo} }}\n')
    # plant time scale of the base network
    from pydesign.core import model as _model, spec as _spec  # noqa: F401
    text = (f'name = "chain {nodes} nodes, {modes} modes"\nTs = 0.1\n[thermal]\n'
            f'nodes = {json.dumps(names)}\nC = {json.dumps([round(c, 3) for c in cap])}\n'
            f'loss = {json.dumps([round(x, 4) for x in loss])}\ncouplings = [\n  {cpl}\n]\n'
            f'heaters = [{{ name = "lamp", node = "n0", gain = 1.0, min = 0.0, max = 500.0 }}]\n'
            + "\n".join(md)
            + '\n[sensor]\nT = 4.0\nmin = -20.0\nmax = 300.0\n'
            '[ambient]\nsource = "constant"\nvalue = 25.0\nmin = 0.0\nmax = 45.0\n')
    sp = _spec.parse(text + '[region]\ntype = "ellipse"\nc = 1.0\nra = 0.5\nrb = 0.5\n')
    A = _model.build(sp).A
    ev = np.concatenate([np.linalg.eigvals(a) for a in A])
    lo, hi = 1.2 * float(np.max(-ev.real)), slow * float(np.min(-ev.real))
    c, ra = 0.5 * (lo + hi), 0.5 * (lo - hi)
    return (text + f'[region]\ntype = "ellipse"\nc = {c:.6g}\nra = {ra:.6g}\nrb = {ra:.6g}\n'
            '[design]\nobjective = "feasibility"\n[c]\nprefix = "chain_obs"\n')


def run_generate(nodes, modes, timeout, slow=1.3):
    with tempfile.TemporaryDirectory() as td:
        path = os.path.join(td, f"chain{nodes}x{modes}.toml")
        with open(path, "w") as f:
            f.write(chain_toml(nodes, modes, slow=slow))
        code = ("import resource, sys, time; sys.argv = ['pydesign', 'generate', %r, '--out', %r]\n"
                "from pydesign.cli import main\nt0 = time.perf_counter()\nrc = 0\n"
                "try:\n    main()\nexcept SystemExit as e:\n    rc = e.code or 0\n"
                "ru = resource.getrusage(resource.RUSAGE_SELF)\n"
                "print('RESULT', rc, time.perf_counter() - t0, ru.ru_maxrss / 1e6, "
                "ru.ru_utime + ru.ru_stime)\n"
                % (path, os.path.join(td, "out")))
        t0 = time.perf_counter()
        try:
            p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               timeout=timeout, cwd=ROOT)
        except subprocess.TimeoutExpired:
            return dict(nodes=nodes, modes=modes, rc="timeout", wall=time.perf_counter() - t0)
        res = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
        cert = [ln for ln in p.stdout.splitlines() if ln.startswith("certificate")]
        if not res:
            return dict(nodes=nodes, modes=modes, rc="crash", wall=time.perf_counter() - t0,
                        msg=(p.stderr.strip().splitlines() or ["?"])[-1][:100])
        _, rc, wall, rss, cpu = res[0].split()
        return dict(nodes=nodes, modes=modes, rc=int(rc), wall=float(wall), rss_gb=float(rss),
                    cpu=float(cpu),
                    certificate=(cert[0].split(":", 1)[1].strip()[:40] if cert else
                                 (p.stderr.strip().splitlines() or ["?"])[-1][:100]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="10x8,20x8,40x8", help="n x M list")
    ap.add_argument("--objectives", default="feasibility,min_gain,h2")
    ap.add_argument("--seeds", default="0", help="rc_chain seeds, e.g. 0,1,2,3")
    ap.add_argument("--generate", action="store_true", help="also the whole generate")
    ap.add_argument("--timeout", type=float, default=600.0)
    a = ap.parse_args(argv)
    print("load:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    hdr = (f"{'n':>3} {'M':>3} {'seed':>4} {'objective':<12} {'wall[s]':>8} {'cpu[s]':>7} {'solver[s]':>9} "
           f"{'RSS[GB]':>8} verified  status")
    print(hdr)
    print("-" * len(hdr))
    for case in a.cases.split(","):
        n, M = (int(v) for v in case.split("x"))
        for seed, obj in [(int(sd), o) for sd in a.seeds.split(",") for o in a.objectives.split(",")]:
            r = run_case(n, M, obj, a.timeout, seed)
            print(f"{r['n']:>3} {r['M']:>3} {seed:>4} {r['objective']:<12} {r['wall']:8.2f} "
                  f"{r.get('cpu', float('nan')):7.2f} "
                  f"{r['solver_s']:9.2f} {r['rss_gb']:8.2f} {'yes' if r['verified'] else 'NO ':<9} "
                  f"{r['status']}", flush=True)
    if a.generate:
        print("\npydesign generate (thermal chain heated and sensed at node 0):")
        for nodes, modes, slow in ((39, 8, 1.3), (39, 8, 0.9), (9, 16, 1.3)):
            r = run_generate(nodes, modes, a.timeout, slow)
            print(f"  {nodes + 1} states, {modes} modes, region from {slow} x slowest: {r}",
                  flush=True)
    print("load:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    main()
