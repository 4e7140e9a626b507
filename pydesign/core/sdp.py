"""A small structured interior-point solver for the design LMIs (used by
``design`` and ``quantize``).

General conic solvers spend their time on dense per-cone KKT blocks: an
``N x N`` LMI costs ``(N(N+1)/2)^2`` KKT entries, which is what makes the
common-P region design of a 40-state, 8-mode model take minutes and
gigabytes through cvxpy + CLARABEL. The design LMIs have a structure that
makes the Newton system cheap instead: every LMI is

    S(x) = C0 + sum_g sum_s G_gs X_g H_gs' + sum_i x_i (U_i V_i' + V_i U_i')  >  0

with a few symmetric matrix variables ``X_g`` (``P``, per-mode H2 matrices)
entering through a handful of ``(N, n)`` factors ``(G, H)`` and the other
coordinates (gains ``Y_k``, scalars) entering with low rank. The barrier
Hessian ``<A_i, S^-1 A_j S^-1>`` of a symmetric group then is a sum of
Kronecker products of ``n x n`` matrices, formed by ONE matrix product per
LMI (``n^4`` entries, no ``N^2 x N^2`` object), and the low-rank
coordinates need ``N x r`` products only.

Every iterate of the solver is strictly feasible by construction (a
Cholesky factorisation of each LMI succeeds), so a phase-I problem can stop
as soon as the slack variable is negative. The results are still verified
independently by the caller. (The primal log-barrier path following used
before 2026-12-17 is gone: ``_newton`` / ``_value``, its Newton system,
remain as the check of ``_hessian`` against finite differences.)

``Problem.solve_pd`` is a primal-dual interior-point method on the same
structure (HKM direction: the Schur matrix ``<A_i, S^-1 A_j Z>`` is formed
by the same products as the barrier Hessian with the dual ``Z`` on one
side; optionally Mehrotra's second-order corrector), used for every phase
of the design (phase I, min_gain, h2) and for the invariant-ellipsoid state
bounds of ``quantize``. Its dual residual
has a rounding floor on badly scaled problems (``eps |Z| |A|``, with the
design's ``P`` spread over 1e5), so the optimisation phases test the true
gap ``<S, Z> + |rd' x|`` and stop when the objective stalls; the design's
conditioning (a congruence by the start ``P``, a relative margin, a bound
on ``P``) is set up by the caller (``design.solve_region_structured``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

#: print the iterations (development aid)
_DEBUG = False


_IDX = {}


def _svec_index(n: int):
    if n not in _IDX:
        _IDX[n] = np.triu_indices(n)
    return _IDX[n]


@dataclass
class Lmi:
    """One LMI ``S(x) = C0 + ... > 0`` (see module docstring).

    N : size.  C0 : (N, N) symmetric constant.
    sym : {group name: [(G (N, n), H (N, n)), ...]}; ``sum G X H'`` must be
        symmetric for symmetric ``X``.
    vec : {group name: (U (nc, N, r), V (nc, N, r))}.
    name : for messages.
    """

    N: int
    C0: np.ndarray
    sym: dict = field(default_factory=dict)
    vec: dict = field(default_factory=dict)
    name: str = ""


@dataclass
class Result:
    x: np.ndarray | None
    status: str
    iters: int
    time_s: float
    value: float = float("nan")
    gap: float = float("nan")


class Problem:
    """Variables: symmetric groups (svec coordinates on the basis ``E_aa``,
    ``E_ab + E_ba``, ``a < b``) and vector groups (plain coordinates)."""

    def __init__(self):
        self.groups = {}       # name -> (kind, size n or nc, offset, count)
        self.nx = 0
        self.lmis: list[Lmi] = []

    def sym_group(self, name: str, n: int):
        q = n * (n + 1) // 2
        self.groups[name] = ("sym", n, self.nx, q)
        self.nx += q
        return slice(self.nx - q, self.nx)

    def vec_group(self, name: str, nc: int):
        self.groups[name] = ("vec", nc, self.nx, nc)
        self.nx += nc
        return slice(self.nx - nc, self.nx)

    def add(self, lmi: Lmi):
        # flat factors (N, nc * r) of the low-rank coordinates, computed once
        lmi.flat = {}
        for g, (U, V) in lmi.vec.items():
            nc, N, r = U.shape
            Uf = U.transpose(1, 0, 2).reshape(N, nc * r)
            Vf = V.transpose(1, 0, 2).reshape(N, nc * r)
            Wf = np.concatenate([U, V], axis=2).transpose(1, 0, 2).reshape(N, nc * 2 * r)
            Wtf = np.concatenate([V, U], axis=2).transpose(1, 0, 2).reshape(N, nc * 2 * r)
            lmi.flat[g] = (Uf, Vf, Wf, Wtf, r)
        self.lmis.append(lmi)

    # ---------------------------------------------------------------- algebra
    def smat(self, name: str, x: np.ndarray) -> np.ndarray:
        kind, n, off, q = self.groups[name]
        ia, ib = _svec_index(n)
        X = np.zeros((n, n))
        X[ia, ib] = x[off:off + q]
        X[ib, ia] = x[off:off + q]
        return X

    def evaluate(self, lmi: Lmi, x: np.ndarray) -> np.ndarray:
        S = lmi.C0.copy()
        for g, terms in lmi.sym.items():
            X = self.smat(g, x)
            for G, H in terms:
                S += G @ X @ H.T
        for g, (Uf, Vf, _, _, r) in lmi.flat.items():
            _, nc, off, _ = self.groups[g]
            Z = (Uf * np.repeat(x[off:off + nc], r)) @ Vf.T
            S += Z + Z.T
        return 0.5 * (S + S.T)

    def _project(self, n: int, W: np.ndarray) -> np.ndarray:
        """<E_ab + E_ba, W> coordinates (a < b), <E_aa, W> (last axes)."""
        ia, ib = _svec_index(n)
        off = (ia != ib)
        return W[..., ia, ib] + W[..., ib, ia] * off

    def _newton(self, x, c, tau, want_hess=True):
        """Barrier value, gradient, Hessian at x; None if x is infeasible."""
        out = self._factor(x)
        if out is None:
            return None
        val = tau * float(c @ x)
        for _, Lc, _ in out:
            val -= 2.0 * float(np.sum(np.log(np.diag(Lc))))
        Ts = [T for _, _, T in out]
        g, H = self._hessian(Ts, Ts if want_hess else None)
        return val, tau * c - g, H

    def _factor(self, x):
        """Per LMI ``(S, chol(S), S^-1)``; None if some ``S`` is not PD."""
        out = []
        for lmi in self.lmis:
            S = self.evaluate(lmi, x)
            try:
                Lc = np.linalg.cholesky(S)
            except np.linalg.LinAlgError:
                return None
            Li = sla.solve_triangular(Lc, np.eye(lmi.N), lower=True, check_finite=False)
            T = Li.T @ Li
            out.append((S, Lc, 0.5 * (T + T.T)))
        return out

    def adjoint(self, Ts) -> np.ndarray:
        """``A*(T)``: ``(<A_i, T_j>)_i`` summed over the LMIs (T_j (N_j, N_j))."""
        g, _ = self._hessian(Ts, None)
        return g

    def _hessian(self, T1s, T2s):
        """``g = A*(T1)`` and (if ``T2s``) ``H_ij = sum <A_i, T1 A_j T2>``:
        the barrier Hessian for ``T1 = T2 = S^-1``, the HKM primal-dual
        Schur matrix for ``T1 = S^-1``, ``T2 = Z``."""
        nx = self.nx
        g = np.zeros(nx)
        want_hess = T2s is not None
        H = np.zeros((nx, nx)) if want_hess else None
        acc = {}
        for j, lmi in enumerate(self.lmis):
            T = T1s[j]
            T2 = T2s[j] if want_hess else None
            # --- gradient
            for gname, terms in lmi.sym.items():
                _, n, off, q = self.groups[gname]
                W = sum(G.T @ T @ Hh for G, Hh in terms)
                g[off:off + q] += self._project(n, W)
            Wd = {}
            for gname, (_, _, Wf, Wtf, r) in lmi.flat.items():
                _, nc, off, _ = self.groups[gname]
                TWf = T @ Wf
                g[off:off + nc] += (Wtf * TWf).sum(axis=0).reshape(nc, 2 * r).sum(axis=1)
                if want_hess:
                    Wd[gname] = (Wf, Wtf, TWf, T2 @ Wtf, r)
            if not want_hess:
                continue
            # --- sym-sym: one matrix product per pair of groups
            names = list(lmi.sym)
            TG1 = {gn: [T @ G for G, _ in lmi.sym[gn]] for gn in names}
            TG2 = {gn: [T2 @ G for G, _ in lmi.sym[gn]] for gn in names}
            for a_i, ga in enumerate(names):
                for gb in names[a_i:]:
                    K2s, K1s = [], []
                    for (G, Hh), T2Ga in zip(lmi.sym[ga], TG2[ga]):
                        for (G2, H2), T1Gb in zip(lmi.sym[gb], TG1[gb]):
                            K2s.append(Hh.T @ T1Gb)     # (na, nb)
                            K1s.append(H2.T @ T2Ga)     # (nb, na)
                    # stacked over all LMIs: ONE product per group pair at the end
                    acc.setdefault((ga, gb), ([], []))
                    acc[(ga, gb)][0].extend(K2s)
                    acc[(ga, gb)][1].extend(K1s)
            # --- low-rank coordinates: <A_i, T1 A_j T2> = sum (W_i'T1 W_j) * (Wt_i'T2 Wt_j)
            vnames = list(Wd)
            for a_i, ga in enumerate(vnames):
                Wa, Wta, TWa, T2Wta, ra = Wd[ga]
                _, nca, offa, _ = self.groups[ga]
                for gb in vnames[a_i:]:
                    Wb, Wtb, TWb, T2Wtb, rb = Wd[gb]
                    _, ncb, offb, _ = self.groups[gb]
                    G1 = Wa.T @ TWb                                # (i r, j s)
                    G2 = Wta.T @ T2Wtb                             # (i r, j s)
                    blk = (G1 * G2).reshape(nca, 2 * ra, ncb, 2 * rb).sum(axis=(1, 3))
                    H[offa:offa + nca, offb:offb + ncb] += blk
                    if gb != ga:
                        H[offb:offb + ncb, offa:offa + nca] += blk.T
                # cross with sym groups: <A(E), T1 A_i T2> = <E, G' T1 W_i Wt_i' T2 H>
                for gs in names:
                    _, n, offs, q = self.groups[gs]
                    Msum = 0.0
                    for G, Hh in lmi.sym[gs]:
                        A1 = (G.T @ TWa).reshape(n, nca, 2 * ra).transpose(1, 0, 2)
                        A2 = (Hh.T @ T2Wta).reshape(n, nca, 2 * ra).transpose(1, 2, 0)
                        Msum = Msum + A1 @ A2                      # (nca, n, n)
                    cr = self._project(n, Msum)                    # (nca, q)
                    H[offa:offa + nca, offs:offs + q] += cr
                    H[offs:offs + q, offa:offa + nca] += cr.T
        if want_hess:
            for (ga, gb), (K2s, K1s) in acc.items():
                _, na, offa, qa = self.groups[ga]
                _, nb, offb, qb = self.groups[gb]
                prod = (np.array(K2s).reshape(len(K2s), -1).T
                        @ np.array(K1s).reshape(len(K1s), -1))
                # prod[(b, c), (d, a)] = sum K2[b, c] K1[d, a]; F[a, b, c, d]
                F = prod.reshape(na, nb, nb, na).transpose(3, 0, 1, 2)
                ia, ib = _svec_index(na)
                ic, idd = _svec_index(nb)
                X1 = F[ia, ib] + F[ib, ia] * (ia != ib)[:, None, None]     # (qa, nb, nb)
                blk = X1[:, ic, idd] + X1[:, idd, ic] * (ic != idd)[None, :]
                H[offa:offa + qa, offb:offb + qb] += blk
                if ga != gb:
                    H[offb:offb + qb, offa:offa + qa] += blk.T
        return g, H

    def _value(self, x, c, tau):
        val = tau * float(c @ x)
        for lmi in self.lmis:
            try:
                Lc = np.linalg.cholesky(self.evaluate(lmi, x))
            except np.linalg.LinAlgError:
                return np.inf
            val -= 2.0 * float(np.sum(np.log(np.diag(Lc))))
        return val

    def nu(self) -> int:
        return sum(l.N for l in self.lmis)

    # ------------------------------------------------------- primal-dual
    def solve_pd(self, c, x0, tau0=1.0, stop=None, gap_tol=None, max_iter=100,
                 time_limit=600.0, res_tol=1e-4, true_gap=False,
                 corrector=False, stall_rel=0.0) -> Result:
        """Minimise ``c'x`` subject to every ``S_j(x) >= 0`` by a primal-dual
        interior-point method (HKM direction, Mehrotra's predictor-based
        centring weight), from a strictly feasible ``x0``.

        The dual is ``max -sum <C0_j, Z_j>`` subject to ``A*(Z) = c``,
        ``Z_j >= 0``. The primal iterates stay strictly feasible (the step
        keeps every ``S_j`` positive definite, checked by Cholesky), the dual
        starts at the central-path guess ``Z_j = S_j^-1 / tau0`` and becomes
        feasible as the dual steps approach 1. The Schur matrix
        ``<A_i, S^-1 A_j Z>`` has the structure of the barrier Hessian (one
        matrix product per group pair), so an iteration costs about one
        barrier Newton step, and the weight is cut adaptively instead of by
        a fixed factor after each centring. Stops: ``stop(x)`` true
        (checked after every step: a phase I needs the primal only), or
        ``sum <S_j, Z_j> <= gap_tol(c'x)`` with the dual residual
        ``|c - A*(Z)| <= res_tol (1 + |c|)`` ("converged"; ``gap`` is then
        ``sum <S_j, Z_j>``, a gap bound only up to that residual).
        ``time_limit``: CPU seconds. ``true_gap``: the test is instead on
        the duality gap ``<S, Z> + |rd' x|`` (the objective difference of
        the two iterates), which counts the dual residual against the
        primal's size (badly scaled problems, where ``|x|`` is large).
        ``corrector``: Mehrotra's second-order term in the centring step.
        ``stall_rel``: with ``true_gap``, also stop ("objective stalled")
        once ``c'x`` moved by at most that (relative) over 3 iterations
        while ``|rd| <= res_tol (1 + |c|)``: the rounding floor of ``rd``
        can keep the true gap above any useful tolerance; and ("stuck (dual
        infeasible)") once the objective stalled that way while ``<S, Z>`` is
        below ``stall_rel |c'x|`` with the dual still infeasible. A dual step
        whose ``Z_j`` fails a Cholesky factorisation (rounding near a
        singular ``Z``) is halved with ``true_gap``, as a primal step that
        leaves the cone (without it, as before: the next iteration ends the
        run, "numerical breakdown")."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return self._solve_pd(c, x0, tau0, stop, gap_tol, max_iter, time_limit, res_tol,
                                  true_gap, corrector, stall_rel)

    def _solve_pd(self, c, x0, tau0, stop, gap_tol, max_iter, time_limit, res_tol,
                  true_gap=False, corrector=False, stall_rel=0.0) -> Result:
        t0 = time.perf_counter()
        c0 = time.process_time()
        self.dual_backoffs = 0
        LZn = None              # Cholesky factors of the current Z (after a step)
        x = np.array(x0, dtype=float)
        c = np.asarray(c, dtype=float)
        nu = self.nu()
        fac = self._factor(x)
        if fac is None:
            return Result(None, "start point infeasible", 0, time.perf_counter() - t0)
        Z = [T / tau0 for _, _, T in fac]
        cn = 1.0 + float(np.linalg.norm(c))
        gap = float("nan")
        status = "iteration limit"

        # LMIs grouped by size: the step-length eigenvalue problems are
        # solved as stacks (one LAPACK call per size instead of one per LMI)
        groups = {}
        for j, lmi in enumerate(self.lmis):
            groups.setdefault(lmi.N, []).append(j)
        groups = [np.array(g) for g in groups.values()]

        def inv_factors(Ls):
            """Inverses of the lower Cholesky factors, by size group."""
            out = [None] * len(Ls)
            for g in groups:
                Inv = np.linalg.inv(np.array([Ls[j] for j in g]))
                for j, Mi in zip(g, Inv):
                    out[j] = Mi
            return out

        def max_step(Lis, Ds):
            """Largest a (capped at 1/0.98) with L L' + a D >= 0 for all LMIs."""
            lam = 0.0
            for g in groups:
                Li = np.array([Lis[j] for j in g])
                Dg = np.array([Ds[j] for j in g])
                Mg = Li @ Dg @ Li.transpose(0, 2, 1)
                lam = min(lam, float(np.min(np.linalg.eigvalsh(Mg)[:, 0])))
            return 1.0 / 0.98 if lam >= -0.98 else -1.0 / lam

        def dirs(smu, cf, g1, corr=None):
            """HKM direction for the target ``S Z = smu I``; ``corr``
            (per LMI) Mehrotra's second-order term ``sym(S^-1 dS_a dZ_a)``."""
            rhs = smu * g1 - c
            if corr is not None:
                rhs = rhs - self.adjoint(corr)
            dx = sla.cho_solve(cf, rhs, check_finite=False)
            dS, dZ = [], []
            for j, lmi in enumerate(self.lmis):
                T = fac[j][2]
                D = self.evaluate(lmi, dx) - lmi.C0
                dS.append(D)
                Y = T @ D @ Z[j]
                Rj = smu * T - Z[j] - 0.5 * (Y + Y.T)
                dZ.append(Rj if corr is None else Rj - corr[j])
            return dx, dS, dZ

        it = 0
        hist = []
        while it < max_iter:
            g1, H = self._hessian([T for _, _, T in fac], Z)
            H = 0.5 * (H + H.T)
            rd = c - self.adjoint(Z)
            sz = sum(float(np.sum(S * Zj)) for (S, _, _), Zj in zip(fac, Z))
            mu = sz / nu
            gap = sz + abs(float(rd @ x))
            if _DEBUG:
                print(f"pd {it} obj {float(c @ x):.6g} mu {mu:.3g} |rd| {np.linalg.norm(rd):.3g}"
                      f" rdx {float(rd @ x):.3g}")
            # the dual residual has a rounding floor (|Z| ~ mu S^-1 grows
            # near the boundary): the test is on <S, Z> with |rd| small
            if true_gap:
                if gap_tol is not None and gap <= gap_tol(float(c @ x)):
                    status = "converged"
                    break
                hist.append(float(c @ x))
                if stall_rel and len(hist) > 3 and np.linalg.norm(rd) <= res_tol * cn and \
                        abs(hist[-4] - hist[-1]) <= stall_rel * abs(hist[-1]):
                    status = "objective stalled"
                    break
                # stuck: the complementarity is spent while the dual is still
                # infeasible; further steps do not move the primal (rc chain
                # n = 40 seeds 1, 3: 25 more iterations at the same value)
                if stall_rel and len(hist) > 3 and sz <= stall_rel * abs(hist[-1]) and \
                        abs(hist[-4] - hist[-1]) <= stall_rel * abs(hist[-1]):
                    status = "stuck (dual infeasible)"
                    break
            elif gap_tol is not None and np.linalg.norm(rd) <= res_tol * cn and \
                    sz <= gap_tol(float(c @ x)):
                status, gap = "converged", sz
                break
            it += 1
            reg = 1e-13 * max(1.0, float(np.max(np.abs(np.diag(H)))))
            try:
                cf = sla.cho_factor(H + reg * np.eye(self.nx), lower=True, check_finite=False)
                LZ = LZn if LZn is not None else [np.linalg.cholesky(Zj) for Zj in Z]
                LiS = inv_factors([Lc for _, Lc, _ in fac])
                LiZ = inv_factors(LZ)
            except (np.linalg.LinAlgError, ValueError):
                status = "numerical breakdown"
                break
            # predictor (target mu = 0) sets the centring weight sigma
            dx, dS, dZ = dirs(0.0, cf, g1)
            ap = min(1.0, max_step(LiS, dS))
            ad = min(1.0, max_step(LiZ, dZ))
            saff = sum(float(np.sum((S + ap * Ds) * (Zj + ad * Dz)))
                       for (S, _, _), Ds, Zj, Dz in zip(fac, dS, Z, dZ))
            sigma = min(1.0, max(0.0, (saff / max(sz, 1e-300)) ** 3))
            corr = None
            if corrector:
                corr = []
                for (_, _, T), Ds, Dz in zip(fac, dS, dZ):
                    Yc = T @ Ds @ Dz
                    corr.append(0.5 * (Yc + Yc.T))
            dx, dS, dZ = dirs(sigma * mu, cf, g1, corr)
            ap = min(1.0, 0.98 * max_step(LiS, dS))
            ad = min(1.0, 0.98 * max_step(LiZ, dZ))
            xn = x + ap * dx
            fn = self._factor(xn)
            while fn is None and ap > 1e-12:       # rounding at the boundary: back off
                ap *= 0.5
                xn = x + ap * dx
                fn = self._factor(xn)
            if fn is None:
                status = "lost feasibility"
                break
            x, fac = xn, fn
            # the dual step keeps every Z_j positive definite in exact
            # arithmetic; near the optimum (Z_j nearly singular) rounding can
            # break that, and the next iteration's Cholesky of Z used to end
            # the run ("numerical breakdown", rc chain n = 40 seeds 1, 3):
            # back the dual step off instead, as the primal one
            Zn = None
            while Zn is None and true_gap:
                Zc = [Zj + ad * Dz for Zj, Dz in zip(Z, dZ)]
                Zc = [0.5 * (Zj + Zj.T) for Zj in Zc]
                try:
                    LZn = [np.linalg.cholesky(Zj) for Zj in Zc]
                    Zn = Zc
                except np.linalg.LinAlgError:
                    if ad <= 1e-12:
                        break
                    ad = 0.0 if ad < 1e-10 else 0.5 * ad
                    self.dual_backoffs += 1
            if Zn is None and true_gap:
                status = "lost dual definiteness"
                break
            if Zn is None:      # (phase I, quantize's ellipsoids: as before)
                Zn = [Zj + ad * Dz for Zj, Dz in zip(Z, dZ)]
                Zn = [0.5 * (Zj + Zj.T) for Zj in Zn]
                LZn = None
            Z = Zn
            if stop is not None and stop(x):
                return Result(x, "stopped", it, time.perf_counter() - t0, float(c @ x), gap)
            if time.process_time() - c0 > time_limit:
                status = "time limit"
                break
            if ap < 1e-10 and ad < 1e-10:
                status = "stalled"
                break
        return Result(x, status, it, time.perf_counter() - t0, float(c @ x), gap)
