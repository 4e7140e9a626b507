"""``pydesign target-report``: size, PIL and cost figures of a generated
observer on a Cortex-M, with the project goals."""
from __future__ import annotations

from pathlib import Path

from .build import build, emulator_missing
from .cycles import _TABLE_NOTE
from .elf import size_report
from .pil import PilObserver, cost_trajectory, macs_per_step, pil_check, saturating_trajectory


# Project goals (issue 3 / 12): checked by target-report and bench_target.
GOAL_FLASH = 1536        # bytes, 16-bit observer, linked (every CPU)
GOAL_M0_VS_DOUBLE = 0.1


def m4_goal(macs: int) -> float:
    """The Cortex-M4 goal: instructions per step <= 1.3 x (3 x MACs) + 30."""
    return 1.3 * 3 * macs + 30


def point_goals(cpu: str, coef_bits: int, macs: int | None, instr_worst: int | None,
                flash_by_cpu: dict | None = None, m0_vs_double: float | None = None) -> list[dict]:
    """The project goals that the measured figures of one configuration can
    show (issue 12 item 6), each ``{"goal", "ok", "text"}``:

    * ``m4_instr`` (``cpu`` a Cortex-M4): worst-case instructions per step
      (in-range and saturating paths) <= :func:`m4_goal` of the largest
      per-mode MAC count;
    * ``flash`` (16-bit coefficients): linked flash <= :data:`GOAL_FLASH` on
      every CPU of ``flash_by_cpu`` ({cpu name: bytes});
    * ``m0_double`` (when measured): M0+ fixed / double instructions <=
      :data:`GOAL_M0_VS_DOUBLE`.

    Goals whose figures are missing (None) are left out."""
    out = []
    if cpu.startswith("cortex-m4") and macs is not None and instr_worst is not None:
        b = m4_goal(macs)
        out.append({"goal": "m4_instr", "ok": bool(instr_worst <= b),
                    "text": f"Cortex-M4 instr/step {instr_worst} <= 1.3 x 3 x {macs} MACs + 30 = {b:.1f} "
                            "(worst of in-range and saturating)"})
    if coef_bits <= 16 and flash_by_cpu:
        worst = max(flash_by_cpu, key=flash_by_cpu.get)
        each = ", ".join(f"{k.replace('cortex-', '')} {v}" for k, v in flash_by_cpu.items())
        out.append({"goal": "flash", "ok": bool(flash_by_cpu[worst] <= GOAL_FLASH),
                    "text": f"flash <= {GOAL_FLASH} B linked on every CPU (16-bit observer): {each} B"})
    if m0_vs_double is not None:
        out.append({"goal": "m0_double", "ok": bool(m0_vs_double <= GOAL_M0_VS_DOUBLE),
                    "text": f"Cortex-M0+ fixed / double instructions {m0_vs_double:.3f} <= {GOAL_M0_VS_DOUBLE}"})
    return out


def stack_note(static: int | None, measured: int | None) -> str:
    """How the emulated stack figure relates to ``-fstack-usage``: the
    emulation counts the bytes one step really WRITES below the caller's
    frame, callees included; the static figure is the frame the compiler
    reserves for ``<prefix>_step`` alone (pushed registers + locals)."""
    if static is None or measured is None:
        return "not compared"
    if measured == static:
        return "consistent (equal)"
    if measured < static:
        return (f"consistent: emulated {static - measured} B below the static frame (reserved slots "
                "not written on the measured path)")
    return (f"emulated exceeds the static frame by {measured - static} B: callees' frames (libgcc helpers, "
            "the ARMv6-M row loop)")


def report(out_dir, cpu: str, work_dir=None, pil_steps: int = 0, cost_steps: int = 300) -> list[str]:
    """Lines of ``pydesign target-report``: sizes, exact instructions per
    step over an in-range and a saturating trajectory (the worst case is
    the larger), the stack figures compared, and the project goals with
    PASS / MISS."""
    tb = build(out_dir, cpu, work_dir=work_dir, harness=emulator_missing() is None)
    rep = size_report(tb)
    lines = rep.lines()
    if tb.backend == "fixed":
        mac = macs_per_step(tb.artifact)
        lines.append(f"MACs/step  : {mac['union']} multiplied (non-zero in some mode; per mode "
                     f"{mac['per_mode']}, dense {mac['dense']})")
    if tb.elf is not None:
        pil = PilObserver(tb)
        if tb.backend == "fixed":
            y0, modes, u, y = cost_trajectory(tb.artifact, cost_steps)
        else:
            y0, modes, u, y = cost_trajectory(tb.artifact, cost_steps, real=pil.dtype.type)
        c = pil.step_cost(y0, modes, u, y).summary()
        lines.append(f"step cost  : {c['min']}..{c['max']} instructions (exact, emulated, {cost_steps} "
                     f"in-range steps, all modes); est. {c['cycles_min']}..{c['cycles_max']} cycles "
                     f"({_TABLE_NOTE[tb.cpu.family]})")
        worst = c["max"]
        if tb.backend == "fixed":
            cs = pil.step_cost(*saturating_trajectory(tb.artifact)).summary()
            worst = max(worst, cs["max"])
            lines.append(f"saturating : {cs['min']}..{cs['max']} instructions (int32-extreme inputs, every row "
                         f"clamping, all modes); est. {cs['cycles_min']}..{cs['cycles_max']} cycles")
            lines.append(f"worst case : {worst} instructions per step (max over both paths)")
        lines.append(f"stack check: static {rep.stack_step} B vs emulated {rep.stack_measured} B: "
                     + stack_note(rep.stack_step, rep.stack_measured))
        lines += goal_lines(tb, rep, worst)
        if pil_steps:
            lines.append("pil check  : " + pil_check(tb, out_dir, n_random=pil_steps).verdict)
    else:
        lines.append(f"step cost  : not measured: {emulator_missing()}")
    return lines


def goal_lines(tb, rep, worst: int) -> list[str]:
    """The project goals that one folder on one CPU can show, PASS/MISS."""
    out = []

    def goal(ok, text):
        out.append(f"goal       : {'PASS' if ok else 'MISS'}  {text}")
    goal(not rep.soft_float, "no soft-float calls")
    if tb.backend == "fixed":
        mac = macs_per_step(tb.artifact)
        for g in point_goals(tb.cpu.name, int(tb.artifact.coef_width), mac["max"], worst):
            goal(g["ok"], g["text"])
        if int(tb.artifact.coef_width) <= 16:
            goal(rep.flash_linked <= GOAL_FLASH, f"flash {rep.flash_linked} B (linked) <= {GOAL_FLASH} B "
                                                 "(16-bit observer)")
        if tb.cpu.family == "v6m":
            out.append(f"goal       : n/a   M0+ fixed <= {GOAL_M0_VS_DOUBLE} x double: needs the double "
                       "build of the design (bench/bench_target.py)")
    return out



def cost_figures(out_dir, cpu: str, work_dir=None, steps: int = 300) -> dict:
    """Flash, state, stack and instructions per step of an emitted folder
    on ``cpu`` in one call (for sweeps): {"flash", "flash_linked",
    "state_size", "stack_step", "externals", "instr_min", "instr_max",
    "instr_per_step" (mean), "cycles_min", "cycles_max"}."""
    tb = build(out_dir, cpu, work_dir=work_dir)
    rep = size_report(tb, measure_stack=False)
    pil = PilObserver(tb)
    real = None if tb.backend == "fixed" else pil.dtype.type
    y0, modes, u, y = cost_trajectory(tb.artifact, steps, real=real)
    c = pil.step_cost(y0, modes, u, y).summary()
    return {"flash": rep.flash, "flash_linked": rep.flash_linked, "state_size": rep.state_size,
            "stack_step": rep.stack_step, "externals": list(rep.externals), "instr_min": c["min"],
            "instr_max": c["max"], "instr_per_step": c["mean"], "cycles_min": c["cycles_min"],
            "cycles_max": c["cycles_max"]}


def cli_target_report(args) -> int:
    lines = report(Path(args.dir), args.cpu, pil_steps=args.pil_steps)
    for ln in lines:
        print(ln)
    return 0
