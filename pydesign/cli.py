"""Command line: ``pydesign generate | simulate | check | demo``.

Every user error prints one line ``pydesign: error: ...`` and exits with
code 2; outputs are written atomically (``atomic.py``)."""
from __future__ import annotations

import argparse
import os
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

    result = pipeline.build(args.config, **_fp_overrides(args))
    emit.write(result, Path(args.out), allow_uncertified=args.allow_uncertified,
               backend=getattr(args, "backend", "fixed"))
    for line in _summary(result):
        print(line)
    print(f"wrote      : {args.out}/{result.prefix}.h, {result.prefix}.c, design.json")
    return 0


def _fp_overrides(args) -> dict:
    out = {}
    if getattr(args, "coef_bits", None):
        out["coef_bits"] = args.coef_bits
    if getattr(args, "state_bits", None):
        out["state_bits"] = args.state_bits
    if getattr(args, "realization", None):
        out["realization"] = args.realization
    return out


def simulate(result, log, backend: str) -> tuple:
    """Run the observer on a log; returns (estimate [degC] (N,), info)."""
    import numpy as np  # lazy: an interrupt during start-up stays one line

    from .studies import data
    from .core import reference

    q = result.quantized
    y0 = float(log.y[0])
    if backend == "float":
        est, _ = reference.run_float(q, y0, log.mode, log.u, log.y, log.ambient)
        return est, {}
    u, y = data.api_inputs(q, log)
    y0i = int(y[0])
    if backend == "fixed":
        tr = reference.run_fixed(q, y0i, log.mode, u, y)
        return np.ldexp(tr.est.astype(float), -q.f_T), {"sat_count": tr.sat_count}
    from .verify import check
    from .codegen import emit
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "obs"
        emit.write(result, out, allow_uncertified=True)
        obs = check.HostObserver(out)
        est, _, sat, _ = obs.run(y0i, log.mode, u, y)
    return np.ldexp(est.astype(float), -q.f_T), {"sat_count": sat}


def _check_modes(result, log):
    import numpy as np  # lazy: an interrupt during start-up stays one line

    bad = np.unique(log.mode[log.mode >= result.model.n_modes])
    if bad.size:
        raise DesignError(f"{log.name}: mode ids {bad.tolist()} not in the model "
                          f"(0..{result.model.n_modes - 1}: {', '.join(result.model.mode_names)})")


def cmd_simulate(args) -> int:
    import numpy as np  # lazy: an interrupt during start-up stays one line

    from . import atomic
    from .studies import data
    from .core import pipeline

    result = pipeline.build(args.config)
    log = data.load_log(args.data, [s.name for s in result.model.inputs], result.model.ambient_value)
    _check_modes(result, log)
    est, info = simulate(result, log, args.backend)
    cols = {"t_s": log.t, "mode": log.mode}
    for i, s in enumerate(result.model.inputs):
        cols["u_w" if len(result.model.inputs) == 1 else f"u_{s.name}"] = log.u[:, i]
    cols["y_sensor_c"] = log.y
    if log.theta_true is not None:
        cols["theta_true_c"] = log.theta_true
    cols["ambient_c"] = log.ambient
    cols["theta_est_c"] = est
    with atomic.atomic_file(args.out) as tmp:
        data.write_csv(tmp, cols)
    msg = f"simulated {len(est)} steps ({args.backend}) -> {args.out}"
    if log.theta_true is not None:
        msg += (f"; RMS error vs truth: estimate {np.sqrt(np.mean((est - log.theta_true) ** 2)):.3f} degC, "
                f"raw sensor {np.sqrt(np.mean((log.y - log.theta_true) ** 2)):.3f} degC")
    print(msg)
    return 0


def cmd_check(args) -> int:
    from .verify import check

    rep = check.check(Path(args.dir), n_random=args.steps)
    print(rep.verdict)
    return 0 if rep.ok else 1


def cmd_demo(args) -> int:
    import numpy as np  # lazy: an interrupt during start-up stays one line

    from .verify import check
    from .studies import data
    from .codegen import emit
    from .core import pipeline

    root = Path(__file__).resolve().parent.parent
    cfg = Path(args.config) if args.config else root / "examples" / "fuser.toml"
    trace = Path(args.data) if args.data else root / "examples" / "data" / "public_set3.csv"
    out = Path(args.out)
    result = pipeline.build(cfg)
    emit.write(result, out, allow_uncertified=False)
    for line in _summary(result):
        print(line)
    print(f"generated  : {out}/ ({result.prefix}.h, {result.prefix}.c, pd_fixed.h, design.json)")
    rep = check.check(out, n_random=args.steps)
    print(f"bit-exact  : {rep.verdict}")
    log = data.load_log(trace, [s.name for s in result.model.inputs], result.model.ambient_value)
    _check_modes(result, log)
    est_c, info = simulate(result, log, "c")
    est_f, _ = simulate(result, log, "float")
    dev = float(np.max(np.abs(est_c - est_f)))
    print(f"trace      : {trace.name}, {len(est_c)} steps through the generated C; "
          f"max |fixed - float| = {dev:.3g} degC (bound {result.certificate.estimate_error_bound:.3g})")
    if log.theta_true is not None:
        rms = lambda e: float(np.sqrt(np.mean(e ** 2)))
        print(f"accuracy   : RMS error vs thermocouple: estimate {rms(est_c - log.theta_true):.2f} degC, "
              f"raw sensor {rms(log.y - log.theta_true):.2f} degC")
    return 0 if rep.ok else 1


def make_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="pydesign", description="Certified fixed-point C99 switching observers "
                "for multi-mode thermal systems.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    g = sub.add_parser("generate", help="design, quantize, certify and emit C")
    g.add_argument("config")
    g.add_argument("--out", required=True)
    g.add_argument("--allow-uncertified", action="store_true",
                   help="emit even if the exact certificate fails (marked UNCERTIFIED)")
    g.add_argument("--coef-bits", type=int)
    g.add_argument("--state-bits", type=int)
    g.add_argument("--realization", choices=("shift", "delta"),
                   help="override fixed_point.realization (the hash covers it)")
    g.add_argument("--backend", choices=("fixed", "float32"), default="fixed",
                   help="fixed: integer C99 (certified); float32: float C99 for MCUs with an FPU")
    g.set_defaults(fn=cmd_generate)
    s = sub.add_parser("simulate", help="run the observer on a log")
    s.add_argument("config")
    s.add_argument("--data", required=True)
    s.add_argument("--backend", choices=("float", "fixed", "c"), default="fixed")
    s.add_argument("--out", required=True)
    s.set_defaults(fn=cmd_simulate)
    c = sub.add_parser("check", help="build generated C and compare with the integer model")
    c.add_argument("dir")
    c.add_argument("--steps", type=int, default=100_000)
    c.set_defaults(fn=cmd_check)
    d = sub.add_parser("demo", help="the whole flow on the bundled fuser example")
    d.add_argument("--config")
    d.add_argument("--data")
    d.add_argument("--out", default="build/demo")
    d.add_argument("--steps", type=int, default=100_000)
    d.set_defaults(fn=cmd_demo)
    i = sub.add_parser("identify", help="fit the thermal network parameters to logs")
    i.add_argument("logs", nargs="+")
    i.add_argument("--config", required=True, help="template design file (structure, start values)")
    i.add_argument("--out", required=True)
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
    t.set_defaults(fn=_lazy("verify.target", "cli_target_report"))
    w = sub.add_parser("sweep", help="quantization / observer-speed sweep: certified, measured, HTML report")
    w.add_argument("config")
    w.add_argument("--out", required=True, help="output folder: report.html, results.csv, results.json")
    w.add_argument("--coef-bits", default="8,10,12,14,16,20,24,32", help="list, or range a:b[:step]")
    w.add_argument("--state-bits", default="16,24,32", help="list, or range a:b[:step]")
    w.add_argument("--speeds", default="0.25,0.5,1,1.5,2", help="factors on the configured region's poles")
    w.add_argument("--realizations", default="shift,delta")
    w.add_argument("--noise", default="0.1,0.5", help="sensor noise std [degC]")
    w.add_argument("--adc-bits", default="10,12", help="ADC bits over the sensor range (0 = no ADC)")
    w.add_argument("--datasets", type=int, default=3, help="simulated data sets per condition")
    w.add_argument("--steps", type=int, default=10_000, help="steps per simulated data set")
    w.add_argument("--mismatch", type=float, default=0.05, help="relative model error of the simulated plant")
    w.add_argument("--seed", type=int, default=0)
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
    w.set_defaults(fn=_lazy("studies.sweep", "cli_sweep"))
    pa = sub.add_parser("paper", help="the paper's experiments: toy problem, Table I on data")
    psub = pa.add_subparsers(dest="paper_cmd", required=True, parser_class=_Parser)
    pt = psub.add_parser("toy", help="section III-A: model-based vs model-free (Figs. 5, 8, 9)")
    pt.add_argument("--out", required=True)
    pt.add_argument("--seed", type=int, default=0, help="noise seed")
    p1 = psub.add_parser("table1", help="Table I: multi-mode vs single-model observer on logs")
    p1.add_argument("--train", nargs="+", required=True, help="identification logs")
    p1.add_argument("--eval", nargs="+", required=True, help="evaluation logs (scoring only)")
    p1.add_argument("--out", required=True)
    p1.add_argument("--config", help="template design file (default examples/fuser.toml)")
    p1.add_argument("--sensor", choices=("gain", "lag"), default="gain",
                    help="sensor model: lag with fitted DC gain, or the paper's unit-gain lag")
    p1.add_argument("--region", default="default",
                    help="default | template | auto (validation on the training logs) | c,ra,rb")
    p1.add_argument("--objective", choices=("min_gain", "feasibility"))
    p1.add_argument("--nodes", type=int, help="thermal nodes (default: the template's)")
    pa.set_defaults(fn=_lazy("studies.paper", "cli_paper"))
    return p


def _lazy(module: str, func: str):
    """Import a command's module only when it runs (keeps start-up fast)."""
    def call(args):
        import importlib

        return getattr(importlib.import_module(f"pydesign.{module}"), func)(args)
    return call


def main(argv=None) -> int:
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
        if os.environ.get("PYDESIGN_DEBUG"):
            raise
        print(f"pydesign: internal error: {type(e).__name__}: {e} (set PYDESIGN_DEBUG=1 for details)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
