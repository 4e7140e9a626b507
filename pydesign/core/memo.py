"""Process-wide memo of pure, expensive stage computations.

The state bounds, the quantizer's format search and the certificate's
error-system bounds are pure functions of numpy arrays and a few options.
Building the same design again in one process (at another word length,
another realization, or the same configuration from another test) then
reuses the verified results instead of solving their SDPs again. Keys are
the exact bytes of every input (dtype, shape, data), so a hit returns what
the computation would return; values are deep-copied on the way in and out
so no caller can change a memoised result.
"""
from __future__ import annotations

import copy
import dataclasses
from collections import OrderedDict

import numpy as np

_MEMO: dict[str, OrderedDict] = {}
SIZE = 16        # entries per memo (each holds a few small arrays)


def key(*objs) -> tuple:
    """Hashable exact key of numpy arrays, scalars, strings, None, frozen
    dataclasses (by their fields) and tuples/lists of those."""
    return tuple(_k(o) for o in objs)


def _k(o):
    if isinstance(o, np.ndarray):
        if o.dtype == object:
            return ("O", o.shape, tuple(repr(x) for x in o.ravel().tolist()))
        return (o.dtype.str, o.shape, o.tobytes())
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return (type(o).__name__,) + tuple((f.name, _k(getattr(o, f.name))) for f in dataclasses.fields(o))
    if isinstance(o, (list, tuple)):
        return (type(o).__name__,) + tuple(_k(x) for x in o)
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    if isinstance(o, float):
        return ("float", repr(o))          # exact, and -0.0 differs from 0.0
    if o is None or isinstance(o, (bool, int, str)):
        return (type(o).__name__, o)
    raise TypeError(f"memo key: unsupported {type(o).__name__}")


def cached(name: str, k: tuple, compute):
    """``compute()`` once per key ``k`` in memo ``name`` (the oldest entry
    is dropped beyond :data:`SIZE`); returns a deep copy."""
    memo = _MEMO.setdefault(name, OrderedDict())
    if k not in memo:
        value = compute()
        while len(memo) >= SIZE:
            memo.popitem(last=False)
        memo[k] = copy.deepcopy(value)
    return copy.deepcopy(memo[k])


def clear() -> None:
    """Forget every memoised result (benchmarks time fresh proofs)."""
    _MEMO.clear()
