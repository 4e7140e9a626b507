"""On the real instruction set: Cortex-M cross-build, ELF loading, emulated
processor-in-the-loop (PIL), exact instruction counts, cycle estimates and
the size report (``pydesign target-report``).

Modules, one concept each:

* :mod:`.build` -- the processor models and the ``arm-none-eabi-gcc``
  cross-build of a generated observer into an emulator image,
* :mod:`.elf` -- ELF sections / symbols and the size report,
* :mod:`.cycles` -- the published per-instruction cycle tables,
* :mod:`.emulator` -- the unicorn emulator with exact instruction counts,
* :mod:`.pil` -- processor-in-the-loop against the host reference and the
  costing trajectories,
* :mod:`.target_report` -- ``pydesign target-report`` and the project goals.
"""
from __future__ import annotations

from .build import (CPUS, FIXED_CPUS, SOFT_FLOAT_RE, Cpu, TargetBuild, build, cross_flags, emulator_missing,
                    get_cpu, toolchain_missing)
from .cycles import insn_cycles
from .elf import Elf, SizeReport, externals, size_report
from .emulator import Emulator, StepCost
from .pil import PilObserver, cost_trajectory, macs_per_step, pil_check, saturating_trajectory
from .target_report import (GOAL_FLASH, GOAL_M0_VS_DOUBLE, cli_target_report, cost_figures, m4_goal, point_goals,
                            report)

__all__ = ["CPUS", "FIXED_CPUS", "GOAL_FLASH", "GOAL_M0_VS_DOUBLE", "SOFT_FLOAT_RE", "Cpu", "Elf", "Emulator",
           "PilObserver", "SizeReport", "StepCost", "TargetBuild", "build", "cli_target_report", "cost_figures",
           "cost_trajectory", "cross_flags", "emulator_missing", "externals", "get_cpu", "insn_cycles",
           "macs_per_step", "m4_goal", "pil_check", "point_goals", "report", "saturating_trajectory", "size_report",
           "toolchain_missing"]
