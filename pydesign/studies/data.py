"""Operation logs: CSV with the columns of ``examples/data/README.md``
(``t_s, mode, u_w, y_sensor_c[, theta_true_c], ambient_c``), and the
conversion of physical signals to the observer's integer formats."""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DesignError
from ..core.fixedpoint import INT32_MAX, INT32_MIN

REQUIRED = ("t_s", "mode", "y_sensor_c")


@dataclass(frozen=True)
class Log:
    """One log. Arrays are (N,); ``u`` is (N, m) heater powers [W] in the
    model's input order; ``theta_true`` is None when the log has none."""

    name: str
    t: np.ndarray
    mode: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ambient: np.ndarray
    theta_true: np.ndarray | None
    columns: tuple


def load_log(path: str | Path, input_names=("u_w",), default_ambient: float = 25.0) -> Log:
    """Read a log; heater ``i`` comes from column ``u_<name>`` or, for a
    single heater, ``u_w``. Raises DesignError (one line) on bad files."""
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as e:
        raise DesignError(f"{path}: cannot read log ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise DesignError(f"{path}: log is not text") from None
    if len(rows) < 2:
        raise DesignError(f"{path}: log has no data rows")
    head = [h.strip() for h in rows[0]]
    for c in REQUIRED:
        if c not in head:
            raise DesignError(f"{path}: missing column {c!r} (have {', '.join(head)})")
    ucols = []
    for name in input_names:
        for cand in (f"u_{name}", name, "u_w" if len(input_names) == 1 else None):
            if cand and cand in head:
                ucols.append(cand)
                break
        else:
            raise DesignError(f"{path}: no column for input {name!r} (expected u_{name} or u_w)")
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
    except ValueError as e:
        raise DesignError(f"{path}: non-numeric value ({e})") from None
    if data.ndim != 2 or data.shape[1] != len(head):
        raise DesignError(f"{path}: rows do not all have {len(head)} columns")
    if not np.all(np.isfinite(data)):
        r = int(np.argwhere(~np.isfinite(data))[0, 0]) + 2
        raise DesignError(f"{path}: non-finite value in line {r}")
    col = {h: data[:, i] for i, h in enumerate(head)}
    back = np.flatnonzero(np.diff(col["t_s"]) <= 0)
    if back.size:
        i = int(back[0])
        raise DesignError(f"{path}: time t_s must increase: {col['t_s'][i + 1]:g} s at line {i + 3} follows "
                          f"{col['t_s'][i]:g} s ({back.size} such steps); sort or split the log")
    mode = col["mode"]
    if np.any(mode != np.round(mode)) or np.any(mode < 0) or np.any(mode > 255):
        raise DesignError(f"{path}: column 'mode' must hold integer mode ids 0..255")
    amb = col.get("ambient_c", np.full(len(mode), default_ambient))
    return Log(name=p.stem, t=col["t_s"], mode=mode.astype(np.int64),
               u=np.column_stack([col[c] for c in ucols]), y=col["y_sensor_c"], ambient=amb,
               theta_true=col.get("theta_true_c"), columns=tuple(head))


def to_int(x: np.ndarray, frac_bits) -> np.ndarray:
    """Physical -> Q(frac_bits) int32, round half up, saturated (the same
    rule as ``fixedpoint.to_fixed``). ``frac_bits`` broadcasts over the last
    axis."""
    q = np.floor(np.asarray(x, float) * np.exp2(np.asarray(frac_bits, float)) + 0.5)
    return np.clip(q, INT32_MIN, INT32_MAX).astype(np.int64)


def api_inputs(q, log: Log) -> tuple[np.ndarray, np.ndarray]:
    """Integer ``u`` (N, n_api_inputs) and ``y`` (N,) for the C API."""
    u = to_int(log.u, q.f_u)
    if q.ambient_runtime:
        u = np.column_stack([u, to_int(log.ambient, q.f_T)])
    return u, to_int(log.y, q.f_T)


def write_csv(path: Path, columns: dict) -> None:
    """Write equal-length columns (name -> array) as CSV."""
    names = list(columns)
    arrs = [np.asarray(columns[n]) for n in names]
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*arrs):
            w.writerow([int(v) if isinstance(v, (np.integer,)) else f"{float(v):.6g}" for v in row])
