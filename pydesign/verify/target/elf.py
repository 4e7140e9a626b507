"""ELF reading (sections, symbols) and the size report of a cross-built
observer: flash / RAM per section, static and measured stack, externals,
soft-float calls."""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

from ...errors import DesignError
from .build import CPUS, SOFT_FLOAT_RE, TargetBuild, _run, emulator_missing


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
            from .pil import PilObserver        # the PIL runs on this module's Elf

            measured = PilObserver(tb).measure_step_stack()
    berk = _run(["arm-none-eabi-size", tb.obj], "arm-none-eabi-size").strip()
    return SizeReport(cpu=tb.cpu.name, backend=tb.backend, text=sizes["text"], rodata=sizes["rodata"],
                      data=sizes["data"], bss=sizes["bss"], flash_linked=flash_linked, state_size=state,
                      stack_step=stack, stack_qualifier=qual, externals=tuple(ext), soft_float=tuple(soft),
                      functions=funcs, stack_measured=measured, size_berkeley=berk)
