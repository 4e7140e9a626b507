"""Processor-in-the-loop (PIL): the emulated observer run against the host
reference, bit for bit, and the trajectories used to cost a step."""
from __future__ import annotations

import struct

import numpy as np

from ...errors import DesignError
from .build import STACK_PROBE, STACK_TOP, TargetBuild
from .emulator import Emulator, StepCost


class PilObserver:
    """The cross-compiled observer in the emulator (processor in the loop).

    Same interface as :class:`pydesign.verify.check.HostObserver`: ``run`` makes
    ONE emulator call for a whole trajectory (the harness's ``<prefix>_run``
    on the target) and returns (est, x_final, sat_count, status) -- for the
    float32 backend (est float32, x_final float32, 0, status)."""

    def __init__(self, tb: TargetBuild):
        if tb.elf is None:
            raise DesignError("build without harness: no PIL image")
        self.tb, self.artifact, self.prefix = tb, tb.artifact, tb.prefix
        self.emu = Emulator(tb.elf, tb.cpu)
        self.n_states, self.n_inputs = self.artifact.n_states, self.artifact.n_inputs
        self.fixed = tb.backend == "fixed"
        self.dtype = np.dtype("<f8") if tb.backend == "double" else np.dtype("<f4")
        self.esize = 4 if self.fixed else self.dtype.itemsize
        img = self.emu.elf
        sym = img.symbol("pd_target_state_size")
        sec = next(s for s in img.sections if s.alloc and s.addr <= sym.value < s.addr + s.size)
        self.state_size = struct.unpack_from("<I", img.section_bytes(sec), sym.value - sec.addr)[0]

    def _prepare(self, y0, modes, u, y):
        from ...core.fixedpoint import INT32_MAX, INT32_MIN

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
        n_modes = self.artifact.n_modes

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
def pil_check(tb: TargetBuild, out_dir, n_random: int = 10000, seed: int = 0, host=None):
    """Target == host C == Python model over ``n_random`` random steps
    (``check.random_trajectories``: mode switching, range ends, int32
    extremes, held extremes, invalid modes; the float backends:
    ``check.real_trajectories``, bit for bit against the numpy reference).
    ``host``: a HostObserver to compare with too (built here when None).
    Returns a :class:`pydesign.verify.check.CheckReport` (``target`` = the CPU)."""
    from ..check import CheckReport, HostObserver, compare, random_trajectories, real_trajectories, \
        reference_real
    from ...core.reference import run_fixed

    art = tb.artifact
    pil = PilObserver(tb)
    host = host or HostObserver(out_dir)
    cpu = tb.cpu.name
    if tb.backend == "fixed":
        q = art.quantized()
        trajs = random_trajectories(art, n_random, seed)
        steps, mism, first, sats = compare([pil, host], lambda *t: run_fixed(q, *t), trajs)
        what = f"target == host C == Python model ({sats} saturations)"
    else:
        trajs = real_trajectories(art, n_random, seed, pil.dtype.type)
        steps, mism, first, sats = compare([pil, host], reference_real(art), trajs, fixed=False)
        what = "target == host C == numpy reference, bit for bit"
    kind = "" if tb.backend == "fixed" else f" {tb.backend}"
    verdict = (f"PASS: {cpu}: {steps}{kind} steps in {len(trajs)} trajectories, {what}") if not mism else \
        f"FAIL: {cpu}: {mism} mismatches in {steps} steps, first at step {first}"
    return CheckReport(steps=steps, trajectories=len(trajs), mismatches=mism, first_mismatch=first,
                       saturations=sats, verdict=verdict, target=cpu, backend=tb.backend)


# ------------------------------------------------------------------ CLI
def macs_per_step(art) -> dict:
    """Multiply-accumulates per step from the artifact: ``dense`` = n * nv,
    ``union`` = coefficients non-zero in some mode (what the generated step
    multiplies), ``per_mode`` = non-zero coefficients of each mode,
    ``max`` = the largest of those (the lower bound of the worst mode)."""
    qd = art.doc["quantized"]
    # the innovation form (scaling "split") stores and multiplies its own
    # mantissa table; ``coef`` is then the equivalent table on [x, u, y, a]
    coef = np.array(qd["split_coef"]) if "split_coef" in qd else np.array([md.coef for md in art.modes])
    nz = coef != 0
    per_mode = [int(m.sum()) for m in nz]
    return {"dense": int(coef.shape[1] * coef.shape[2]), "union": int(nz.any(axis=0).sum()),
            "per_mode": per_mode, "max": max(per_mode), "min": min(per_mode)}


def cost_trajectory(art, n_steps: int = 500, seed: int = 1, real=None):
    """A deterministic in-range trajectory cycling through every mode (for
    instruction counts; no saturation, no invalid modes). ``real``: a numpy
    float type for the float backends (physical units)."""
    from ..check import random_trajectories, real_trajectories

    M = art.n_modes
    if real is None:
        y0, modes, u, y = random_trajectories(art, n_steps * 3, seed)[0]
    else:
        y0, modes, u, y = real_trajectories(art, n_steps * 3, seed, real)[0]
    modes = (np.arange(n_steps) // 7) % M
    return y0, modes, u[:n_steps], y[:n_steps]


def saturating_trajectory(art, hold: int = 150):
    """A fixed-point trajectory that drives rows into saturation (their
    clamping path): every sign combination of the inputs and the sensor at
    the int32 extremes, each held ``hold`` steps (the states need time to
    run into their limits), the modes cycling every 5 steps."""
    M = art.n_modes
    nu = art.n_inputs
    hi, lo = (1 << 31) - 1, -(1 << 31)
    y, u = [], []
    for combo in range(1 << (nu + 1)):
        signs = [(combo >> b) & 1 for b in range(nu + 1)]
        y += [hi if signs[0] else lo] * hold
        u += [[hi if sg else lo for sg in signs[1:]]] * hold
    n = len(y)
    modes = (np.arange(n) // 5) % M
    return int(hi), modes, np.array(u, dtype=np.int64).reshape(n, nu), np.array(y, dtype=np.int64)
