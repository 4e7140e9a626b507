"""The ``design.json`` artifact of an output folder: the one owner of its format.

``emit`` writes it (:func:`dumps` of :meth:`Artifact.from_result`), and
everything that works from an output folder alone (``check``, the target
build and PIL, ``target-report``, the sweep's cost figures) reads it with
:func:`load`, which validates the format name and :data:`FORMAT_VERSION`
and turns every malformed or foreign file into a one-line
:class:`~pydesign.errors.DesignError`. The typed fields of
:class:`Artifact` are what those readers use; :attr:`Artifact.doc` is the
whole document (audit fields: continuous matrices, gains, eigenvalues,
certificate, design checks).

Layout (key order fixed by construction, one line per vector / matrix
row)::

    format, format_version, generator, [backend], prefix, spec_name,
    spec_hash, files, Ts, C, states, inputs, output, estimate, ambient,
    quantized, design, modes, certificate

``backend`` is present for the float backends only ("float32", or the
bench-only "double"); its absence means "fixed".
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import __version__
from ..errors import DesignError

FILE_NAME = "design.json"
FORMAT = "pydesign-observer"
FORMAT_VERSION = 2          # 1 was the "pydesign-observer/1" string without a version field
GENERATOR = f"pydesign {__version__}"
BACKENDS = ("fixed", "float32", "double")


# ----------------------------------------------------------------- types
@dataclass(frozen=True)
class Channel:
    """One quantity of the C API: a state, an input, the sensor reading or
    the estimate.

    name, unit : str.  frac_bits : int, the integer is the value times
    ``2**frac_bits`` (fixed backend).  range : (lo, hi) declared [unit] or
    None.  range_q : (lo, hi) the same in Q(frac_bits) or None.
    """

    name: str
    unit: str
    frac_bits: int
    range: tuple[float, float] | None = None
    range_q: tuple[int, int] | None = None

    @property
    def lsb(self) -> float:
        """One step of the integer [unit]."""
        return 2.0 ** -self.frac_bits


@dataclass(frozen=True, eq=False)
class ModeTables:
    """The per-mode tables of the artifact (read-only arrays).

    F : (n, n) float, G : (n, m + 2) float -- the unquantized discrete
    observer ``[Gamma, L, g]``.  coef : (n, nv) int64 coefficient table,
    shift : (n,) int64 row shifts, acc_bound : (n,) int accumulator bounds.
    """

    id: int
    name: str
    F: np.ndarray
    G: np.ndarray
    coef: np.ndarray
    shift: np.ndarray
    acc_bound: tuple


@dataclass(frozen=True, eq=False)
class Artifact:
    """Contents of one ``design.json`` (build with :meth:`from_result` or
    :func:`load`).

    Attributes
    ----------
    prefix : str, C identifier prefix.  backend : "fixed" | "float32" | "double".
    files : mapping role -> relative path ("header", "source", "selftest",
        "design", and "runtime" for the fixed backend).
    spec_name, spec_hash : str.  Ts : float, sampling period [s].
    states : tuple of Channel (n,).  inputs : tuple of Channel, the API
        inputs ``u`` in order (heaters, then ambient when it is a runtime
        input).  output : Channel, the sensor reading ``y``.
    estimate_index : int, the estimated state.
    ambient_runtime : bool; ambient_value : float [degC] (when constant).
    state_width, coef_width : int [bits].
    modes : tuple of ModeTables (M,).
    doc : read-only mapping, the whole document.
    """

    prefix: str
    backend: str
    files: Mapping
    spec_name: str
    spec_hash: str
    Ts: float
    states: tuple
    inputs: tuple
    output: Channel
    estimate_index: int
    ambient_runtime: bool
    ambient_value: float
    state_width: int
    coef_width: int
    modes: tuple
    doc: Mapping

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_inputs(self) -> int:
        """API inputs (``u`` of ``<prefix>_step``, ambient included when runtime)."""
        return len(self.inputs)

    @property
    def n_modes(self) -> int:
        return len(self.modes)

    @classmethod
    def from_result(cls, result, files: Mapping, backend: str = "fixed") -> "Artifact":
        """The artifact of a :class:`~pydesign.core.pipeline.PipelineResult`
        as emitted with ``files`` (role -> relative path) for ``backend``."""
        return _parse(design_doc(result, dict(files), backend), "design.json")

    def text(self) -> str:
        """The file's text (ASCII, deterministic, trailing newline)."""
        return dumps_json(_plain(self.doc)) + "\n"

    def quantized(self):
        """Rebuild the :class:`~pydesign.core.quantize.Quantized` (integers
        exactly; ``F_hat``/``G_hat`` the exact dyadic values of the tables)."""
        from ..core.quantize import Quantized

        qd = self.doc["quantized"]
        n = self.n_states
        coef = np.array([md.coef for md in self.modes], dtype=np.int64)
        shift = np.array([md.shift for md in self.modes], dtype=np.int64)
        f_x, fv = np.array(qd["f_x"], dtype=np.int64), np.array(qd["fv"], dtype=np.int64)
        exact = np.ldexp(coef.astype(float), fv[None, None, :] - f_x[None, :, None] - shift[:, :, None])
        realization = qd.get("realization", "shift")
        if realization == "delta":
            exact[:, :, :n] += np.eye(n)
        return Quantized(
            state_width=self.state_width, coef_width=self.coef_width, scaling=qd["scaling"],
            f_x=f_x, f_u=np.array(qd["f_u"], dtype=np.int64), f_T=int(qd["f_T"]), fv=fv,
            coef=coef, shift=shift, F_hat=exact[:, :, :n], G_hat=exact[:, :, n:],
            F=np.array([md.F for md in self.modes], dtype=float),
            G=np.array([md.G for md in self.modes], dtype=float),
            state_bound=np.array([_num(b) for b in qd["state_bound"]], dtype=float),
            acc_bound=np.array([md.acc_bound for md in self.modes], dtype=object),
            ambient_runtime=self.ambient_runtime, ambient_const=int(qd["ambient_const"]),
            estimate_index=self.estimate_index, realization=realization,
            y_offset=self.y_offset, rounding=qd.get("rounding", "nearest"),
            **({"split_coef": np.array(qd["split_coef"], dtype=np.int64),
                "split_exp": np.array(qd["split_exp"], dtype=np.int64),
                "nu_state": int(qd["nu_state"])} if "nu_state" in qd else {}))

    @property
    def y_offset(self) -> int:
        """Sensor offset in Q(f_T) the step subtracts from each reading
        (``[sensor] offset``; 0 when the document has none)."""
        return int(self.doc["quantized"].get("y_offset", 0))


# --------------------------------------------------------------- writing
def ranges_q(result) -> tuple[list, tuple, tuple]:
    """Declared ranges as integers: API inputs [(lo, hi)], y (lo, hi), ambient (lo, hi)."""
    from ..core.fixedpoint import to_fixed

    q, mdl = result.quantized, result.model
    rng = [(to_fixed(s.lo, int(f)), to_fixed(s.hi, int(f))) for s, f in zip(mdl.inputs, q.f_u)]
    amb = (to_fixed(mdl.ambient.lo, q.f_T), to_fixed(mdl.ambient.hi, q.f_T))
    if q.ambient_runtime:
        rng.append(amb)
    yr = (to_fixed(mdl.sensor.lo, q.f_T), to_fixed(mdl.sensor.hi, q.f_T))
    return rng, yr, amb


def _dc_lsb(result) -> list:
    """Per mode, the worst steady-state estimate difference fixed vs float
    over constant in-range inputs [LSB of the estimate]."""
    from ..core.quantize import dc_error_lsb, input_box

    return dc_error_lsb(result.quantized, *input_box(result.model))


def design_doc(result, files: dict, backend: str = "fixed") -> dict:
    """The document: everything needed to audit the design or rebuild the
    ``Quantized`` (:meth:`Artifact.quantized`). Key order is fixed by
    construction."""
    q, mdl, smp, d, cert = (result.quantized, result.model, result.sampled, result.design,
                            result.certificate)
    urng, yr, amb = ranges_q(result)
    inputs = [{"name": s.name, "unit": s.unit, "frac_bits": int(f), "lsb": 2.0 ** -int(f),
               "offset": 0, "range": [s.lo, s.hi], "range_q": list(urng[i])}
              for i, (s, f) in enumerate(zip(mdl.inputs, q.f_u))]
    if q.ambient_runtime:
        inputs.append({"name": mdl.ambient.name, "unit": "degC", "frac_bits": int(q.f_T),
                       "lsb": 2.0 ** -int(q.f_T), "offset": 0,
                       "range": [mdl.ambient.lo, mdl.ambient.hi], "range_q": list(amb)})
    cmodes = {c.mode: c for c in cert.modes}
    modes = []
    for k, name in enumerate(mdl.mode_names):
        mc = cmodes.get(name)
        modes.append({
            "id": k, "name": name,
            "A": mdl.A[k], "B": mdl.B[k], "Phi": smp.Phi[k], "Gamma": smp.Gamma[k],
            "L": d.L[k], "F": q.F[k], "G": q.G[k],
            "eig": [[z.real, z.imag] for z in np.asarray(d.eig[k], dtype=complex)],
            "coef": q.coef[k], "shift": q.shift[k], "acc_bound": q.acc_bound[k],
            "certificate": None if mc is None else {"passed": mc.passed, "min_pivot": mc.min_pivot,
                                                    "rho_hat": mc.rho_hat},
        })
    head = {"format": FORMAT, "format_version": FORMAT_VERSION, "generator": GENERATOR}
    if backend != "fixed":
        head["backend"] = backend
    doc = {
        **head, "prefix": result.prefix,
        "spec_name": result.spec_name, "spec_hash": result.spec_hash, "files": files,
        "Ts": mdl.Ts, "C": mdl.C,
        "states": [{"name": nm, "unit": "degC", "frac_bits": int(f), "lsb": 2.0 ** -int(f), "offset": 0}
                   for nm, f in zip(mdl.state_names, q.f_x)],
        "inputs": inputs,
        "output": {"name": mdl.sensor.name, "unit": "degC", "frac_bits": int(q.f_T),
                   "lsb": 2.0 ** -int(q.f_T), "offset": 0,
                   "range": [mdl.sensor.lo, mdl.sensor.hi], "range_q": list(yr)},
        "estimate": {"state_index": int(q.estimate_index), "state_name": mdl.state_names[q.estimate_index],
                     "unit": "degC", "frac_bits": int(q.f_T), "lsb": 2.0 ** -int(q.f_T), "offset": 0},
        "ambient": {"name": mdl.ambient.name, "runtime": bool(q.ambient_runtime), "value": mdl.ambient_value,
                    "const_q": int(q.ambient_const), "range": [mdl.ambient.lo, mdl.ambient.hi],
                    "range_q": list(amb)},
        "quantized": {"state_width": q.state_width, "coef_width": q.coef_width, "scaling": q.scaling,
                      "realization": q.realization,
                      "f_x": q.f_x, "f_u": q.f_u, "f_T": q.f_T, "fv": q.fv,
                      "ambient_runtime": bool(q.ambient_runtime), "ambient_const": int(q.ambient_const),
                      "estimate_index": int(q.estimate_index), "state_bound": q.state_bound,
                      "dc_error_lsb": _dc_lsb(result),
                      # only when not the default: other documents stay byte-identical
                      **({"rounding": q.rounding} if getattr(q, "rounding", "nearest") != "nearest" else {}),
                      # only with scaling "split": the innovation form's stored tables
                      **({"nu_state": int(q.nu_state), "split_exp": q.split_exp,
                          "split_coef": q.split_coef} if getattr(q, "nu_state", -1) >= 0 else {}),
                      # only when set: documents without an offset stay byte-identical
                      **({"y_offset": int(q.y_offset), "y_offset_degC": float(mdl.sensor_offset)}
                         if q.y_offset else {})},
        "design": {"method": d.method, "region": d.region.name,
                   "z_region": getattr(d.z_region, "name", None),
                   "P": d.P, "rho": d.rho, "warnings": list(d.warnings),
                   "checks": [{"name": c.name, "max_eig": c.max_eig, "margin": c.margin,
                               "passed": c.passed} for c in d.checks]},
        "modes": modes,
        "certificate": {"certified": bool(cert.certified), "rho_hat": cert.rho_hat,
                        "rho2_exact": cert.rho2_exact, "P_hat": cert.P_hat,
                        "error_bound": cert.error_bound,
                        "estimate_error_bound": cert.estimate_error_bound,
                        "fits_format": bool(cert.fits_format), "reasons": list(cert.reasons),
                        "estimate_error_method": cert.estimate_error_method,
                        "mode_error": list(cert.mode_error),
                        "adversarial_error": cert.adversarial_error},
    }
    return _plain(doc)


def _plain(x):
    """numpy/complex/Fraction -> JSON-able, non-finite floats as strings."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (complex, np.complexfloating)):
        return [_plain(float(x.real)), _plain(float(x.imag))]
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else ("inf" if x > 0 else "-inf" if x < 0 else "nan")
    if isinstance(x, Fraction):
        return f"{x.numerator}/{x.denominator}"
    if x is None or isinstance(x, str):
        return x
    return str(x)


def dumps_json(x, ind: int = 0) -> str:
    """JSON with one line per vector / matrix row (json.dumps's indent
    puts every number on its own line). ``x`` must be :func:`_plain`."""
    pad = " " * (ind + 1)
    if isinstance(x, dict) and x:
        items = [f"{pad}{json.dumps(k)}: {dumps_json(v, ind + 1)}" for k, v in x.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * ind + "}"
    if isinstance(x, list) and any(isinstance(v, (dict, list)) for v in x):
        return "[\n" + ",\n".join(pad + dumps_json(v, ind + 1) for v in x) + "\n" + " " * ind + "]"
    return json.dumps(x, ensure_ascii=True, allow_nan=False)


def dumps(art: Artifact) -> str:
    """Text of ``design.json`` for ``art`` (:meth:`Artifact.text`)."""
    return art.text()


def save(path_or_dir, art: Artifact) -> Path:
    """Write ``art`` to ``path_or_dir`` (a ``.json`` file, or a folder that
    gets ``design.json``) atomically; returns the file's path."""
    from ..atomic import atomic_file

    path = _path(path_or_dir)
    text = art.text()
    with atomic_file(path) as tmp:
        with open(tmp, "w", encoding="ascii", newline="\n") as fh:
            fh.write(text)
    return path


# --------------------------------------------------------------- reading
def _path(path_or_dir) -> Path:
    p = Path(path_or_dir)
    return p if p.suffix == ".json" and not p.is_dir() else p / FILE_NAME


def load(path_or_dir) -> Artifact:
    """Read and validate ``design.json`` (the file, or an output folder
    holding it). Raises :class:`DesignError` (one line) when the file is
    missing, not JSON, not a pydesign observer artifact, of a missing or
    unsupported :data:`FORMAT_VERSION`, or malformed."""
    path = _path(path_or_dir)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DesignError(f"{path} not found: not a pydesign output folder") from None
    except IsADirectoryError:
        raise DesignError(f"{path} is a folder, not a design.json file") from None
    except OSError as e:
        raise DesignError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise DesignError(f"{path}: not a pydesign design.json (not UTF-8 text)") from None
    except json.JSONDecodeError as e:
        raise DesignError(f"{path}: not a pydesign design.json (invalid JSON: {e.msg} at line "
                          f"{e.lineno} column {e.colno})") from None
    except RecursionError:
        raise DesignError(f"{path}: not a pydesign design.json (JSON nested too deeply)") from None
    return parse(doc, str(path))


def parse(doc, where: str = "design.json") -> Artifact:
    """:func:`load` of an already parsed JSON document (e.g. ``json.loads``)."""
    check_header(doc, where)
    return _parse(doc, where)


def check_header(doc, where: str) -> None:
    """Format name and version of a parsed document, else one-line DesignError."""
    if not isinstance(doc, dict):
        raise DesignError(f"{where}: not a pydesign design.json (the top level is a JSON "
                          f"{type(doc).__name__}, not an object)")
    fmt = doc.get("format")
    if isinstance(fmt, str) and fmt.startswith(FORMAT + "/"):
        raise DesignError(f"{where}: written by an older pydesign (format {fmt!r}); regenerate the "
                          f"folder with this version (pydesign generate), which writes format_version "
                          f"{FORMAT_VERSION}")
    if fmt != FORMAT:
        raise DesignError(f"{where}: not a pydesign observer design.json (format {fmt!r}, "
                          f"expected {FORMAT!r})")
    ver = doc.get("format_version")
    if "format_version" not in doc:
        raise DesignError(f"{where}: no format_version; this pydesign reads format_version "
                          f"{FORMAT_VERSION}: regenerate the folder (pydesign generate)")
    if type(ver) is not int or ver != FORMAT_VERSION:
        raise DesignError(f"{where}: format_version {ver!r} is not supported (this pydesign reads "
                          f"{FORMAT_VERSION}); regenerate the folder with this version (pydesign generate)")


class _Malformed(Exception):
    pass


def _num(v) -> float:
    """A JSON number, or the strings "inf"/"-inf"/"nan" that :func:`_plain` writes."""
    if isinstance(v, str) and v in ("inf", "-inf", "nan"):
        return float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Malformed(f"{v!r} is not a number")
    return float(v)


def _int(v) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _Malformed(f"{v!r} is not an integer")
    return v


def _str(v) -> str:
    if not isinstance(v, str):
        raise _Malformed(f"{v!r} is not a string")
    return v


def _pair(v, conv):
    if not isinstance(v, list) or len(v) != 2:
        raise _Malformed(f"{v!r} is not a [lo, hi] pair")
    return (conv(v[0]), conv(v[1]))


def _channel(d) -> Channel:
    if not isinstance(d, dict):
        raise _Malformed(f"{d!r} is not an object")
    return Channel(name=_str(d["name"]), unit=_str(d["unit"]), frac_bits=_int(d["frac_bits"]),
                   range=_pair(d["range"], _num) if "range" in d else None,
                   range_q=_pair(d["range_q"], _int) if "range_q" in d else None)


def _matrix(v, dtype, shape) -> np.ndarray:
    conv = _int if dtype == np.int64 else _num
    if not isinstance(v, list) or (len(shape) == 2 and not all(isinstance(r, list) for r in v)):
        raise _Malformed(f"a table is not a list{' of rows' if len(shape) == 2 else ''}")
    rows = [[conv(x) for x in r] for r in v] if len(shape) == 2 else [conv(x) for x in v]
    a = np.array(rows, dtype=dtype) if rows else np.zeros(shape, dtype=dtype)
    if a.shape != shape:
        raise _Malformed(f"a table has shape {a.shape}, expected {shape}")
    a.flags.writeable = False
    return a


def _parse(doc: dict, where: str) -> Artifact:
    """Typed view of a document whose header passed :func:`check_header`."""
    key = "?"
    try:
        key = "backend"
        backend = _str(doc.get("backend", "fixed"))
        if backend not in BACKENDS:
            raise _Malformed(f"unknown backend {backend!r}")
        key = "files"
        files = doc["files"]
        if not isinstance(files, dict) or not all(isinstance(files.get(r), str)
                                                  for r in ("header", "source")):
            raise _Malformed("needs the header and source paths")
        key = "states"
        states = tuple(_channel(s) for s in doc["states"])
        key = "inputs"
        inputs = tuple(_channel(s) for s in doc["inputs"])
        key = "output"
        output = _channel(doc["output"])
        n, nu = len(states), len(inputs)
        key = "quantized"
        qd = doc["quantized"]
        state_width, coef_width = _int(qd["state_width"]), _int(qd["coef_width"])
        fv = qd["fv"]
        if not n or len(qd["f_x"]) != n or not isinstance(fv, list):
            raise _Malformed("f_x / fv do not match the states")
        nv = len(fv)
        if not -(1 << 31) < _int(qd.get("y_offset", 0)) < (1 << 31):
            raise _Malformed("y_offset must be an int32")
        key = "estimate"
        est = _int(doc["estimate"]["state_index"])
        if not 0 <= est < n:
            raise _Malformed(f"state_index {est} outside 0..{n - 1}")
        key = "ambient"
        amb = doc["ambient"]
        amb_runtime, amb_value = bool(amb["runtime"]), _num(amb["value"])
        key = "modes"
        modes = []
        for md in doc["modes"]:
            ng = nv - n
            modes.append(ModeTables(
                id=_int(md["id"]), name=_str(md["name"]), F=_matrix(md["F"], float, (n, n)),
                G=_matrix(md["G"], float, (n, ng)), coef=_matrix(md["coef"], np.int64, (n, nv)),
                shift=_matrix(md["shift"], np.int64, (n,)),
                acc_bound=tuple(_int(b) for b in md["acc_bound"])))
        if not modes:
            raise _Malformed("no modes")
        if nu > nv - n - 1:
            raise _Malformed(f"{nu} inputs for operand vector of {nv}")
        key = "prefix"
        art = Artifact(prefix=_str(doc["prefix"]), backend=backend, files=MappingProxyType(dict(files)),
                       spec_name=_str(doc["spec_name"]), spec_hash=_str(doc["spec_hash"]),
                       Ts=_num(doc["Ts"]), states=states, inputs=inputs, output=output,
                       estimate_index=est, ambient_runtime=amb_runtime, ambient_value=amb_value,
                       state_width=state_width, coef_width=coef_width, modes=tuple(modes),
                       doc=MappingProxyType(doc))
    except (_Malformed, KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        what = f"missing key {e.args[0]!r}" if isinstance(e, KeyError) else " ".join(str(e).split())
        raise DesignError(f"{where}: malformed design.json ({key}: {what}); regenerate the folder "
                          "(pydesign generate)") from None
    return art
