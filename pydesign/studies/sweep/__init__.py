"""Quantization sweep (issue 4): the paper's gain / quantization trade-off,
measured and certified. See :mod:`.engine` for the method.

Modules, one concept each:

* :mod:`.engine` -- the method and the orchestration (:func:`run_sweep`,
  executors),
* :mod:`.grid` -- what is swept (:class:`Grid`) and the result row fields,
* :mod:`.datasets` -- simulated data sets (the plant of ``studies/plant.py``
  under a thermostat) and logs as trajectories,
* :mod:`.batch` -- the bit-exact batch simulation of the observer,
* :mod:`.points` -- per-point design / quantization / certification and
  measurement; its worker tasks :func:`design_group` and :func:`run_chunk`
  live here so Dask and process pools pickle them by module path,
* :mod:`.recommend` -- configurations, the recommendation, its error budget
  and its re-simulation through the generated C,
* :mod:`.report` -- ``results.csv`` / ``results.json`` /
  ``recommended.toml`` and the HTML report,
* :mod:`.figures` -- the trajectory figures,
* :mod:`.command` -- the ``pydesign sweep`` handler.
"""
from __future__ import annotations

from .command import cli_sweep, summary_table
from .batch import simulate_batch
from .datasets import exact_plant_error, int_inputs, make_trajectories, simulate_plant
from .engine import SweepResult, run_sweep
from .grid import DITHER_MIN, FIELDS, REALIZATIONS, ROUNDOFF_FACTOR, Grid
from .points import build_point, design_group, noise_gain_per_mode, quantize_only, quantize_point
from .recommend import CONFIG_KEYS, recommend, verify_recommendation
from .report import build_report, comparable, results_doc, write_outputs

__all__ = ["CONFIG_KEYS", "DITHER_MIN", "FIELDS", "REALIZATIONS", "ROUNDOFF_FACTOR", "Grid", "SweepResult",
           "build_point", "build_report", "cli_sweep", "comparable", "design_group", "exact_plant_error", "int_inputs",
           "make_trajectories", "noise_gain_per_mode", "quantize_only", "quantize_point", "recommend", "results_doc",
           "run_sweep", "simulate_batch", "simulate_plant", "summary_table", "verify_recommendation",
           "write_outputs"]
