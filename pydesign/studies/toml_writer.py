"""The one TOML writer of the design files that identify, paper and fit
write: scalars, then ``[tables]``, ``[[modes]]`` in the schema's order.

``value`` writes floats with 6 significant digits (identified parameters,
readable design files); ``value_exact`` with ``repr`` (every bit: the
``[statespace]`` matrices of ``paper table1``, whose designs must be
reproduced exactly from the file).
"""
from __future__ import annotations

import json
import math
from typing import Sequence

import numpy as np

from ..errors import DesignError


def _short_float(v: float) -> str:
    if not math.isfinite(v):
        raise DesignError(f"cannot write non-finite value {v}")
    s = f"{v:.6g}"
    return s if any(c in s for c in ".en") else s + ".0"


def value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _short_float(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        if v and all(isinstance(x, dict) for x in v):
            return "[\n" + "".join(f"  {value(x)},\n" for x in v) + "]"
        return "[" + ", ".join(value(x) for x in v) + "]"
    raise DesignError(f"cannot write {type(v).__name__} value to TOML")


def document(doc: dict, header: Sequence[str] = ()) -> str:
    """Serialize the design-file dict: scalars, then [tables], then
    [[modes]] (arrays of tables) -- the schema's shapes only."""
    lines = [f"# {h}" for h in header]
    tables, arrays = {}, {}
    for k, v in doc.items():
        if isinstance(v, dict):
            tables[k] = v
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v) and k == "modes":
            arrays[k] = v
        else:
            lines.append(f"{k} = {value(v)}")
    order = ["thermal"] + [k for k in tables if k != "thermal"]
    for k in order:
        if k not in tables:
            continue
        if k == "thermal":
            lines += ["", f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in tables[k].items()]
            for ak, av in arrays.items():
                for item in av:
                    lines += ["", f"[[{ak}]]"] + [f"{kk} = {value(vv)}" for kk, vv in item.items()]
        else:
            lines += ["", f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in tables[k].items()]
    if "thermal" not in tables:
        for ak, av in arrays.items():
            for item in av:
                lines += ["", f"[[{ak}]]"] + [f"{kk} = {value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def value_exact(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            raise DesignError(f"cannot write non-finite value {v} to a design file")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {value_exact(x)}" for k, x in v.items() if x is not None) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value_exact(x) for x in v) + "]"
    raise DesignError(f"cannot write {type(v).__name__} to a design file")  # pragma: no cover
