"""Where the Jinja2 templates, the C runtime and the examples live.

In the repository they are the top-level ``templates/``, ``c_runtime/``
and ``examples/`` folders; an installed wheel carries them as the data
packages ``pydesign._templates``, ``pydesign._c_runtime`` and
``pydesign._examples`` (``pyproject.toml`` maps the folders there), so a
non-editable install finds them too. Nothing else in pydesign locates
files relative to its own source.
"""
from __future__ import annotations

from pathlib import Path


def _locate(package_dir: str, repo_dir: str) -> Path:
    here = Path(__file__).resolve().parent
    for p in (here / package_dir, here.parent / repo_dir):  # wheel, then source tree
        if p.is_dir():
            return p
    raise FileNotFoundError(f"pydesign installation is incomplete: {repo_dir}/ not found")


def templates_dir() -> Path:
    """Folder of the ``*.j2`` C templates."""
    return _locate("_templates", "templates")


def runtime_dir() -> Path:
    """Folder of the hand-written C runtime (``pd_fixed.h`` ...)."""
    return _locate("_c_runtime", "c_runtime")


def examples_dir() -> Path:
    """Folder of the example design files (``fuser.toml``, ``toy.toml``,
    ``fuser_identified.toml``) and their logs (``data/*.csv``)."""
    return _locate("_examples", "examples")


def example(name: str) -> Path:
    """An example file, e.g. ``example("fuser.toml")`` or
    ``example("data/public_set3.csv")``."""
    return examples_dir() / name


def example_logs(pattern: str) -> list[Path]:
    """Bundled logs matching a glob, sorted (``"public_set*.csv"``)."""
    return sorted((examples_dir() / "data").glob(pattern))
