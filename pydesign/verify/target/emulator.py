"""The unicorn emulator running a cross-built image with exact instruction
counts and cycle estimates.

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
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ...errors import DesignError
from .build import (BUF_BASE, BUF_SIZE, FLASH_BASE, FLASH_SIZE, RAM_BASE, RAM_SIZE, STACK_TOP, STOP_ADDR, Cpu,
                    emulator_missing)
from .cycles import insn_cycles
from .elf import Elf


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
