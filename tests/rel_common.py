"""Shared helpers of the reliability tests (``tests/test_rel_*.py``) and of
``bench/bench_reliability.py``: tool probes, the stand-alone C drivers in
``tests/c/`` (binary vectors in, states out), the worst-case input search
for the state bounds, and small generation helpers.

Nothing here is imported by pydesign itself.
"""
from __future__ import annotations

import functools
import os
import re
import shutil
import struct
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"
CDIR = TESTS / "c"
EXAMPLES = ROOT / "examples"
SAN_FLAGS = ["-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g"]
# clang only: checks beyond "undefined": implicit conversions that change a
# value (truncation, sign change) and local array bounds. Not
# unsigned-integer-overflow: the fast row form of pd_fixed.h wraps uint64
# accumulators on purpose (well defined; the proof is about the true sum).
CLANG_EXTRA = ["-fsanitize=implicit-conversion,local-bounds"]
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1:abort_on_error=0:detect_stack_use_after_return=1",
           "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}


def in_ci() -> bool:
    """CI runs set CI=true (GitHub, GitLab, .ci/run)."""
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def sanitizer_env() -> dict:
    env = dict(os.environ)
    env.update(SAN_ENV)
    return env


# ------------------------------------------------------------------ probes
@functools.lru_cache(maxsize=None)
def probe(cc: str, flags: tuple) -> str:
    """'' if ``cc flags`` builds and runs a trivial program, else why not."""
    if not shutil.which(cc):
        return f"{cc} not installed"
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "p.c"
        src.write_text("#include <stdint.h>\n#include <stddef.h>\n"
                       "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n);\n"
                       "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }\n"
                       if "-fsanitize=fuzzer" in " ".join(flags) else
                       "int main(void) { return 0; }\n")
        exe = Path(tmp) / "p"
        r = subprocess.run([cc, *flags, str(src), "-o", str(exe)], capture_output=True, text=True)
        if r.returncode != 0:
            return f"{cc} {' '.join(flags)} does not link: {r.stderr.strip().splitlines()[-1:]}"
        args = ["-runs=1"] if "-fsanitize=fuzzer" in " ".join(flags) else []
        r = subprocess.run([str(exe), *args], capture_output=True, text=True, env=sanitizer_env(), timeout=60)
        if r.returncode != 0:
            return f"{cc} {' '.join(flags)}: the test program fails to run: {r.stderr.strip()[:200]}"
    return ""


def sanitizer_missing(cc: str) -> str:
    return probe(cc, tuple(san_flags(cc)))


def libfuzzer_missing() -> str:
    why = probe("clang", ("-fsanitize=fuzzer,address,undefined",))
    if why:
        return why + " (Debian: apt-get install clang libclang-rt-14-dev)"
    return ""


def san_flags(cc: str) -> list:
    return SAN_FLAGS + (CLANG_EXTRA if "clang" in Path(cc).name else [])


# ------------------------------------------------------------- generation
def generate(config, out: Path, allow_uncertified: bool = False, **fixed_point):
    """pipeline.build + emit.write; returns the PipelineResult (the build
    shared by the workers of a pytest run: ``synthetic.shared_build``)."""
    from pydesign.codegen import emit

    from synthetic import shared_build

    result = shared_build(config, **fixed_point)
    emit.write(result, out, allow_uncertified=allow_uncertified)
    return result


def design_doc(out: Path):
    """The folder's design.json as a read-only mapping (validated by ``artifact.load``)."""
    from pydesign.codegen import artifact

    return artifact.load(out).doc


def api_names(doc: dict) -> tuple:
    """(prefix, PREFIX, header file, source file)."""
    p = doc["prefix"]
    return p, p.upper(), doc["files"]["header"], doc["files"]["source"]


# ------------------------------------------------------------ C drivers
def runtime_module(tmp: Path, cdef: str, split: int | None = None):
    """``c_runtime/pd_fixed.h`` compiled through cffi with the prototypes
    ``cdef`` (fresh folder, unique module name); ``split`` sets
    ``PD_SPLIT_MUL`` (None: the header's default). Returns ``(ffi, lib)``."""
    import uuid

    import cffi

    from pydesign.verify.check import import_cffi
    from pydesign.resources import runtime_dir

    ffi = cffi.FFI()
    ffi.cdef(cdef)
    name = f"_pdcrt_{uuid.uuid4().hex[:12]}"
    define = "" if split is None else f"#define PD_SPLIT_MUL {split}\n"
    ffi.set_source(name, define + '#include "pd_fixed.h"', include_dirs=[str(runtime_dir())],
                   extra_compile_args=["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wconversion"])
    mod = import_cffi(ffi, name, tmp)
    return mod.ffi, mod.lib


def compile_exe(sources, exe: Path, include_dirs, cc: str, extra=(), defines=()) -> Path:
    """Strict flags (check.STRICT_FLAGS) + ``extra``; raises CompileError."""
    from pydesign.verify.check import STRICT_FLAGS, compile_c

    flags = list(STRICT_FLAGS) + list(extra) + [f"-D{d}" for d in defines]
    return compile_c(list(sources), exe, include_dirs=list(include_dirs), flags=flags, cc=cc, link=True)


def build_vectors_driver(out: Path, exe: Path, cc: str = "gcc", sanitize: bool = True,
                         defines=()) -> Path:
    """tests/c/pd_vectors.c + the emitted observer (+ runtime header);
    ``defines`` e.g. ``["PD_SPLIT_MUL=1"]`` (the ARMv6-M multiply path)."""
    doc = design_doc(out)
    p, P, header, source = api_names(doc)
    extra = san_flags(cc) if sanitize else ["-O1"]
    return compile_exe([CDIR / "pd_vectors.c", Path(out) / source], exe, [out], cc, extra,
                       [f'PD_HEADER="{header}"', f"PD_PREFIX={p}", f"PD_UPREFIX={P}", *defines])


def write_vectors(path: Path, n_inputs: int, n_states: int, trajs) -> None:
    """trajs: [(y0, modes (N,), u (N, n_inputs), y (N,))] -> the PDV1 file."""
    parts = [b"PDV1", struct.pack("<III", n_inputs, n_states, len(trajs))]
    for y0, modes, u, y in trajs:
        modes = np.asarray(modes, dtype=np.int64)
        N = len(modes)
        parts.append(struct.pack("<iI", int(y0), N))
        parts.append(modes.astype(np.uint8).tobytes())
        parts.append(np.asarray(u, dtype=np.int64).reshape(N, n_inputs).astype("<i4").tobytes())
        parts.append(np.asarray(y, dtype=np.int64).astype("<i4").tobytes())
    Path(path).write_bytes(b"".join(parts))


def read_results(path: Path, n_states: int, lengths) -> list:
    """PDR1 file -> [(est (N,), status (N,), x (N, n), sat)]."""
    buf = Path(path).read_bytes()
    assert buf[:4] == b"PDR1", "bad result file"
    off, out = 4, []
    for N in lengths:
        rec = np.frombuffer(buf, dtype="<i4", count=N * (2 + n_states), offset=off).reshape(N, 2 + n_states)
        off += 4 * rec.size
        sat = struct.unpack_from("<I", buf, off)[0]
        off += 4
        out.append((rec[:, 0].astype(np.int64), rec[:, 1].astype(np.int64), rec[:, 2:].astype(np.int64), sat))
    assert off == len(buf), "trailing bytes in result file"
    return out


@dataclass
class Replay:
    """Outcome of replaying trajectories through a driver."""

    steps: int
    mismatches: int
    saturations: int
    stderr: str
    returncode: int
    first: str = ""


def replay(exe: Path, out: Path, trajs, q=None, tmp: Path | None = None, timeout: float = 600) -> Replay:
    """Run the driver on ``trajs`` and compare every state of every step,
    the estimates, the status codes and the final sat_count with
    ``reference.run_fixed`` (``q`` defaults to the folder's design.json)."""
    from pydesign.verify.check import load_quantized
    from pydesign.core.fixedpoint import UINT32_MAX
    from pydesign.core.reference import run_fixed

    doc = design_doc(out)
    q = q if q is not None else load_quantized(out)
    n, nu = len(doc["states"]), len(doc["inputs"])
    tmp = Path(tmp or tempfile.mkdtemp(prefix="pdrel-"))
    fin, fout = tmp / f"{exe.name}.in", tmp / f"{exe.name}.out"
    write_vectors(fin, nu, n, trajs)
    r = subprocess.run([str(exe), str(fin), str(fout)], capture_output=True, text=True,
                       env=sanitizer_env(), timeout=timeout)
    if r.returncode != 0:
        return Replay(0, -1, 0, r.stderr, r.returncode)
    res = read_results(fout, n, [len(t[1]) for t in trajs])
    steps = mism = sats = 0
    first = ""
    for (y0, modes, u, y), (est, status, x, sat) in zip(trajs, res):
        ref = run_fixed(q, y0, modes, u, y)
        bad = (est != ref.est) | (status != ref.status) | np.any(x != ref.x[1:], axis=1)
        nb = int(np.count_nonzero(bad)) + int(sat != min(ref.sat_count, UINT32_MAX))
        if nb and not first:
            k = int(np.flatnonzero(bad)[0]) if bad.any() else len(modes)
            first = f"step {steps + k}"
        mism += nb
        steps += len(modes)
        sats += sat
    return Replay(steps, mism, sats, r.stderr, r.returncode, first)


def data_trajectory(out: Path, csv: Path):
    """A bundled log in the API's integer formats (one trajectory)."""
    from pydesign.studies import data
    from pydesign.verify.check import load_quantized

    q = load_quantized(out)
    doc = design_doc(out)
    log = data.load_log(csv, [i["name"] for i in doc["inputs"][:q.n_heaters]],
                        doc["ambient"]["value"])
    u, y = data.api_inputs(q, log)
    return int(y[0]), log.mode, u, y


# ---------------------------------------------------- worst-case inputs
def _costates(FT: np.ndarray, sig: np.ndarray, c_end: np.ndarray) -> np.ndarray:
    N, n = len(sig), len(c_end)
    C = np.empty((N + 1, n))
    C[N] = c_end
    for t in range(N - 1, -1, -1):
        C[t] = FT[sig[t]] @ C[t + 1]
    return C


def _value(F, G, sig, c_end, wc, half, y_lo, y_hi):
    """Exact max over the input box of c_end' x[N] for the mode sequence sig
    (bang-bang inputs), the costates and the best start y0."""
    C = _costates(np.transpose(F, (0, 2, 1)), sig, c_end)
    V = np.einsum("tnd,tn->td", G[sig], C[1:])      # G_k' c_{t+1} for the chosen modes
    val = float((V @ wc + np.abs(V) @ half).sum())
    s = float(C[0].sum())
    y0 = y_hi if s > 0 else y_lo
    return val + s * y0, C, y0


@dataclass
class WorstCase:
    """A worst-case trajectory for ``sign * x[state]`` at the final step."""

    state: int
    sign: int
    value: float              # sign * x_state[N] reached by the float observer
    y0: float
    modes: np.ndarray         # (N,)
    w: np.ndarray             # (N, m + 2) physical [u, y, ambient], at box corners


def worst_case(F, G, lo, hi, y_lo, y_hi, state: int, sign: int, N: int, iters: int = 12,
               seed: int = 0, restarts: int = 1) -> WorstCase:
    """Worst-case inputs and switching for ``sign * x_state[N]``.

    For a fixed mode sequence the maximum over the input box is exact:
    ``w_t`` is the box corner given by the sign of the impulse response
    towards the state, ``G_k' c_{t+1}`` with the costate
    ``c_t = F_{k_t}' c_{t+1}``, ``c_N = sign e_state`` (and the best start
    ``y0``). The mode sequence is improved by the maximum principle:
    forward in time, each step takes the mode that maximises the
    Hamiltonian ``c_{t+1}' (F_k x_t + G_k w)`` over the modes and the box
    (a greedy per-step mode choice steered by the costates of the current
    sequence), until the value stops growing. Starts: every constant mode,
    then ``restarts - 1`` random dwell sequences."""
    M, n, _ = F.shape
    wc, half = (lo + hi) / 2, (hi - lo) / 2
    c_end = np.zeros(n)
    c_end[state] = sign
    GT = np.transpose(G, (0, 2, 1))
    FT, Fl = np.transpose(F, (0, 2, 1)), list(F)
    rng = np.random.default_rng(seed)
    starts = [np.full(N, k) for k in range(M)]
    starts = [max(starts, key=lambda s: _value(F, G, s, c_end, wc, half, y_lo, y_hi)[0])]
    for _ in range(restarts - 1):
        starts.append(np.repeat(rng.integers(0, M, N // 40 + 1), 40)[:N])
    best = (-np.inf, None, None)
    for sig in starts:
        cur = -np.inf
        for _ in range(iters):
            v, C, y0 = _value(F, G, sig, c_end, wc, half, y_lo, y_hi)
            if v > best[0]:
                best = (v, sig.copy(), y0)
            if v <= cur + 1e-12 * abs(cur):
                break
            cur = v
            # what does not depend on x for all steps at once (G_k' c, its
            # support over the box, the bang-bang G_k w, F_k' c); only x is
            # sequential: the Hamiltonian of mode k is x' (F_k' c) + support
            GC = (GT[None] @ C[1:, None, :, None])[..., 0]                    # (N, M, d)
            g = GC @ wc + np.abs(GC) @ half                                    # (N, M)
            Gw = (G[None] @ (wc + np.where(GC > 0, half, -half))[..., None])[..., 0]   # (N, M, n)
            D = (FT[None] @ C[1:, None, :, None])[..., 0]                     # (N, M, n)
            x = np.full(n, y0)
            new = np.empty_like(sig)
            for t, (Dt, gt, gw) in enumerate(zip(D, g, Gw)):
                k = int((Dt @ x + gt).argmax())
                new[t] = k
                x = Fl[k] @ x + gw[k]
            sig = new
    v, sig, y0 = best
    C = _costates(np.transpose(F, (0, 2, 1)), sig, c_end)
    V = np.einsum("tnd,tn->td", G[sig], C[1:])
    w = wc + np.where(V > 0, half, -half)
    return WorstCase(state, sign, v, y0, sig, w)


def worst_cases_all(F, G, lo, hi, y_lo, y_hi, N: int, iters: int = 12, seed: int = 0,
                    restarts: int = 1) -> list:
    """:func:`worst_case` for every state and both signs, ``[(state 0, +1),
    (0, -1), (1, +1), ...]``, the searches run side by side: the same
    starts, the same greedy maximum-principle sweeps and stopping rule per
    search, but one Python loop over the time steps for all of them (the
    per-step loops are the search's cost). Values agree with
    :func:`worst_case` up to float rounding (test_rel_bounds compares)."""
    M, n, _ = F.shape
    wc, half = (lo + hi) / 2, (hi - lo) / 2
    pairs = [(i, s) for i in range(n) for s in (1, -1)]
    P = len(pairs)
    c_end = np.zeros((P, n))
    for p, (i, s) in enumerate(pairs):
        c_end[p, i] = s
    FT = np.transpose(F, (0, 2, 1))
    GT = np.transpose(G, (0, 2, 1))

    def values(sig, ce):
        """Batched _value: sig (S, N), ce (S, n) -> v (S,), C (S, N + 1, n), y0 (S,)."""
        S = len(sig)
        C = np.empty((S, N + 1, n))
        C[:, N] = ce
        for t in range(N - 1, -1, -1):
            C[:, t] = (FT[sig[:, t]] @ C[:, t + 1, :, None])[..., 0]
        V = np.einsum("stnd,stn->std", G[sig], C[:, 1:])
        v = (V @ wc + np.abs(V) @ half).sum(axis=1)
        s0 = C[:, 0].sum(axis=1)
        y0 = np.where(s0 > 0, y_hi, y_lo)
        return v + s0 * y0, C, y0

    # the best constant mode per search (worst_case's first start)
    const = np.stack([np.full(N, k) for k in range(M)])
    vc = np.stack([values(const, np.repeat(c_end[p:p + 1], M, axis=0))[0] for p in range(P)])   # (P, M)
    rng = np.random.default_rng(seed)
    rand = [np.repeat(rng.integers(0, M, N // 40 + 1), 40)[:N] for _ in range(restarts - 1)]
    sig = np.stack([const[int(np.argmax(vc[p]))] if r == 0 else rand[r - 1]
                    for p in range(P) for r in range(restarts)])                     # (S, N)
    ce = np.repeat(c_end, restarts, axis=0)
    S = len(sig)
    owner = np.repeat(np.arange(P), restarts)
    best_v = np.full(P, -np.inf)
    best_sig = np.zeros((P, N), dtype=sig.dtype)
    best_y0 = np.zeros(P)
    cur = np.full(S, -np.inf)
    active = np.ones(S, dtype=bool)
    for _ in range(iters):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        v, C, y0 = values(sig[idx], ce[idx])
        for j, s_ in enumerate(idx):          # in start order: the first of equal values is kept
            p = owner[s_]
            if v[j] > best_v[p]:
                best_v[p], best_sig[p], best_y0[p] = v[j], sig[s_], y0[j]
        c = cur[idx]
        stop = np.isfinite(c) & (v <= c + 1e-12 * np.abs(np.where(np.isfinite(c), c, 0.0)))
        cur[idx] = v
        active[idx[stop]] = False
        go = ~stop
        if not go.any():
            break
        idx, C, y0 = idx[go], C[go], y0[go]
        Cn = np.ascontiguousarray(np.swapaxes(C[:, 1:], 0, 1))                  # (N, A, n), time first
        GC = np.einsum("mdn,tan->tamd", GT, Cn)                                  # (N, A, M, d)
        g = GC @ wc + np.abs(GC) @ half                                          # (N, A, M)
        Gw = np.einsum("mnd,tamd->tamn", G, wc + np.where(GC > 0, half, -half))  # (N, A, M, n)
        D = np.einsum("mkn,tan->tamk", FT, Cn)                                   # (N, A, M, n): F_k' c
        x = np.repeat(y0[:, None], n, axis=1)
        new = np.empty((len(idx), N), dtype=sig.dtype)
        ar = np.arange(len(idx))
        for t in range(N):
            k = ((D[t] @ x[:, :, None])[..., 0] + g[t]).argmax(axis=1)
            new[:, t] = k
            x = (F[k] @ x[:, :, None])[..., 0] + Gw[t, ar, k]
        sig[idx] = new
    out = []
    for p, (i, s) in enumerate(pairs):
        sg = best_sig[p]
        C = _costates(FT, sg, c_end[p])
        V = np.einsum("tnd,tn->td", G[sg], C[1:])
        w = wc + np.where(V > 0, half, -half)
        out.append(WorstCase(i, s, float(best_v[p]), float(best_y0[p]), sg.copy(), w))
    return out


def horizon(F, tol: float = 1e-3, cap: int = 40000) -> int:
    """Steps until the slowest mode's response decays to ``tol``."""
    r = max(float(np.max(np.abs(np.linalg.eigvals(f)))) for f in F)
    if r >= 1:
        return cap
    return int(min(cap, max(200, np.ceil(np.log(tol) / np.log(r)))))


def to_api(q, model, wc: WorstCase):
    """A worst case as one integer trajectory for the C API (inputs at the
    quantized range ends: exactly the declared values up to half an LSB)."""
    from pydesign.core.fixedpoint import to_fixed

    m = q.n_heaters
    N = len(wc.modes)
    u = np.zeros((N, q.n_api_inputs), dtype=np.int64)
    for j in range(m):
        u[:, j] = [to_fixed(v, int(q.f_u[j])) for v in wc.w[:, j]]
    if q.ambient_runtime:
        u[:, m] = [to_fixed(v, q.f_T) for v in wc.w[:, m + 1]]
    y = np.array([to_fixed(v, q.f_T) for v in wc.w[:, m]], dtype=np.int64)
    return to_fixed(wc.y0, q.f_T), wc.modes.astype(np.int64), u, y


def header_functions(path: Path) -> dict:
    """``static inline`` functions of pd_fixed.h: name -> C prototype."""
    text = Path(path).read_text()
    out = {}
    for m in re.finditer(r"static inline\s+([A-Za-z0-9_ ]+?)\s+(pd_\w+)\s*\(([^)]*)\)\s*\{", text):
        ret, name, args = m.group(1).strip(), m.group(2), " ".join(m.group(3).split())
        out[name] = f"{ret} {name}({args});"
    return out
