"""Quantization sweep (issue 4): the paper's gain / quantization trade-off,
measured and certified. See :mod:`.engine` for the method.

Modules, one concept each:

* :mod:`.engine` -- the grid, per-point design / quantization /
  certification, the bit-exact batch simulation and the orchestration
  (:func:`run_sweep`; its worker task :func:`run_chunk` lives here so Dask
  and process pools pickle it by module path),
* :mod:`.recommend` -- configurations, the recommendation, its error budget
  and its re-simulation through the generated C,
* :mod:`.report` -- ``results.csv`` / ``results.json`` /
  ``recommended.toml`` and the HTML report,
* :mod:`.figures` -- the trajectory figures,
* :mod:`.command` -- the ``pydesign sweep`` handler.
"""
from __future__ import annotations

from .command import cli_sweep, summary_table
from .engine import (DITHER_MIN, FIELDS, REALIZATIONS, ROUNDOFF_FACTOR, Grid,
                     SweepResult, build_point, design_group, int_inputs, make_trajectories,
                     noise_gain_per_mode, quantize_point, run_sweep, simulate_batch, simulate_plant)
from .recommend import CONFIG_KEYS, recommend, verify_recommendation
from .report import build_report, comparable, results_doc, write_outputs

__all__ = ["CONFIG_KEYS", "DITHER_MIN", "FIELDS", "REALIZATIONS", "ROUNDOFF_FACTOR", "Grid", "SweepResult",
           "build_point", "build_report", "cli_sweep", "comparable", "design_group", "int_inputs",
           "make_trajectories", "noise_gain_per_mode", "quantize_point", "recommend", "results_doc",
           "run_sweep", "simulate_batch", "simulate_plant", "summary_table", "verify_recommendation",
           "write_outputs"]
