"""Reliability figures (issue 6): prints the table of the README section
"Reliability figures".

    .venv/bin/python bench/bench_reliability.py            # full: ~8 min on 2 cores
    .venv/bin/python bench/bench_reliability.py --quick    # ~2 min

* steps compared bit for bit under ASan+UBSan (gcc, clang, and the ARMv6-M
  split-multiply build on the host), and the sanitizer findings;
* libFuzzer executions of ``<prefix>_step`` (no finding allowed);
* adversarial state bounds: reached / proven per state;
* the random-model corpus, counts by outcome;
* the hostile specs tried (all exit 2 with one line, nothing written);
* the primitive edge grid under the sanitizers.

The tests (``tests/test_rel_*.py``) assert the same things; this script
only measures and prints.
"""
from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))


import rel_common as rc  # noqa: E402


def sanitizer_suite(steps: int, work: Path):
    import test_rel_sanitizers as ts
    from pydesign.codegen import artifact
    from pydesign.verify import check

    total, findings, builds = 0, 0, 0
    rows = []
    for name in sorted(ts.CONFIGS):
        cfg, fp = ts.CONFIGS[name]
        out = work / f"san_{name}"
        rc.generate(rc.EXAMPLES / cfg, out, **fp)
        trajs = check.random_trajectories(artifact.load(out), steps, seed=6)
        trajs.append(rc.data_trajectory(out, rc.EXAMPLES / "data" / "public_set3.csv"))
        for b in ts.BUILDS:
            cc, defines = ts.BUILDS[b]
            if rc.sanitizer_missing(cc):
                rows.append((name, b, "skipped: " + rc.sanitizer_missing(cc)))
                continue
            exe = rc.build_vectors_driver(out, work / f"vec_{name}_{b}", cc=cc, sanitize=True, defines=defines)
            rep = rc.replay(exe, out, trajs, tmp=work)
            bad = rep.returncode != 0 or rep.stderr != "" or rep.mismatches != 0
            findings += int(bad)
            total += rep.steps
            builds += 1
            rows.append((name, b, f"{rep.steps} steps, {rep.mismatches} mismatches, {rep.saturations} saturations"
                         + (f", FINDING: {rep.stderr[-300:]}" if bad else "")))
    return total, findings, builds, rows


def fuzz(seconds: int, work: Path):
    import test_rel_fuzz as tf

    why = rc.libfuzzer_missing()
    if why:
        return [("fuzz", f"skipped: {why}")], 0, 0
    rows, execs, findings = [], 0, 0
    for name, (cfg, fp, defines) in sorted(tf.TARGETS.items()):
        out = work / f"fz_{name}"
        rc.generate(rc.EXAMPLES / cfg, out, **fp)
        d = work / f"fzb_{name}"
        d.mkdir()
        exe = tf.build_fuzzer(out, d / "fuzz", defines)
        corpus = d / "corpus"
        tf.seed_corpus(rc.design_doc(out), corpus)
        code, n, err = tf.run_fuzzer(exe, corpus, seconds)
        findings += int(code != 0)
        execs += n
        rows.append((name, f"{n} executions in {seconds} s, exit {code}"))
    return rows, execs, findings


def bounds():
    import test_rel_bounds as tb
    from pydesign.core import pipeline

    out = []
    for name in ("toy-c32", "fuser-c32", "fuser-c32-polytope"):
        cfg, fp = tb.CONFIGS[name]
        t = time.perf_counter()
        result = pipeline.build(rc.EXAMPLES / cfg, **fp)
        t = time.perf_counter() - t
        wcs = tb.worst_cases(result, restarts=max(3, tb.RESTARTS.get(name, 1)))
        reached, r = tb.ratios(result, wcs)
        out.append((name, result.model.state_names, result.quantized.state_bound, reached, r, t))
    return out


def hostile():
    import test_rel_hostile as th

    ok = 0
    for case, (content, needle) in sorted(th.HOSTILE.items()):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            work = tmp / "a" / "b"
            work.mkdir(parents=True)
            cfg = work / "in.toml"
            cfg.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
            before = th.tree(tmp)
            code, _, err = th.run_cli(["generate", cfg, "--out", work / "out"], cwd=work)
            line = err.rstrip("\n")
            ok += int(code == 2 and "\n" not in line and line.startswith("pydesign: error: ") and needle in line
                      and th.tree(tmp) == before)
    return len(th.HOSTILE), ok


def grid():
    import test_rel_primitives as tp

    return len(tp.edge_grid()), len(tp.FUNCS)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="10^4 steps, 10 s fuzz, 60 corpus cases")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--fuzz-seconds", type=int)
    ap.add_argument("--cases", type=int)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    steps = a.steps or (10_000 if a.quick else 100_000)
    fsec = a.fuzz_seconds or (10 if a.quick else 60)
    ncases = a.cases or (60 if a.quick else 200)
    import corpus

    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="pdrel-bench-") as tmp:
        work = Path(tmp)
        san_steps, san_find, san_builds, san_rows = sanitizer_suite(steps, work)
        fz_rows, fz_execs, fz_find = fuzz(fsec, work)
    bnd = bounds()
    t1 = time.time()
    outs = corpus.run_all(ncases, workers=a.workers)
    t_corpus = time.time() - t1
    n_host, ok_host = hostile()
    n_grid, n_funcs = grid()
    counts = collections.Counter(o.category for o in outs)
    tracebacks = sum(o.category == "TRACEBACK" for o in outs)
    fails = sum(not o.ok for o in outs)

    print("| figure | value |")
    print("|---|---|")
    print(f"| steps compared bit for bit under ASan+UBSan | {san_steps:,} ({san_builds} builds: 6 observers x "
          f"gcc/clang, each also with PD_SPLIT_MUL=1; every state of every step vs run_fixed) |")
    print(f"| sanitizer findings | {san_find} |")
    print(f"| fuzz executions of `<prefix>_step` (libFuzzer + ASan + UBSan, 128-bit oracle) | {fz_execs:,} in "
          f"{len(fz_rows)} x {fsec} s, {fz_find} findings |")
    for name, states, b, reached, r, t in bnd:
        cells = ", ".join(f"{s} {ri:.1%}" for s, ri in zip(states, r))
        print(f"| bound ratio reached/proven, {name} (pipeline build {t:.1f} s) | {cells} |")
    print(f"| random-model corpus ({len(outs)} models, seed 20240606) | "
          + ", ".join(f"{k}: {v}" for k, v in counts.most_common()) + f"; tracebacks: {tracebacks}, other failures: "
          f"{fails - tracebacks}; {sum(o.steps for o in outs):,} bit-exact steps; {t_corpus:.0f} s on {a.workers} workers |")
    print(f"| hostile specs tried | {n_host}: {ok_host} exit 2 with one line naming the problem, nothing written |")
    print(f"| runtime primitives vs apytypes | {n_funcs} functions; edge grid of {n_grid} records under "
          f"ASan+UBSan (gcc, clang, split 0/1) + hypothesis properties |")
    print()
    for name, b, txt in san_rows:
        print(f"  sanitizers {name:18s} {b:12s} {txt}")
    for name, txt in fz_rows:
        print(f"  fuzz       {name:18s} {txt}")
    for name, states, b, reached, r, _ in bnd:
        for s, bi, ri, q in zip(states, b, reached, r):
            print(f"  bound      {name:10s} {s:10s} proven {bi:12.2f} reached {ri:12.2f}  {q:.1%}")
    print(f"\n(total {time.time() - t0:.0f} s)")
    return 0 if san_find == 0 and fz_find == 0 and fails == 0 and ok_host == n_host else 1


if __name__ == "__main__":
    sys.exit(main())
