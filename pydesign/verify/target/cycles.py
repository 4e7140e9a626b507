"""Per-instruction cycle tables of the Cortex-M processors.


Instructions per step are exact (the emulator counts every executed
instruction, callees such as ``__aeabi_lmul`` included). Cycles are an
*estimate* from the processors' published cycle tables, zero wait states:

* Cortex-M0+: ARM DDI 0484C, Cortex-M0+ TRM, Table 3.1 "Cortex-M0+
  instruction summary" (MULS 1 cycle: the fast-multiplier configuration;
  the small multiplier takes 32).
* Cortex-M3: ARM DDI 0337I, Cortex-M3 TRM r2p1, Table 3.1 "Cortex-M3
  instruction set summary".
* Cortex-M4: ARM DDI 0439B, Cortex-M4 TRM r0p1, Table 3.1 "Cortex-M4
  instruction set summary" and Table 7.1 "FPU instruction set" (FPv4-SP).

Variable entries give a range: a pipeline refill P = 1..3 (M3/M4), loads
that pipeline with a neighbouring load/store (1 instead of 2, M3/M4), early
terminating multiplies (M3 SMULL 3-5, SMLAL 4-7), an IT that folds (0-1).
Taken/not-taken branches are told apart from the executed block sequence.
"""
from __future__ import annotations

import re




# ---------------------------------------------------------- cycle tables
_BRANCH_CC = re.compile(r"^b(eq|ne|cs|hs|cc|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le)(\.w|\.n)?$")


def _nregs(op_str: str) -> int:
    m = re.search(r"\{([^}]*)\}", op_str)
    if not m:
        return 1
    n = 0
    for part in m.group(1).split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            n += int(re.sub(r"\D", "", b)) - int(re.sub(r"\D", "", a)) + 1
        elif part:
            n += 1
    return n


def insn_cycles(family: str, mnem: str, op_str: str, prev_ls: bool) -> tuple[int, int, tuple | None, bool]:
    """Cycles of one instruction from the published tables (module doc).

    Returns (min, max, branch, is_load_store): ``branch`` is None or
    ``((taken_min, taken_max), (not_min, not_max))`` for the instruction
    that ends a block; the caller resolves taken / not taken."""
    m = mnem.lower()
    base = re.sub(r"(\.w|\.n)$", "", m)
    writes_pc = "pc" in op_str.split(",")[0] if op_str else False
    if family == "v6m":
        if base in ("b",):
            return 2, 2, ((2, 2), (2, 2)), False
        if _BRANCH_CC.match(m):
            return 0, 0, ((2, 2), (1, 1)), False
        if base == "bl":
            return 3, 3, ((0, 0), (0, 0)), False
        if base in ("bx", "blx"):
            return 2, 2, ((0, 0), (0, 0)), False
        if base == "pop":
            n = _nregs(op_str)
            return (3 + n, 3 + n, ((0, 0), (0, 0)), False) if "pc" in op_str else (1 + n, 1 + n, None, False)
        if base in ("push", "ldm", "ldmia", "stm", "stmia"):
            n = _nregs(op_str)
            return 1 + n, 1 + n, None, False
        if base.startswith(("ldr", "str")):
            return 2, 2, None, True
        if base in ("mov", "add") and writes_pc:
            return 2, 2, ((0, 0), (0, 0)), False
        return 1, 1, None, False
    # ARMv7-M: Cortex-M3 / M4
    P = (1, 3)
    if base in ("b",):
        return 1 + P[0], 1 + P[1], ((0, 0), (0, 0)), False
    if _BRANCH_CC.match(m):
        return 0, 0, ((1 + P[0], 1 + P[1]), (1, 1)), False
    if base in ("cbz", "cbnz"):
        return 0, 0, ((1 + P[0], 1 + P[1]), (1, 1)), False
    if base in ("bl", "bx", "blx"):
        return 1 + P[0], 1 + P[1], ((0, 0), (0, 0)), False
    if base in ("tbb", "tbh"):
        return 2 + P[0], 2 + P[1], ((0, 0), (0, 0)), False
    if base.startswith("it"):
        return 0, 1, None, False
    if base in ("pop", "ldm", "ldmia", "ldmdb", "ldmfd"):
        n = _nregs(op_str)
        if "pc" in op_str:
            return 1 + n + P[0], 1 + n + P[1], ((0, 0), (0, 0)), False
        return 1 + n, 1 + n, None, False
    if base in ("push", "stm", "stmia", "stmdb", "stmfd"):
        n = _nregs(op_str)
        return 1 + n, 1 + n, None, False
    if base in ("ldrd", "strd"):
        return 3, 3, None, False
    if base.startswith(("ldr", "str")) and not base.startswith(("strex", "ldrex")):
        if writes_pc:
            return 2 + P[0], 2 + P[1], ((0, 0), (0, 0)), False
        return (1 if prev_ls else 2), 2, None, True
    if base in ("mov", "add") and writes_pc:
        return 1 + P[0], 1 + P[1], ((0, 0), (0, 0)), False
    if base in ("sdiv", "udiv"):
        return 2, 12, None, False
    if family == "m3":
        if base in ("mla", "mls"):
            return 2, 2, None, False
        if base in ("smull", "umull"):
            return 3, 5, None, False
        if base in ("smlal", "umlal"):
            return 4, 7, None, False
        return 1, 1, None, False
    # Cortex-M4: integer MACs single cycle; FPv4-SP (Table 7.1)
    if base.startswith("v"):
        if base.startswith(("vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms")):
            return 3, 3, None, False
        if base.startswith(("vdiv", "vsqrt")):
            return 14, 14, None, False
        if base.startswith(("vldr", "vstr")):
            return 2, 2, None, False
        if base.startswith(("vldm", "vstm", "vpush", "vpop")):
            n = _nregs(op_str)
            return 1 + n, 1 + n, None, False
        if base.startswith("vmov") and op_str.count(",") >= 3:
            return 2, 2, None, False
        return 1, 1, None, False
    return 1, 1, None, False


_TABLE_NOTE = {"v6m": "ARM DDI 0484C Table 3.1", "m3": "ARM DDI 0337I Table 3.1",
               "m4": "ARM DDI 0439B Tables 3.1, 7.1"}
