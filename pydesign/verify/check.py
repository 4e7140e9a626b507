"""Stage 8 -- check: the emitted C, compiled on the host, against the
bit-exact Python model ``reference.run_fixed``.

Works from the output folder alone: ``design.json`` (read through
:mod:`pydesign.codegen.artifact`) gives back the ``Quantized`` and the
trajectory harness is rendered from it, so ``pydesign check DIR`` needs no
design file. :class:`CheckReport` is the one report type of every
bit-exactness comparison (host here, the emulated target in
``verify.target.pil``).

The observer source is compiled with the strict flags (:data:`STRICT_FLAGS`)
into an object file first and linked into the cffi extension (API mode, out
of line), so cffi's own generated wrapper is not held to ``-Werror``. Each
:func:`build` uses a fresh temporary folder and a unique module name:
cffi cannot rebuild a module name in one process once its folder is gone.
"""
from __future__ import annotations

import atexit
import importlib.util
import os
import shutil
import subprocess
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..codegen import artifact
from ..codegen.artifact import Artifact
from ..errors import DesignError
from ..core.fixedpoint import INT32_MAX, INT32_MIN, UINT32_MAX
from ..core.quantize import Quantized
from ..core.reference import run_fixed

STRICT_FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion",
                "-Wsign-conversion", "-Werror"]


class CompileError(DesignError):
    """The emitted C did not compile; ``stderr`` has the compiler output."""

    def __init__(self, message: str, stderr: str = ""):
        super().__init__(message)
        self.stderr = stderr


def load_quantized(out_dir) -> Quantized:
    """The folder's ``Quantized``: ``artifact.load(out_dir).quantized()``."""
    return artifact.load(out_dir).quantized()


def compiler() -> str:
    """C compiler for the host build: $CC, else gcc, else cc."""
    return os.environ.get("CC") or shutil.which("gcc") or "cc"


def compile_c(sources, out: Path, include_dirs=(), flags=STRICT_FLAGS, cc=None, link=False) -> Path:
    """Compile (``-c``) or compile-and-link ``sources`` with ``flags``;
    raise :class:`CompileError` with the compiler's output on failure."""
    cmd = [cc or compiler(), *flags, *(f"-I{d}" for d in include_dirs)]
    cmd += [str(s) for s in sources] + ([] if link else ["-c"]) + ["-o", str(out)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True)
    except (FileNotFoundError, PermissionError):
        raise CompileError(f"no C compiler: {cmd[0]!r} not found; install gcc or clang, or set CC", "") from None
    if r.returncode != 0:
        first = next((ln for ln in r.stderr.splitlines() if "error" in ln), r.stderr.strip()[:200])
        raise CompileError(f"compiling {', '.join(Path(s).name for s in sources)} failed: {first}", r.stderr)
    return out


def _run_decl(p: str) -> str:
    return (f"int {p}_run({p}_state_t *s, int32_t y0, size_t n, const uint8_t *modes,"
            " const int32_t *u, const int32_t *y, int32_t *est, int *status);")


REAL_FLAGS = ["-ffp-contract=off"]    # float backends: no fused multiply-add


def real_type(art: Artifact) -> str:
    """C type of a float backend's values."""
    return "double" if art.backend == "double" else "float"


def _run_decl_real(p: str, real: str) -> str:
    return (f"int {p}_run({p}_state_t *s, const {real} *y0, size_t n, const uint8_t *modes,"
            f" const {real} *u, const {real} *y, {real} *est, int *status);")


def _cdef_real(art: Artifact) -> str:
    p, P, r = art.prefix, art.prefix.upper(), real_type(art)
    return f"""
typedef struct {{ {r} x[{art.n_states}]; uint8_t mode; }} {p}_state_t;
void {p}_init({p}_state_t *s, {r} y0);
int {p}_step({p}_state_t *s, uint8_t mode, const {r} *u, {r} y);
{r} {p}_estimate(const {p}_state_t *s);
{_run_decl_real(p, r)}
#define {P}_N_MODES ...
#define {P}_N_STATES ...
#define {P}_N_INPUTS ...
#define {P}_ERR_MODE ...
"""


def _cdef(art: Artifact) -> str:
    p, P = art.prefix, art.prefix.upper()
    return f"""
typedef struct {{ int32_t x[{art.n_states}]; uint32_t sat_count; uint8_t mode; }} {p}_state_t;
void {p}_init({p}_state_t *s, int32_t y0);
int {p}_step({p}_state_t *s, uint8_t mode, const int32_t *u, int32_t y);
int32_t {p}_estimate(const {p}_state_t *s);
{_run_decl(p)}
#define {P}_N_MODES ...
#define {P}_N_STATES ...
#define {P}_N_INPUTS ...
#define {P}_ERR_MODE ...
"""


def build(out_dir, extra_flags=()):
    """Compile ``<prefix>.c`` + the trajectory harness into a fresh cffi
    extension and import it; returns the module (``.ffi``, ``.lib``).
    ``extra_flags`` are added to the strict flags (e.g. ``-DPD_SPLIT_MUL=1``
    to run the ARMv6-M split multiplies on the host). Float backends are
    compiled with ``-ffp-contract=off``."""
    import cffi

    from ..codegen.emit import render_template

    out_dir = Path(out_dir).resolve()
    art = artifact.load(out_dir)
    p = art.prefix
    fixed = art.backend == "fixed"
    bdir = Path(tempfile.mkdtemp(prefix=f"pydesign-{p}-"))
    atexit.register(shutil.rmtree, bdir, True)
    traj = bdir / "trajectory.c"
    hctx = {"prefix": p, "header": art.files["header"], "nu": art.n_inputs, "real": real_type(art)}
    traj.write_text(render_template("trajectory.c.j2" if fixed else "trajectory_f32.c.j2", hctx),
                    encoding="ascii")
    flags = STRICT_FLAGS + ["-fPIC"] + ([] if fixed else REAL_FLAGS) + list(extra_flags)
    objs = [compile_c([src], bdir / f"{src.stem}.o", [out_dir], flags)
            for src in (out_dir / art.files["source"], traj)]
    name = f"_pd_host_{p}_{uuid.uuid4().hex[:12]}"
    ffi = cffi.FFI()
    ffi.cdef(_cdef(art) if fixed else _cdef_real(art))
    decl = _run_decl(p) if fixed else _run_decl_real(p, real_type(art))
    ffi.set_source(name, f'#include "{art.files["header"]}"\n{decl}\n',
                   include_dirs=[str(out_dir)], extra_objects=[str(o) for o in objs])
    return import_cffi(ffi, name, bdir)


def import_cffi(ffi, name: str, tmpdir) -> object:
    """Compile the out-of-line cffi module ``name`` (``ffi.set_source``
    done) in ``tmpdir`` and import it; returns the module (``.ffi``,
    ``.lib``). Fails with ``CompileError``."""
    try:
        so = ffi.compile(tmpdir=str(tmpdir), verbose=False)
    except Exception as e:  # cffi raises VerificationError / distutils errors
        raise CompileError(f"building the cffi host module failed: {e}", str(e)) from None
    spec = importlib.util.spec_from_file_location(name, so)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class HostObserver:
    """The emitted observer compiled for the host.

    ``run`` makes ONE C call per trajectory. ``lib``/``ffi``/``fn`` give the
    raw API (``fn("step")`` is ``lib.<prefix>_step``); ``artifact`` the
    folder's :class:`~pydesign.codegen.artifact.Artifact`."""

    def __init__(self, out_dir, extra_flags=()):
        self.artifact = artifact.load(out_dir)
        self.prefix = self.artifact.prefix
        self.backend = self.artifact.backend
        self.module = build(out_dir, extra_flags)
        self.ffi, self.lib = self.module.ffi, self.module.lib
        self.n_states, self.n_inputs = self.artifact.n_states, self.artifact.n_inputs

    def fn(self, name: str):
        return getattr(self.lib, f"{self.prefix}_{name}")

    def new_state(self):
        return self.ffi.new(f"{self.prefix}_state_t *")

    def run(self, y0: int, modes, u, y):
        """init(y0) then N steps. modes (N,) in 0..255; u (N, n_inputs)
        int32; y (N,) int32. Returns (est (N,) int64 -- before each step,
        x_final (n,) int64, sat_count int, status (N,) int64)."""
        modes = np.asarray(modes)
        if modes.size and (modes.min() < 0 or modes.max() > 255):
            raise ValueError("modes must fit uint8_t")
        if self.backend != "fixed":
            return self._run_real(y0, modes, u, y)
        N = len(modes)
        modes = np.ascontiguousarray(modes, dtype=np.uint8)
        u = np.asarray(u, dtype=np.int64).reshape(N, self.n_inputs)
        y = np.asarray(y, dtype=np.int64)
        for a in (u, y, np.asarray(y0)):
            if a.size and (a.min() < INT32_MIN or a.max() > INT32_MAX):
                raise ValueError("inputs must be int32")
        u = np.ascontiguousarray(u, dtype=np.int32)
        y = np.ascontiguousarray(y, dtype=np.int32)
        est = np.zeros(N, dtype=np.int32)
        status = np.zeros(N, dtype=np.intc)
        s = self.new_state()
        fb = self.ffi.from_buffer
        u_ptr = fb("int32_t[]", u) if u.size else self.ffi.NULL
        self.fn("run")(s, int(y0), N, fb("uint8_t[]", modes), u_ptr, fb("int32_t[]", y),
                       fb("int32_t[]", est, require_writable=True),
                       fb("int[]", status, require_writable=True))
        return (est.astype(np.int64), np.array(list(s.x), dtype=np.int64), int(s.sat_count),
                status.astype(np.int64))

    def _run_real(self, y0, modes, u, y):
        """Float backends: (est (N,) float32/float64, x_final (n,), 0, status)."""
        dt = np.float64 if self.backend == "double" else np.float32
        real = "double" if dt == np.float64 else "float"
        N = len(modes)
        modes = np.ascontiguousarray(modes, dtype=np.uint8)
        u = np.ascontiguousarray(np.asarray(u, dtype=dt).reshape(N, self.n_inputs))
        y = np.ascontiguousarray(np.asarray(y, dtype=dt))
        est = np.zeros(N, dtype=dt)
        status = np.zeros(N, dtype=np.intc)
        s = self.new_state()
        fb = self.ffi.from_buffer
        u_ptr = fb(f"{real}[]", u) if u.size else self.ffi.NULL
        y0p = self.ffi.new(f"{real} *", float(dt(y0)))
        self.fn("run")(s, y0p, N, fb("uint8_t[]", modes), u_ptr, fb(f"{real}[]", y),
                       fb(f"{real}[]", est, require_writable=True),
                       fb("int[]", status, require_writable=True))
        return est, np.array(list(s.x), dtype=dt), 0, status.astype(np.int64)


@dataclass(frozen=True)
class CheckReport:
    """Result of a bit-exactness check: :func:`check` (host build against
    the Python model) and ``verify.target.pil_check`` (emulated target
    against the host build and the model).

    steps : steps compared (all trajectories).  trajectories : how many.
    mismatches : steps whose estimate or status differ, plus one per
        trajectory whose final state or sat_count differ.
    first_mismatch : global step index of the first one (a final-state
        mismatch counts at the trajectory's end), or None.
    saturations : total saturations counted by the C code (0 for the float
        backends).
    verdict : one line.
    target : "host" or the emulated CPU's name.  backend : "fixed",
        "float32" or "double".
    """

    steps: int
    trajectories: int
    mismatches: int
    first_mismatch: int | None
    saturations: int
    verdict: str
    target: str = "host"
    backend: str = "fixed"

    @property
    def ok(self) -> bool:
        return self.mismatches == 0

    @property
    def cpu(self) -> str:
        """The target's name (the emulated CPU for a PIL check)."""
        return self.target


def compare(observers, reference, trajectories, *, fixed: bool = True) -> tuple[int, int, int | None, int]:
    """Run every observer (``.run(y0, modes, u, y)`` -> (est, x_final,
    sat_count, status)) on every trajectory and compare it with
    ``reference(y0, modes, u, y)`` (a ``FixedTrace``/``RealTrace``): the
    estimate and status of each step, the final state and (fixed) the
    saturation count, exactly (float: bit for bit, NaN payloads aside).
    Returns (steps, mismatches, first mismatch or None, saturations of
    the first observer) for :class:`CheckReport`."""
    same = (lambda a, b: np.asarray(a) == np.asarray(b)) if fixed else _same_bits
    steps = mism = sats = 0
    first = None
    for y0, modes, u, y in trajectories:
        modes = np.asarray(modes, dtype=np.int64)
        N = len(modes)
        ref = reference(y0, modes, u, y)
        ref_sat = min(ref.sat_count, UINT32_MAX) if fixed else 0
        bad_step, bad_end, sat0 = np.zeros(N, dtype=bool), False, None
        for obs in observers:
            est, xf, sat, status = obs.run(y0, modes, u, y)
            bad_step |= ~same(est, ref.est) | (np.asarray(status) != ref.status)
            bad_end = bad_end or not (bool(np.all(same(xf, ref.x[N]))) and sat == ref_sat)
            sat0 = sat if sat0 is None else sat0
        bad = np.flatnonzero(bad_step)
        if bad_end:
            bad = np.append(bad, N)
        if bad.size and first is None:
            first = steps + int(bad[0])
        mism += int(bad.size)
        steps += N
        sats += int(sat0 or 0)
    return steps, mism, first, sats


def _held(rng, N: int, choices: np.ndarray, mean_dwell: float) -> np.ndarray:
    """(N, len(choices)) piecewise-constant columns: each column's values
    drawn from its row of ``choices`` and held for random (geometric) dwells."""
    cols = []
    for c in choices:
        d = rng.geometric(1 / mean_dwell, size=N)
        cols.append(np.repeat(rng.choice(c, size=N), d)[:N])
    return np.stack(cols, axis=1)


def random_trajectories(art: Artifact, n_steps: int, seed: int = 0):
    """Random test trajectories [(y0, modes, u, y)] totalling n_steps, inputs
    ordered [u..., y] with ranges from design.json:

    0. in range, mode dwell mean 50 steps (40 %);
    1. exact range ends, fast switching (25 %);
    2. full int32 mix: specials, raw int32, in range (15 %);
    3. extremes HELD for ~500 steps, so a slow observer really saturates (10 %);
    4. in range again (recovery from saturation, 10 %).
    Each has a few invalid modes (M, M+1, 255)."""
    rng = np.random.default_rng(seed)
    M = art.n_modes
    urng = np.array([i.range_q for i in art.inputs], dtype=np.int64).reshape(-1, 2)
    ylo, yhi = art.output.range_q
    lo = np.concatenate([urng[:, 0], [ylo]])
    hi = np.concatenate([urng[:, 1], [yhi]])
    specials = np.array([INT32_MIN, INT32_MAX, INT32_MIN + 1, INT32_MAX - 1, 0, -1, 1], dtype=np.int64)
    sizes = [int(n_steps * f) for f in (0.40, 0.25, 0.15, 0.10)]
    sizes.append(n_steps - sum(sizes))
    out = []
    for kind, N in enumerate(sizes):
        if N <= 0:
            continue
        modes = _held(rng, N, [np.arange(M)], 3 if kind == 1 else 50)[:, 0]
        bad = rng.integers(0, N, size=min(5, N))
        modes[bad] = rng.choice([M, min(M + 1, 255), 255], size=len(bad))
        w = rng.integers(lo, hi + 1, size=(N, len(lo)))
        if kind == 1:
            ends = np.where(rng.integers(0, 2, size=w.shape) == 1, hi, lo)
            w = np.where(rng.random(w.shape) < 0.7, ends, w)
        elif kind == 2:
            pick = rng.random(w.shape)
            raw = rng.integers(INT32_MIN, INT32_MAX + 1, size=w.shape)
            w = np.where(pick < 0.4, rng.choice(specials, size=w.shape), np.where(pick < 0.7, raw, w))
        elif kind == 3:
            w = _held(rng, N, [np.concatenate([specials[:2], [a, b]]) for a, b in zip(lo, hi)], 500)
        y0 = int(rng.choice(specials)) if kind in (2, 3) else int(rng.integers(ylo, yhi + 1))
        out.append((y0, modes, w[:, :-1], w[:, -1]))
    return out


def real_trajectories(art: Artifact, n_steps: int, seed: int = 0, dtype=np.float32):
    """Random trajectories for the float backends, physical units: the
    integer ones of :func:`random_trajectories` (same kinds: in range,
    range ends, int32 extremes, held extremes, recovery, invalid modes)
    scaled by each input's LSB, plus a short one with huge magnitudes
    (+-1e30, +-3e38: overflow to inf and NaN)."""
    f_in = [i.frac_bits for i in art.inputs]
    f_y = art.output.frac_bits
    out = []
    for y0, modes, u, y in random_trajectories(art, n_steps, seed):
        uu = (np.asarray(u, np.float64) * np.ldexp(1.0, -np.array(f_in, dtype=int))).astype(dtype) \
            if len(f_in) else np.zeros((len(modes), 0), dtype)
        out.append((dtype(y0 * 2.0 ** -f_y), np.asarray(modes), uu,
                    (np.asarray(y, np.float64) * 2.0 ** -f_y).astype(dtype)))
    rng = np.random.default_rng(seed + 1)
    N = 64
    big = np.array([1e30, -1e30, 3e38, -3e38, 0.0, 1e-30], dtype=dtype)
    out.append((dtype(25.0), rng.integers(0, art.n_modes, N), rng.choice(big, (N, len(f_in))),
                rng.choice(big, N)))
    return out


def _same_bits(a, b) -> np.ndarray:
    """Elementwise bit equality of float arrays, every NaN equal to every
    NaN (x86 and ARM produce different default-NaN payloads)."""
    a, b = np.asarray(a), np.asarray(b)
    it = np.uint64 if a.dtype == np.float64 else np.uint32
    return (a.view(it) == b.view(it)) | (np.isnan(a) & np.isnan(b))


def reference_real(art: Artifact):
    """``reference.run_real`` of a float-backend artifact, as a function of
    one trajectory ``(y0, modes, u, y)``."""
    from ..core.reference import real_tables, run_real

    dtype = np.float64 if art.backend == "double" else np.float32
    coef = real_tables([md.F for md in art.modes], [md.G for md in art.modes], dtype)
    amb = None if art.ambient_runtime else art.ambient_value
    off = art.y_offset * 2.0 ** -int(art.doc["quantized"]["f_T"]) if art.y_offset else None
    return lambda y0, modes, u, y: run_real(coef, art.estimate_index, y0, modes, u, y, amb, off)


def check_real(out_dir, n_random: int = 100000, seed: int = 0, host=None) -> CheckReport:
    """Float backends: the host build against ``reference.run_real``, bit
    for bit (NaN payloads aside), on :func:`real_trajectories`."""
    art = artifact.load(out_dir)
    host = host or HostObserver(out_dir)
    dt = np.float64 if art.backend == "double" else np.float32
    trajs = real_trajectories(art, n_random, seed, dt)
    steps, mism, first, _ = compare([host], reference_real(art), trajs, fixed=False)
    verdict = (f"PASS: {steps} {art.backend} steps in {len(trajs)} trajectories bit-exact against the "
               "numpy reference") if not mism else \
        f"FAIL: {mism} mismatches in {steps} steps, first at step {first}"
    return CheckReport(steps=steps, trajectories=len(trajs), mismatches=mism, first_mismatch=first,
                       saturations=0, verdict=verdict, backend=art.backend)


def _as_trajectories(data):
    if data is None:
        return []
    if isinstance(data, dict):
        return [(data["y0"], data["modes"], data["u"], data["y"])]
    if len(data) == 4 and np.ndim(data[0]) == 0:
        return [tuple(data)]
    return [tuple(t) for t in data]


def check(out_dir, n_random: int = 100000, data=None, seed: int = 0) -> CheckReport:
    """Compile the folder's observer and compare it bit for bit with
    ``reference.run_fixed`` on ``n_random`` random steps plus ``data``:
    one trajectory ``(y0, modes, u, y)`` of integers in the API formats (a
    tuple, or a dict with those keys) or a list of them."""
    art = artifact.load(out_dir)
    if art.backend != "fixed":
        if data is not None:
            raise DesignError("check: replaying data is implemented for the fixed-point backend only")
        return check_real(out_dir, n_random, seed)
    q = art.quantized()
    host = HostObserver(out_dir)
    trajs = random_trajectories(art, n_random, seed) + _as_trajectories(data)
    steps, mism, first, sats = compare([host], lambda *t: run_fixed(q, *t), trajs)
    if mism:
        verdict = f"FAIL: {mism} mismatches in {steps} steps, first at step {first}"
    else:
        verdict = f"PASS: {steps} steps in {len(trajs)} trajectories bit-exact ({sats} saturations)"
    return CheckReport(steps=steps, trajectories=len(trajs), mismatches=mism, first_mismatch=first,
                       saturations=sats, verdict=verdict)
