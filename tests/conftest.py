"""Shared fixtures and the test tiers.

Layout of ``tests/`` (no test module imports another test module; a test
in ``test_api.py`` checks it):

* ``test_*.py``: test modules, collected by pytest.
* ``conftest.py`` (this file): pytest fixtures shared by several modules
  and the ``slow`` tier.
* helper modules, plain Python imported by tests and ``bench/``:
  ``synthetic.py`` (synthetic and real pipeline results for emit / check /
  target), ``rel_common.py`` (tool probes, C drivers, worst-case inputs of
  the reliability tier), ``corpus.py`` (the seeded random design files).

Tiers: ``pytest -m "not slow"`` (``make test-quick``) is the quick loop;
``make test`` runs everything. A module is slow when it needs
long solver runs (polytope bounds, sweeps), fuzzing, sanitizer builds,
emulation or a wheel / CMake build; the list is kept here, in one place,
so test modules need no marker boilerplate (a module may also mark a
single test ``@pytest.mark.slow``).
"""
from __future__ import annotations

from pathlib import Path

import pytest

SLOW_MODULES = frozenset({
    "test_rel_bounds",       # worst-case input search over long horizons
    "test_rel_corpus",       # the random-model corpus through the pipeline
    "test_rel_fuzz",         # libFuzzer runs (10 s per target locally, 60 s in CI)
    "test_rel_interrupt",    # signals at random moments of real runs
    "test_rel_primitives",   # hypothesis against the C runtime, sanitizer builds
    "test_rel_sanitizers",   # ASan/UBSan builds of generated observers
    "test_polytope",         # invariant-polytope bounds (minutes)
    "test_sweep",            # quantization / speed sweeps
    "test_target",           # cross builds and emulated processor-in-the-loop
    "test_wheel",            # wheel build + fresh venv
    "test_cmake",            # CMake parent projects (host + arm-none-eabi)
})

# Single long tests of otherwise quick modules (measured 2026-12-16, 2 cores
# shared, load ~5: 40-100 s each).
SLOW_TESTS = frozenset({
    "test_paper.py::test_cli_table1_errors",
    "test_paper.py::test_cli_toy",
    "test_paper.py::test_table1_ratios_come_from_the_generated_c",
    "test_pipeline.py::test_float_observer_unbiased_fuser_and_zoh_of_ode_is_biased",
    "test_identify.py::test_auto_picks_two_nodes",
})


def pytest_collection_modifyitems(config, items):
    slow = pytest.mark.slow
    for item in items:
        path = Path(str(item.fspath))
        if path.stem in SLOW_MODULES or f"{path.name}::{item.originalname}" in SLOW_TESTS:
            item.add_marker(slow)


@pytest.fixture(scope="session")
def emitted(tmp_path_factory):
    """variant name (``synthetic.VARIANTS``) -> emitted folder (emitted once
    per session)."""
    from pydesign.codegen import emit
    from synthetic import VARIANTS, synthetic_result

    cache = {}

    def get(name: str) -> Path:
        if name not in cache:
            cache[name] = emit.write(synthetic_result(**VARIANTS[name]),
                                     tmp_path_factory.mktemp(name) / "out")
        return cache[name]
    return get
