"""Command line: ``pydesign generate | simulate | check | demo | init | ...``.

Every user error prints one line ``pydesign: error: ...`` and exits with
code 2; outputs are written atomically (``atomic.py``)."""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from .errors import DesignError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: one line, exit 2
        raise DesignError(message)


def _summary(result) -> list[str]:
    q, c, d = result.quantized, result.certificate, result.design
    lines = [
        f"model      : {result.spec_name}: {result.model.n_states} states, "
        f"{result.model.n_modes} modes ({', '.join(result.model.mode_names)}), Ts = {result.model.Ts:g} s",
        f"design     : {d.method} LMI, common P, rho = {d.rho:.6f} per step "
        f"(solver {d.solver.get('name', '?')}, {d.solver.get('solve_time_s', 0):.3f} s)",
        f"certificate: {'CERTIFIED' if c.certified else 'NOT CERTIFIED'} (exact rational check), "
        f"rho_hat = {c.rho_hat:.6f}" + ("" if c.certified else f"; {'; '.join(c.reasons)}"),
        f"fixed point: states {q.state_width} bit, coefficients {q.coef_width} bit, "
        f"state formats Q(f) f = {list(map(int, q.f_x))}, y/estimate Q{q.f_T}",
        "bounds     : |state| <= " + ", ".join(f"{b:.4g}" for b in q.state_bound) + " degC; "
        f"fixed-vs-float estimate error <= {c.estimate_error_bound:.3g} degC",
    ]
    lines += [f"warning    : {w}" for w in d.warnings]
    return lines


def cmd_generate(args) -> int:
    from .codegen import emit
    from .core import pipeline

    _notice_slow_bounds(args.config)
    result = pipeline.build(args.config, **_fp_overrides(args))
    emit.write(result, Path(args.out), allow_uncertified=args.allow_uncertified,
               backend=getattr(args, "backend", "fixed"))
    for line in _summary(result):
        print(line)
    print(f"wrote      : {args.out}/{result.prefix}.h, {result.prefix}.c, design.json")
    return 0


def _notice_slow_bounds(config) -> None:
    """Say up front that the polytope bound of a switched observer takes
    minutes (stdout: stderr stays the one error line)."""
    from .core import model, quantize, spec

    sp, _ = spec.load(config)
    method = sp.fixed_point.state_bound
    if method == "auto":
        from .errors import DesignError

        try:
            mdl = model.build(sp)
        except DesignError:        # the build itself reports it, in one line
            return
        method = quantize.resolve_state_bound(method, mdl.n_states, mdl.n_modes)
    if method == "polytope" and len(sp.modes) > 1:
        print('bounds     : state_bound = "polytope": proving the switched state bounds takes seconds to '
              'minutes (progress on stderr; "ellipsoid": seconds)', flush=True)


def _fp_overrides(args) -> dict:
    out = {}
    if getattr(args, "coef_bits", None):
        out["coef_bits"] = args.coef_bits
    if getattr(args, "state_bits", None):
        out["state_bits"] = args.state_bits
    if getattr(args, "realization", None):
        out["realization"] = args.realization
    if getattr(args, "rounding", None):
        out["rounding"] = args.rounding
    return out


def simulate(result, log, backend: str) -> tuple:
    """Run the observer on a log; returns (estimate [degC] (N,), info).
    The library function is :func:`pydesign.studies.replay.estimate`."""
    from .studies import replay

    return replay.estimate(result, log, backend)


def _check_modes(result, log):
    from .studies import replay

    replay.check_log(result.model, log)


def cmd_simulate(args) -> int:
    from . import atomic
    from .core import model, pipeline, spec
    from .studies import data, replay

    # the log is checked against the model before the (seconds-long) certified build
    sp, spec_hash = spec.load(args.config)
    mdl = model.build(sp)
    log = data.load_log(args.data, [s.name for s in mdl.inputs], mdl.ambient_value)
    replay.check_log(mdl, log)
    result = pipeline.run(sp, spec_hash, Path(args.config).name)
    rep = replay.run(result, log, args.backend)
    with atomic.atomic_file(args.out) as tmp:
        data.write_csv(tmp, replay.columns(result, rep))
    msg = f"simulated {len(rep.estimate)} steps ({args.backend}) -> {args.out}"
    if getattr(args, "score", False):
        from .studies import score

        if log.theta_true is None:
            raise DesignError(f"{args.data}: --score needs the column 'theta_true_c'")
        names = result.model.mode_names
        sc = score.score_log(log.t, log.mode, rep.estimate, log.theta_true, names)
        raw = score.score_log(log.t, log.mode, log.y, log.theta_true, names)
        print(msg)
        for line in score.lines(sc, "estimate", raw):
            print(line)
        return 0
    if log.theta_true is not None:
        raw = float(((log.y - log.theta_true) ** 2).mean() ** 0.5)
        msg += f"; RMS error vs truth: estimate {rep.rms_error():.3f} degC, raw sensor {raw:.3f} degC"
    print(msg)
    return 0


def cmd_fit(args) -> int:
    from .studies import fit

    return fit.cli_fit(args)


def cmd_check(args) -> int:
    from .verify import check

    rep = check.check(Path(args.dir), n_random=args.steps)
    print(rep.verdict)
    return 0 if rep.ok else 1


def cmd_demo(args) -> int:
    import numpy as np  # lazy: an interrupt during start-up stays one line

    from .verify import check
    from .studies import data, score
    from .codegen import emit
    from .core import pipeline

    from .resources import example, example_logs

    # the shipped example is what `pydesign fit` makes from the public training
    # logs, in the configuration `pydesign sweep --cpu` recommends (scripts/make_example.py)
    cfg = Path(args.config) if args.config else example("fuser.toml")
    traces = [Path(p) for p in args.data] if args.data else example_logs("public_set*.csv")
    out = Path(args.out)
    if not shutil.which(check.compiler()):  # before anything is written
        raise DesignError(f"no C compiler: {check.compiler()!r} not found; install gcc or clang, or set CC")
    if not traces:
        raise DesignError("no evaluation logs: give --data LOG.csv")
    result = pipeline.build(cfg)
    logs = []
    for trace in traces:  # every log is checked before anything is written
        log = data.load_log(trace, [s.name for s in result.model.inputs], result.model.ambient_value)
        _check_modes(result, log)
        logs.append(log)
    emit.write(result, out, allow_uncertified=False)
    for line in _summary(result):
        print(line)
    print(f"generated  : {out}/ ({result.prefix}.h, {result.prefix}.c, pd_fixed.h, design.json)")
    rep = check.check(out, n_random=args.steps)
    print(f"bit-exact  : {rep.verdict}")
    host = check.HostObserver(out)
    q = result.quantized
    runs, raws, dev, steps = [], [], 0.0, 0
    for log in logs:
        u, y = data.api_inputs(q, log)
        est_q, _, _, _ = host.run(int(y[0]), log.mode, u, y)
        est_c = np.ldexp(est_q.astype(float), -q.f_T)
        est_f, _ = simulate(result, log, "float")
        dev = max(dev, float(np.max(np.abs(est_c - est_f))))
        steps += len(est_c)
        if log.theta_true is not None:
            runs.append((log.t, log.mode, est_c, log.theta_true))
            raws.append((log.t, log.mode, log.y, log.theta_true))
    names = ", ".join(p.name for p in traces) if len(traces) <= 2 else \
        f"{len(traces)} logs ({traces[0].name} .. {traces[-1].name})"
    print(f"trace      : {names}, {steps} steps through the generated C; "
          f"max |fixed - float| = {dev:.3g} degC (bound {result.certificate.estimate_error_bound:.3g})")
    if runs:
        mn = result.model.mode_names
        sc, raw = score.score_logs(runs, mn), score.score_logs(raws, mn)
        a, r = sc["after_startup"], raw["after_startup"]
        print(f"accuracy   : RMS error vs thermocouple after the first {sc['startup_s']:g} s of each log, "
              f"pooled: estimate {a['rms']:.2f} degC, raw sensor {r['rms']:.2f} degC "
              f"(x{r['rms'] / a['rms']:.1f}); all samples: estimate {sc['all']['rms']:.2f}, raw sensor "
              f"{raw['all']['rms']:.2f} degC")
        for nm, st in sc["per_mode"].items():
            rs = raw["per_mode"][nm]["after_startup"]
            print(f"  {nm:<9}: estimate RMS {st['after_startup']['rms']:5.2f} (mean "
                  f"{st['after_startup']['mean']:+.2f}), raw sensor RMS {rs['rms']:5.2f} (mean "
                  f"{rs['mean']:+.2f}) degC after start-up")
    return 0 if rep.ok else 1


def _int_in(lo: int, hi: int):
    """argparse type: an int in lo..hi (else one line, exit 2)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{v} outside {lo}..{hi}")
        return v
    parse.__name__ = f"integer {lo}..{hi}"
    return parse


INIT_KINDS = ("thermal", "statespace")


def cmd_init(args) -> int:
    from . import atomic
    from .resources import templates_dir

    kind = "statespace" if args.statespace else "thermal"
    out = Path(args.out)
    if out.exists() and not args.force:
        raise DesignError(f"{out} exists; choose another name or pass --force")
    text = (templates_dir() / f"init_{kind}.toml").read_text(encoding="utf-8")
    with atomic.atomic_file(out) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    print(f"wrote {out} ({kind} template); next: pydesign generate {out} --out build/obs")
    return 0


def _paper_defaults(args) -> None:
    """``paper table1`` without --train/--eval: the bundled fuser logs."""
    from .resources import example_logs

    if args.paper_cmd == "table1":
        args.train = args.train or [str(p) for p in example_logs("public_train_*.csv")]
        args.eval = args.eval or [str(p) for p in example_logs("public_set*.csv")]


def _cli_paper(args):
    _paper_defaults(args)
    return _lazy("studies.paper", "cli_paper")(args)


def make_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="pydesign", description="Certified fixed-point C99 switching observers "
                "for multi-mode thermal systems.")
    p.add_argument("--version", action="version", version=f"pydesign {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    g = sub.add_parser("generate", help="design, quantize, certify and emit C")
    g.add_argument("config", help="design file (TOML; pydesign init writes a template)")
    g.add_argument("--out", required=True, help="output folder (replaced atomically)")
    g.add_argument("--allow-uncertified", action="store_true",
                   help="emit even if the exact certificate fails (marked UNCERTIFIED)")
    g.add_argument("--coef-bits", type=_int_in(4, 32), metavar="4..32",
                   help="coefficient word length [bits] (overrides [fixed_point] coef_bits)")
    g.add_argument("--state-bits", type=_int_in(8, 32), metavar="8..32",
                   help="state word length [bits] (overrides [fixed_point] state_bits)")
    g.add_argument("--realization", choices=("shift", "delta"),
                   help="override [fixed_point] realization (the design hash covers it)")
    g.add_argument("--rounding", choices=("nearest", "dc"),
                   help="override [fixed_point] rounding: dc = integer coefficients that keep the float "
                        "design's DC gain to the estimate within 1 LSB in every mode (same step code)")
    g.add_argument("--backend", choices=("fixed", "float32"), default="fixed",
                   help="fixed: integer C99 (certified); float32: float C99 for MCUs with an FPU")
    g.set_defaults(fn=cmd_generate)
    s = sub.add_parser("simulate", help="run the observer on a log")
    s.add_argument("config", help="design file (TOML)")
    s.add_argument("--data", required=True, help="CSV log (columns: examples/data/README.md)")
    s.add_argument("--backend", choices=("float", "fixed", "c"), default="fixed",
                   help="float64 unquantized, bit-exact integer model, or the generated C on the host")
    s.add_argument("--out", required=True, help="output CSV (the log's columns + theta_est_c)")
    s.add_argument("--score", action="store_true",
                   help="print the error statistics vs theta_true_c (all samples, after start-up, "
                        "per mode, after mode switches) next to the raw sensor's")
    s.set_defaults(fn=cmd_simulate)
    f = sub.add_parser("fit", help="from training logs to a certified observer: structure, sensor, "
                                   "region and objective chosen by validation")
    f.add_argument("train", nargs="+", help="training logs (CSV with theta_true_c)")
    f.add_argument("--out", required=True, help="output folder: model.toml, <prefix>/, fit.json, report.html")
    f.add_argument("--config", help="template design file (mode names, ranges, prefix, fixed point); "
                                    "default: the bundled examples/fuser_template.toml (5 modes)")
    f.add_argument("--jobs", type=int, help="worker processes for the candidates (default: env "
                   "PYDESIGN_JOBS, else min(2, CPU count); 1 = serial; the result does not depend on it)")
    f.set_defaults(fn=cmd_fit)
    c = sub.add_parser("check", help="build generated C and compare with the integer model")
    c.add_argument("dir", help="an emitted folder (pydesign generate --out DIR)")
    c.add_argument("--steps", type=_int_in(0, 100_000_000), default=100_000,
                   help="random steps to compare (default 100000)")
    c.set_defaults(fn=cmd_check)
    d = sub.add_parser("demo", help="the whole flow on the bundled fuser example")
    d.add_argument("--config", help="design file (default: the bundled examples/fuser.toml, "
                   "made by `pydesign fit` from the public training logs)")
    d.add_argument("--data", nargs="+", help="CSV logs to run and score (default: the bundled "
                   "evaluation logs examples/data/public_set*.csv)")
    d.add_argument("--out", default="build/demo", help="output folder (default build/demo)")
    d.add_argument("--steps", type=_int_in(0, 100_000_000), default=100_000,
                   help="random steps of the bit-exact check (default 100000)")
    d.set_defaults(fn=cmd_demo)
    n = sub.add_parser("init", help="write a commented design-file template")
    kind = n.add_mutually_exclusive_group()
    kind.add_argument("--thermal", action="store_true", help="lumped thermal RC network (default)")
    kind.add_argument("--statespace", action="store_true", help="raw per-mode state-space model")
    n.add_argument("out", help="the design file to write, e.g. my_unit.toml")
    n.add_argument("--force", action="store_true", help="replace an existing file")
    n.set_defaults(fn=cmd_init)
    i = sub.add_parser("identify", help="fit the thermal network parameters to logs")
    i.add_argument("logs", nargs="+", help="training logs (CSV)")
    i.add_argument("--config", required=True, help="template design file (structure, start values)")
    i.add_argument("--out", required=True, help="the identified design file to write")
    i.add_argument("--nodes", help="number of thermal nodes, or 'auto' (1..4 by validation error)")
    i.add_argument("--no-truth", action="store_true", help="fit from the sensor alone")
    i.add_argument("--fix", nargs="*", default=[], help="parameters to keep at the template value")
    i.set_defaults(fn=_lazy("studies.identify", "cli_identify"))
    t = sub.add_parser("target-report", help="cross-build for a Cortex-M: flash, RAM, stack, externals, "
                       "instructions per step (emulated)")
    t.add_argument("dir", help="an emitted folder (pydesign generate --out DIR)")
    t.add_argument("--cpu", default="cortex-m0plus",
                   help="cortex-m0plus | cortex-m3 | cortex-m4 | cortex-m4f (FPU, for --backend float32)")
    t.add_argument("--pil-steps", type=int, default=0,
                   help="also check target == host C == Python model on this many random steps")
    t.set_defaults(fn=_lazy("verify.target.target_report", "cli_target_report"))
    w = sub.add_parser("sweep", help="quantization / observer-speed sweep: certified, measured, HTML report")
    w.add_argument("config", help="design file (TOML)")
    w.add_argument("--out", required=True, help="output folder: report.html, results.csv, results.json")
    w.add_argument("--coef-bits", default="8,10,12,14,16,20,24,32", help="list, or range a:b[:step]")
    w.add_argument("--state-bits", default="16,24,32", help="list, or range a:b[:step]")
    w.add_argument("--speeds", default="0.25,0.5,1,1.5,2", help="factors on the configured region's poles")
    w.add_argument("--realizations", default="shift,delta", help="list of shift, delta")
    w.add_argument("--noise", default="0.1,0.5", help="sensor noise std [degC]")
    w.add_argument("--adc-bits", default="10,12", help="ADC bits over the sensor range (0 = no ADC)")
    w.add_argument("--datasets", type=int, default=3, help="simulated data sets per condition")
    w.add_argument("--steps", type=int, default=10_000, help="steps per simulated data set")
    w.add_argument("--mismatch", type=float, default=0.05, help="relative model error of the simulated plant")
    w.add_argument("--seed", type=int, default=0, help="master seed (data sets, noise)")
    w.add_argument("--data", nargs="*", default=[], help="CSV logs evaluated at every point")
    w.add_argument("--target-rms", type=float, default=1.0, help="error target [degC] of the recommendation")
    w.add_argument("--settle-band", type=float, default=1.0, help="settling band [degC]")
    w.add_argument("--settle-window", type=float, default=2.0, help="settling moving average [s]")
    w.add_argument("--workers", type=int, help="local processes (default: CPU count; 1 = in process)")
    w.add_argument("--scheduler", help="Dask scheduler tcp://HOST:PORT (dask.distributed)")
    w.add_argument("--chunk", type=int, default=16, help="points per task")
    w.add_argument("--cpu", help="Cortex-M target for code size / instructions per step (pydesign.verify.target)")
    w.add_argument("--no-verify", action="store_true", help="skip re-simulating the recommendation in C")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    w.set_defaults(fn=_lazy("studies.sweep.command", "cli_sweep"))
    pa = sub.add_parser("paper", help="the paper's experiments: toy problem, Table I on data")
    psub = pa.add_subparsers(dest="paper_cmd", required=True, parser_class=_Parser)
    pt = psub.add_parser("toy", help="section III-A: model-based vs model-free (Figs. 5, 8, 9)")
    pt.add_argument("--out", required=True, help="output folder: report.html, toy.csv")
    pt.add_argument("--seed", type=int, default=0, help="noise seed")
    p1 = psub.add_parser("table1", help="Table I: multi-mode vs single-model observer on logs, both "
                                        "made by `pydesign fit`")
    p1.add_argument("--train", nargs="+", help="training logs for fit (default: the bundled public_train_*.csv)")
    p1.add_argument("--eval", nargs="+", help="evaluation logs, scoring only (default: the bundled "
                    "public_set*.csv)")
    p1.add_argument("--out", required=True, help="output folder: table1.csv, table1_modes.csv, table1.json, "
                    "report.html, ...")
    p1.add_argument("--config", help="fit's template design file (default: the bundled "
                    "examples/fuser_template.toml, as for `pydesign fit`)")
    p1.add_argument("--quick", action="store_true",
                    help="fit with a reduced candidate grid (seconds per model instead of minutes; "
                         "a smoke test, not the tool's best)")
    pa.set_defaults(fn=_cli_paper)
    return p


def _lazy(module: str, func: str):
    """Import a command's module only when it runs (keeps start-up fast)."""
    def call(args):
        import importlib

        return getattr(importlib.import_module(f"pydesign.{module}"), func)(args)
    return call


class _SigintSeen:
    """SIGINT handler that remembers it fired: a Ctrl-C that lands inside an
    extension module's import surfaces as ``ImportError`` (e.g. "initialization
    failed"), not as KeyboardInterrupt, and must still be reported as an
    interruption."""

    def __init__(self):
        self.fired = False

    def __call__(self, signum, frame):
        self.fired = True
        raise KeyboardInterrupt


def _interrupted(e: BaseException, seen: _SigintSeen) -> bool:
    while e is not None:
        if isinstance(e, KeyboardInterrupt):
            return True
        e = e.__cause__ or e.__context__
    return seen.fired


def main(argv=None) -> int:
    import signal
    import threading

    seen = _SigintSeen()
    # only the default handler is replaced (an embedding program keeps its own)
    own = (threading.current_thread() is threading.main_thread()
           and signal.getsignal(signal.SIGINT) is signal.default_int_handler)
    if own:
        signal.signal(signal.SIGINT, seen)
    try:
        args = make_parser().parse_args(argv)
        return args.fn(args)
    except DesignError as e:
        print(f"pydesign: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("pydesign: interrupted; no partial output written", file=sys.stderr)
        return 130
    except Exception as e:  # a bug of ours: one line unless debugging
        if _interrupted(e, seen):
            print("pydesign: interrupted; no partial output written", file=sys.stderr)
            return 130
        if os.environ.get("PYDESIGN_DEBUG"):
            raise
        print(f"pydesign: internal error: {type(e).__name__}: {e} (set PYDESIGN_DEBUG=1 for details)",
              file=sys.stderr)
        return 1
    finally:
        if own:
            signal.signal(signal.SIGINT, signal.default_int_handler)


if __name__ == "__main__":
    sys.exit(main())
