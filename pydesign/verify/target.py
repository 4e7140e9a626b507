"""On the real instruction set: Cortex-M cross-build, ELF loading, emulated
processor-in-the-loop (PIL), exact instruction counts, cycle estimates and
the size report (``pydesign target-report``).

Cross-build
    ``arm-none-eabi-gcc`` (Debian ``gcc-arm-none-eabi``), freestanding C99
    with the host's strict warning flags (``check.STRICT_FLAGS``) plus
    ``-ffreestanding -fstack-usage``; floating-point contraction off
    (``-ffp-contract=off``) for the float32 backend. The emulator image
    links the observer, the trajectory harness and libgcc with a small
    generated linker script: flash at 0x00000000, RAM at 0x20000000.

Emulator: unicorn (PyPI ``unicorn`` 2.1.x, QEMU's TCG in-process), chosen
    over ``qemu-system-arm`` because it runs inside the test process: one
    call maps memory, loads the ELF's sections, sets r0-r3 / s0-s15, sp and
    lr (= a stop address) and runs a whole trajectory; a block hook with
    capstone counts executed instructions exactly. unicorn has no Cortex-M0+
    model: the M0 model runs the same ARMv6-M instruction set (it rejects
    ARMv7-M instructions, so a wrong -mcpu is caught; the M3 model rejects
    FPU instructions). The Cortex-M4 model executes the FPv4-SP
    instructions (QEMU softfloat, IEEE-exact), so the float32 backend is
    checked on the target too. (unicorn 2.1 quirk: with UC_MODE_MCLASS it
    always emulates a Cortex-M33 and ignores the model; we open the engine
    in plain Thumb mode and select the M-profile model, and check it.)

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

import atexit
import re
import shutil
import struct
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DesignError

CROSS_CC = "arm-none-eabi-gcc"
FLASH_BASE, FLASH_SIZE = 0x00000000, 0x00100000
RAM_BASE, RAM_SIZE = 0x20000000, 0x00100000
BUF_BASE, BUF_SIZE = 0x60000000, 0x01000000      # trajectory buffers (harness I/O)
STOP_ADDR = 0x1FFF0000                            # lr target; mapped, never executed
STACK_TOP = RAM_BASE + RAM_SIZE
STACK_PROBE = 0x4000                              # bytes painted below sp for the high-water mark
SOFT_FLOAT_RE = re.compile(
    r"^(__aeabi_[fd]\w*|__aeabi_\w*2[fd]\w*|__aeabi_[a-z0-9]*(f2|d2)\w*|"
    r"__(add|sub|mul|div|neg|cmp|eq|ne|lt|le|gt|ge|un)[sd]f[23]|__float\w+|__fix\w+|__extendsfdf2|__truncdfsf2)$")


@dataclass(frozen=True)
class Cpu:
    """One cross target: gcc flags, unicorn model, cycle table family."""

    name: str
    flags: tuple
    uc_model: str          # attribute of unicorn.arm_const
    family: str            # "v6m" (M0+), "m3", "m4"
    fpu: bool = False

    @property
    def arch_note(self) -> str:
        return {"v6m": "ARMv6-M", "m3": "ARMv7-M", "m4": "ARMv7E-M"}[self.family] + \
            (" + FPv4-SP (hard-float ABI)" if self.fpu else " (soft-float ABI)")


CPUS = {
    "cortex-m0plus": Cpu("cortex-m0plus", ("-mcpu=cortex-m0plus", "-mthumb", "-mfloat-abi=soft"),
                         "UC_CPU_ARM_CORTEX_M0", "v6m"),
    "cortex-m3": Cpu("cortex-m3", ("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft"),
                     "UC_CPU_ARM_CORTEX_M3", "m3"),
    "cortex-m4": Cpu("cortex-m4", ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft"),
                     "UC_CPU_ARM_CORTEX_M4", "m4"),
    "cortex-m4f": Cpu("cortex-m4f", ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"),
                      "UC_CPU_ARM_CORTEX_M4", "m4", fpu=True),
}
FIXED_CPUS = ("cortex-m0plus", "cortex-m3", "cortex-m4")
CPU_ALIASES = {"m0+": "cortex-m0plus", "m0plus": "cortex-m0plus", "cortex-m0+": "cortex-m0plus",
               "m3": "cortex-m3", "m4": "cortex-m4", "m4f": "cortex-m4f"}


def get_cpu(name: str) -> Cpu:
    key = CPU_ALIASES.get(name.lower(), name.lower())
    if key not in CPUS:
        raise DesignError(f"unknown CPU {name!r}; choose one of {', '.join(CPUS)}")
    return CPUS[key]


# ------------------------------------------------------------ availability
def toolchain_missing() -> str | None:
    """None if the cross compiler is usable, else the reason."""
    if not shutil.which(CROSS_CC):
        return f"{CROSS_CC} not installed (Debian package gcc-arm-none-eabi)"
    for tool in ("arm-none-eabi-nm", "arm-none-eabi-size"):
        if not shutil.which(tool):
            return f"{tool} not installed (Debian package binutils-arm-none-eabi)"
    return None


def emulator_missing() -> str | None:
    """None if unicorn and capstone import, else the reason."""
    try:
        import capstone  # noqa: F401
        import unicorn  # noqa: F401
    except ImportError as e:
        return f"emulator not available: {e} (pip install unicorn capstone)"
    return None


# --------------------------------------------------------------- ELF file
@dataclass(frozen=True)
class Section:
    name: str
    type: int
    flags: int
    addr: int
    offset: int
    size: int

    @property
    def alloc(self) -> bool:
        return bool(self.flags & 0x2)

    @property
    def nobits(self) -> bool:
        return self.type == 8


@dataclass(frozen=True)
class Symbol:
    name: str
    value: int
    size: int
    kind: int       # STT_*: 1 object, 2 func
    bind: int       # STB_*: 0 local, 1 global, 2 weak
    shndx: int


class Elf:
    """Minimal little-endian ELF32 reader (sections and symbols): all the
    loader and the size report need, no extra dependency."""

    def __init__(self, path):
        self.path = Path(path)
        self.data = self.path.read_bytes()
        d = self.data
        if d[:4] != b"\x7fELF" or d[4] != 1 or d[5] != 1:
            raise DesignError(f"{path}: not a little-endian ELF32 file")
        self.machine = struct.unpack_from("<H", d, 18)[0]
        self.entry = struct.unpack_from("<I", d, 24)[0]
        shoff = struct.unpack_from("<I", d, 32)[0]
        shentsize, shnum, shstrndx = struct.unpack_from("<HHH", d, 46)
        raw = [struct.unpack_from("<10I", d, shoff + i * shentsize) for i in range(shnum)]
        strtab = raw[shstrndx]
        names = d[strtab[4]:strtab[4] + strtab[5]]

        def cstr(tab: bytes, off: int) -> str:
            return tab[off:tab.index(b"\0", off)].decode("ascii", "replace")
        self.sections = [Section(cstr(names, r[0]), r[1], r[2], r[3], r[4], r[5]) for r in raw]
        self.symbols: list[Symbol] = []
        for r in raw:
            if r[1] != 2:   # SHT_SYMTAB
                continue
            link = raw[r[6]]
            stab = d[link[4]:link[4] + link[5]]
            for k in range(r[5] // 16):
                nm, val, sz, info, _other, shn = struct.unpack_from("<IIIBBH", d, r[4] + 16 * k)
                if nm:
                    self.symbols.append(Symbol(cstr(stab, nm), val, sz, info & 0xF, info >> 4, shn))

    def symbol(self, name: str) -> Symbol:
        for s in self.symbols:
            if s.name == name and s.shndx != 0:
                return s
        raise DesignError(f"{self.path.name}: no symbol {name!r}")

    def section_bytes(self, sec: Section) -> bytes:
        return b"\0" * sec.size if sec.nobits else self.data[sec.offset:sec.offset + sec.size]

    def alloc_sections(self):
        return [s for s in self.sections if s.alloc and s.size]


# ------------------------------------------------------------- cross build
LINKER_SCRIPT = f"""/* pydesign emulator image: flash + RAM (generated by pydesign.verify.target) */
ENTRY(pd_target_entry)
MEMORY
{{
  FLASH (rx) : ORIGIN = {FLASH_BASE:#010x}, LENGTH = {FLASH_SIZE:#x}
  RAM (rwx)  : ORIGIN = {RAM_BASE:#010x}, LENGTH = {RAM_SIZE - STACK_PROBE - 0x10000:#x}
}}
SECTIONS
{{
  .text : {{ KEEP(*(.text.pd_target_entry)) *(.text .text.*) }} > FLASH
  .rodata : {{ *(.rodata .rodata.*) }} > FLASH
  .ARM.exidx : {{ *(.ARM.exidx*) }} > FLASH
  .data : {{ *(.data .data.*) }} > RAM AT > FLASH
  .bss (NOLOAD) : {{ *(.bss .bss.* COMMON) }} > RAM
}}
"""

ENTRY_C = """/* pd_target_entry: keeps the image's entry symbol; never called. */
void pd_target_entry(void);
void pd_target_entry(void)
{
}
"""


def cross_flags(cpu: Cpu, backend: str = "fixed", opt: str = "-O2") -> list[str]:
    """Compiler flags of the cross-build (the CMake toolchain uses the same)."""
    from .check import STRICT_FLAGS

    flags = [f for f in STRICT_FLAGS if not f.startswith("-O")] + [opt]
    flags += list(cpu.flags) + ["-ffreestanding", "-fno-common", "-ffunction-sections",
                                "-fdata-sections", "-fstack-usage"]
    if backend != "fixed":
        flags.append("-ffp-contract=off")
    return flags


def _run(cmd, what: str) -> str:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        from .check import CompileError

        first = next((ln for ln in r.stderr.splitlines() if "error" in ln), r.stderr.strip()[:300])
        raise CompileError(f"{what} failed: {first}", r.stderr)
    return r.stdout


@dataclass(frozen=True)
class TargetBuild:
    """Result of :func:`build`.

    cpu : Cpu.  backend : "fixed" | "float32" | "double" (the last one:
    the bench-only straightforward implementation).
    obj : the observer object file alone (size report, external symbols).
    su : its ``-fstack-usage`` file.  elf : the emulator image (observer,
    harness, libgcc) or None.  fw_elf : the observer linked alone with
    libgcc (``--gc-sections``, entry = step): flash of what a firmware gets.
    prefix, doc : from ``design.json``.
    """

    cpu: Cpu
    backend: str
    obj: Path
    su: Path
    elf: Path | None
    fw_elf: Path
    prefix: str
    doc: dict
    work: Path


def _libgcc(cpu: Cpu) -> Path:
    out = subprocess.run([CROSS_CC, *cpu.flags, "-print-libgcc-file-name"], capture_output=True,
                         text=True).stdout.strip()
    return Path(out)


def build(out_dir, cpu, work_dir=None, opt: str = "-O2", harness: bool = True, extra_flags=()) -> TargetBuild:
    """Cross-compile an emitted folder (any backend) for ``cpu`` (name or
    :class:`Cpu`): the observer object, the firmware-size image and, with
    ``harness``, the PIL image. ``extra_flags`` go to the compiler (e.g.
    ``-DPD_SPLIT_MUL=0``). Fails with ``CompileError``."""
    from .check import load_design
    from ..codegen.emit import render_template

    reason = toolchain_missing()
    if reason:
        raise DesignError(reason)
    cpu = get_cpu(cpu) if isinstance(cpu, str) else cpu
    out_dir = Path(out_dir).resolve()
    doc = load_design(out_dir)
    p = doc["prefix"]
    backend = doc.get("backend", "fixed")
    if work_dir:
        work = Path(work_dir)
        work.mkdir(parents=True, exist_ok=True)
    else:                                   # a private folder, removed at exit
        work = Path(tempfile.mkdtemp(prefix=f"pydesign-{cpu.name}-"))
        atexit.register(shutil.rmtree, work, True)
    src = out_dir / doc["files"]["source"]
    flags = cross_flags(cpu, backend, opt) + list(extra_flags)
    inc = [f"-I{out_dir}", f"-I{src.parent}"]
    obj = work / f"{src.stem}.o"
    _run([CROSS_CC, *flags, *inc, "-c", src, "-o", obj], f"cross-compiling {src.name} for {cpu.name}")
    su = obj.with_suffix(".su")
    libgcc = _libgcc(cpu)
    link = [CROSS_CC, *cpu.flags, "-nostdlib", "-nostartfiles", "-Wl,--gc-sections"]
    fw_elf = work / f"{src.stem}_fw.elf"
    _run([*link, f"-Wl,-e,{p}_step", f"-Wl,-u,{p}_init", f"-Wl,-u,{p}_estimate",
          f"-Wl,-T,{_write(work / 'link.ld', LINKER_SCRIPT)}", obj, _write(work / "entry.c", ENTRY_C),
          libgcc, "-o", fw_elf], f"linking {src.stem} for {cpu.name}")
    elf = None
    if harness:
        nu = len(doc["inputs"])
        if backend == "fixed":
            htext = render_template("trajectory.c.j2", {"prefix": p, "header": doc["files"]["header"], "nu": nu})
        else:
            htext = render_template("trajectory_f32.c.j2", {"prefix": p, "header": doc["files"]["header"],
                                                           "nu": nu, "real": _real_type(backend)})
        htext += (f"\nconst uint32_t pd_target_state_size = (uint32_t)sizeof({p}_state_t);\n"
                  "extern const uint32_t pd_target_state_size;\n")
        hsrc = _write(work / "harness.c", "#include <stdint.h>\n" + htext)
        hobj = work / "harness.o"
        _run([CROSS_CC, *flags, *inc, "-c", hsrc, "-o", hobj], f"cross-compiling the harness for {cpu.name}")
        eobj = work / "entry.o"
        _run([CROSS_CC, *flags, "-c", work / "entry.c", "-o", eobj], "cross-compiling the entry stub")
        elf = work / f"{src.stem}_pil.elf"
        _run([*link, f"-Wl,-u,{p}_run", "-Wl,-u,pd_target_state_size", f"-Wl,-T,{work / 'link.ld'}",
              eobj, obj, hobj, libgcc, "-o", elf], f"linking the PIL image for {cpu.name}")
    return TargetBuild(cpu=cpu, backend=backend, obj=obj, su=su, elf=elf, fw_elf=fw_elf, prefix=p,
                       doc=doc, work=work)


def _real_type(backend: str) -> str:
    return "double" if backend == "double" else "float"


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="ascii")
    return path


# ------------------------------------------------------------ size report
@dataclass(frozen=True)
class SizeReport:
    """Flash/RAM/stack/external symbols of one cross-built observer.

    text, rodata, data, bss : bytes of the observer object (all its
    sections of that kind; ``-ffunction-sections``).
    flash : text + rodata + data (initialised data is stored in flash too).
    flash_linked : flash of the observer linked alone with the libgcc
        helpers it needs (``--gc-sections``).
    ram : data + bss (static RAM; the observer has none).
    state_size : sizeof(<prefix>_state_t), read from the PIL image (None
        without it).
    stack_step : ``-fstack-usage`` of ``<prefix>_step`` [bytes] and its
        qualifier (static / dynamic / bounded); libgcc callees not included.
    stack_measured : high-water mark of one emulated step, callees included
        (None when not measured).
    externals : undefined symbols of the object (``arm-none-eabi-nm -u``).
    soft_float : the soft-float helpers among them (must be empty for the
        fixed-point build).
    functions : {symbol: size} of the object's functions.
    """

    cpu: str
    backend: str
    text: int
    rodata: int
    data: int
    bss: int
    flash_linked: int
    state_size: int | None
    stack_step: int | None
    stack_qualifier: str
    externals: tuple
    soft_float: tuple
    functions: dict = field(default_factory=dict)
    stack_measured: int | None = None
    size_berkeley: str = ""

    @property
    def flash(self) -> int:
        return self.text + self.rodata + self.data

    @property
    def ram(self) -> int:
        return self.data + self.bss

    def lines(self) -> list[str]:
        st = "n/a" if self.state_size is None else f"{self.state_size} B"
        meas = "" if self.stack_measured is None else \
            f", emulated: {self.stack_measured} B written (callees included)"
        return [
            f"cpu        : {self.cpu} ({CPUS[self.cpu].arch_note}), backend {self.backend}",
            f"flash      : {self.flash} B (text {self.text} + rodata {self.rodata} + data {self.data}); "
            f"linked with libgcc helpers: {self.flash_linked} B",
            f"ram        : {self.ram} B static (data {self.data} + bss {self.bss}); state struct {st}",
            f"stack      : step {self.stack_step} B ({self.stack_qualifier}, -fstack-usage){meas}",
            "externals  : " + (", ".join(self.externals) if self.externals else "none"),
            "soft-float : " + (", ".join(self.soft_float) if self.soft_float else "none"),
        ]


def _section_sizes(elf: Elf) -> dict:
    out = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    for s in elf.sections:
        if not s.alloc or not s.size:
            continue
        n = s.name
        if n.startswith(".text"):
            out["text"] += s.size
        elif n.startswith(".rodata"):
            out["rodata"] += s.size
        elif n.startswith(".data"):
            out["data"] += s.size
        elif n.startswith(".bss") or n == "COMMON":
            out["bss"] += s.size
        else:
            out["text"] += s.size       # .ARM.exidx and the like live in flash
    return out


def _stack_usage(su: Path, func: str) -> tuple[int | None, str]:
    if not su.is_file():
        return None, "no .su file"
    for line in su.read_text().splitlines():
        parts = line.split("\t")
        if len(parts) >= 3 and parts[0].rsplit(":", 1)[-1] == func:
            return int(parts[1]), parts[2]
    return None, "not listed"


def externals(obj: Path) -> list[str]:
    """Undefined symbols of an object (``arm-none-eabi-nm -u``)."""
    out = _run(["arm-none-eabi-nm", "-u", obj], f"nm -u {obj.name}")
    return sorted({ln.split()[-1] for ln in out.splitlines() if ln.strip()})


def size_report(tb: TargetBuild, measure_stack: bool = True) -> SizeReport:
    """Size report of a :class:`TargetBuild` (object, linked firmware, PIL image)."""
    objelf = Elf(tb.obj)
    sizes = _section_sizes(objelf)
    fw = Elf(tb.fw_elf)
    keep = {".text", ".rodata", ".data", ".ARM.exidx"}
    flash_linked = sum(s.size for s in fw.sections if s.alloc and s.name in keep)
    ext = externals(tb.obj)
    soft = [e for e in ext if SOFT_FLOAT_RE.match(e)]
    funcs = {s.name: s.size for s in objelf.symbols if s.kind == 2}
    stack, qual = _stack_usage(tb.su, f"{tb.prefix}_step")
    state = None
    measured = None
    if tb.elf is not None:
        img = Elf(tb.elf)
        sym = img.symbol("pd_target_state_size")
        sec = next(s for s in img.sections if s.addr <= sym.value < s.addr + s.size and s.alloc)
        state = struct.unpack_from("<I", img.section_bytes(sec), sym.value - sec.addr)[0]
        if measure_stack and emulator_missing() is None:
            measured = PilObserver(tb).measure_step_stack()
    berk = _run(["arm-none-eabi-size", tb.obj], "arm-none-eabi-size").strip()
    return SizeReport(cpu=tb.cpu.name, backend=tb.backend, text=sizes["text"], rodata=sizes["rodata"],
                      data=sizes["data"], bss=sizes["bss"], flash_linked=flash_linked, state_size=state,
                      stack_step=stack, stack_qualifier=qual, externals=tuple(ext), soft_float=tuple(soft),
                      functions=funcs, stack_measured=measured, size_berkeley=berk)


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


# -------------------------------------------------------------- emulator
class Emulator:
    """One unicorn instance with an ELF image loaded.

    ``call(func, *args)`` runs a function until it returns to the stop
    address: integer args in r0-r3 (more on the stack), float args (with
    ``fargs``, hard-float ABI) in s0-s15. With ``count=True`` every executed
    instruction is counted (block hook + capstone, cached per block)."""

    def __init__(self, elf_path, cpu: Cpu):
        reason = emulator_missing()
        if reason:
            raise DesignError(reason)
        import capstone
        import unicorn
        from unicorn import arm_const as A

        self.A, self.cpu = A, cpu
        self.elf = Elf(elf_path)
        # UC_MODE_THUMB without UC_MODE_MCLASS: with MCLASS, unicorn 2.1
        # forces the Cortex-M33 whatever ctl_set_cpu_model says (qemu/target/
        # arm/cpu.c, cpu_arm_init); the model alone selects the M profile.
        uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB)
        uc.ctl_set_cpu_model(getattr(A, cpu.uc_model))
        if uc.ctl_get_cpu_model() != getattr(A, cpu.uc_model):
            raise DesignError(f"unicorn did not select the {cpu.uc_model} model")
        uc.mem_map(FLASH_BASE, FLASH_SIZE)
        uc.mem_map(RAM_BASE, RAM_SIZE)
        uc.mem_map(BUF_BASE, BUF_SIZE)
        uc.mem_map(STOP_ADDR, 0x1000)
        for s in self.elf.alloc_sections():
            uc.mem_write(s.addr, self.elf.section_bytes(s))
        self.uc = uc
        self.cs = capstone.Cs(capstone.CS_ARCH_ARM, capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
        self._blocks: dict = {}
        self._buf_next = BUF_BASE

    # -- memory helpers
    def alloc(self, nbytes: int, align: int = 8) -> int:
        addr = (self._buf_next + align - 1) // align * align
        if addr + nbytes > BUF_BASE + BUF_SIZE:
            raise DesignError("emulator buffer region exhausted")
        self._buf_next = addr + nbytes
        return addr

    def reset_buffers(self):
        self._buf_next = BUF_BASE

    def put(self, arr: np.ndarray) -> int:
        b = np.ascontiguousarray(arr).tobytes()
        addr = self.alloc(max(len(b), 4))
        if b:
            self.uc.mem_write(addr, b)
        return addr

    def get(self, addr: int, dtype, count: int) -> np.ndarray:
        dt = np.dtype(dtype)
        return np.frombuffer(bytes(self.uc.mem_read(addr, dt.itemsize * count)), dtype=dt).copy()

    def addr(self, name: str) -> int:
        return self.elf.symbol(name).value & ~1

    # -- block decode + cycle table
    def _block(self, address: int, size: int):
        key = (address, size)
        blk = self._blocks.get(key)
        if blk is None:
            code = bytes(self.uc.mem_read(address, size))
            insns = list(self.cs.disasm(code, address))
            cmin = cmax = 0
            prev_ls = False
            branch = None
            for k, ins in enumerate(insns):
                a, b, br, ls = insn_cycles(self.cpu.family, ins.mnemonic, ins.op_str, prev_ls)
                cmin += a
                cmax += b
                prev_ls = ls
                if br is not None and k == len(insns) - 1:
                    branch = br
            last = insns[-1] if insns else None
            fall = (last.address + last.size) if last else address + size
            blk = (len(insns), cmin, cmax, branch, fall)
            self._blocks[key] = blk
        return blk

    # -- calls
    def call(self, func, args=(), fargs=(), count: bool = False, per_call_of: str | None = None,
             timeout_us: int = 0, max_insns: int = 0):
        """Run ``func`` (name or address) with integer ``args``; returns
        (r0, stats). stats = dict(insns, cycles_min, cycles_max) when
        counting, and ``per_call`` arrays for the function ``per_call_of``
        (instructions/cycles of each call of it, callees included)."""
        uc, A = self.uc, self.A
        faddr = self.addr(func) if isinstance(func, str) else func
        sp = STACK_TOP - 64
        regs = [A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3]
        args = [int(a) & 0xFFFFFFFF for a in args]
        extra = args[4:]
        if extra:
            sp -= 4 * len(extra)
            sp &= ~7
            uc.mem_write(sp, struct.pack(f"<{len(extra)}I", *extra))
        for r, v in zip(regs, args[:4]):
            uc.reg_write(r, v)
        for k, v in enumerate(fargs):
            uc.reg_write(getattr(A, f"UC_ARM_REG_S{k}"), struct.unpack("<I", struct.pack("<f", v))[0])
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_LR, STOP_ADDR | 1)
        stats = {}
        hook = None
        if count:
            st = {"n": 0, "cmin": 0, "cmax": 0, "pend": None, "in": False, "ret": None, "n0": 0,
                  "c0": 0, "c1": 0, "calls_n": [], "calls_cmin": [], "calls_cmax": []}
            target = self.addr(per_call_of) if per_call_of else None
            blockinfo = self._block

            def on_block(u, address, size, _):
                pend = st["pend"]
                if pend is not None:
                    (tk, nt), fall = pend
                    if address == fall:
                        st["cmin"] += nt[0]
                        st["cmax"] += nt[1]
                    else:
                        st["cmin"] += tk[0]
                        st["cmax"] += tk[1]
                if target is not None:
                    if st["in"] and address == st["ret"]:
                        st["calls_n"].append(st["n"] - st["n0"])
                        st["calls_cmin"].append(st["cmin"] - st["c0"])
                        st["calls_cmax"].append(st["cmax"] - st["c1"])
                        st["in"] = False
                    if not st["in"] and address == target:
                        st["in"] = True
                        st["ret"] = u.reg_read(A.UC_ARM_REG_LR) & ~1
                        st["n0"], st["c0"], st["c1"] = st["n"], st["cmin"], st["cmax"]
                n, cmin, cmax, br, fall = blockinfo(address, size)
                st["n"] += n
                st["cmin"] += cmin
                st["cmax"] += cmax
                st["pend"] = (br, fall) if br is not None else None
            import unicorn

            hook = uc.hook_add(unicorn.UC_HOOK_BLOCK, on_block)
        try:
            uc.emu_start(faddr | 1, STOP_ADDR, timeout=timeout_us, count=max_insns)
        except Exception as e:  # unicorn.UcError: a fault on the target
            pc = uc.reg_read(A.UC_ARM_REG_PC)
            raise DesignError(f"{self.cpu.name}: emulation of {func} faulted at pc={pc:#x}: {e}") from None
        finally:
            if hook is not None:
                uc.hook_del(hook)
        pc = uc.reg_read(A.UC_ARM_REG_PC)
        if pc != STOP_ADDR:
            raise DesignError(f"{self.cpu.name}: {func} did not return (pc={pc:#x}); timeout or fault")
        if count:
            if st["pend"] is not None:          # the final return is a taken branch
                (tk, _nt), _f = st["pend"]
                st["cmin"] += tk[0]
                st["cmax"] += tk[1]
                if st["in"]:
                    st["calls_n"].append(st["n"] - st["n0"])
                    st["calls_cmin"].append(st["cmin"] - st["c0"])
                    st["calls_cmax"].append(st["cmax"] - st["c1"])
            stats = {"insns": st["n"], "cycles_min": st["cmin"], "cycles_max": st["cmax"]}
            if per_call_of:
                stats["per_call"] = {"insns": np.array(st["calls_n"], dtype=np.int64),
                                     "cycles_min": np.array(st["calls_cmin"], dtype=np.int64),
                                     "cycles_max": np.array(st["calls_cmax"], dtype=np.int64)}
        return uc.reg_read(A.UC_ARM_REG_R0), stats


@dataclass(frozen=True)
class StepCost:
    """Exact instructions and estimated cycles per step call.

    insns, cycles_min, cycles_max : (N,) per call of ``<prefix>_step``
    (callees included); modes : (N,) the mode of each call."""

    cpu: str
    insns: np.ndarray
    cycles_min: np.ndarray
    cycles_max: np.ndarray
    modes: np.ndarray

    def summary(self) -> dict:
        ok = self.modes < 256
        i = self.insns[ok]
        return {"min": int(i.min()), "max": int(i.max()), "mean": float(i.mean()),
                "cycles_min": int(self.cycles_min[ok].min()), "cycles_max": int(self.cycles_max[ok].max()),
                "cycles_mean": float((self.cycles_min[ok] + self.cycles_max[ok]).mean() / 2)}


class PilObserver:
    """The cross-compiled observer in the emulator (processor in the loop).

    Same interface as :class:`pydesign.verify.check.HostObserver`: ``run`` makes
    ONE emulator call for a whole trajectory (the harness's ``<prefix>_run``
    on the target) and returns (est, x_final, sat_count, status) -- for the
    float32 backend (est float32, x_final float32, 0, status)."""

    def __init__(self, tb: TargetBuild):
        if tb.elf is None:
            raise DesignError("build without harness: no PIL image")
        self.tb, self.doc, self.prefix = tb, tb.doc, tb.prefix
        self.emu = Emulator(tb.elf, tb.cpu)
        self.n_states, self.n_inputs = len(self.doc["states"]), len(self.doc["inputs"])
        self.fixed = tb.backend == "fixed"
        self.dtype = np.dtype("<f8") if tb.backend == "double" else np.dtype("<f4")
        self.esize = 4 if self.fixed else self.dtype.itemsize
        img = self.emu.elf
        sym = img.symbol("pd_target_state_size")
        sec = next(s for s in img.sections if s.alloc and s.addr <= sym.value < s.addr + s.size)
        self.state_size = struct.unpack_from("<I", img.section_bytes(sec), sym.value - sec.addr)[0]

    def _prepare(self, y0, modes, u, y):
        from ..core.fixedpoint import INT32_MAX, INT32_MIN

        emu = self.emu
        emu.reset_buffers()
        modes = np.asarray(modes)
        N = len(modes)
        if modes.size and (modes.min() < 0 or modes.max() > 255):
            raise ValueError("modes must fit uint8_t")
        if self.fixed:
            u = np.asarray(u, dtype=np.int64).reshape(N, self.n_inputs)
            y = np.asarray(y, dtype=np.int64)
            for a in (u, y, np.asarray(y0)):
                if a.size and (a.min() < INT32_MIN or a.max() > INT32_MAX):
                    raise ValueError("inputs must be int32")
            u, y = u.astype("<i4"), y.astype("<i4")
            y0v = int(y0)
        else:
            u = np.asarray(u, dtype=self.dtype).reshape(N, self.n_inputs)
            y = np.asarray(y, dtype=self.dtype)
            y0v = emu.put(np.array([y0], dtype=self.dtype))     # passed by pointer
        s = emu.alloc(self.state_size)
        pm, pu, py = emu.put(modes.astype(np.uint8)), emu.put(u), emu.put(y)
        pe, pst = emu.alloc(self.esize * max(N, 1)), emu.alloc(4 * max(N, 1))
        return N, (s, y0v, N, pm, pu, py, pe, pst)

    def _call_run(self, args, count=False):
        return self.emu.call(f"{self.prefix}_run", args, count=count,
                             per_call_of=f"{self.prefix}_step" if count else None)

    def run(self, y0, modes, u, y):
        N, args = self._prepare(y0, modes, u, y)
        self._call_run(args)
        emu = self.emu
        s, pe, pst = args[0], args[6], args[7]
        status = emu.get(pst, "<i4", N).astype(np.int64)
        if self.fixed:
            st = emu.get(s, "<i4", self.n_states + 1)
            est = emu.get(pe, "<i4", N).astype(np.int64)
            return est, st[:self.n_states].astype(np.int64), int(np.uint32(st[self.n_states])), status
        est = emu.get(pe, self.dtype, N)
        return est, emu.get(s, self.dtype, self.n_states), 0, status

    def step_cost(self, y0, modes, u, y) -> StepCost:
        """Exact instructions (and estimated cycles) of every step call of a
        trajectory (one emulator call, counting hook on)."""
        N, args = self._prepare(y0, modes, u, y)
        _, stats = self._call_run(args, count=True)
        pc = stats["per_call"]
        if len(pc["insns"]) != N:
            raise DesignError(f"counted {len(pc['insns'])} step calls, expected {N}")
        return StepCost(cpu=self.tb.cpu.name, insns=pc["insns"], cycles_min=pc["cycles_min"],
                        cycles_max=pc["cycles_max"], modes=np.asarray(modes, dtype=np.int64))

    def measure_step_stack(self) -> int:
        """Stack high-water mark [bytes] of one step, callees included:
        paint the stack, run a one-step trajectory per mode through the
        harness, subtract the harness's own frame (measured with n = 0)."""
        emu = self.emu
        top = STACK_TOP - 64
        n_modes = len(self.doc["modes"])

        def used(modes) -> int:
            N, args = self._prepare(self._y0_default(), modes, self._u_default(len(modes)),
                                    self._y_default(len(modes)))
            emu.uc.mem_write(top - STACK_PROBE, b"\xa5" * STACK_PROBE)
            self._call_run(args)
            mem = bytes(emu.uc.mem_read(top - STACK_PROBE, STACK_PROBE))
            return next((STACK_PROBE - k for k in range(STACK_PROBE) if mem[k] != 0xA5), 0)
        base = used(np.zeros(0, dtype=np.int64))
        return max(used(np.array([k])) for k in range(n_modes)) - base

    def _y0_default(self):
        return (25 << 16) if self.fixed else 25.0

    def _u_default(self, N):
        return np.full((N, self.n_inputs), (1 << 20) if self.fixed else 1.0)

    def _y_default(self, N):
        return np.full(N, (30 << 16) if self.fixed else 30.0)


# ------------------------------------------------------------ bit-exactness
@dataclass(frozen=True)
class PilReport:
    cpu: str
    steps: int
    trajectories: int
    mismatches: int
    first_mismatch: int | None
    saturations: int
    verdict: str

    @property
    def ok(self) -> bool:
        return self.mismatches == 0


def pil_check(tb: TargetBuild, out_dir, n_random: int = 10000, seed: int = 0, host=None) -> PilReport:
    """Target == host C == Python model over ``n_random`` random steps
    (``check.random_trajectories``: mode switching, range ends, int32
    extremes, held extremes, invalid modes). ``host``: a HostObserver to
    compare with too (built here when None)."""
    from .check import HostObserver, load_quantized, random_trajectories
    from ..core.fixedpoint import UINT32_MAX
    from ..core.reference import run_fixed

    doc = tb.doc
    pil = PilObserver(tb)
    host = host or HostObserver(out_dir)
    if tb.backend != "fixed":
        return _pil_check_f32(tb, out_dir, pil, host, n_random, seed)
    q = load_quantized(out_dir)
    steps = mism = sats = 0
    first = None
    trajs = random_trajectories(doc, n_random, seed)
    for y0, modes, u, y in trajs:
        N = len(modes)
        est, xf, sat, status = pil.run(y0, modes, u, y)
        hest, hxf, hsat, hstatus = host.run(y0, modes, u, y)
        ref = run_fixed(q, y0, modes, u, y)
        bad = np.flatnonzero((est != ref.est) | (status != ref.status) | (hest != est) | (hstatus != status))
        if not (np.array_equal(xf, ref.x[N]) and np.array_equal(hxf, xf) and sat == hsat == min(ref.sat_count, UINT32_MAX)):
            bad = np.append(bad, N)
        if bad.size and first is None:
            first = steps + int(bad[0])
        mism += int(bad.size)
        steps += N
        sats += sat
    verdict = (f"PASS: {tb.cpu.name}: {steps} steps in {len(trajs)} trajectories, target == host C == "
               f"Python model ({sats} saturations)") if not mism else \
        f"FAIL: {tb.cpu.name}: {mism} mismatches in {steps} steps, first at step {first}"
    return PilReport(cpu=tb.cpu.name, steps=steps, trajectories=len(trajs), mismatches=mism,
                     first_mismatch=first, saturations=sats, verdict=verdict)


def _pil_check_f32(tb, out_dir, pil, host, n_random, seed) -> PilReport:
    from .check import _same_bits, real_trajectories
    from ..core.reference import run_real_doc

    doc = tb.doc
    steps = mism = 0
    first = None
    trajs = real_trajectories(doc, n_random, seed, pil.dtype.type)
    for y0, modes, u, y in trajs:
        N = len(modes)
        est, xf, _, status = pil.run(y0, modes, u, y)
        hest, hxf, _, hstatus = host.run(y0, modes, u, y)
        ref = run_real_doc(doc, y0, modes, u, y)
        bad = np.flatnonzero(~_same_bits(est, ref.est) | (status != ref.status) | ~_same_bits(hest, est)
                             | (hstatus != status))
        if not (_same_bits(xf, ref.x[N]).all() and _same_bits(hxf, xf).all()):
            bad = np.append(bad, N)
        if bad.size and first is None:
            first = steps + int(bad[0])
        mism += int(bad.size)
        steps += N
    verdict = (f"PASS: {tb.cpu.name}: {steps} {tb.backend} steps in {len(trajs)} trajectories, target == "
               f"host C == numpy reference, bit for bit") if not mism else \
        f"FAIL: {tb.cpu.name}: {mism} mismatches in {steps} steps, first at step {first}"
    return PilReport(cpu=tb.cpu.name, steps=steps, trajectories=len(trajs), mismatches=mism,
                     first_mismatch=first, saturations=0, verdict=verdict)


# ------------------------------------------------------------------ CLI
def macs_per_step(doc: dict) -> dict:
    """Multiply-accumulates per step from design.json: ``dense`` = n * nv,
    ``union`` = coefficients non-zero in some mode (what the generated step
    multiplies), ``per_mode`` = non-zero coefficients of each mode,
    ``max`` = the largest of those (the lower bound of the worst mode)."""
    coef = np.array([md["coef"] for md in doc["modes"]], dtype=object)
    nz = np.array([[[int(c) != 0 for c in row] for row in md["coef"]] for md in doc["modes"]])
    per_mode = [int(m.sum()) for m in nz]
    return {"dense": int(coef.shape[1] * coef.shape[2]), "union": int(nz.any(axis=0).sum()),
            "per_mode": per_mode, "max": max(per_mode), "min": min(per_mode)}


def cost_trajectory(doc: dict, n_steps: int = 500, seed: int = 1, real=None):
    """A deterministic in-range trajectory cycling through every mode (for
    instruction counts; no saturation, no invalid modes). ``real``: a numpy
    float type for the float backends (physical units)."""
    from .check import random_trajectories, real_trajectories

    M = len(doc["modes"])
    if real is None:
        y0, modes, u, y = random_trajectories(doc, n_steps * 3, seed)[0]
    else:
        y0, modes, u, y = real_trajectories(doc, n_steps * 3, seed, real)[0]
    modes = (np.arange(n_steps) // 7) % M
    return y0, modes, u[:n_steps], y[:n_steps]


def saturating_trajectory(doc: dict, hold: int = 150):
    """A fixed-point trajectory that drives rows into saturation (their
    clamping path): every sign combination of the inputs and the sensor at
    the int32 extremes, each held ``hold`` steps (the states need time to
    run into their limits), the modes cycling every 5 steps."""
    M = len(doc["modes"])
    nu = len(doc["inputs"])
    hi, lo = (1 << 31) - 1, -(1 << 31)
    y, u = [], []
    for combo in range(1 << (nu + 1)):
        signs = [(combo >> b) & 1 for b in range(nu + 1)]
        y += [hi if signs[0] else lo] * hold
        u += [[hi if sg else lo for sg in signs[1:]]] * hold
    n = len(y)
    modes = (np.arange(n) // 5) % M
    return int(hi), modes, np.array(u, dtype=np.int64).reshape(n, nu), np.array(y, dtype=np.int64)


# Project goals (issue 3 / 12): checked by target-report and bench_target.
GOAL_FLASH = 1536        # bytes, 16-bit observer, linked (every CPU)
GOAL_M0_VS_DOUBLE = 0.1


def m4_goal(macs: int) -> float:
    """The Cortex-M4 goal: instructions per step <= 1.3 x (3 x MACs) + 30."""
    return 1.3 * 3 * macs + 30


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
    return f"emulated exceeds the static frame by {measured - static} B: callees' frames (libgcc helpers)"


def report(out_dir, cpu: str, work_dir=None, pil_steps: int = 0, cost_steps: int = 300) -> list[str]:
    """Lines of ``pydesign target-report``: sizes, exact instructions per
    step over an in-range and a saturating trajectory (the worst case is
    the larger), the stack figures compared, and the project goals with
    PASS / MISS."""
    tb = build(out_dir, cpu, work_dir=work_dir, harness=emulator_missing() is None)
    rep = size_report(tb)
    lines = rep.lines()
    if tb.backend == "fixed":
        mac = macs_per_step(tb.doc)
        lines.append(f"MACs/step  : {mac['union']} multiplied (non-zero in some mode; per mode "
                     f"{mac['per_mode']}, dense {mac['dense']})")
    if tb.elf is not None:
        pil = PilObserver(tb)
        if tb.backend == "fixed":
            y0, modes, u, y = cost_trajectory(tb.doc, cost_steps)
        else:
            y0, modes, u, y = cost_trajectory(tb.doc, cost_steps, real=pil.dtype.type)
        c = pil.step_cost(y0, modes, u, y).summary()
        lines.append(f"step cost  : {c['min']}..{c['max']} instructions (exact, emulated, {cost_steps} "
                     f"in-range steps, all modes); est. {c['cycles_min']}..{c['cycles_max']} cycles "
                     f"({_TABLE_NOTE[tb.cpu.family]})")
        worst = c["max"]
        if tb.backend == "fixed":
            cs = pil.step_cost(*saturating_trajectory(tb.doc)).summary()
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
        mac = macs_per_step(tb.doc)
        if tb.cpu.name.startswith("cortex-m4"):
            b = m4_goal(mac["max"])
            goal(worst <= b, f"Cortex-M4 instr/step {worst} <= 1.3 x 3 x {mac['max']} MACs + 30 = {b:.1f} "
                             "(worst of in-range and saturating)")
        if int(tb.doc["quantized"]["coef_width"]) <= 16:
            goal(rep.flash_linked <= GOAL_FLASH, f"flash {rep.flash_linked} B (linked) <= {GOAL_FLASH} B "
                                                 "(16-bit observer)")
        if tb.cpu.family == "v6m":
            out.append(f"goal       : n/a   M0+ fixed <= {GOAL_M0_VS_DOUBLE} x double: needs the double "
                       "build of the design (bench/bench_target.py)")
    return out


_TABLE_NOTE = {"v6m": "ARM DDI 0484C Table 3.1", "m3": "ARM DDI 0337I Table 3.1",
               "m4": "ARM DDI 0439B Tables 3.1, 7.1"}


def cost_figures(out_dir, cpu: str, work_dir=None, steps: int = 300) -> dict:
    """Flash, state, stack and instructions per step of an emitted folder
    on ``cpu`` in one call (for sweeps): {"flash", "flash_linked",
    "state_size", "stack_step", "externals", "instr_min", "instr_max",
    "instr_per_step" (mean), "cycles_min", "cycles_max"}."""
    tb = build(out_dir, cpu, work_dir=work_dir)
    rep = size_report(tb, measure_stack=False)
    pil = PilObserver(tb)
    real = None if tb.backend == "fixed" else pil.dtype.type
    y0, modes, u, y = cost_trajectory(tb.doc, steps, real=real)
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
