"""A seeded corpus of random design files for the reliability tests (issue 6).

``cases(n, seed)`` returns ``n`` TOML texts (deterministic for a seed):
random thermal RC networks with 1-8 nodes + the sensor lag, 1-6 modes
(per-mode losses, couplings, capacities, heater gains; lamps switched
off), random but physical parameters (capacities 3-2000 J/K, conductances
0.05-10 W/K, sensor lags 0.3-16 s, sampling periods matched to the plant),
random regions (ellipse, disk, half plane, intersections, placed around the
plant's own poles), random word lengths (states 16-32 bits, coefficients
4-32 bits, row/matrix scaling, shift/delta), constant or runtime ambient,
and raw ``[statespace]`` models. Some are made to fail on purpose:

* ``infeasible``: a region far faster than the plant;
* ``unobservable``: a node (or a state) with no path to the sensor;
* ``coarse``: 4-6 bit coefficients (the exact certificate must refuse);
* ``slow``: a sampling period too long for the plant's fastest pole.

The generator draws intents with fixed probabilities; the tool decides the
outcome. ``python tests/corpus.py N DIR`` writes the files for inspection.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

INTENTS = (("normal", 0.70), ("infeasible", 0.10), ("unobservable", 0.08), ("coarse", 0.07), ("slow", 0.05))
WORDS = ["roller", "pressure", "frame", "lamp_zone", "belt", "shaft", "cover", "Core", "rim", "hub",
         "nip", "sleeve", "bearing", "film", "heat_pipe", "ceramic"]


@dataclass(frozen=True)
class Case:
    """One corpus entry: ``name`` (file stem), ``intent``, ``kind``
    ("thermal"/"statespace"), ``toml`` text, ``n_states``, ``n_modes``."""

    name: str
    intent: str
    kind: str
    toml: str
    n_states: int
    n_modes: int


def fl(v: float) -> str:
    """A TOML float literal (always with '.' or an exponent)."""
    s = repr(float(f"{float(v):.6g}"))
    return s if ("." in s or "e" in s or "inf" in s or "nan" in s) else s + ".0"


def lst(vals) -> str:
    return "[" + ", ".join(fl(v) for v in vals) + "]"


def _log(rng, lo, hi) -> float:
    return float(10 ** rng.uniform(math.log10(lo), math.log10(hi)))


def _pick(rng, options, p=None):
    return options[int(rng.choice(len(options), p=p))]


def _region(rng, slow: float, fast: float, intent: str) -> str:
    """A region in rad/s around the plant's poles (far beyond them when the
    case is meant to be infeasible)."""
    if intent == "infeasible":
        alpha = fast * rng.uniform(20, 80)
        t = _pick(rng, ["halfplane", "ellipse"])
        if t == "halfplane":
            return f'type = "halfplane"\nalpha = {fl(alpha)}'
        c = alpha * rng.uniform(1.1, 1.5)
        return f'type = "ellipse"\nc = {fl(c)}\nra = {fl(c - alpha)}\nrb = {fl(c * rng.uniform(0.05, 0.3))}'
    alpha = max(slow, 1e-5) * rng.uniform(0.3, 1.6)       # guaranteed decay near the slowest pole
    left = max(fast, alpha) * rng.uniform(1.5, 4.0)         # room for the fast poles
    t = _pick(rng, ["ellipse", "disk", "halfplane", "intersection"], [0.45, 0.2, 0.2, 0.15])
    if t == "ellipse":
        c, ra = (left + alpha) / 2, (left - alpha) / 2
        return f'type = "ellipse"\nc = {fl(c)}\nra = {fl(ra)}\nrb = {fl(c * rng.uniform(0.3, 1.5))}'
    if t == "disk":
        r = (left - alpha) / 2
        return f'type = "disk"\ncenter = {fl(-(alpha + r))}\nradius = {fl(r)}'
    if t == "halfplane":
        return f'type = "halfplane"\nalpha = {fl(alpha)}'
    return (f'type = "intersection"\nparts = [{{ type = "halfplane", alpha = {fl(alpha)} }}, '
            f'{{ type = "disk", center = 0.0, radius = {fl(left)} }}]')


def _fixed_point(rng, intent: str) -> str:
    coef = int(rng.integers(4, 7)) if intent == "coarse" else \
        int(_pick(rng, [8, 10, 12, 16, 20, 24, 32], [0.05, 0.05, 0.1, 0.3, 0.1, 0.1, 0.3]))
    state = int(_pick(rng, [16, 20, 24, 28, 32], [0.15, 0.1, 0.2, 0.1, 0.45]))
    return (f"[fixed_point]\nstate_bits = {state}\ncoef_bits = {coef}\n"
            f'scaling = "{_pick(rng, ["row", "matrix"], [0.8, 0.2])}"\n'
            f'realization = "{_pick(rng, ["shift", "delta"])}"\n'
            f"temperature_frac_bits = {int(rng.integers(4, 21))}\n")


def _ambient_sensor(rng) -> tuple[str, float, float]:
    s_lo, s_hi = rng.uniform(-40, 10), rng.uniform(150, 400)
    if rng.random() < 0.5:
        a_lo, a_hi = rng.uniform(-10, 20), rng.uniform(25, 50)
        amb = f'[ambient]\nsource = "runtime"\nvalue = {fl((a_lo + a_hi) / 2)}\nmin = {fl(a_lo)}\nmax = {fl(a_hi)}\n'
    else:
        v = rng.uniform(10, 35)
        amb = f'[ambient]\nsource = "constant"\nvalue = {fl(v)}\nmin = {fl(v - 5)}\nmax = {fl(v + 5)}\n'
    return amb, s_lo, s_hi


def _design(rng) -> str:
    return (f'[design]\nmethod = "{_pick(rng, ["discrete", "continuous"], [0.9, 0.1])}"\n'
            f'objective = "{_pick(rng, ["min_gain", "feasibility"], [0.8, 0.2])}"\n')


def _thermal_A(C, loss, G, T):
    N = len(C)
    A = np.zeros((N + 1, N + 1))
    A[:N, :N] = (G - np.diag(G.sum(axis=1) + loss)) / C[:, None]
    A[N, 0], A[N, N] = 1.0 / T, -1.0 / T
    return A


def _rates(As) -> tuple[float, float]:
    ev = np.concatenate([np.linalg.eigvals(a) for a in As])
    nz = np.abs(ev.real)[np.abs(ev.real) > 1e-9]
    return (float(nz.min()) if nz.size else 1e-3), float(np.abs(ev).max())


def thermal_case(rng, i: int, intent: str) -> Case:
    N = int(rng.integers(1, 9))
    if intent == "unobservable" and N < 2:
        N = 2
    words = list(rng.permutation(WORDS))
    nodes = [f"{words[j % len(words)]}{j}" for j in range(N)]
    C = np.array([_log(rng, 3, 2000) for _ in range(N)])
    loss = np.array([0.0 if rng.random() < 0.3 else _log(rng, 0.01, 5) for _ in range(N)])
    if not loss.any():
        loss[0] = _log(rng, 0.05, 2)
    G = np.zeros((N, N))
    couplings = []
    cut = int(rng.integers(1, N)) if intent == "unobservable" else -1
    for j in range(1, N):
        if j == cut:
            continue
        a = int(rng.integers(0, j))
        while a == cut:
            a = int(rng.integers(0, j))
        g = _log(rng, 0.05, 10)
        G[a, j] = G[j, a] = g
        couplings.append((nodes[a], nodes[j], g))
    for _ in range(int(rng.integers(0, N))):
        a, b = (int(v) for v in rng.choice(N, 2, replace=False))
        if cut in (a, b) or G[a, b]:
            continue
        g = _log(rng, 0.05, 5)
        G[a, b] = G[b, a] = g
        couplings.append((nodes[a], nodes[b], g))
    n_heat = int(rng.integers(1, min(3, N) + 1))
    heaters = []
    for h in range(n_heat):
        node = nodes[0] if h == 0 else nodes[int(rng.integers(0, N))]
        hmax = _log(rng, 10, 2000)
        heaters.append((f"heater{h}", node, rng.uniform(0.5, 1.0), rng.uniform(0, 0.1) * hmax, hmax))
    T = _log(rng, 0.3, 16)
    M = int(rng.integers(1, 7))
    modes, As = [], []
    for k in range(M):
        lines = [f'[[modes]]\nname = "{_pick(rng, ["mode", "Mode", "m"])}_{k}"']
        Ck, lk, Gk = C.copy(), loss.copy(), G.copy()
        if k > 0:
            if rng.random() < 0.6:
                j = int(rng.integers(0, N))
                lk[j] = loss[j] * rng.uniform(0.3, 3) if loss[j] else _log(rng, 0.01, 2)
                lines.append(f"loss = {{ {nodes[j]} = {fl(lk[j])} }}")
            if rng.random() < 0.3:
                j = int(rng.integers(0, N))
                Ck[j] = C[j] * rng.uniform(0.8, 1.25)
                lines.append(f"C = {{ {nodes[j]} = {fl(Ck[j])} }}")
            if couplings and rng.random() < 0.5:
                a, b, g = couplings[int(rng.integers(0, len(couplings)))]
                g2 = g * rng.uniform(0.3, 3)
                ia, ib = nodes.index(a), nodes.index(b)
                Gk[ia, ib] = Gk[ib, ia] = g2
                lines.append(f'couplings = [{{ a = "{a}", b = "{b}", g = {fl(g2)} }}]')
            if rng.random() < 0.15:
                lines.append(f"heater_gain = {{ {heaters[0][0]} = 0.0 }}")
        modes.append("\n".join(lines))
        As.append(_thermal_A(Ck, lk, Gk, T))
    slow, fast = _rates(As)
    Ts = float(min(0.5, _log(rng, 0.01, 0.5)))
    if fast * Ts > 1.0:
        Ts = rng.uniform(0.05, 0.5) / fast
    if intent == "slow":
        Ts = rng.uniform(2.5, 6.0) / fast
    amb, s_lo, s_hi = _ambient_sensor(rng)
    heat = ",\n  ".join(f'{{ name = "{n}", node = "{nd}", gain = {fl(g)}, min = {fl(lo)}, max = {fl(hi)} }}'
                        for n, nd, g, lo, hi in heaters)
    coup = ",\n  ".join(f'{{ a = "{a}", b = "{b}", g = {fl(g)} }}' for a, b, g in couplings)
    text = "\n".join([
        f'# corpus case {i}: intent {intent}, thermal, {N} nodes, {M} modes',
        f'name = "corpus {i}"', f"Ts = {fl(Ts)}", "",
        "[thermal]", f"nodes = [{', '.join(repr(n).replace(chr(39), chr(34)) for n in nodes)}]",
        f"C = {lst(C)}", f"loss = {lst(loss)}", f"couplings = [\n  {coup}\n]" if couplings else "couplings = []",
        f"heaters = [\n  {heat}\n]", "",
        *[m + "\n" for m in modes],
        f"[sensor]\nT = {fl(T)}\nmin = {fl(s_lo)}\nmax = {fl(s_hi)}\n", amb,
        "[region]\n" + _region(rng, slow, fast, intent) + "\n", _design(rng), _fixed_point(rng, intent),
        f'[c]\nprefix = "c{i}_{_pick(rng, ["obs", "soft_sensor", "Fuser"])}"\n'])
    return Case(f"case{i:03d}", intent, "thermal", text, N + 1, M)


def statespace_case(rng, i: int, intent: str) -> Case:
    n = int(rng.integers(1, 9))
    if intent == "unobservable" and n < 2:
        n = 2
    m = int(rng.integers(1, 4))
    M = int(rng.integers(1, 7))
    states = [f"s{j}" for j in range(n)]
    rates = np.array([_log(rng, 0.002, 2.0) for _ in range(n)])
    As, Bs = [], []
    for k in range(M):
        A = -np.diag(rates * (rng.uniform(0.7, 1.4, n) if k else 1.0))
        for j in range(n - 1):                           # a chain s0 -> s1 -> ... -> s_{n-1} (measured)
            A[j + 1, j] = rates[j + 1] * rng.uniform(0.3, 1.0)
        if intent == "unobservable":
            A[n - 1, 0] = 0.0                              # s0 no longer reaches the output
            if n > 1:
                A[1, 0] = 0.0
        B = np.zeros((n, m))
        for l in range(m):
            B[int(rng.integers(0, n)), l] = rng.uniform(0.001, 0.05)
        As.append(A)
        Bs.append(B)
    slow, fast = _rates(As)
    Ts = min(0.5, 0.2 / fast)
    if intent == "slow":
        Ts = rng.uniform(2.5, 6.0) / fast
    Cm = np.zeros(n)
    Cm[-1] = 1.0
    amb, s_lo, s_hi = _ambient_sensor(rng)
    inputs = ", ".join(f'{{ name = "in{l}", unit = "W", min = 0.0, max = {fl(_log(rng, 10, 1000))} }}'
                       for l in range(m))
    modes = []
    for k in range(M):
        modes.append(f'[[modes]]\nname = "q{k}"\nA = [{", ".join(lst(r) for r in As[k])}]\n'
                     f'B = [{", ".join(lst(r) for r in Bs[k])}]\n')
    text = "\n".join([
        f"# corpus case {i}: intent {intent}, statespace, {n} states, {M} modes",
        f'name = "corpus {i}"', f"Ts = {fl(Ts)}", "",
        "[statespace]", f"states = [{', '.join(chr(34) + s + chr(34) for s in states)}]",
        f"C = [{lst(Cm)}]", 'estimate = "s0"', f"inputs = [{inputs}]", "", *modes,
        f"[sensor]\nmin = {fl(s_lo)}\nmax = {fl(s_hi)}\n", amb,
        "[region]\n" + _region(rng, slow, fast, intent) + "\n", _design(rng), _fixed_point(rng, intent),
        f'[c]\nprefix = "ss{i}"\n'])
    return Case(f"case{i:03d}", intent, "statespace", text, n, M)


def cases(n: int = 200, seed: int = 20240606) -> list:
    """``n`` corpus cases, deterministic for ``seed`` (case ``i`` depends
    only on ``(seed, i)``, so a chunk can be regenerated alone)."""
    return [case(i, seed) for i in range(n)]


def case(i: int, seed: int = 20240606) -> Case:
    rng = np.random.default_rng([seed, i])
    names, p = zip(*INTENTS)
    intent = names[int(rng.choice(len(names), p=p))]
    if rng.random() < 0.12:
        return statespace_case(rng, i, intent)
    return thermal_case(rng, i, intent)


# ------------------------------------------------------------ evaluation
CATEGORIES = (("LMI infeasible", "infeasible LMI"), ("unobservable", "unobservable"),
              ("not certified", "uncertified (refused)"), ("too long for the fastest", "Ts too long"),
              ("coefficient is too large", "coefficient overflow"), ("z_image", "region not mappable"))


@dataclass
class Outcome:
    """What the tool did with one case."""

    name: str
    intent: str
    category: str          # "certified, bit-exact" or an error category or "TRACEBACK" / "FAIL: ..."
    message: str           # the error line, the check verdict, or the traceback
    seconds: float
    steps: int = 0         # bit-exact steps compared

    @property
    def ok(self) -> bool:
        return not (self.category.startswith("FAIL") or self.category == "TRACEBACK")


def categorize(line: str) -> str:
    for key, cat in CATEGORIES:
        if key in line:
            return cat
    return "other error"


def evaluate(c: Case, work: Path, check_steps: int = 2000) -> Outcome:
    """``pydesign generate`` on the case (in process, PYDESIGN_DEBUG=1 so an
    internal error raises), then for a written folder: the strict -Werror
    compile (gcc) and ``check.check`` (cffi, bit-exact vs run_fixed on
    ``check_steps`` random steps); for an error: one line, exit code 2,
    nothing written."""
    import contextlib
    import io
    import os
    import time
    import traceback

    from pydesign.codegen import artifact
    from pydesign.verify import check
    from pydesign import cli

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    cfg = work / f"{c.name}.toml"
    cfg.write_text(c.toml)
    out = work / f"{c.name}_out"
    t0 = time.perf_counter()
    old = os.environ.get("PYDESIGN_DEBUG")
    os.environ["PYDESIGN_DEBUG"] = "1"
    so, se = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
            rc = cli.main(["generate", str(cfg), "--out", str(out)])
    except Exception:  # noqa: BLE001 - exactly what must never happen
        return Outcome(c.name, c.intent, "TRACEBACK", traceback.format_exc(), time.perf_counter() - t0)
    finally:
        if old is None:
            os.environ.pop("PYDESIGN_DEBUG", None)
        else:
            os.environ["PYDESIGN_DEBUG"] = old
    err = se.getvalue()
    leftovers = sorted(p.name for p in work.iterdir() if p.name not in (cfg.name, out.name))
    if rc != 0:
        line = err.strip()
        if rc != 2 or "\n" in line or not line.startswith("pydesign: error: ") or "Traceback" in err:
            return Outcome(c.name, c.intent, f"FAIL: exit {rc} / not one line", err, time.perf_counter() - t0)
        if out.exists() or leftovers:
            return Outcome(c.name, c.intent, "FAIL: wrote output on error", f"{line} {leftovers}",
                           time.perf_counter() - t0)
        return Outcome(c.name, c.intent, categorize(line), line, time.perf_counter() - t0)
    if leftovers:
        return Outcome(c.name, c.intent, "FAIL: temporary files left", str(leftovers), time.perf_counter() - t0)
    try:
        doc = artifact.load(out).doc
        if not doc["certificate"]["certified"]:
            return Outcome(c.name, c.intent, "FAIL: emitted uncertified", "", time.perf_counter() - t0)
        check.compile_c([out / doc["files"]["source"]], work / f"{c.name}.o", [out], check.STRICT_FLAGS)
        rep = check.check(out, n_random=check_steps, seed=1)
    except Exception:  # noqa: BLE001
        return Outcome(c.name, c.intent, "TRACEBACK", traceback.format_exc(), time.perf_counter() - t0)
    if not rep.ok:
        return Outcome(c.name, c.intent, "FAIL: not bit-exact", rep.verdict, time.perf_counter() - t0, rep.steps)
    return Outcome(c.name, c.intent, "certified, bit-exact", rep.verdict, time.perf_counter() - t0, rep.steps)


def _evaluate_index(args):
    i, seed, check_steps, work = args
    import tempfile

    with tempfile.TemporaryDirectory(dir=work) as tmp:
        return evaluate(case(i, seed), Path(tmp), check_steps)


def run_all(n: int = 200, seed: int = 20240606, workers: int = 2, check_steps: int = 2000,
            work: str | None = None) -> list:
    """Evaluate cases 0..n-1 in a process pool; returns the Outcomes."""
    from concurrent.futures import ProcessPoolExecutor

    args = [(i, seed, check_steps, work) for i in range(n)]
    if workers <= 1:
        return [_evaluate_index(a) for a in args]
    with ProcessPoolExecutor(workers) as ex:
        return list(ex.map(_evaluate_index, args, chunksize=1))


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    out = Path(sys.argv[2] if len(sys.argv) > 2 else "build/corpus")
    out.mkdir(parents=True, exist_ok=True)
    for c in cases(n):
        (out / f"{c.name}.toml").write_text(c.toml)
    print(f"wrote {n} cases to {out}")
