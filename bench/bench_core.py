"""Core pipeline figures (issue 2), printed as a table.

Run:  .venv/bin/python bench/bench_core.py        (about 30 s)

1. design + generate wall time for examples/fuser.toml (spec -> C folder),
   split by stage (quantize into state bounds and format search, certify
   into bounds and the adversarial search), and a cold ``pydesign
   generate`` process (wall, CPU, imports);
2. CLARABEL vs SCS on the same design (time and the verified worst LMI
   margin -- the verifier, not the solver status, decides);
3. bit-exact trajectory throughput: the generated C (one cffi call per
   trajectory) vs the Python integer model, as a ratio measured in one run.
See bench/bench_solvers.py for the solver comparison on larger models.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pydesign.core import certify, design, discretize, errbound, memo, model, pipeline, quantize, reference, regions, spec  # noqa: E402
from pydesign.verify import check
from pydesign.codegen import emit
from pydesign.errors import DesignError  # noqa: E402


def timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t


def cold_generate(cfg: Path) -> tuple[float, float, float]:
    """``python -m pydesign generate`` in a fresh process: (wall, CPU, import
    wall) [s]; CPU is user + system of the child (less sensitive to the
    machine's load than wall)."""
    import resource
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pydesign", "generate", str(cfg), "--out", str(Path(tmp) / "o")],
                       check=True, capture_output=True, cwd=ROOT)
        wall = time.perf_counter() - t
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import pydesign.cli, pydesign.core.pipeline, pydesign.codegen.emit"],
                       check=True, capture_output=True, cwd=ROOT)
        imp = time.perf_counter() - t
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, cpu, imp


def main() -> None:
    cfg = ROOT / "examples" / "fuser.toml"
    wall, cpu, imp = cold_generate(cfg)
    # warm-up: imports and cvxpy's first compile are not what a user repeats
    pipeline.build(cfg)
    memo.clear()     # bounds and searches are memoised per process (core/memo.py): time fresh ones
    (s, h), t_spec = timed(spec.load, cfg)
    m, t_model = timed(model.build, s)
    sm, t_zoh = timed(discretize.discretize, m)
    reg = regions.region_from_dict(s.region.model_dump())
    d, t_design = timed(design.design, sm, reg)
    X, t_sb = timed(quantize.state_bounds, sm, d)
    q, t_q = timed(quantize.quantize, sm, d, s.fixed_point, state_bound=X)
    box = quantize.input_box(m)
    c, t_c = timed(certify.certify, q, d.P, m.mode_names, box, adversarial=False)
    lo, hi = box
    es = errbound.error_system(q, lo, hi, float(lo[q.n_heaters]), float(hi[q.n_heaters]))
    _, t_adv = timed(errbound.adversarial, q, None, es)
    c = certify.certify(q, d.P, m.mode_names, box)
    res = pipeline.PipelineResult(h, cfg.name, s.c.prefix, m, sm, d, q, c)
    with tempfile.TemporaryDirectory() as tmp:
        _, t_emit = timed(emit.write, res, Path(tmp) / "out")
        obs, t_build = timed(check.HostObserver, Path(tmp) / "out")
        print("## design + generate, examples/fuser.toml (4 states, 5 modes)")
        print("| stage | wall [s] |\n|---|---|")
        for name, t in [("spec", t_spec), ("model", t_model), ("discretize", t_zoh), ("design (LMI)", t_design),
                        ("quantize: state bounds (ellipsoid SDPs)", t_sb),
                        ("quantize: format search (incl. exact per-mode ranking)", t_q),
                        ("certify: exact check + error bounds (l1, switched ellipsoid SDPs)", t_c),
                        ("certify: adversarial search", t_adv), ("emit", t_emit)]:
            print(f"| {name} | {t:.3f} |")
        total = t_spec + t_model + t_zoh + t_design + t_sb + t_q + t_c + t_adv + t_emit
        print(f"| **total design+generate (in process)** | **{total:.3f}** |")
        print(f"| `python -m pydesign generate` cold: wall / CPU | {wall:.2f} / {cpu:.2f} |")
        print(f"| of which imports (wall, separate run) | {imp:.2f} |")
        print(f"| host C build (cffi, gcc) | {t_build:.3f} |\n")

        print("## CLARABEL vs SCS, same LMI (fuser)")
        print("| solver | wall [s] | worst verified LMI max-eig | accepted |\n|---|---|---|---|")
        for solver in ("CLARABEL", "SCS"):
            t = time.perf_counter()
            try:
                dd = design.design(sm, reg, solver=solver)
                worst = max(ch.max_eig for ch in dd.checks if ch.name.startswith("region"))
                ok = "yes" + (" (after fallback: " + "; ".join(dd.warnings) + ")" if dd.warnings else "")
            except DesignError as e:
                worst, ok = float("nan"), f"no: {e}"
            print(f"| {solver} | {time.perf_counter() - t:.2f} | {worst:.3e} | {ok[:120]} |")

        print("\n## bit-exact trajectory throughput (fuser, 32-bit)")
        rng = np.random.default_rng(0)
        N = 200_000
        modes = np.repeat(rng.integers(0, 5, N // 100), 100)
        u = np.column_stack([rng.integers(0, 750 << int(q.f_u[0]), N), np.full(N, 25 << q.f_T)])
        y = rng.integers(-20 << q.f_T, 300 << q.f_T, N)
        (c_out), t_cc = timed(obs.run, int(y[0]), modes, u, y)
        Np = 20_000
        py_out, t_py = timed(reference.run_fixed, q, int(y[0]), modes[:Np], u[:Np], y[:Np])
        assert np.array_equal(c_out[0][:Np], py_out.est)
        rc, rp = N / t_cc, Np / t_py
        print("| implementation | steps/s |\n|---|---|")
        print(f"| generated C, one cffi call | {rc:,.0f} |")
        print(f"| Python integer model | {rp:,.0f} |")
        print(f"| **ratio C / Python** | **{rc / rp:,.0f}x** |")


if __name__ == "__main__":
    main()
