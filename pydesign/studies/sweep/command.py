"""``pydesign sweep`` command handler and its console summary."""
from __future__ import annotations

from pathlib import Path

from ...errors import DesignError
from .engine import SweepResult, run_sweep
from .grid import Grid, parse_list
from .recommend import _cfg_short, _cfg_text, configs, cost_key, meets
from .report import write_outputs


# =================================================================== CLI
def summary_table(res: SweepResult):
    """A rich Table: best configuration per coefficient word length + the
    recommendation."""
    from rich.table import Table

    g = res.grid
    cs = configs(res.rows)
    t = Table(title=f"sweep {res.spec_name}: {res.meta['points']} points, {res.meta['rows']} rows, "
                    f"{res.meta['wall_seconds']:.1f} s ({res.meta['executor']})")
    for h in ("coef bits", "certified", "best configuration", "worst RMS [degC]", "meets"):
        t.add_column(h)
    for cb in g.coef_bits:
        cc = [c for c in cs if c["coef_bits"] == cb]
        cert = [c for c in cc if c["certified"] and c["rms_worst_c"] is not None]
        if cert:
            b = min(cert, key=lambda c: (c["rms_worst_c"], cost_key(c)))
            t.add_row(str(cb), f"{len(cert)}/{len(cc)}", _cfg_short(b), f"{b['rms_worst_c']:.3g}",
                      "yes" if meets(b, g.target_rms) else "no")
        else:
            t.add_row(str(cb), f"0/{len(cc)}", "-", "-", "no")
    return t


def cli_sweep(args) -> int:
    """``pydesign sweep``: see :mod:`pydesign.studies.sweep`."""
    from rich.console import Console

    grid = Grid(
        coef_bits=parse_list(args.coef_bits, int, "coef-bits"),
        state_bits=parse_list(args.state_bits, int, "state-bits"),
        speeds=parse_list(args.speeds, float, "speeds"),
        realizations=tuple(x.strip() for x in args.realizations.split(",") if x.strip()),
        noise=parse_list(args.noise, float, "noise"),
        adc_bits=parse_list(args.adc_bits, int, "adc-bits"),
        datasets=args.datasets, steps=args.steps, mismatch=args.mismatch, seed=args.seed,
        target_rms=args.target_rms, settle_band=args.settle_band, settle_window_s=args.settle_window,
        chunk=args.chunk, cpu=args.cpu,
    ).validate()
    out = Path(args.out).absolute()
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "results.json").is_file())):
        raise DesignError(f"{out} exists and is not a sweep output folder; refusing to replace it")
    err = Console(stderr=True)
    res = run_sweep(args.config, grid, data=args.data or (), scheduler=args.scheduler, workers=args.workers,
                    progress=not args.no_progress, verify=not args.no_verify, console=err)
    write_outputs(res, out)
    con = Console()
    con.print(summary_table(res))
    rec = res.recommendation or {}
    if rec.get("config"):
        c = rec["config"]
        cost = ""
        if c.get("instr_per_step") is not None:
            cost = (f"; {grid.cpu}: {c['instr_per_step']:.0f} instructions/step in range, worst "
                    f"{c.get('instr_max')} (saturating path included), <= {c.get('cycles_max')} cycles, "
                    f"flash {c.get('flash_linked')} B, state RAM {c.get('state_bytes')} B")
        con.print(f"recommendation: {_cfg_text(c)}: worst-case RMS {c['rms_worst_c']:.3g} degC "
                  f"<= target {grid.target_rms:g}{cost}", soft_wrap=True)
        for g in (c.get("goals") or "").split("; "):
            if g:
                con.print(f"goal        : {g}", soft_wrap=True, markup=False)
        con.print(f"generate it : pydesign generate {out}/recommended.toml --out <dir>", soft_wrap=True,
                  markup=False)
        for line in rec.get("error_budget", []):
            con.print(line, soft_wrap=True, markup=False)
    else:
        con.print(f"recommendation: none ({rec.get('why', '')})")
    v = res.verification or {}
    if v.get("tried") and "error" not in v["tried"][-1]:
        t = v["tried"][-1]
        con.print(f"re-simulated through the generated C on fresh data: worst RMS {t['rms_worst_c']:.3g} degC "
                  f"({'meets' if t['meets'] else 'MISSES'} the target), bit-exact {t['bit_exact']}")
    con.print(f"wrote {out}/report.html, results.csv, results.json")
    return 0
