"""Generated output of every shipped example and the test configurations,
for a before/after byte comparison of a change that must not alter it.

Run:  .venv/bin/python bench/snapshot_generate.py OUT [case ...]
      (all cases but the polytope one by default, ~1-2 min; add
      fuser-c32-polytope explicitly, ~30 s more)
then  diff -r OUT_before/ OUT_after/

Each case is ``pipeline.build`` + ``emit.write`` (the C files, header,
runtime header and design.json) into OUT/<case>/; the wall time per case is
printed (noisy on a shared machine).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pydesign.codegen import emit  # noqa: E402
from pydesign.core import pipeline  # noqa: E402

CASES = {
    "fuser": ("fuser", {}), "fuser_identified": ("fuser_identified", {}),
    "toy": ("toy", {}),
    "fuser-c32-shift": ("fuser", dict(coef_bits=32, realization="shift")),
    "fuser-c32-delta": ("fuser", dict(coef_bits=32, realization="delta")),
    "fuser-c16-shift": ("fuser", dict(coef_bits=16, realization="shift")),
    "fuser-c14-shift": ("fuser", dict(coef_bits=14, realization="shift")),
    "fuser-c14-delta": ("fuser", dict(coef_bits=14, realization="delta")),
    "fuser-c12-shift": ("fuser", dict(coef_bits=12, realization="shift")),
    "fuser-c8-shift": ("fuser", dict(coef_bits=8, realization="shift")),
    "toy-c16": ("toy", dict(coef_bits=16)),
    "toy-c16-delta": ("toy", dict(coef_bits=16, realization="delta")),
    "toy-c32-shift": ("toy", dict(coef_bits=32, realization="shift")),
    "fuser-c16-delta": ("fuser", dict(coef_bits=16, realization="delta")),
    "ident-c16-delta": ("fuser_identified", dict(coef_bits=16, realization="delta")),
    "fuser-c32-polytope": ("fuser", dict(coef_bits=32, realization="shift", state_bound="polytope")),
}


def main(argv: list[str]) -> None:
    out = Path(argv[0])
    names = argv[1:] or [k for k in CASES if k != "fuser-c32-polytope"]
    times = {}
    for name in names:
        example, fp = CASES[name]
        t = time.perf_counter()
        emit.write(pipeline.build(ROOT / "examples" / f"{example}.toml", **fp), out / name, allow_uncertified=True)
        times[name] = round(time.perf_counter() - t, 2)
        print(name, times[name], flush=True)
    print(json.dumps(times))


if __name__ == "__main__":
    main(sys.argv[1:])
