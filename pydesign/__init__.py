"""pydesign: certified fixed-point C99 switching observers for multi-mode
thermal systems.

The public Python API (the command line, ``pydesign.cli``, calls the same
functions)::

    import pydesign
    spec = pydesign.load("examples/fuser.toml")     # path, TOML text or dict
    result = pydesign.build(spec)                     # design, quantize, certify
    out = pydesign.write(result, "build/obs")         # C99 files + design.json
    report = pydesign.check(out)                      # compiled C == integer model
    log = pydesign.load_log("log.csv", result)
    run = pydesign.simulate(result, log)              # estimate on a log

Importing ``pydesign`` loads nothing heavy: every function imports its
stage on first call, and the result types are resolved lazily.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from .errors import DesignError

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "DesignError",
    "example",
    # spec
    "load", "spec_from_systems",
    # the pipeline and its outputs
    "build", "write", "check",
    # data
    "load_log", "simulate",
    # studies
    "sweep",
    # fit: added by the fitting work (``pydesign.fit``), next to sweep
    # types (lazy)
    "Spec", "PipelineResult", "CheckReport", "Log", "Replay", "Grid", "SweepResult",
]

_LAZY = {
    "Spec": ("pydesign.core.spec", "Spec"),
    "PipelineResult": ("pydesign.core.pipeline", "PipelineResult"),
    "CheckReport": ("pydesign.verify.check", "CheckReport"),
    "Log": ("pydesign.studies.data", "Log"),
    "Replay": ("pydesign.studies.replay", "Replay"),
    "Grid": ("pydesign.studies.sweep", "Grid"),
    "SweepResult": ("pydesign.studies.sweep", "SweepResult"),
}


def __getattr__(name):  # PEP 562: the types load on first use
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'pydesign' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


def example(name: str) -> Path:
    """Path of a bundled example file (works from an installed wheel).

    Parameters
    ----------
    name : str
        Relative to the examples folder: ``"fuser.toml"``, ``"toy.toml"``,
        ``"fuser_identified.toml"``, ``"data/public_set3.csv"``, ...

    Returns
    -------
    pathlib.Path

    Raises
    ------
    DesignError
        No such example.
    """
    from .resources import example as _example

    p = _example(name)
    if not p.is_file():
        raise DesignError(f"no bundled example {name!r} (have fuser.toml, toy.toml, fuser_identified.toml, "
                          "data/*.csv)")
    return p


# ------------------------------------------------------------------ spec
def _plain(v):
    """numpy arrays / scalars inside a design dict -> lists / floats."""
    if hasattr(v, "tolist") and callable(v.tolist):
        return v.tolist()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _is_toml_text(s: str) -> bool:
    return "\n" in s or "=" in s


def _load_with_hash(source, name: str | None = None):
    """(Spec, sha256 hex, display name). The hash of a file is that of its
    bytes (as ``pydesign generate``); of text, its UTF-8 bytes; of a dict or
    a Spec, its canonical JSON."""
    from .core import spec as _spec

    if isinstance(source, _spec.Spec):
        doc = json.dumps(source.model_dump(mode="json"), sort_keys=True)
        return source, hashlib.sha256(doc.encode()).hexdigest(), name or "spec"
    if isinstance(source, dict):
        raw = _plain(source)
        sp = _spec.validate(raw, name or "<dict>")
        doc = json.dumps(sp.model_dump(mode="json"), sort_keys=True)
        return sp, hashlib.sha256(doc.encode()).hexdigest(), name or "spec"
    if isinstance(source, str) and _is_toml_text(source):
        return _spec.parse(source, name or "<text>"), hashlib.sha256(source.encode()).hexdigest(), \
            name or "spec"
    if isinstance(source, (str, Path)):
        sp, h = _spec.load(source)
        return sp, h, Path(source).name
    raise DesignError(f"cannot read a design from {type(source).__name__}: give a path, TOML text, "
                      "a dict or a pydesign.Spec")


def load(source, name: str | None = None):
    """Read and validate a design.

    Parameters
    ----------
    source : str, pathlib.Path, dict or Spec
        A design file path; TOML text (a string holding a newline or ``=``);
        the TOML's content as a dict (numpy arrays accepted where the file
        has lists, e.g. per-mode ``A`` and ``B``); or an already loaded Spec.
    name : str, optional
        Name used in error messages and the generated header.

    Returns
    -------
    Spec
        The validated, frozen design (``pydesign.core.spec.Spec``).

    Raises
    ------
    DesignError
        One line naming the key and what to fix (unknown keys with a
        did-you-mean, TOML syntax errors with the line, unit slips).
    """
    return _load_with_hash(source, name)[0]


def _system_matrices(sys_) -> tuple:
    """(A, B, C, D) of a python-control StateSpace-like object (attributes
    A, B, C, D) or of a tuple (A, B, C[, D])."""
    import numpy as np

    if all(hasattr(sys_, k) for k in "ABCD"):
        dt = getattr(sys_, "dt", 0)
        if dt not in (0, None) and dt is not True:
            raise DesignError(f"system with dt = {dt}: give continuous-time systems (pydesign samples "
                              "them itself at Ts)")
        if dt is True:
            raise DesignError("discrete-time system: give continuous-time systems")
        mats = (sys_.A, sys_.B, sys_.C, sys_.D)
    elif isinstance(sys_, (tuple, list)) and len(sys_) in (3, 4):
        mats = tuple(sys_) + ((None,) if len(sys_) == 3 else ())
    else:
        raise DesignError(f"a mode's system must be (A, B, C[, D]) or have A, B, C, D attributes, "
                          f"got {type(sys_).__name__}")
    try:
        A, B, C = (np.atleast_2d(np.asarray(m, dtype=float)) for m in mats[:3])
        D = None if mats[3] is None else np.atleast_2d(np.asarray(mats[3], dtype=float))
    except (TypeError, ValueError) as e:
        raise DesignError(f"system matrices must be numeric: {e}") from None
    return A, B, C, D


def spec_from_systems(systems, *, Ts: float, inputs, region: dict, sensor: dict | None = None,
                      states=None, estimate: str | None = None, name: str = "observer", **sections):
    """A ``[statespace]`` design from per-mode continuous-time systems.

    Parameters
    ----------
    systems : dict or list
        Mode name -> system (a dict keeps the mode order), or a list of
        ``(name, system)``. A system is ``(A, B, C[, D])`` with numpy
        arrays or lists, or an object with ``A``, ``B``, ``C``, ``D``
        attributes such as ``control.StateSpace`` (python-control is not
        needed by pydesign). A (n, n) [1/s], B (n, m), C (1, n), common to all
        modes; D must be zero (the observer has no feedthrough).
    Ts : float
        Sampling period [s].
    inputs : list of dict
        One per column of B: ``{"name": ..., "min": ..., "max": ...}`` with
        optional ``"unit"`` and ``"frac_bits"`` (the declared ranges bound the
        states).
    region : dict
        The pole region, as ``[region]`` in a design file (e.g.
        ``{"type": "ellipse", "c": 0.4, "ra": 0.36, "rb": 0.4}``).
    sensor : dict, optional
        ``[sensor]``: the measured output's range ``min``/``max`` [degC].
    states : list of str, optional
        State names (default ``x0``, ``x1``, ...).
    estimate : str, optional
        The estimated state (default: the first).
    name : str
        The design's name.
    **sections
        Further design-file tables: ``ambient``, ``design``,
        ``fixed_point``, ``c``.

    Returns
    -------
    Spec

    Raises
    ------
    DesignError
        Shapes that disagree, C differing between modes, nonzero D,
        discrete-time systems, or any design-file error.
    """
    import numpy as np

    items = list(systems.items()) if isinstance(systems, dict) else list(systems)
    if not items:
        raise DesignError("systems: give at least one mode")
    modes, C0 = [], None
    for mode_name, sys_ in items:
        A, B, C, D = _system_matrices(sys_)
        if C0 is None:
            C0 = C
        elif C.shape != C0.shape or not np.array_equal(C, C0):
            raise DesignError(f"mode {mode_name}: C differs from the first mode's (one sensor for all modes)")
        if D is not None and np.any(D):
            raise DesignError(f"mode {mode_name}: D must be zero (the observer has no feedthrough)")
        modes.append({"name": str(mode_name), "A": A, "B": B})
    n = modes[0]["A"].shape[0]
    states = list(states) if states is not None else [f"x{i}" for i in range(n)]
    doc = {"name": name, "Ts": Ts, "modes": modes, "region": region,
           "statespace": {"states": states, "C": C0, "estimate": estimate or states[0],
                          "inputs": list(inputs)}}
    if sensor is not None:
        doc["sensor"] = sensor
    doc.update(sections)
    return load(doc, name)


# -------------------------------------------------------------- pipeline
def build(source, **fixed_point):
    """Design, quantize and certify an observer.

    Parameters
    ----------
    source : str, pathlib.Path, dict or Spec
        Anything :func:`load` accepts. A path gives the same result (and
        header hash) as ``pydesign generate``.
    **fixed_point
        Overrides of ``[fixed_point]`` entries, e.g. ``coef_bits=16``.

    Returns
    -------
    PipelineResult
        The model, sampled model, design, quantized observer and its exact
        certificate (``result.certificate.certified``).

    Raises
    ------
    DesignError
        Bad design, infeasible pole region, word lengths out of range.
    """
    from pydantic import ValidationError

    from .core import pipeline
    from .core import spec as _spec

    sp, h, name = _load_with_hash(source)
    if fixed_point:
        try:
            fp = _spec.FixedPoint.model_validate({**sp.fixed_point.model_dump(), **fixed_point})
        except ValidationError as e:
            raise DesignError(f"fixed_point: {_spec.describe_errors(e)}") from None
        sp = sp.model_copy(update={"fixed_point": fp})
        h = hashlib.sha256((h + repr(sorted(fixed_point.items()))).encode()).hexdigest()
    return pipeline.run(sp, h, name)


def write(result, out, *, backend: str = "fixed", allow_uncertified: bool = False) -> Path:
    """Emit the C99 observer into a folder (written atomically).

    Parameters
    ----------
    result : PipelineResult
        From :func:`build`.
    out : str or pathlib.Path
        Output folder: ``<prefix>.h``, ``<prefix>.c``, ``pd_fixed.h``,
        ``design.json``, ``test/<prefix>_selftest.c``.
    backend : {"fixed", "float32"}
        Integer C99 (certified) or float C99 for MCUs with an FPU.
    allow_uncertified : bool
        Emit even when the exact certificate fails (marked UNCERTIFIED).

    Returns
    -------
    pathlib.Path
        The output folder.

    Raises
    ------
    DesignError
        Uncertified observer without ``allow_uncertified``, unknown backend,
        an output path that cannot be written.
    """
    from .codegen import emit

    return emit.write(result, Path(out), allow_uncertified=allow_uncertified, backend=backend)


def check(out, n_random: int = 100_000, seed: int = 0):
    """Compile an emitted folder on the host and compare it bit for bit
    with the integer model (float32: with the numpy float32 reference).

    Parameters
    ----------
    out : str or pathlib.Path
        A folder written by :func:`write` (or ``pydesign generate``).
    n_random : int
        Random steps (switching modes, inputs over the declared ranges).
    seed : int
        Seed of the random trajectories.

    Returns
    -------
    CheckReport
        ``report.ok``, ``report.verdict`` (one line), step and mismatch counts.

    Raises
    ------
    DesignError
        Not an emitted folder, no C compiler, the C does not compile.
    """
    from .verify import check as _check

    return _check.check(Path(out), n_random=n_random, seed=seed)


# ------------------------------------------------------------------ data
def load_log(path, result=None):
    """Read an operation log (CSV, columns of ``examples/data/README.md``).

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file: ``t_s, mode, u_w | u_<input>..., y_sensor_c
        [, theta_true_c][, ambient_c]``.
    result : PipelineResult, optional
        Takes the input column names and the default ambient from its
        model (default: one heater column ``u_w``, ambient 25 degC).

    Returns
    -------
    Log
        Arrays (N,) ``t, mode, y, ambient, theta_true``; ``u`` (N, m).

    Raises
    ------
    DesignError
        Unreadable file, missing columns, non-numeric or non-finite values,
        time that does not increase.
    """
    from .studies import data

    if result is None:
        return data.load_log(path)
    m = result.model
    return data.load_log(path, [s.name for s in m.inputs], m.ambient_value)


def simulate(result, log, backend: str = "fixed"):
    """Run the observer on a log.

    Parameters
    ----------
    result : PipelineResult
        From :func:`build`.
    log : Log or str or pathlib.Path
        From :func:`load_log`, or a CSV path (read with ``result``'s inputs).
    backend : {"fixed", "float", "c"}
        The bit-exact integer model, float64 with unquantized gains, or the
        generated C compiled on the host.

    Returns
    -------
    Replay
        ``estimate`` (N,) [degC], ``sat_count``, ``rms_error()`` against the
        log's thermocouple column.

    Raises
    ------
    DesignError
        Mode ids not in the model, samples outside the declared ranges, no C
        compiler for ``backend="c"``.
    """
    from .studies import replay

    if isinstance(log, (str, Path)):
        log = load_log(log, result)
    return replay.run(result, log, backend)


# --------------------------------------------------------------- studies
# fit(logs, template, ...) -> fitted design: added here by the fitting work
# (pydesign.studies.fit), with a numpydoc docstring and an entry in __all__.


def sweep(source, grid=None, *, data=(), workers: int | None = 1, progress: bool = False,
          verify: bool = True, out=None, **grid_options):
    """Quantization / observer-speed sweep (``pydesign sweep``).

    Parameters
    ----------
    source : str, pathlib.Path, dict or Spec
        The design (anything :func:`load` accepts).
    grid : Grid, optional
        What to sweep (``pydesign.Grid``); default: ``Grid(**grid_options)``.
    data : sequence of str or pathlib.Path
        CSV logs evaluated at every point.
    workers : int or None
        Local processes (1: in this process; None: CPU count).
    progress : bool
        Show a progress bar on stderr.
    verify : bool
        Re-simulate the recommendation through the generated C.
    out : str or pathlib.Path, optional
        Also write ``report.html``, ``results.csv``, ``results.json`` there.
    **grid_options
        Fields of :class:`Grid` (e.g. ``coef_bits=(12, 16)``) when ``grid``
        is not given.

    Returns
    -------
    SweepResult
        Rows per point, the recommendation and its verification.

    Raises
    ------
    DesignError
        Bad design or grid values.
    """
    import tempfile

    from .studies import sweep as _sweep

    if grid is None:
        try:
            grid = _sweep.Grid(**grid_options)
        except TypeError as e:
            raise DesignError(f"sweep: {e}") from None
    with tempfile.TemporaryDirectory() as tmp:
        path = source
        if not (isinstance(source, (str, Path)) and not (isinstance(source, str) and _is_toml_text(source))):
            path = Path(tmp) / "spec.toml"  # the sweep ships the design text to its workers
            sp = load(source)
            path.write_text(_toml(sp.model_dump(exclude_none=True)), encoding="utf-8")
        res = _sweep.run_sweep(path, grid, data=tuple(data), workers=workers, progress=progress,
                               verify=verify)
    if out is not None:
        _sweep.write_outputs(res, Path(out))
    return res


def _toml(doc: dict) -> str:
    """A validated design dict as TOML (tables after keys, arrays of tables)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        return "[" + ", ".join(val(x) for x in v) + "]"

    def table(d: dict, path: str, lines: list):
        subs = []
        for k, v in d.items():
            if isinstance(v, dict) and v:
                subs.append((k, v, False))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                subs.append((k, v, True))
            else:
                lines.append(f"{k} = {val(v)}")
        for k, v, many in subs:
            key = f"{path}.{k}" if path else k
            for item in (v if many else [v]):
                lines.append(f"\n[[{key}]]" if many else f"\n[{key}]")
                table(item, key, lines)
        return lines

    return "\n".join(table(doc, "", [])) + "\n"
