"""Core pipeline figures (issue 2), printed as a table.

Run:  .venv/bin/python bench/bench_core.py        (about 30 s)

1. design + generate wall time for examples/fuser.toml (spec -> C folder),
   split by stage;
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

from pydesign.core import certify, design, discretize, model, pipeline, quantize, reference, regions, spec  # noqa: E402
from pydesign.verify import check
from pydesign.codegen import emit
from pydesign.errors import DesignError  # noqa: E402


def timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t


def main() -> None:
    cfg = ROOT / "examples" / "fuser.toml"
    # warm-up: imports and cvxpy's first compile are not what a user repeats
    pipeline.build(cfg)
    (s, h), t_spec = timed(spec.load, cfg)
    m, t_model = timed(model.build, s)
    sm, t_zoh = timed(discretize.discretize, m)
    reg = regions.region_from_dict(s.region.model_dump())
    d, t_design = timed(design.design, sm, reg)
    q, t_q = timed(quantize.quantize, sm, d, s.fixed_point)
    c, t_c = timed(certify.certify, q, d.P, m.mode_names, quantize.input_box(m))
    res = pipeline.PipelineResult(h, cfg.name, s.c.prefix, m, sm, d, q, c)
    with tempfile.TemporaryDirectory() as tmp:
        _, t_emit = timed(emit.write, res, Path(tmp) / "out")
        obs, t_build = timed(check.HostObserver, Path(tmp) / "out")
        print("## design + generate, examples/fuser.toml (4 states, 5 modes)")
        print("| stage | wall [s] |\n|---|---|")
        for name, t in [("spec", t_spec), ("model", t_model), ("discretize", t_zoh), ("design (LMI, both)", t_design),
                        ("quantize (bounds SDP)", t_q), ("certify (exact)", t_c), ("emit", t_emit)]:
            print(f"| {name} | {t:.3f} |")
        total = t_spec + t_model + t_zoh + t_design + t_q + t_c + t_emit
        print(f"| **total design+generate** | **{total:.3f}** |")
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
