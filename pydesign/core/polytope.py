"""Tight state bounds of a SWITCHED observer: a verified invariant template
polytope (used by :mod:`pydesign.core.quantize` when ``fixed_point.state_bound =
"polytope"``).

The absolute-temperature observer ``x+ = F_k x + G_k w`` (modes ``k`` in any
order, ``w`` in the input box, start ``x0 = y0 1``) keeps every state in
any set ``T`` that holds the start and is invariant: ``F_k T + G_k W`` inside
``T`` for every mode. A common invariant ellipsoid is ~2x wider than the
states can really get for a box of inputs (a box is not round); this module
builds a polytope ``T = {x : c_j' x <= h_j}`` instead:

1. *Witnesses* (a lower bound): for each ``+-e_i`` (and random directions)
   the worst mode sequence and bang-bang inputs by the maximum principle
   (:func:`worst_cases`); the state they reach is a real trajectory of the
   float observer, so the true bound lies between it and the proven one.
   More witnesses (optional) come from the mode policy the final T finds worst.
2. *Template* ``c_j``: facets of the hull of the reached states, ``+-e_i``
   and the costates of the worst sequences (the directions in which the
   support of the reachable set propagates).
3. The least invariant ``h`` for this template by policy iteration
   (Gaubert et al., *Static analysis by policy iteration on relational
   domains*): a policy writes ``max_{x in T} c_j' F_k x`` as ``lam' h`` with
   ``F_k' c_j = C' lam``, ``lam >= 0`` (LP duality: the multipliers of a
   maximising vertex, found by the simplex method on T's vertex graph,
   :func:`_walk`); each policy's least fixpoint of
   ``h = max(h0, max_k (b_k + Lam_k h))`` by Howard's policy iteration on
   the max (sparse linear solves; an LP as fallback). When the first
   policy does not contract (no fixpoint: the 5-state fuser), a coarser
   template is raised by Kleene steps until a policy's fixpoint verifies
   (:func:`_post_fixpoint`) and policy iteration lowers it from there.
4. :func:`verify` re-checks the final ``(C, h)`` on its own: for every row
   and mode a dual certificate ``lam >= 0`` with its residual bounded by the
   polytope's own box, ``b + lam' h + |r|' box <= h`` in float with a
   margin, and the start inside. The solver's word is never used.
5. :func:`lookahead` tightens the bound on each ``+-x_i`` below T's own
   box (by 1-3 % on the fuser): a best-first search over the last modes of
   a trajectory, whose earlier state lies in the verified T, with certified
   dual bounds at the leaves. A branch left unexplored keeps its bound, so
   a smaller search budget makes the bound less tight, never wrong.

Shapes: F (M, n, n), G (M, n, d), lo/hi (d,) input box, states in degC.
Work is done in coordinates ``z = x / s`` with powers of two ``s`` (exact).
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PolytopeBound:
    """A verified invariant polytope and what it proves.

    bound : (n,) guaranteed ``max |x_i|`` [degC] over every switching
        sequence and input in the box (the lookahead's, <= box).
    box : (n,) ``max |x_i|`` [degC] over T itself.
    reached : (n,) ``max |x_i|`` [degC] that a constructed input/mode
        sequence really reaches (a lower bound on the true supremum).
    C : (K, n) unit template rows and h : (K,) their values, in the
        coordinates ``z = x / scale`` (scale : (n,) powers of two):
        ``T = {z : C z <= h}``; box_rows : (2, n) the rows of ``+-e_i``.
    margin : float, the smallest verified slack ``h - (b + lam' h + |r|' box)``.
    """

    bound: np.ndarray
    box: np.ndarray
    reached: np.ndarray
    C: np.ndarray
    h: np.ndarray
    scale: np.ndarray
    box_rows: np.ndarray
    margin: float


def _support(V: np.ndarray, wc: np.ndarray, half: np.ndarray) -> np.ndarray:
    """``max_{w in box} v' w`` for the rows of V (..., d)."""
    return V @ wc + np.abs(V) @ half


def worst_cases(F, G, lo, hi, y_lo, y_hi, C_end: np.ndarray, N: int, iters: int = 6):
    """Worst-case mode sequences and inputs for ``c' x[N]``, batched over the
    directions ``C_end`` (K, n).

    For a fixed mode sequence the maximum over the box is exact (inputs at
    the corner given by the sign of ``G_k' c_{t+1}``, costates
    ``c_t = F_k' c_{t+1}``, the best start ``y0``); the sequence starts as
    the best constant mode and is improved by the maximum principle (each
    step the mode maximising the Hamiltonian ``c_{t+1}' (F_k x_t + G_k w)``
    along the current costates) while the value grows.

    Returns ``(value (K,), modes (K, N) int, y0 (K,), x_end (K, n))``:
    ``value = c' x_end`` is reached by the float observer from ``y0 1``."""
    M, n, _ = F.shape
    K = len(C_end)
    wc, half = (lo + hi) / 2, (hi - lo) / 2
    FT, GT = np.transpose(F, (0, 2, 1)), np.transpose(G, (0, 2, 1))
    rows = np.arange(K)

    def costates(sig):
        C = np.empty((N + 1, K, n))
        C[N] = C_end
        for t in range(N - 1, -1, -1):
            C[t] = (FT[sig[:, t]] @ C[t + 1][:, :, None])[..., 0]
        return C

    def value(sig, C):
        V = np.einsum("tkdn,tkn->tkd", GT[sig.T], C[1:])
        s = C[0].sum(axis=1)
        y0 = np.where(s > 0, y_hi, y_lo)
        return _support(V, wc, half).sum(axis=0) + s * y0, y0

    best_v, best_sig, best_y0 = np.full(K, -np.inf), np.zeros((K, N), int), np.zeros(K)

    def keep(sig, v, y0):
        b = v > best_v
        best_v[b], best_sig[b], best_y0[b] = v[b], sig[b], y0[b]

    for k in range(M):
        sig = np.full((K, N), k)
        keep(sig, *value(sig, costates(sig)))
    sig = best_sig.copy()
    for _ in range(iters):
        C = costates(sig)
        v, y0 = value(sig, C)
        keep(sig, v, y0)
        x = np.repeat(y0[:, None], n, axis=1)
        new = np.empty_like(sig)
        # everything that depends on the costates only, for all steps at once:
        # F_k' c_{t+1}, the best corner's input term and its value
        # one GEMM each over all steps, modes and directions (the stacked
        # 4 x 4 matmuls cost ~3x more)
        Cf = C[1:].reshape(N * K, n)
        d = G.shape[2]
        FTc = (Cf @ F.transpose(1, 0, 2).reshape(n, M * n)).reshape(N, K, M, n).transpose(0, 2, 1, 3)
        gc = (Cf @ G.transpose(1, 0, 2).reshape(n, M * d)).reshape(N, K, M, d).transpose(0, 2, 1, 3)
        S = _support(gc, wc, half)                                   # (N, M, K)
        Gw = (wc + np.where(gc > 0, half, -half)) @ GT[None]          # (N, M, K, n)
        for t in range(N):
            k = np.argmax((FTc[t] * x).sum(axis=2) + S[t], axis=0)
            new[:, t] = k
            x = (F[k] @ x[:, :, None])[..., 0] + Gw[t, k, rows]
        if np.array_equal(new, sig):        # a fixed point of the improvement
            break
        sig = new
    C = costates(best_sig)
    x = np.repeat(best_y0[:, None], n, axis=1)
    for t in range(N):
        k = best_sig[:, t]
        gc = (GT[k] @ C[t + 1][:, :, None])[..., 0]
        x = (F[k] @ x[:, :, None])[..., 0] + (G[k] @ (wc + np.where(gc > 0, half, -half))[:, :, None])[..., 0]
    return best_v, best_sig, best_y0, x


class _Scaled:
    """The observer in coordinates ``z = x / s`` (s: powers of two, exact)."""

    def __init__(self, F, G, lo, hi, y_lo, y_hi, s):
        self.M, self.n, _ = F.shape
        self.s = s
        self.F = F * (s[None, None, :] / s[None, :, None])
        self.G = G / s[None, :, None]
        self.wc, self.half = (lo + hi) / 2, (hi - lo) / 2
        self.z0 = np.outer([y_lo, y_hi], np.ones(self.n)) / s

    def b(self, C):
        """``max_w c_j' G_k w`` (M, K)."""
        return np.array([_support(C @ g, self.wc, self.half) for g in self.G])

    def images(self, C):
        """Rows ``F_k' c_j`` (M, K, n)."""
        return np.einsum("kj,mji->mki", C, self.F)

    def groups(self, rtol: float = 1e-9) -> list[list[int]]:
        """Modes whose F agree to ``rtol`` (relative to the largest entry),
        the first of each group its representative (a mode that only
        switches an input off has the same F up to the design's rounding)."""
        scale = float(np.abs(self.F).max())
        out: list[list[int]] = []
        for k in range(self.M):
            for g in out:
                if np.abs(self.F[k] - self.F[g[0]]).max() <= rtol * scale:
                    g.append(k)
                    break
            else:
                out.append([k])
        return out

    def grouped(self, C, groups, box):
        """One step back for each group of modes with (nearly) the same F:
        rows ``F_g' c_j`` (G, K, n) of the representative and the worst
        input term over the group (G, K), ``max_k max_w c' G_k w +
        |(F_k - F_g)' c|' box`` (the difference of the F's on a state in
        the box ``|z| <= box``: exact for the representative, a bound for
        the others)."""
        b = self.b(C)
        D = np.einsum("kj,mji->mki", C, self.F[[g[0] for g in groups]])
        bg = np.array([np.max([b[k] + np.abs(C @ (self.F[k] - self.F[g[0]])) @ box for k in g], axis=0)
                       for g in groups])
        return D, bg


class _Hull:
    """The vertices of ``T = {z : C z <= h}`` (the origin inside), each with
    the n rows that define it and its n neighbours along T's edges: the
    facets of the hull of the dual points ``c_j / h_j`` (qhull,
    triangulated: a vertex on more than n rows appears once per simplex).

    V (F, n) vertices; act (F, n) their rows; nbr (F, n): ``nbr[f, i]``
    is the vertex reached from f by leaving row ``act[f, i]``; first (K,)
    a vertex on row j (-1 if the row is redundant)."""

    def __init__(self, C, h):
        from scipy.spatial import ConvexHull

        from scipy.spatial import QhullError

        try:
            hull = ConvexHull(C / h[:, None], qhull_options="Qt")
        except QhullError:
            # nearly degenerate dual points (many rows almost redundant):
            # joggled input; the vertices only steer the walks, every
            # certificate is checked on the exact rows
            hull = ConvexHull(C / h[:, None], qhull_options="QJ")
        eq = hull.equations
        self.V = eq[:, :-1] / -eq[:, -1:]
        self.act = np.asarray(hull.simplices, dtype=int)
        self.nbr = np.asarray(hull.neighbors, dtype=int)
        if not (np.all(np.isfinite(self.V)) and np.all(self.nbr >= 0)):
            raise ArithmeticError("the template polytope is not bounded")
        self.first = np.full(len(C), -1)
        f = np.repeat(np.arange(len(self.act)), C.shape[1])
        self.first[self.act.ravel()[::-1]] = f[::-1]
        # per vertex inv(C[act]') once: a multiplier is then one product
        self.inv_t = _inv_t(C[self.act])

    def start(self, D: np.ndarray) -> np.ndarray:
        """A maximising vertex (K,) of each direction of D (K, n), by brute force."""
        return np.argmax(D @ self.V.T, axis=1) if len(D) else np.zeros(0, int)

    def row_starts(self, C: np.ndarray) -> np.ndarray:
        """Per row of the template a vertex on it (a maximiser of the row)."""
        f = self.first.copy()
        miss = f < 0
        if miss.any():          # a redundant row: from a vertex of the closest row on the hull
            on = np.nonzero(~miss)[0]
            f[miss] = f[on[np.argmax(C[miss] @ C[on].T, axis=1)]]
        return f


def _inv_t(A):
    """``inv(A')`` for the stacked (F, n, n) A (NaN where A is singular)."""
    At = np.swapaxes(A, -1, -2)
    with np.errstate(all="ignore"):
        try:
            return np.linalg.inv(At)
        except np.linalg.LinAlgError:
            out = np.full(A.shape, np.nan)
            for t, a in enumerate(At):
                try:
                    out[t] = np.linalg.inv(a)
                except np.linalg.LinAlgError:
                    pass
            return out


def _walk(C, hull: _Hull, D, f0, max_pivots: int = 400):
    """Dual certificates for ``max_{z in T} d' z`` for the rows of D (K, n):
    the simplex method on T's vertex graph, from the vertices f0 (K,).
    At a vertex, ``d = C[act]' l``; ``l >= 0`` proves it maximal, else the
    walk leaves the row of the most negative multiplier (the edge along
    which ``d' z`` grows). Returns ``(cols (K, n), lam (K, n) >= 0, f (K,),
    ok (K,))``; ``ok`` False: no certificate within ``max_pivots`` (a
    degenerate cycle) or a singular vertex."""
    K, n = D.shape
    f = np.array(f0, dtype=int)
    lam, ok = np.zeros((K, n)), np.zeros(K, bool)
    todo = np.arange(K)
    with np.errstate(all="ignore"):
        for _ in range(max_pivots):
            if not len(todo):
                break
            l = np.einsum("kij,kj->ki", hull.inv_t[f[todo]], D[todo])
            fin = np.isfinite(l).all(axis=1)
            i = np.argmin(l, axis=1)
            lmin = l[np.arange(len(todo)), i]
            neg = fin & (lmin < -1e-12 * np.abs(l).max(axis=1))
            done = fin & ~neg
            lam[todo[done]], ok[todo[done]] = l[done], True
            todo, i = todo[neg], i[neg]
            f[todo] = hull.nbr[f[todo], i]
        cols = hull.act[f]
        # one step of iterative refinement (ill-conditioned vertices), then >= 0
        lam = lam + np.einsum("kij,kj->ki", hull.inv_t[f], D - np.einsum("kl,kli->ki", lam, C[cols]))
        lam = np.where(ok[:, None] & np.isfinite(lam), np.maximum(lam, 0.0), 0.0)
    res = np.abs(np.einsum("kl,kli->ki", lam, C[cols]) - D).max(axis=1)
    ok &= res <= 1e-9 * np.maximum(np.abs(D).max(axis=1), 1e-300)
    return cols, lam, f, ok


def _certificates(C, h, hull: _Hull, D, f0):
    """:func:`_walk`, with an LP for the rows it leaves without a
    certificate. Returns ``(cols, lam, f)``; ArithmeticError if an LP fails."""
    cols, lam, f, ok = _walk(C, hull, D, f0)
    bad = np.nonzero(~ok)[0]
    if len(bad):
        # again from the maximising vertex itself (brute force over the
        # vertices): a walk that cycled on a degenerate vertex or met a
        # singular one usually needs no pivot from there; an LP only for
        # what is still left (~10 ms each at ~1,700 rows)
        c2, l2, f2, ok2 = _walk(C, hull, D[bad], hull.start(D[bad]))
        cols[bad[ok2]], lam[bad[ok2]], f[bad[ok2]] = c2[ok2], l2[ok2], f2[ok2]
        ok[bad[ok2]] = True
    bad = np.nonzero(~ok)[0]
    if len(bad):
        # a degenerate maximiser (more than n rows through it) is one vertex
        # of several triangulated simplices: the one whose multipliers are
        # >= 0 proves it
        u = D[bad] @ hull.V.T                                     # (B, F)
        umax = u.max(axis=1, keepdims=True)
        near = u >= umax - 1e-9 * np.maximum(np.abs(umax), 1e-300)
        for r, j in enumerate(bad):
            cand = np.nonzero(near[r])[0]
            if len(cand) < 2:
                continue
            c3, l3, f3, ok3 = _walk(C, hull, np.repeat(D[j][None], len(cand), axis=0), cand,
                                    max_pivots=1)
            if ok3.any():
                t = int(np.argmax(ok3))
                cols[j], lam[j], f[j], ok[j] = c3[t], l3[t], f3[t], True
    for j in np.nonzero(~ok)[0]:
        got = _lp_certificate(C, h, D[j], C.shape[1])
        if got is None:
            raise ArithmeticError("no dual certificate for a template row")
        cols[j], lam[j] = got
    return cols, lam, f


def _lp_certificate(C, h, d, n):
    """``min lam' h`` s.t. ``C' lam = d``, ``lam >= 0`` (a basic solution has
    at most n nonzeros); None if the LP fails."""
    from scipy.optimize import linprog

    r = linprog(h, A_eq=C.T, b_eq=d, bounds=(0, None), method="highs")
    if r.status != 0:
        return None
    idx = np.argsort(-r.x)[:n]
    return idx, np.maximum(r.x[idx], 0)


def _images_certificates(sys_, C, h, hull: _Hull, D):
    """Certificates (M, K, n) for the rows ``F_k' c_j`` of D (M, K, n),
    each walk starting on row j."""
    M, K, n = D.shape
    cols, lam, _ = _certificates(C, h, hull, D.reshape(-1, n), np.tile(hull.row_starts(C), M))
    return cols.reshape(M, K, n), lam.reshape(M, K, n)


def _least_fixpoint(b, cols, lam, h0, delta, sig=None, max_iter: int = 200):
    """Least ``h >= h0`` with ``h >= b_k + delta + Lam_k h`` for every mode,
    by Howard's policy iteration on the max: a policy chooses per row
    ``h0`` (0) or a mode k (k + 1); its values solve one sparse linear
    system and lie below every fixpoint when its ``Lam`` is a contraction;
    improving the policy raises them to the least fixpoint. ``sig`` (K,):
    a starting policy (the last one found). Falls back to the LP
    (:func:`_least_fixpoint_lp`) on a policy that is not a contraction.
    Returns ``(h or None, sig)``."""
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    M, K, n = lam.shape
    ar = np.arange(K)
    rows = np.repeat(ar, n)
    L = [sparse.csr_matrix((lam[k].ravel(), (rows, cols[k].ravel())), shape=(K, K)) for k in range(M)]
    bb = b + delta

    def values(sig):
        sel = np.nonzero(sig > 0)[0]
        m = sig[sel] - 1
        A = sparse.eye(K, format="csr") - sparse.csr_matrix(
            (lam[m, sel].ravel(), (np.repeat(sel, n), cols[m, sel].ravel())), shape=(K, K))
        with np.errstate(all="ignore"):
            return spsolve(A.tocsc(), np.where(sig > 0, bb[np.maximum(sig - 1, 0), ar], h0))

    if sig is None:
        sig, h = np.zeros(K, int), np.array(h0, float)
    else:
        h = values(sig)
        if not np.all(np.isfinite(h)):
            sig, h = np.zeros(K, int), np.array(h0, float)
    for _ in range(max_iter):
        cand = np.vstack([h0[None]] + [bb[k] + L[k] @ h for k in range(M)])      # (M + 1, K)
        new = np.argmax(cand, axis=0)
        better = cand[new, ar] > cand[sig, ar] + 1e-12 * np.abs(cand[sig, ar])
        if not better.any():
            return h, sig
        sig = np.where(better, new, sig)
        hn = values(sig)
        if not (np.all(np.isfinite(hn)) and np.all(hn >= h - 1e-9 * np.abs(h))):
            break          # a policy that is not a contraction: the LP decides
        h = hn
    return _least_fixpoint_lp(b, cols, lam, h0, delta), None


def _least_fixpoint_lp(b, cols, lam, h0, delta):
    """The least fixpoint of :func:`_least_fixpoint` as an LP (the sum of h
    is minimal at the least fixpoint); None if none."""
    from scipy import sparse
    from scipy.optimize import linprog

    M, K, n = lam.shape
    rows = np.repeat(np.arange(K), n)
    A = sparse.vstack([sparse.csr_matrix((lam[k].ravel(), (rows, cols[k].ravel())), shape=(K, K))
                       - sparse.eye(K) for k in range(M)]).tocsr()
    r = linprog(np.ones(K), A_ub=A, b_ub=-(b + delta).ravel(), bounds=list(zip(h0, [None] * K)),
                method="highs")
    return r.x if r.status == 0 and np.all(np.isfinite(r.x)) else None


def _policy_iteration(sys_, C, h, max_iter: int, delta: float, box_rows, tol: float = 1e-3):
    """Policy iteration from ``h`` (K,); returns the smallest invariant ``h``
    found (or None). Stops when the rows of the box settle (relative change
    below ``tol``; each iterate is invariant, stopping early only leaves T
    a little larger)."""
    h0 = np.max(C @ sys_.z0.T, axis=1)
    b, D = sys_.b(C), sys_.images(C)
    watch = box_rows.ravel()
    best, sig = None, None
    for _ in range(max_iter):
        hull = _Hull(C, h)
        cols, lam = _images_certificates(sys_, C, h, hull, D)
        up = b + _dual_value(C, h, _box(h, box_rows), D, cols, lam)
        invariant = bool(np.all(np.max(up, axis=0) <= h)) and bool(np.all(h >= h0))
        if invariant:
            prev = best
            best = h.copy() if best is None else np.minimum(best, h)
            # converged when the box rows (the bounds) stop moving
            if prev is not None and np.all(best[watch] >= prev[watch] * (1 - tol)):
                break
        hn, sig = _least_fixpoint(b, cols, lam, h0, delta, sig)
        if hn is None or not np.all(hn > 0):
            break
        h = np.minimum(h, hn) if invariant else hn
    return best


def _post_fixpoint(sys_: _Scaled, C, h, box_rows, max_iter: int = 60, every: int = 5,
                   delta: float = 1e-6):
    """An invariant ``h`` (K,) for the template C, for when the first
    policy's certificates do not contract: Kleene steps
    ``h <- max(h, h0, max_k b_k + max_T F_k' c_j)`` (certified supports)
    reshape T towards the reachable set; every ``every`` steps the least
    fixpoint of the current policy (:func:`_least_fixpoint`) is tried and
    kept once :func:`verify` proves it invariant. None if none is found
    within ``max_iter`` steps."""
    h0 = np.max(C @ sys_.z0.T, axis=1)
    b, D = sys_.b(C), sys_.images(C)
    for it in range(max_iter):
        hull = _Hull(C, h)
        cols, lam = _images_certificates(sys_, C, h, hull, D)
        up = np.maximum(np.max(b + _dual_value(C, h, _box(h, box_rows), D, cols, lam), axis=0), h0)
        if np.all(up <= h):
            return h if (verify(sys_, C, h, box_rows) or 0) > 0 else None
        if it % every == every - 1:
            hn, _ = _least_fixpoint(b, cols, lam, h0, delta)
            if hn is not None and np.all(hn > 0):
                m = verify(sys_, C, hn, box_rows)
                if m is not None and m > 0:
                    return hn
        h = np.maximum(h, up)
    return None


def verify(sys_: _Scaled, C: np.ndarray, h: np.ndarray, box_rows: np.ndarray) -> float | None:
    """Independent check that ``T = {z : C z <= h}`` holds the start and is
    invariant. Returns the smallest slack ``h - (b + lam' h + |r|' box)``
    over rows and modes (must be > 0), None if the check cannot be made.
    ``box_rows`` (2, n): the rows of ``+e_i`` and ``-e_i`` (the box of T).
    The multipliers are found afresh (:func:`_walk` on T's own vertices, LP
    where it finds none); whatever finds them, the inequality is what proves
    invariance, evaluated here."""
    if not np.all(C @ sys_.z0.T <= h[:, None]):
        return None
    try:
        hull = _Hull(C, h)
        D = sys_.images(C)
        cols, lam = _images_certificates(sys_, C, h, hull, D)
    except Exception:          # qhull / LP: no valid polytope, nothing proven
        return None
    if not np.all(lam >= 0):
        return None
    up = sys_.b(C) + _dual_value(C, h, _box(h, box_rows), D, cols, lam)
    return float(np.min(h[None, :] - up))


def _box(h, box_rows):
    """``max |z_i|`` over T (n,): the values of the rows ``+-e_i``."""
    return np.maximum(h[box_rows[0]], h[box_rows[1]])


def _dual_value(C, h, box, D, cols, lam):
    """Certified ``max_{z in T} d' z <= lam' h + |r|' box`` for the rows d of
    D (..., n) and multipliers ``lam >= 0`` (..., n) on the rows ``cols``,
    with the residual ``r = d - C[cols]' lam`` bounded by the box of T."""
    res = D - np.einsum("...l,...li->...i", lam, C[cols])
    return np.einsum("...l,...l->...", lam, h[cols]) + np.abs(res) @ box


def _support_T(C, h, box, hull: _Hull, D, f0):
    """Certified upper bounds (K,) of ``max_{z in T} d' z`` for the rows of D
    (K, n), and the maximising vertices (K,): walks from the vertices f0
    (:func:`_certificates`); the bound itself is :func:`_dual_value` (no
    trust in qhull's vertices)."""
    cols, lam, f = _certificates(C, h, hull, D, f0)
    return _dual_value(C, h, box, D, cols, lam), f


def _policy_witnesses(sys_: _Scaled, C, hull: _Hull, N: int) -> np.ndarray:
    """``max |x_i|`` [degC] (n,) that real sequences reach: backward from
    ``+-x_i``, each step the mode whose image T bounds worst
    (``max_w c' G_k w + max_T (F_k' c)' z``), inputs at the maximising
    corner, best start; N steps."""
    n, M, rows = sys_.n, sys_.M, np.arange(2 * sys_.n)
    c, val = np.vstack([np.diag(sys_.s), -np.diag(sys_.s)]), np.zeros(2 * n)
    f = np.tile(hull.start(c), M)
    for _ in range(N):
        Dm, bm = sys_.images(c), sys_.b(c)
        # each mode's walk starts where that mode's ended one step before;
        # the support only steers the choice (the values are exact sums)
        D = Dm.reshape(-1, n)
        f = _walk(C, hull, D, f)[2]
        u = np.einsum("ki,ki->k", D, hull.V[f])
        k = np.argmax(bm + u.reshape(M, -1), axis=0)
        val += bm[k, rows]
        c = Dm[k, rows]
    val += np.max(c @ sys_.z0.T, axis=1)
    return np.maximum(val[:n], val[n:])


def lookahead(sys_: _Scaled, C, h, box_rows, c0, expansions: int = 100000, batch: int = 2000,
              stop_at: float = -np.inf, hull: _Hull | None = None) -> float:
    """A guaranteed ``max c0' z`` over every reachable state, at most the
    support of the verified invariant T and usually tighter.

    Any state at time t is ``x_t = Phi x_{t-j} + sum of inputs`` over its last
    j modes, with ``x_{t-j}`` in T (T holds the start and is invariant). Over
    the tree of backward mode sequences (costates ``c' = F_k' c``, value so
    far ``A += max_w c' G_k w``), a node bounds all sequences through it by
    ``A + max_T c`` (certified, :func:`_support_T`; the walk for a child
    starts at its parent's maximiser) and, for the states of exactly that
    length, by ``A + max_start c``. Best-first: the ``batch`` leaves with
    the largest bound are expanded into their children, one per group of
    modes with the same F (:meth:`_Scaled.grouped`: a mode that only
    switches an input off adds no branch), until ``expansions`` nodes are
    expanded or the bound is <= ``stop_at``.
    Returns the max over the leaves' bounds and every node's start value.

    c0 : (n,) direction in z coordinates; the result is in the units of
    ``c0' z`` (degC for ``c0 = +-s_i e_i``); hull : ``_Hull(C, h)`` if
    already computed."""
    hull = _Hull(C, h) if hull is None else hull
    box, n = _box(h, box_rows), len(c0)
    groups = sys_.groups()
    M = len(groups)          # children per node: one per group of modes with the same F
    # the tree in preallocated arrays; an expanded node's U is -inf (no leaf)
    cap = 1 + M * (expansions + batch)
    A, Cs, U, fs = np.zeros(cap), np.zeros((cap, n)), np.full(cap, -np.inf), np.zeros(cap, int)
    Cs[0] = c0
    U[:1], fs[:1] = _support_T(C, h, box, hull, Cs[:1], hull.start(Cs[:1]))
    start, done, size = float(np.max(Cs[:1] @ sys_.z0.T)), 0, 1
    while done < expansions and U[:size].max() > stop_at:
        k = min(batch, max(1, size // 4))      # best-first from the root on, not level by level
        top = np.argpartition(-U[:size], k - 1)[:k]
        top = top[U[top] > -np.inf]
        D2, b2 = sys_.grouped(Cs[top], groups, box)
        A2 = (A[top][None, :] + b2).ravel()                   # (M * k,) group-major
        C2 = D2.reshape(-1, n)
        u2, f2 = _support_T(C, h, box, hull, C2, np.tile(fs[top], M))
        start = max(start, float(np.max(A2 + np.max(C2 @ sys_.z0.T, axis=1))))
        new = slice(size, size + len(A2))
        A[new], Cs[new], U[new], fs[new] = A2, C2, A2 + u2, f2
        U[top] = -np.inf
        size += len(A2)
        done += len(top)
    return max(float(U[:size].max()), start)


class _Stages:
    """Progress: one line per finished stage on stderr, once the bound has
    been running for more than ``after`` seconds (silent when it is quick
    or ``out`` is None)."""

    def __init__(self, out=sys.stderr, after: float = 1.0):
        self.out, self.after = out, after
        self.t0 = self.t = time.perf_counter()

    def __call__(self, what: str) -> None:
        now = time.perf_counter()
        if self.out is not None and now - self.t0 > self.after:
            print(f"pydesign: polytope state bound: {what} ({now - self.t:.1f} s; {now - self.t0:.1f} s so far)",
                  file=self.out, flush=True)
        self.t = now


def _unit_rows(C, decimals: int = 7):
    """Rows normalised, near-duplicates (qhull precision) dropped, first
    occurrence kept in order."""
    C = C / np.linalg.norm(C, axis=1)[:, None]
    _, idx = np.unique(np.round(C, decimals), axis=0, return_index=True)
    return C[np.sort(idx)]


def polytope_bound(F, G, lo, hi, y_lo: float, y_hi: float, X_prior: np.ndarray,
                   n_random: int = 100, every: int = 5, max_iter: int = 25,
                   expansions: int = 100000, seed: int = 0, witnesses: bool = True,
                   decay: float = 1e-3, progress=sys.stderr) -> PolytopeBound | None:
    """Guaranteed ``max |x_i|`` [degC] (n,) from a verified invariant
    template polytope tightened by a lookahead (module docstring), or None
    if none verifies.

    X_prior : (n,) any valid bound (sets the scaling only). n_random :
    random template directions besides ``+-e_i``; every : costate sampling
    step along the worst sequences; max_iter : policy iterations;
    expansions : lookahead nodes per state and sign (:func:`lookahead`);
    witnesses : also follow the mode policy the final T finds worst
    (:func:`_policy_witnesses`: a better ``reached``, ~1 s; the bound does
    not depend on it); decay : the worst-case sequences (witnesses and
    template) run until the slowest mode has decayed to this (fuser: 1e-3,
    1,714 steps, 3,346 rows: a tighter bound than 1e-4 at 3/4 of the cost;
    1e-2 is too coarse a template); progress : a text stream for one line
    per stage when it takes more than a second (None: silent).
    Deterministic (seeded). Single-threaded BLAS (threadpoolctl): the
    products are of 4-6 columns; threaded OpenBLAS only spins on the
    shared cores."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _polytope_bound(F, G, lo, hi, y_lo, y_hi, X_prior, n_random, every, max_iter,
                               expansions, seed, witnesses, decay, progress)


def _polytope_bound(F, G, lo, hi, y_lo, y_hi, X_prior, n_random, every, max_iter, expansions,
                    seed, witnesses, decay, progress):
    from scipy.spatial import ConvexHull

    n = F.shape[1]
    stage = _Stages(progress)
    s = 2.0 ** np.round(np.log2(np.maximum(np.asarray(X_prior, float), 1e-300)))
    sys_ = _Scaled(F, G, lo, hi, y_lo, y_hi, s)
    r = max(float(np.max(np.abs(np.linalg.eigvals(f)))) for f in F)
    if not r < 1:
        return None
    N = int(min(20000, max(200, np.ceil(np.log(decay) / np.log(r)))))
    rng = np.random.default_rng(seed)
    U = rng.normal(size=(n_random, n))
    axes = np.vstack([np.eye(n), -np.eye(n)])
    dirs = np.vstack([axes, U / s])
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    val, sig, y0, x_end = worst_cases(F, G, lo, hi, y_lo, y_hi, dirs, N)
    reached = np.maximum(val[:n], val[n:2 * n])
    stage(f"worst-case sequences for {len(dirs)} directions, {N} steps")
    Z = np.vstack([x_end / s, sys_.z0])
    FT = np.transpose(sys_.F, (0, 2, 1))

    def orbit(starts, seqs, every=every):
        out, c = [], starts.copy()
        for t in range(seqs.shape[1] - 1, -1, -1):
            c = np.einsum("kij,kj->ki", FT[seqs[:, t]], c)
            if (seqs.shape[1] - t) % every == 0:
                out.append(c)
        return np.concatenate(out)

    box_rows = np.arange(2 * n).reshape(2, n)     # +-e_i: the first rows of every template
    try:
        hull = ConvexHull(Z).equations[:, :-1]
        C = _unit_rows(np.vstack([axes, hull, orbit(axes, sig[:2 * n])]))
        h = np.max(C @ Z.T, axis=1)
        h = h * (1 + 1e-3 * rng.random(len(h)))       # generic: no degenerate start vertices
        h1 = _policy_iteration(sys_, C, h, max_iter, 1e-6, box_rows)
        stage(f"invariant polytope, {len(C)} rows (policy iteration)")
        if h1 is None:
            # the first policy does not contract (5-state fuser: its
            # certificates grow 3-4 % per step): a coarser template, raised
            # by Kleene steps until a policy's fixpoint is invariant, then
            # lowered by policy iteration from that post-fixpoint
            C = _unit_rows(np.vstack([axes, hull, orbit(axes, sig[:2 * n], 5 * every)]))
            h = np.max(C @ Z.T, axis=1)
            h = h * (1 + 1e-3 * rng.random(len(h)))
            h = _post_fixpoint(sys_, C, h, box_rows)
            stage(f"post-fixpoint, {len(C)} rows (Kleene steps)" if h is not None else "no post-fixpoint")
            if h is None:
                return None
            h1 = _policy_iteration(sys_, C, h, 3 * max_iter, 1e-6, box_rows, tol=1e-4)
            stage(f"invariant polytope, {len(C)} rows (policy iteration from above)")
        h = h1
        if h is None:
            return None
        margin = verify(sys_, C, h, box_rows)
        stage(f"independent check (margin {margin:.3g})" if margin is not None else "independent check failed")
        if margin is None or not margin > 0:
            return None
        hull = _Hull(C, h)
        if witnesses:
            reached = np.maximum(reached, _policy_witnesses(sys_, C, hull, N))
            stage("witness sequences of the polytope's policy")
        box = _box(h, box_rows) * s
        bound = np.empty(n)
        for i in range(n):
            # the larger side first; the other one only has to stay below it
            got = -np.inf
            for _, sgn in sorted([(h[box_rows[0, i]], 1), (h[box_rows[1, i]], -1)], reverse=True):
                c0 = np.zeros(n)
                c0[i] = sgn * s[i]                 # +-x_i in z coordinates: values in degC
                got = max(got, lookahead(sys_, C, h, box_rows, c0, expansions, stop_at=got, hull=hull))
            bound[i] = got
            stage(f"lookahead, state {i + 1} of {n}")
    except Exception:          # qhull precision / LP trouble: no polytope, the caller keeps its bound
        return None
    bound = bound * (1 + 1e-9)
    return PolytopeBound(bound=bound, reached=reached, box=box * (1 + 1e-9), C=C, h=h, scale=s,
                         box_rows=box_rows, margin=margin)
