"""Cost of the generated observer on Cortex-M (issue 3), printed as tables.

Run:  .venv/bin/python bench/bench_target.py [--config examples/fuser.toml] [--markdown]
(about a minute; needs arm-none-eabi-gcc and the unicorn + capstone wheels).

For the fuser example (its own realization and state words, i.e. the
sweep's pick for the shipped file) at 16- and 32-bit coefficients it
cross-builds the fixed-point observer for Cortex-M0+, M3 and
M4 (-O2, soft-float ABI), runs it in the emulator and reports:

  MACs        non-zero coefficients per step (largest over the modes; the
              generated step multiplies the coefficients that are non-zero
              in some mode -- the same number here)
  instr/step  executed instructions of one <prefix>_step call, exact (the
              emulator counts them, libgcc callees included), min..max over
              300 in-range steps that visit every mode and (fixed point) the
              saturating path of target.saturating_trajectory: the max is
              the worst case the M4 goal is checked on
  cycles      estimate from the published cycle tables (pydesign.verify.target:
              ARM DDI 0484C / 0337I / 0439B), zero wait states, a range
  flash       text + rodata of the observer (with the libgcc helpers it
              pulls in); state: sizeof(<prefix>_state_t); stack: step's
              -fstack-usage
and checks the goals: M4 instr/step <= 1.3 x (3 x MACs) + 30; flash <= 1.5 KB,
state <= 64 B; fixed <= 0.1 x double on the M0+.

The comparison implementations are the straightforward double and float
observers a user would write (same algorithm -- same realization, dense [mode][row]
[operand] table, same operation order -- compiled soft-float): the double one
is the bench-only ``emit.render(result, "double")``, the float one is the
float32 backend (``pydesign generate --backend float32``), which is also
measured with the FPU on the Cortex-M4F. The M0+ arithmetic table compares
the ARMv6-M split multiplies (PD_SPLIT_MUL=1, the default there: 16-bit
halves of the operands, and of the coefficients too at 32 bits) with
libgcc's __aeabi_lmul (PD_SPLIT_MUL=0), at -O2 and -Os.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pydesign.codegen import emit
from pydesign.core import pipeline
from pydesign.verify import target  # noqa: E402

CPUS = ("cortex-m0plus", "cortex-m3", "cortex-m4")
STEPS = 300
SHORT = {"cortex-m0plus": "M0+", "cortex-m3": "M3", "cortex-m4": "M4", "cortex-m4f": "M4F"}


def measure(folder: Path, cpu: str, work: Path, extra=(), opt="-O2") -> dict:
    tb = target.build(folder, cpu, work_dir=work, extra_flags=extra, opt=opt)
    rep = target.size_report(tb, measure_stack=False)
    pil = target.PilObserver(tb)
    real = None if tb.backend == "fixed" else pil.dtype.type
    y0, modes, u, y = target.cost_trajectory(tb.artifact, STEPS, real=real)
    c = pil.step_cost(y0, modes, u, y)
    mx, cmx = int(c.insns.max()), int(c.cycles_max.max())
    if tb.backend == "fixed":          # the saturating path too: the max is the worst case (issue 12)
        sc = pil.step_cost(*target.saturating_trajectory(tb.artifact))
        mx, cmx = max(mx, int(sc.insns.max())), max(cmx, int(sc.cycles_max.max()))
    return {"min": int(c.insns.min()), "max": mx, "mean": float(c.insns.mean()),
            "cmin": int(c.cycles_min.min()), "cmax": cmx, "flash": rep.flash,
            "flash_linked": rep.flash_linked, "state": rep.state_size, "stack": rep.stack_step,
            "ext": rep.externals, "soft": rep.soft_float}


def rng(a: int, b: int) -> str:
    return str(a) if a == b else f"{a}..{b}"


def table(head: list[str], rows: list[list], md: bool) -> str:
    cells = [[str(c) for c in r] for r in rows]
    w = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(head)]
    if md:
        out = ["| " + " | ".join(h.ljust(w[i]) for i, h in enumerate(head)) + " |",
               "|" + "|".join("-" * (x + 2) for x in w) + "|"]
        out += ["| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)) + " |" for r in cells]
    else:
        out = ["  ".join(h.ljust(w[i]) for i, h in enumerate(head))]
        out += ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in cells]
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "examples" / "fuser.toml"))
    ap.add_argument("--markdown", action="store_true", help="Markdown tables (bench/README.md)")
    args = ap.parse_args()
    reason = target.toolchain_missing() or target.emulator_missing()
    if reason:
        print(f"bench_target: {reason}")
        return 2
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="pydesign-bench-target-"))
    k = 0

    def work() -> Path:
        nonlocal k
        k += 1
        return tmp / f"w{k}"

    res, folders, macs = {}, {}, {}
    for cb in (16, 32):
        r = pipeline.build(args.config, coef_bits=cb)     # the file's realization and state bits
        res[cb] = r
        folders[cb] = emit.write(r, tmp / f"fixed{cb}", allow_uncertified=True)
        macs[cb] = target.macs_per_step(target.build(folders[cb], "cortex-m4", work_dir=work(),
                                                     harness=False).artifact)
    f32 = emit.write(res[16], tmp / "float32", allow_uncertified=True, backend="float32")
    dbl = emit.write(res[16], tmp / "double", allow_uncertified=True, backend="double")

    fixed = {(cb, cpu): measure(folders[cb], cpu, work()) for cb in (16, 32) for cpu in CPUS}
    real = {("double", cpu): measure(dbl, cpu, work()) for cpu in ("cortex-m0plus", "cortex-m4")}
    real.update({("float", cpu): measure(f32, cpu, work()) for cpu in ("cortex-m0plus", "cortex-m4", "cortex-m4f")})
    m0 = {(cb, split, opt): measure(folders[cb], "cortex-m0plus", work(),
                                    () if split else ("-DPD_SPLIT_MUL=0",), opt)
          for cb in (16, 32) for split in (True, False) for opt in ("-O2", "-Os")}

    md = args.markdown
    model = res[16].model
    q16 = res[16].quantized
    print(f"fuser example {Path(args.config).name}: {model.n_states} states, {model.n_modes} modes, "
          f"{model.n_inputs} heater + sensor + ambient inputs; {q16.realization} realization, "
          f"{q16.state_width}-bit states; "
          f"arm-none-eabi-gcc -O2, {STEPS} in-range steps + the saturating path per figure\n")

    head = ["coef bits", "MACs (per mode)", "CPU", "instr/step", "est. cycles", "flash B (linked)", "state B",
            "stack B", "M4 goal <= 1.3*3*MACs+30", "externals"]
    rows, verdicts = [], []
    for cb in (16, 32):
        mc = macs[cb]
        bound = 1.3 * 3 * mc["max"] + 30
        for cpu in CPUS:
            f = fixed[(cb, cpu)]
            goal = ""
            if cpu == "cortex-m4":
                ok = f["max"] <= bound
                goal = f"{f['max']} <= {bound:.1f}: {'PASS' if ok else 'MISS'}"
                verdicts.append(("M4 instr/step bound, %d-bit" % cb, ok))
            rows.append([cb, f"{mc['max']} ({'/'.join(map(str, mc['per_mode']))})", SHORT[cpu],
                         rng(f["min"], f["max"]), rng(f["cmin"], f["cmax"]),
                         f"{f['flash']} ({f['flash_linked']})", f["state"], f["stack"], goal,
                         ", ".join(f["ext"]) or "none"])
            verdicts.append((f"no soft-float, {cb}-bit {SHORT[cpu]}", not f["soft"]))
    print("Fixed-point observer (exact instructions per step, emulated)")
    print(table(head, rows, md))

    print("\nAgainst a straightforward double / float implementation (16-bit coefficients for fixed)")
    head = ["CPU", "fixed instr/step", "double (soft) instr/step", "float instr/step", "fixed/double",
            "fixed/float", "double flash B (linked)", "float flash B (linked)"]
    rows = []
    for cpu in ("cortex-m0plus", "cortex-m4"):
        f, d, fl = fixed[(16, cpu)], real[("double", cpu)], real[("float", cpu)]
        rd, rf = f["max"] / d["mean"], f["max"] / fl["mean"]
        rows.append([SHORT[cpu], f["max"], f"{d['mean']:.0f} ({rng(d['min'], d['max'])})",
                     f"{fl['mean']:.0f} ({rng(fl['min'], fl['max'])})", f"{rd:.3f}", f"{rf:.3f}",
                     f"{d['flash']} ({d['flash_linked']})", f"{fl['flash']} ({fl['flash_linked']})"])
        if cpu == "cortex-m0plus":
            verdicts.append(("M0+ fixed <= 0.1 x double (16-bit)", rd <= 0.1))
            verdicts.append(("M0+ fixed <= 0.1 x double (32-bit)", fixed[(32, cpu)]["max"] / d["mean"] <= 0.1))
    h = real[("float", "cortex-m4f")]
    rows.append(["M4F (FPU)", fixed[(16, "cortex-m4")]["max"], "-", f"{h['mean']:.0f} ({rng(h['min'], h['max'])})",
                 "-", f"{fixed[(16, 'cortex-m4')]['max'] / h['mean']:.3f}", "-", f"{h['flash']} ({h['flash_linked']})"])
    print(table(head, rows, md))
    d32 = fixed[(32, "cortex-m0plus")]["max"] / real[("double", "cortex-m0plus")]["mean"]
    print(f"(32-bit coefficients on the M0+: fixed/double = {d32:.3f})")

    print("\nCortex-M0+ arithmetic: split multiplies (ARMv6-M, default) vs __aeabi_lmul")
    head = ["coef bits", "multiply", "-O2 instr/step", "-O2 flash B", "-Os instr/step", "-Os flash B", "externals (-O2)"]
    rows = []
    for cb in (16, 32):
        for split in (True, False):
            a, b = m0[(cb, split, "-O2")], m0[(cb, split, "-Os")]
            what = ("16x32 split, H/L sums (PD_SPLIT_MUL=1)" if cb == 16 else
                    "4-product split, HH/XA/XB/LL (PD_SPLIT_MUL=1)") \
                if split else "__aeabi_lmul (PD_SPLIT_MUL=0)"
            rows.append([cb, what, rng(a["min"], a["max"]), a["flash_linked"], rng(b["min"], b["max"]),
                         b["flash_linked"], ", ".join(a["ext"]) or "none"])
    print(table(head, rows, md))

    print("\nGoals")
    f16 = fixed[(16, "cortex-m0plus")]
    verdicts.append(("flash <= 1.5 KB (16-bit, every CPU, with helpers)",
                     all(fixed[(16, c)]["flash_linked"] <= 1536 for c in CPUS)))
    verdicts.append(("flash <= 1.5 KB (32-bit, every CPU, with helpers)",
                     all(fixed[(32, c)]["flash_linked"] <= 1536 for c in CPUS)))
    verdicts.append(("state <= 64 B", f16["state"] <= 64))
    for name, ok in verdicts:
        print(f"  {'PASS' if ok else 'MISS'}  {name}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0 if all(ok for name, ok in verdicts if "32-bit" not in name) else 1


if __name__ == "__main__":
    sys.exit(main())
