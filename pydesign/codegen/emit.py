"""Stage 7 -- emit: the firmware folder.

Canonicalize/render split (as in CVXPYgen): :func:`canonicalize` turns a
:class:`~pydesign.core.pipeline.PipelineResult` into a plain dict in which every
number is already a C literal or a formatted string; the Jinja2 templates in
``templates/`` only lay them out. Output folder::

    <prefix>.h  <prefix>.c  pd_fixed.h      the firmware (C99, integers only)
    design.json                             every number of the design (``artifact``)
    test/<prefix>_selftest.c                deterministic vector vs run_fixed

The C step realises exactly the row semantics of ``quantize.py`` with the
arithmetic of ``c_runtime/pd_fixed.h`` (= ``fixedpoint.py``). Output is a
pure function of the result: no timestamps, no dict/set order dependence,
the selftest vector comes from a fixed integer generator (not numpy's, whose
streams may change between versions).
"""
from __future__ import annotations

import math
import os
import re
from fractions import Fraction
from pathlib import Path

import jinja2
import numpy as np

from ..atomic import atomic_dir
from ..errors import DesignError
from ..core.fixedpoint import (INT32_MAX, INT32_MIN, INT64_MAX, acc_bound, form_a_bound, int_range,
                                operand_max, row_init_a, row_init_b)
from ..core.reference import run_fixed
from ..resources import runtime_dir, templates_dir
from . import adc, artifact
from .artifact import GENERATOR
from .artifact import ranges_q as _ranges_q

SELFTEST_STEPS = 200
RUNTIME_HEADER = "pd_fixed.h"
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while _Bool _Complex _Imaginary".split())


# ----------------------------------------------------------------- literals
def c_int(v: int, bits: int = 32) -> str:
    """C99 literal of an ``int<bits>_t`` value. The minimum is written
    ``(-MAX - 1)``: ``-2147483648`` is unary minus applied to a constant that
    does not fit ``int`` (and ``-32768`` likewise on 16-bit ``int``)."""
    v = int(v)
    lo, hi = int_range(bits)
    if not lo <= v <= hi:
        raise ValueError(f"{v} does not fit int{bits}_t")
    if bits > 32:
        return f"(-INT64_C({hi}) - 1)" if v == lo else f"INT64_C({v})"
    return f"({lo + 1} - 1)" if v == lo and bits >= 16 else str(v)


def c_uint32(v: int) -> str:
    """uint32_t literal (``u`` suffix; the value always fits unsigned long)."""
    v = int(v)
    if not 0 <= v <= 0xFFFFFFFF:
        raise ValueError(f"{v} does not fit uint32_t")
    return f"{v}u"


def comment_text(s, limit: int = 100) -> str:
    """Text safe inside a C block comment: one line of printable ASCII, no
    comment delimiters, no trigraphs, no backslashes (line splices), and not
    the words the no-floating-point grep looks for."""
    s = "".join(ch if 32 <= ord(ch) < 127 else ("?" if ord(ch) >= 127 else " ") for ch in str(s))
    s = s.replace("\\", "|")
    while "*/" in s or "/*" in s or "??" in s:
        s = s.replace("*/", "* /").replace("/*", "/ *").replace("??", "? ?")
    s = re.sub(r"\bfloat\b", "flt", s)
    s = re.sub(r"\bdouble\b", "dbl", s)
    s = " ".join(s.split())
    if len(s) > limit:
        s = s[:limit - 3].rstrip() + "..."
    return s


def macro_part(s: str, what: str) -> str:
    """Upper-case identifier fragment for macro names (``MODE_<X>``)."""
    t = re.sub(r"[^A-Za-z0-9_]", "_", str(s)).upper().strip("_")
    if not t:
        raise DesignError(f"{what} {s!r} gives an empty C macro name; use letters or digits")
    return t


def _span(name: str, k: int) -> str:
    """'x[0..k-1]' for comments ('x[0]' for one, '' for none)."""
    return "" if k == 0 else f"{name}[0]" if k == 1 else f"{name}[0..{k - 1}]"


def _g(x) -> str:
    """Short fixed repr for comments (6 significant digits)."""
    x = float(x)
    return "inf" if math.isinf(x) else f"{x:.6g}"


# ------------------------------------------------------------- validation
def stored_tables(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(stored, effective, exponent)``: the coefficient table the step
    stores (M, n, nv), the integers it multiplies (``stored << exponent``)
    and the exponents (n, nv). Without ``scaling = "split"`` all three are
    ``q.coef`` and zeros; with it the innovation form's mantissas
    (quantize.py, pd_fixed.h "Innovation form")."""
    if getattr(q, "nu_state", -1) >= 0:
        from ..core.quantize import split_effective

        return (np.asarray(q.split_coef, dtype=np.int64), split_effective(q.split_coef, q.split_exp),
                np.asarray(q.split_exp, dtype=np.int64))
    c = np.asarray(q.coef, dtype=np.int64)
    return c, c, np.zeros(c.shape[1:], dtype=np.int64)


def _validate(result) -> None:
    """Independent re-checks of everything the C code relies on, so that a
    wrong table can never become undefined behaviour in the firmware."""
    q, p = result.quantized, result.prefix
    if not _IDENT.match(p or "") or p in _C_KEYWORDS:
        raise DesignError(f"prefix {p!r} is not a C identifier")
    if p == RUNTIME_HEADER[:-2]:
        raise DesignError(f"prefix {p!r} would overwrite the runtime header {RUNTIME_HEADER}; choose another")
    mant, eff, sexp = stored_tables(q)
    M, n, nv = q.coef.shape
    m = q.n_heaters
    if not 1 <= M <= 255:
        raise DesignError(f"{M} modes: the C API carries the mode in a uint8_t (1..255 modes)")
    if nv != n + m + 2 or q.shift.shape != (M, n) or len(q.f_x) != n or len(q.fv) != nv:
        raise DesignError("quantized tables have inconsistent shapes")
    if not (2 <= q.state_width <= 32 and 2 <= q.coef_width <= 32):
        raise DesignError(f"widths out of range: state {q.state_width}, coef {q.coef_width} (2..32)")
    lo, hi = int_range(q.coef_width)
    if mant.min() < lo or mant.max() > hi:
        raise DesignError(f"a coefficient does not fit {q.coef_width} bits")
    if sexp.min() < 0 or sexp.max() > (max(0, 32 - q.coef_width) if q.coef_width <= 16 else 0):
        raise DesignError("a split exponent is outside 0..32 - coef_width (16-bit coefficients only)")
    if q.nu_state >= 0 and not (0 <= q.nu_state < n and 0 <= int(q.f_T) - int(q.f_x[q.nu_state]) <= 31):
        raise DesignError("the innovation needs 0 <= f_T - f_x[s] <= 31")
    if q.shift.min() < 1 or q.shift.max() > 62:
        raise DesignError("a row shift is outside 1..62")
    for j in range(n):
        if abs(int(q.f_x[j]) - int(q.f_T)) > 31:
            raise DesignError(f"state {j}: |f_x - f_T| > 31, init/estimate cannot requantize")
    if not q.ambient_runtime and not INT32_MIN <= int(q.ambient_const) <= INT32_MAX:
        raise DesignError("ambient constant does not fit int32")
    if not 0 <= q.estimate_index < n:
        raise DesignError("estimate index out of range")
    # no-overflow proof of the int64 accumulator, recomputed from the tables
    vmax = operand_max(n, m + 2, q.state_width, None if q.ambient_runtime else q.ambient_const)
    for k in range(M):
        for i in range(n):
            b = acc_bound(eff[k, i], vmax, int(q.shift[k, i]))
            if b > INT64_MAX:
                raise DesignError(f"mode {k} row {i}: the int64 accumulator could overflow "
                                  f"(bound {b} > 2^63 - 1); reduce coef_width or the shift")


# -------------------------------------------------------------- selftest
class _SplitMix64:
    """Fixed integer PRNG (splitmix64): the selftest vector must not depend
    on numpy's generator streams."""

    def __init__(self, seed: int):
        self.s = seed & 0xFFFFFFFFFFFFFFFF

    def next(self) -> int:
        mask = 0xFFFFFFFFFFFFFFFF
        self.s = (self.s + 0x9E3779B97F4A7C15) & mask
        z = self.s
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        return z ^ (z >> 31)

    def randint(self, lo: int, hi: int) -> int:
        """Integer in [lo, hi] (modulo bias is irrelevant here)."""
        return lo + self.next() % (hi - lo + 1)


def selftest_vector(result, n_steps: int = SELFTEST_STEPS):
    """Deterministic (y0, modes (N,), u (N, nu), y (N,)) exercising mode
    switching, in-range values, exact range ends, two invalid modes and a
    burst of full-int32 extremes (saturation) followed by recovery."""
    q = result.quantized
    urng, yr, _ = _ranges_q(result)
    seed = int(result.spec_hash[:16], 16) if re.fullmatch(r"[0-9a-fA-F]{16,}", result.spec_hash or "") else 1
    r = _SplitMix64(seed)
    M, nu = q.n_modes, q.n_api_inputs
    burst = range(int(n_steps * 0.85), int(n_steps * 0.9))

    def pick(lo, hi, k):
        if k in burst:
            return (INT32_MIN, INT32_MAX, 0, -1)[r.randint(0, 3)]
        t = r.randint(0, 7)
        return lo if t == 0 else hi if t == 1 else r.randint(lo, hi)

    modes, u, y = [], [], []
    mode, dwell = 0, 0
    for k in range(n_steps):
        if dwell == 0:
            mode, dwell = r.randint(0, M - 1), r.randint(1, 15)
        dwell -= 1
        modes.append(mode)
        u.append([pick(lo, hi, k) for lo, hi in urng])
        y.append(pick(*yr, k))
    modes[n_steps * 3 // 10] = M      # invalid: first id past the last mode
    modes[n_steps * 3 // 10 + 1] = 255
    y0 = r.randint(*yr)
    return (y0, np.array(modes, dtype=np.int64), np.array(u, dtype=np.int64).reshape(n_steps, nu),
            np.array(y, dtype=np.int64))


# ------------------------------------------------------------- step plan
def _neg_pos_sums(rows) -> tuple[int, int]:
    """Largest over the modes of the sum of the negative and of the
    positive multipliers of one row: ``rows`` is [mode][term] of ints; the
    offset proofs of the split rows need both (pd_fixed.h)."""
    return (max(sum(-v for v in r if v < 0) for r in rows),
            max(sum(v for v in r if v > 0) for r in rows))


def step_plan(q) -> dict:
    """How the generated step evaluates each row (numbers for the template).

    * Only coefficients that are non-zero in some mode are stored and
      multiplied (``terms``: (table index, operand) per row; the table of a
      mode is the concatenation of its rows' terms).
    * Rows whose shift is the same in every mode use the offset accumulator
      of ``pd_fixed.h`` ("Fast row form"): form "A" (start 2^(w-1+s), the
      delta term folded into the sum) when ``w + s <= 62`` and the
      worst-case true sum stays below 2^63 (proved here from the tables,
      every int32 input, every state in range); otherwise form "B" (start
      2^63, valid under the contract's bound alone).
    * ``split`` rows (coefficients <= 16 bits) use the ARMv6-M 16-bit-half
      accumulation when ``H`` (int32) and ``L`` (uint32 with offset ``W``)
      provably cannot overflow in any mode; the other fast 16-bit rows
      (``wide16``) sum ``H`` and ``L`` in uint64. With 32-bit coefficients every
      fast row is split (four 32-bit products per term, ``HH``/``XA``/``XB``/
      ``LL`` of pd_fixed.h); ``xa32`` (``XA`` in uint32 offset by ``W``) is
      proved per row, else ``XA`` is summed in the uint64 ``XB``.
    Rows with per-mode shifts ("generic") use the contract's
    ``pd_round_shift``/``pd_sat``. Every form gives the contract's values
    (``tests/test_target.py``)."""
    M, n, nv = q.coef.shape
    w = int(q.state_width)
    delta = q.realization == "delta"
    vmax = operand_max(n, nv - n, w, None if q.ambient_runtime else q.ambient_const)
    mant, eff, sexp = stored_tables(q)
    used = (mant != 0).any(axis=0)          # (n, nv)
    rows, k = [], 0
    for i in range(n):
        # terms with an exponent (pd_mac_exp) last: the ARMv6-M half-word
        # loop covers the others (t0..t1), the step adds these after it
        js = [j for j in range(nv) if used[i, j] and not sexp[i, j]]
        jx = [j for j in range(nv) if used[i, j] and sexp[i, j]]
        n_plain = len(js)
        has_exp = bool(jx)
        js = js + jx
        terms = [(k + t, j) for t, j in enumerate(js)]
        k += len(js)
        shifts = {int(q.shift[md, i]) for md in range(M)}
        s = min(shifts)
        form = "B" if len(shifts) == 1 else "generic"
        if form == "B" and w + s <= 62 and form_a_bound(eff[:, i], vmax, s, w, delta) <= INT64_MAX:
            form = "A"
        fast = form != "generic"
        t0 = row_init_a(s, w) if form == "A" else row_init_b(s)
        split, W, xa32 = False, 0, False
        if fast and q.coef_width > 16 and js:
            # 32-bit coefficients (ARMv6-M split, pd_fixed.h "Split multiplies"):
            # c = 2^16 ch + cl, ch = floor(c / 2^16) in [-2^15, 2^15), cl in
            # [0, 2^16); HH (mod 2^32), XB and LL (uint64) need no proof.
            # XA = sum ch l (l in [0, 65535]) lies in [-65535 neg, 65535 pos];
            # offset by W = 65535 neg it stays in [0, 2^32) when
            # neg + pos <= 65536 (65536 * 65535 < 2^32), then it is summed in
            # uint32 (xa32), else it goes to the uint64 XB.
            neg, pos = _neg_pos_sums([[int(mant[md, i, j]) >> 16 for j in js] for md in range(M)])
            split = True
            xa32 = neg + pos <= 65536
            W = 65535 * neg if xa32 else 0
        if fast and q.coef_width <= 16:
            jp = js[:n_plain]
            l1 = [sum(abs(int(mant[md, i, j])) for j in jp) for md in range(M)]
            neg, pos = _neg_pos_sums([[int(mant[md, i, j]) for j in jp] for md in range(M)])
            split = bool(jp) and max(l1) <= 65535 and neg + pos <= 65536
            W = 65535 * neg
        wsh = W << 16 if q.coef_width > 16 else W    # the 32-bit rows add 2^16 (W + XA)
        rows.append({"index": i, "terms": terms, "shift": s, "fast": fast, "split": split, "form": form,
                     "exp": [int(sexp[i, j]) for j in js], "has_exp": has_exp, "n_plain": n_plain,
                     "init": f"UINT64_C({t0})" if fast else "", "W": f"{W}u", "xa32": xa32,
                     "init_split": f"UINT64_C({(t0 - wsh) % (1 << 64)})" if fast else ""})
    return {"rows": rows, "n_coef": k, "used": used}


# ---------------------------------------------------------- canonicalize
def canonicalize(result) -> dict:
    """The template context: strings and C literals only, fixed order."""
    _validate(result)
    q, mdl, cert = result.quantized, result.model, result.certificate
    p = result.prefix
    P = p.upper()
    M, n, nv = q.coef.shape
    m, nu = q.n_heaters, q.n_api_inputs
    files = {"header": f"{p}.h", "source": f"{p}.c", "runtime": RUNTIME_HEADER,
             "selftest": f"test/{p}_selftest.c", "design": artifact.FILE_NAME}

    mode_macros = [macro_part(nm, "mode name") for nm in mdl.mode_names]
    if len(set(mode_macros)) != M:
        raise DesignError(f"mode names {list(mdl.mode_names)} collide as C macros (case-insensitive)")
    in_macros = [macro_part(s.name, "input name") for s in mdl.inputs]
    if q.ambient_runtime:
        in_macros.append("AMBIENT")
    if len(set(in_macros)) != nu:
        raise DesignError(f"input names {in_macros} collide as C macros (case-insensitive)")

    def scale(f):   # 2^f exactly as a decimal floating literal (macros only)
        return f"{1 << f}.0" if f >= 0 else repr(2.0 ** f)

    urng, yr, amb = _ranges_q(result)
    inputs = []
    for i, (s, f) in enumerate(zip(mdl.inputs, q.f_u)):
        unit = re.sub(r"[^A-Za-z0-9]", "", s.unit).upper() or "RAW"
        inputs.append({"index": i, "macro": in_macros[i], "name": comment_text(s.name, 40),
                       "unit": comment_text(s.unit, 20) or "-", "unit_macro": unit, "f": int(f),
                       "lsb": _g(2.0 ** -int(f)), "one": c_int(1 << int(f), 64 if f >= 31 else 32),
                       "scale": scale(int(f)), "lo": _g(s.lo), "hi": _g(s.hi),
                       "qlo": str(urng[i][0]), "qhi": str(urng[i][1])})
    coef_bits = 16 if q.coef_width <= 16 else 32
    plan = step_plan(q)
    mant = stored_tables(q)[0]
    modes = []
    for k in range(M):
        rows = [{"coef": [c_int(c, coef_bits) for c in mant[k, i]],
                 "acc_bound": str(int(q.acc_bound[k, i]))} for i in range(n)]
        table = [c_int(mant[k, r["index"], j], coef_bits) for r in plan["rows"] for _, j in r["terms"]]
        tab = [int(mant[k, r["index"], j]) for r in plan["rows"] for _, j in r["terms"]]
        modes.append({"id": k, "name": comment_text(mdl.mode_names[k], 40), "macro": mode_macros[k],
                      "rows": rows, "shift": [str(int(s)) for s in q.shift[k]], "table": table,
                      "ch": [c_int(v >> 16, 16) for v in tab], "cl": [f"{v & 0xFFFF}u" for v in tab]})
    split_form = q.nu_state >= 0
    op_names = [f"x{j}" for j in range(n)] + [f"u{j}" for j in range(m)] + ["nu" if split_form else "y", "ambient"]
    step_rows = [{"index": r["index"], "shift": r["shift"], "fast": r["fast"], "split": r["split"],
                  "form": r["form"],
                  "init": r["init"], "init_split": r["init_split"], "W": r["W"], "xa32": r["xa32"],
                  "wide16": bool(r["fast"] and not r["split"] and r["n_plain"] and q.coef_width <= 16),
                  "terms": [{"k": kk, "j": j, "e": e} for (kk, j), e in zip(r["terms"], r["exp"])],
                  "t0": r["terms"][0][0] if r["terms"] else 0,
                  "t1": r["terms"][r["n_plain"] - 1][0] + 1 if r["n_plain"] else 0,
                  "layout": " ".join(op_names[j] + (f"*2^{e}" if e else "") for (_, j), e in zip(r["terms"], r["exp"]))
                  or "(none)"}
                 for r in plan["rows"]]
    # ARMv6-M: the operands split into 16-bit halves (the rows of the split
    # block: split rows, and with 16-bit coefficients the uint64 "wide16" ones,
    # which loop over an operand-index table, _op, into the halves array)
    split_ops = sorted({t["j"] for r in step_rows if r["split"] or r["wide16"] for t in r["terms"] if not t["e"]})
    slot = {j: 2 * i for i, j in enumerate(split_ops)}
    op_table = [0] * plan["n_coef"]
    for r in step_rows:
        if (r["split"] or r["wide16"]) and q.coef_width <= 16:
            for t in r["terms"]:
                if not t["e"]:
                    op_table[t["k"]] = slot[t["j"]]
    delta_ops = {r["index"] for r in step_rows} if q.realization == "delta" else set()
    used_ops = sorted({t["j"] for r in step_rows for t in r["terms"]} | delta_ops)

    y0, vm, vu, vy = selftest_vector(result)
    tr = run_fixed(q, y0, vm, vu, vy)
    last_valid = [int(k) for k in vm if 0 <= k < M]
    return {
        "facts": header_facts(result), "adc": adc.header_context(result),
        "generator": GENERATOR, "prefix": p, "P": P, "files": files,
        "spec_name": comment_text(result.spec_name, 60), "spec_hash": comment_text(result.spec_hash, 64),
        "certified": bool(cert.certified), "rho_hat": _g(cert.rho_hat), "rho": _g(result.design.rho),
        "est_error_bound": _g(cert.estimate_error_bound),
        "reasons": [comment_text(r, 90) for r in cert.reasons],
        "warnings": [comment_text(w, 90) for w in result.design.warnings],
        "n": n, "m": m, "nu": nu, "nv": nv, "n_modes": M,
        "state_width": q.state_width, "coef_width": q.coef_width, "scaling": comment_text(q.scaling, 20),
        "delta": q.realization == "delta",
        "coef_type": f"int{coef_bits}_t", "f_T": int(q.f_T),
        "temp_one": c_int(1 << int(q.f_T), 64 if q.f_T >= 31 else 32),
        "temp_scale": scale(int(q.f_T)), "temp_lsb": _g(2.0 ** -int(q.f_T)),
        "fv": [str(int(f)) for f in q.fv],
        "v_layout": ", ".join(t for t in (_span("x", n), _span("u", m), "nu" if split_form else "y", "ambient")
                              if t),
        "innovation": ({"state": int(q.nu_state), "d": int(q.f_T) - int(q.f_x[q.nu_state])} if split_form
                       else None),
        "states": [{"index": j, "name": comment_text(mdl.state_names[j], 40), "f": int(q.f_x[j]),
                    "lsb": _g(2.0 ** -int(q.f_x[j])), "bound": _g(q.state_bound[j]),
                    "err": _g(cert.error_bound[j])} for j in range(n)],
        "est_index": int(q.estimate_index), "est_f": int(q.f_x[q.estimate_index]),
        "est_name": comment_text(mdl.state_names[q.estimate_index], 40),
        "sensor": {"name": comment_text(mdl.sensor.name, 40),
                   "lo": _g(mdl.sensor.lo), "hi": _g(mdl.sensor.hi),
                   "qlo": str(yr[0]), "qhi": str(yr[1])},
        "y_offset": ({"q": c_int(q.y_offset), "degc": _g(q.y_offset * 2.0 ** -int(q.f_T))}
                     if q.y_offset else None),
        "ambient": {"runtime": bool(q.ambient_runtime), "name": comment_text(mdl.ambient.name, 40),
                    "value": _g(mdl.ambient_value), "q": c_int(q.ambient_const),
                    "lo": _g(mdl.ambient.lo), "hi": _g(mdl.ambient.hi)},
        "inputs": inputs, "modes": modes,
        "step_rows": step_rows, "n_coef": max(plan["n_coef"], 1), "split_ops": split_ops,
        "used_ops": used_ops,
        "u_used": any(n <= j < n + m or (q.ambient_runtime and j == n + m + 1) for j in used_ops),
        "y_used": (n + m) in used_ops, "any_terms": plan["n_coef"] > 0,
        "any_generic": any(not r["fast"] for r in step_rows),
        "any_fast": any(r["fast"] for r in step_rows),
        "any_xa32": any(r["split"] and r["xa32"] for r in step_rows),
        "c_after_split": any(r["terms"] and not r["split"] for r in step_rows),
        "any_split": bool(split_ops), "split32": q.coef_width > 16, "uniform_shift": all(r["fast"] for r in step_rows),
        "any_split16": any(r["split"] for r in step_rows), "any_wide16": any(r["wide16"] for r in step_rows),
        "op_table": [f"{v}u" for v in op_table] or ["0u"],
        "op_type": "uint8_t" if 2 * len(split_ops) <= 256 else "uint16_t",
        "split_layout": " ".join(op_names[j] for j in split_ops),
        "mac": "pd_mac16" if q.coef_width <= 16 else "pd_mac", "mul": "pd_mul16" if q.coef_width <= 16 else "pd_mul",
        "test": {"steps": len(vm), "y0": c_int(y0), "modes": [str(int(k)) for k in vm],
                 "u": [[c_int(v) for v in row] for row in vu] if nu else [["0"] for _ in vm],
                 "y": [c_int(v) for v in vy], "est": [c_int(v) for v in tr.est],
                 "status": [str(int(s)) for s in tr.status],
                 "x": [[c_int(v) for v in row] for row in tr.x],
                 "sat": c_uint32(min(tr.sat_count, 0xFFFFFFFF)),
                 "mode": str(last_valid[-1] if last_valid else 0)},
    }


def header_facts(result) -> dict:
    """Numbers the header states as macros (computed here, laid out by the
    template): the sampling period in microseconds, the realization, the
    spec hash (its first 32 bits as an integer too) and the certified
    bounds -- per state ``|x_j|`` in the state's own format Q(f_x[j])
    (rounded up; fits int32 by construction) and the fixed-vs-float
    estimate bound in Q(f_T) (rounded up), both also in degC."""
    from ..core.quantize import dc_error_lsb, input_box

    q, cert, mdl = result.quantized, result.certificate, result.model
    ts_us = Fraction(mdl.Ts).limit_denominator(10 ** 9) * 10 ** 6
    h = result.spec_hash if re.fullmatch(r"[0-9a-fA-F]{8,64}", result.spec_hash or "") else "0" * 8
    lsb = [Fraction(1, 1 << int(f)) if f >= 0 else Fraction(1 << -int(f)) for f in q.f_x]
    xq = [min(INT32_MAX, math.ceil(Fraction(float(b)) / l)) for b, l in zip(q.state_bound, lsb)]
    e = cert.estimate_error_bound
    eq = c_int(min(INT32_MAX, math.ceil(Fraction(float(e)) * (1 << int(q.f_T))))) if math.isfinite(e) else None
    adv = cert.adversarial_error
    return {
        "ts_us": str(round(ts_us)), "ts_exact": ts_us.denominator == 1, "ts_s": repr(float(mdl.Ts)),
        "realization": q.realization, "delta": int(q.realization == "delta"),
        "hash": h.lower(), "hash32": f"0x{h[:8].upper()}u",
        "state_bounds": [{"index": j, "q": c_int(xq[j]), "f": int(q.f_x[j]), "degc": repr(float(q.state_bound[j]))}
                         for j in range(q.n_states)],
        "est_bound_q": eq, "est_bound_degc": repr(float(e)) if math.isfinite(e) else None,
        "est_bound_method": cert.estimate_error_method,
        "mode_error": ", ".join(_g(x) for x in cert.mode_error) or "-",
        "adversarial": _g(adv) if math.isfinite(adv) else "not run",
        # only with fixed_point.rounding = "dc" (the header line is absent otherwise)
        "dc_lsb": (", ".join(_g(x) for x in dc_error_lsb(q, *input_box(mdl)))
                   if getattr(q, "rounding", "nearest") == "dc" else None),
    }


def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())),
                              undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                              keep_trailing_newline=True, autoescape=False)


def render_template(name: str, ctx: dict) -> str:
    """Render one template of ``templates/`` with a context dict."""
    return _env().get_template(name).render(**ctx)


# ------------------------------------------------------- float backends
BACKENDS = ("fixed", "float32")
BENCH_BACKENDS = ("double",)           # bench only: bench/bench_target.py
_REAL = {"float32": ("float", np.float32, "f", "uint32_t"), "double": ("double", np.float64, "", "uint64_t")}


def c_real(v, real: str) -> str:
    """Exact C99 hexadecimal floating literal of a float32/float64 value."""
    v = float(v)
    if not math.isfinite(v):
        raise DesignError(f"non-finite coefficient {v} for the {real} backend")
    return v.hex() + ("f" if real == "float" else "")


def _bits(a: np.ndarray, dtype) -> list[str]:
    it = np.uint32 if dtype == np.float32 else np.uint64
    return [f"{int(b):#x}u" if dtype == np.float32 else f"UINT64_C({int(b):#x})"
            for b in np.asarray(a, dtype=dtype).view(it).ravel()]


def canonicalize_real(result, backend: str = "float32") -> dict:
    """Template context of the float backends (``observer_f32.*.j2``):
    the same design, the unquantized matrices rounded to float32 (float64
    for the bench-only ``double``), exact hexadecimal literals; the
    selftest's expected bits come from ``reference.run_real``."""
    from ..core.reference import real_tables, run_real

    if backend not in _REAL:
        raise DesignError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    real, dt, _suffix, bits_t = _REAL[backend]
    base = canonicalize(result)
    q, mdl = result.quantized, result.model
    p = result.prefix
    files = {"header": f"{p}.h", "source": f"{p}.c", "selftest": f"test/{p}_selftest.c",
             "design": artifact.FILE_NAME}
    coef = real_tables(q.F, q.G, dt)
    modes = [dict(md, rows=[[c_real(v, real) for v in row] for row in coef[k]])
             for k, md in enumerate(base["modes"])]
    amb_lit = c_real(dt(mdl.ambient_value), real)
    y0, vm, vu, vy = selftest_vector(result)
    scale_u = [2.0 ** -int(f) for f in q.f_u] + ([2.0 ** -int(q.f_T)] if q.ambient_runtime else [])
    fu = (np.asarray(vu, dtype=np.float64) * np.array(scale_u)).astype(dt) if q.n_api_inputs else \
        np.zeros((len(vm), 0), dtype=dt)
    fy = (np.asarray(vy, dtype=np.float64) * 2.0 ** -int(q.f_T)).astype(dt)
    fy0 = dt(y0 * 2.0 ** -int(q.f_T))
    off = q.y_offset * 2.0 ** -int(q.f_T) if q.y_offset else None
    tr = run_real(coef, q.estimate_index, fy0, vm, fu, fy, None if q.ambient_runtime else mdl.ambient_value,
                  off)
    ctx = dict(base, files=files, modes=modes, real=real, bits_t=bits_t, backend=backend,
               bench=backend in BENCH_BACKENDS, zero=c_real(0.0, real),
               ambient=dict(base["ambient"], literal=amb_lit),
               y_offset=None if off is None else {"literal": c_real(dt(off), real), "degc": _g(off)})
    ctx["test"] = {"steps": len(vm), "y0": c_real(fy0, real), "modes": [str(int(k)) for k in vm],
                   "u": [[c_real(v, real) for v in row] for row in fu] if q.n_api_inputs else
                   [[c_real(0.0, real)] for _ in vm],
                   "y": [c_real(v, real) for v in fy], "est": _bits(tr.est, dt),
                   "status": [str(int(v)) for v in tr.status],
                   "x": [_bits(row, dt) for row in tr.x]}
    return ctx


def render(result, backend: str = "fixed") -> dict[str, str]:
    """File name (relative, '/'-separated) -> text, for the whole folder.
    ``backend``: "fixed" (default, integers only) or "float32" (FPU MCUs;
    ``canonicalize_real``); "double" renders the bench-only implementation."""
    if backend == "fixed":
        ctx = canonicalize(result)
        f = ctx["files"]
        out = {
            f["header"]: render_template("observer.h.j2", ctx),
            f["source"]: render_template("observer.c.j2", ctx),
            RUNTIME_HEADER: (runtime_dir() / RUNTIME_HEADER).read_text(encoding="ascii"),
            f["selftest"]: render_template("selftest.c.j2", ctx),
            f["design"]: artifact.Artifact.from_result(result, f).text(),
        }
    else:
        ctx = canonicalize_real(result, backend)
        f = ctx["files"]
        out = {
            f["header"]: render_template("observer_f32.h.j2", ctx),
            f["source"]: render_template("observer_f32.c.j2", ctx),
            f["selftest"]: render_template("selftest_f32.c.j2", ctx),
            f["design"]: artifact.Artifact.from_result(result, f, backend).text(),
        }
    for name, text in out.items():
        try:
            text.encode("ascii")
        except UnicodeEncodeError as e:
            raise DesignError(f"{name}: non-ASCII text at offset {e.start}") from None
    return out


def write(result, out_dir, allow_uncertified: bool = False, backend: str = "fixed") -> Path:
    """Render and write the folder atomically (``atomic.atomic_dir``): all
    files go into a sibling temp folder, which then replaces ``out_dir``.
    An existing ``out_dir`` is replaced only once the new one is complete,
    and only if it is empty or a previous output (holds design.json).
    ``backend``: see :func:`render`."""
    out = Path(out_dir).absolute()
    if not result.certificate.certified and not allow_uncertified:
        why = "; ".join(" ".join(r.split()) for r in result.certificate.reasons)   # one line
        raise DesignError(f"observer {result.prefix!r} is not certified "
                          f"(rho_hat = {_g(result.certificate.rho_hat)}{': ' + why if why else ''}); "
                          "refusing to emit (use allow_uncertified / --allow-uncertified to emit anyway)")
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / artifact.FILE_NAME).is_file())):
        raise DesignError(f"{out} exists and is not a pydesign output folder; refusing to replace it")
    files = render(result, backend)  # every rendering failure happens before any disk write
    with atomic_dir(out) as tmp:
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)    # mkdtemp makes 0700; an output folder is ordinary
        for name, text in files.items():
            path = tmp / name
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "w", encoding="ascii", newline="\n") as fh:
                fh.write(text)
    return out
