"""LMI regions of the complex plane (Chilali & Gahinet 1996).

A region is ``D = {z : f(z) = L + M z + M' conj(z) < 0}`` with ``L``
symmetric (d, d) and ``M`` (d, d), both real, so every region is convex
and symmetric about the real axis. A matrix ``A`` has all its eigenvalues
in ``D`` if there is ``P > 0`` with

    kron(L, P) + kron(M, P A) + kron(M', A' P) < 0

(right-eigenvector form, the one used for observers: ``P A_cl = P A - Y C``).

Planes
------
``"s"``  continuous time [rad/s].
``"z"``  discrete time (dimensionless).
``"w"``  the delta plane ``w = (z - 1) / Ts`` [rad/s]. The discrete design
         is solved there (``Region.delta``) because near ``z = 1`` the
         z-plane coefficients are ``O(1 / (1 - |z|))`` and the LMI loses
         digits to cancellation; in ``w`` they are ``O(1)`` again.

Constructors: ``ellipse``, ``disk``, ``halfplane``, ``intersection``,
``region_from_dict`` (the spec format) and ``z_image`` (inner approximation
of ``exp(Ts D)``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError

_PLANES = ("s", "z", "w")
_UNITS = {"s": "rad/s", "z": "", "w": "rad/s (delta plane)"}


@dataclass(frozen=True)
class Region:
    """An LMI region ``{z : L + M z + M^T conj(z) < 0}``.

    name : short description, e.g. "ellipse(c=0.5, ra=0.4, rb=0.5)".
    L : (d, d) real symmetric.  M : (d, d) real.
    plane : "s" (continuous, rad/s) or "z" (discrete); "w" is the delta
        plane ``(z - 1) / Ts`` used internally by the discrete design.
    kind : "ellipse", "disk", "halfplane", "intersection" or "custom".
    params : tuple of (key, value) pairs of a primitive (e.g. ``c, ra, rb``).
    parts : tuple of primitive Regions for an intersection (its L, M are
        their block diagonal); ``()`` for a primitive.
    """

    name: str
    L: np.ndarray
    M: np.ndarray
    plane: str = "s"
    kind: str = "custom"
    params: tuple = ()
    parts: tuple = ()

    # ------------------------------------------------------------------ basics
    @property
    def dim(self) -> int:
        """Size d of the LMI blocks (the LMI of an n-state matrix is d n)."""
        return self.L.shape[0]

    @property
    def unit(self) -> str:
        return _UNITS.get(self.plane, "")

    def label(self) -> str:
        """Name with its unit, for messages: ``"ellipse(c=3, ...) rad/s"``."""
        u = self.unit
        if self.plane == "s":
            return f"{self.name} {u}".strip()
        return f"{self.name} ({self.plane}-plane)"

    def param(self, key: str) -> float:
        return dict(self.params)[key]

    def primitives(self) -> tuple:
        """The primitive regions whose intersection this is (itself if
        primitive). The LMI of each is imposed as a separate block."""
        return self.parts if self.parts else (self,)

    def blocks(self) -> list:
        """List of ``(L_i, M_i)`` of the primitives (block-diagonal parts)."""
        return [(p.L, p.M) for p in self.primitives()]

    # ------------------------------------------------------------- membership
    def f(self, z) -> np.ndarray:
        """Hermitian characteristic matrix ``f(z)``, shape ``z.shape + (d, d)``."""
        z = np.asarray(z, dtype=complex)
        zz = z[..., None, None]
        return self.L + self.M * zz + self.M.T * np.conj(zz)

    def value(self, z) -> np.ndarray:
        """Largest eigenvalue of ``f(z)`` (``< 0`` inside), shape of ``z``.

        Block-diagonal: the max over the primitives; 1x1 and 2x2 blocks use
        the closed form (fast for the dense boundary sampling of ``z_image``)."""
        z = np.asarray(z, dtype=complex)
        out = None
        for p in self.primitives():
            d = p.L.shape[0]
            if d == 1:
                v = p.L[0, 0] + 2.0 * p.M[0, 0] * z.real
            elif d == 2:
                # the entries of f(z) in real arithmetic, in the order numpy's
                # complex L + M z + M' conj(z) rounds them (same bits, ~3x
                # faster for z_image's boundary sampling)
                x, y = z.real, z.imag
                Lp, Mp = p.L, p.M
                a = (Lp[0, 0] + Mp[0, 0] * x) + Mp[0, 0] * x
                dd = (Lp[1, 1] + Mp[1, 1] * x) + Mp[1, 1] * x
                b = ((Lp[0, 1] + Mp[0, 1] * x) + Mp[1, 0] * x) \
                    + 1j * ((0.0 + Mp[0, 1] * y) + (-(Mp[1, 0] * y)))
                v = 0.5 * (a + dd) + np.sqrt(0.25 * (a - dd) ** 2 + np.abs(b) ** 2)
            else:
                v = np.linalg.eigvalsh(p.f(z))[..., -1]
            out = v if out is None else np.maximum(out, v)
        return out

    def contains(self, z, margin: float = 0.0):
        """True where ``max eig f(z) < -margin`` (bool or bool array)."""
        v = self.value(z) < -margin
        return bool(v) if np.ndim(v) == 0 else v

    # --------------------------------------------------------------- geometry
    def real_interval(self) -> tuple[float, float]:
        """``(x_lo, x_hi)`` such that the region meets the real axis in the
        open interval ``(x_lo, x_hi)`` (entries may be +-inf).

        Exact: on the real axis ``f(x) = L + x (M + M^T)`` is a symmetric
        pencil, so the endpoints are among its real generalized eigenvalues.
        Every non-empty region meets the real axis (convex and symmetric).
        Raises DesignError if the region is empty."""
        S = self.M + self.M.T
        L = self.L
        cand = []
        try:
            from scipy.linalg import eigvals
            ev = eigvals(L, -S)
            cand = [float(e.real) for e in ev
                    if np.isfinite(e) and abs(e.imag) <= 1e-9 * (1 + abs(e))]
        except Exception:  # pragma: no cover - degenerate pencils
            cand = []
        cand = sorted(set(cand))
        if not cand:
            tests = [0.0]
            edges = [-np.inf, np.inf]
        else:
            span = max(1.0, max(abs(c) for c in cand))
            tests = ([cand[0] - span] + [(a + b) / 2 for a, b in zip(cand, cand[1:])]
                     + [cand[-1] + span])
            edges = [-np.inf] + cand + [np.inf]
        inside = [bool(np.linalg.eigvalsh(L + x * S)[-1] < 0) for x in tests]
        if not any(inside):
            raise DesignError(f"region {self.label()} is empty (no point satisfies its LMI)")
        idx = [i for i, v in enumerate(inside) if v]
        # convex: the inside segments are contiguous
        return float(edges[idx[0]]), float(edges[idx[-1] + 1])

    def interior_point(self) -> float:
        """A real point strictly inside the region."""
        lo, hi = self.real_interval()
        if np.isfinite(lo) and np.isfinite(hi):
            return 0.5 * (lo + hi)
        if np.isfinite(hi):
            return hi - max(1.0, abs(hi))
        if np.isfinite(lo):
            return lo + max(1.0, abs(lo))
        return 0.0

    def _ray_exit(self, z0: float, theta: np.ndarray) -> np.ndarray:
        """Distance from ``z0`` (inside) to the boundary along ``exp(i theta)``;
        inf where the ray never leaves. Exact: ``f(z0 + t w) = F0 + t H(w)``
        is a Hermitian pencil in ``t``."""
        F0 = np.real(self.f(z0))
        U = np.linalg.cholesky(-F0).T.conj()          # -F0 = U^H U
        Ui = np.linalg.inv(U)
        w = np.exp(1j * np.asarray(theta))[:, None, None]
        H = self.M * w + self.M.T * np.conj(w)
        G = Ui.conj().T @ H @ Ui
        lam = np.linalg.eigvalsh(G)[:, -1]
        with np.errstate(divide="ignore"):
            t = np.where(lam > 0, 1.0 / np.where(lam > 0, lam, 1.0), np.inf)
        return t

    def boundary_points(self, n: int = 256) -> np.ndarray:
        """(k,) complex boundary points, ``k <= n``: where ``n`` rays from an
        interior real point at equal angles leave the region (rays that never
        leave an unbounded region are dropped)."""
        z0 = self.interior_point()
        theta = 2 * np.pi * np.arange(n) / n
        t = self._ray_exit(z0, theta)
        ok = np.isfinite(t)
        return z0 + t[ok] * np.exp(1j * theta[ok])

    def is_bounded(self, n: int = 64) -> bool:
        """True if every sampled ray from an interior point leaves the region."""
        z0 = self.interior_point()
        t = self._ray_exit(z0, 2 * np.pi * (np.arange(n) + 0.5) / n)
        return bool(np.all(np.isfinite(t)))

    def decay_rate(self) -> float:
        """``-max Re z`` over the region [rad/s in the s-plane]: the minimal
        decay rate it guarantees (-inf if unbounded to the right)."""
        return -self.real_interval()[1]

    # ------------------------------------------------------------ plane change
    def delta(self, Ts: float) -> "Region":
        """This z-plane region expressed in the delta plane
        ``w = (z - 1) / Ts`` (same set, well-scaled coefficients).

        Primitives are converted analytically (an ellipse stays an ellipse, a
        disk a disk); a custom region uses the exact algebraic substitution
        ``L + (M + M^T) + Ts (M w + M^T conj w)``."""
        if self.plane != "z":
            raise ValueError("delta() needs a z-plane region")
        out = []
        for p in self.primitives():
            kv = dict(p.params)
            if p.kind == "ellipse":
                q = -kv["c"]
                out.append(ellipse((1.0 - q) / Ts, kv["ra"] / Ts, kv["rb"] / Ts, plane="w"))
            elif p.kind == "disk":
                out.append(disk((kv["center"] - 1.0) / Ts, kv["radius"] / Ts, plane="w"))
            elif p.kind == "halfplane":
                out.append(halfplane((1.0 + kv["alpha"]) / Ts, plane="w"))
            else:
                out.append(Region(name=f"delta({p.name})", L=p.L + p.M + p.M.T,
                                  M=Ts * p.M, plane="w"))
        return out[0] if len(out) == 1 else intersection(*out)


# ----------------------------------------------------------------- builders
def _check_plane(plane: str) -> None:
    if plane not in _PLANES:
        raise DesignError(f"region plane must be one of {_PLANES}, got {plane!r}")


def _finite(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise DesignError(f"region {name} must be a number, got {v!r}")
    v = float(v)
    if not np.isfinite(v):
        raise DesignError(f"region {name} must be finite, got {v!r}")
    return v


def ellipse(c: float, ra: float, rb: float, plane: str = "s") -> Region:
    """Ellipse centred at ``-c`` (on the real axis) with radius ``ra`` along
    the real axis and ``rb`` along the imaginary axis.

    ``f(z) = [[-1, c/ra + a z + b conj z], [c/ra + a conj z + b z, -1]]``
    with ``a = (1/ra + 1/rb)/2``, ``b = (1/ra - 1/rb)/2``; ``f < 0`` iff
    ``((x + c)/ra)^2 + (y/rb)^2 < 1`` for ``z = x + i y``.
    In the s-plane all of ``c, ra, rb`` are in rad/s."""
    _check_plane(plane)
    c, ra, rb = _finite("ellipse.c", c), _finite("ellipse.ra", ra), _finite("ellipse.rb", rb)
    if ra <= 0 or rb <= 0:
        raise DesignError(f"ellipse radii must be > 0, got ra={ra:g}, rb={rb:g}")
    al = 0.5 * (1.0 / ra + 1.0 / rb)
    be = 0.5 * (1.0 / ra - 1.0 / rb)
    L = np.array([[-1.0, c / ra], [c / ra, -1.0]])
    M = np.array([[0.0, al], [be, 0.0]])
    if plane == "s":
        name = f"ellipse(c={c:.6g}, ra={ra:.6g}, rb={rb:.6g})"
    else:
        name = f"ellipse(center={-c:.10g}, ra={ra:.6g}, rb={rb:.6g})"
    return Region(name=name, L=L, M=M, plane=plane, kind="ellipse",
                  params=(("c", c), ("ra", ra), ("rb", rb)))


def disk(center: float, radius: float, plane: str = "s") -> Region:
    """Disk ``|z - center| < radius`` (``center`` real).

    Plain form ``[[-r, z - q], [conj z - q, -r]] < 0``. For a disk in the open
    left half plane (``q < 0``, ``|q| > r``) the equivalent *shifted* form
    ``[[d + z + conj z, g z], [g conj z, -1]] < 0`` with ``g = 1/sqrt|q|``,
    ``d = (q^2 - r^2)/|q|`` is used instead: it stays well scaled when the
    disk is huge compared with the points of interest (the image of
    ``|z| < rho`` in the delta plane is such a disk)."""
    _check_plane(plane)
    q, r = _finite("disk.center", center), _finite("disk.radius", radius)
    if r <= 0:
        raise DesignError(f"disk radius must be > 0, got {r:g}")
    if q < 0 and -q > r:
        aq = -q
        d = (aq - r) * (aq + r) / aq
        g = 1.0 / np.sqrt(aq)
        L = np.array([[d, 0.0], [0.0, -1.0]])
        M = np.array([[1.0, g], [0.0, 0.0]])
    else:
        L = np.array([[-r, -q], [-q, -r]])
        M = np.array([[0.0, 1.0], [0.0, 0.0]])
    return Region(name=f"disk(center={q:.10g}, radius={r:.10g})", L=L, M=M, plane=plane,
                  kind="disk", params=(("center", q), ("radius", r)))


def halfplane(alpha: float, plane: str = "s") -> Region:
    """Half plane ``Re z < -alpha`` (``2 alpha + z + conj z < 0``). In the
    s-plane: decay rate at least ``alpha`` [rad/s]. In the z-plane use
    ``disk(0, exp(-alpha Ts))`` instead."""
    _check_plane(plane)
    a = _finite("halfplane.alpha", alpha)
    return Region(name=f"halfplane(alpha={a:.6g})", L=np.array([[2.0 * a]]),
                  M=np.array([[1.0]]), plane=plane, kind="halfplane", params=(("alpha", a),))


def intersection(*regions: Region) -> Region:
    """Intersection: block-diagonal ``L`` and ``M`` (nested intersections are
    flattened). All regions must be in the same plane."""
    if not regions:
        raise DesignError("intersection needs at least one region")
    planes = {r.plane for r in regions}
    if len(planes) != 1:
        raise DesignError(f"intersection of regions in different planes {sorted(planes)}")
    parts = tuple(p for r in regions for p in r.primitives())
    if len(parts) == 1:
        return parts[0]
    from scipy.linalg import block_diag
    L = block_diag(*[p.L for p in parts])
    M = block_diag(*[p.M for p in parts])
    name = " & ".join(p.name for p in parts)
    return Region(name=name, L=L, M=M, plane=planes.pop(), kind="intersection", parts=parts)


# ----------------------------------------------------------------- spec dict
_KEYS = {"ellipse": {"c", "ra", "rb"}, "disk": {"center", "radius"},
         "halfplane": {"alpha"}, "intersection": {"parts"}}


def region_from_dict(d: dict, plane: str = "s", where: str = "region") -> Region:
    """Build a Region from the spec format::

        {"type": "ellipse", "c": 0.3, "ra": 0.25, "rb": 0.5}
        {"type": "disk", "center": -0.3, "radius": 0.2}
        {"type": "halfplane", "alpha": 0.05}
        {"type": "intersection", "parts": [{...}, {...}]}

    Values in rad/s. Raises DesignError (one line, naming ``where`` and the
    key) for unknown types or keys, non-numbers, radii <= 0, a lone
    half plane with ``alpha <= 0`` or a region with no point of
    ``Re s < 0``. A region that merely reaches ``Re s >= 0`` (e.g.
    ``ra >= c``) is accepted; see ``region_warnings``."""
    if not isinstance(d, dict):
        raise DesignError(f"{where} must be a table/dict with a 'type' key, got {type(d).__name__}")
    t = d.get("type")
    if t not in _KEYS:
        raise DesignError(f"{where}.type must be one of {sorted(_KEYS)}, got {t!r}")
    extra = set(d) - _KEYS[t] - {"type"}
    missing = _KEYS[t] - set(d)
    if extra:
        raise DesignError(f"{where}: unknown key(s) {sorted(extra)} for type {t!r}; "
                          f"allowed {sorted(_KEYS[t])}")
    if missing:
        raise DesignError(f"{where}: missing key(s) {sorted(missing)} for type {t!r}")
    if t == "intersection":
        parts = d["parts"]
        if not isinstance(parts, (list, tuple)) or not parts:
            raise DesignError(f"{where}.parts must be a non-empty list of regions")
        reg = intersection(*[region_from_dict(p, plane, f"{where}.parts[{i}]")
                             for i, p in enumerate(parts)])
    else:
        vals = {k: _finite(f"{where}.{k}", d[k]) for k in _KEYS[t]}
        if t == "ellipse":
            for k in ("ra", "rb"):
                if vals[k] <= 0:
                    raise DesignError(f"{where}.{k} must be > 0 rad/s, got {vals[k]:g}")
            if plane == "s" and vals["c"] + vals["ra"] <= 0:
                raise DesignError(f"{where}: ellipse with c + ra <= 0 has no stable point; "
                                  f"use c > 0 (centre -c rad/s)")
            reg = ellipse(vals["c"], vals["ra"], vals["rb"], plane)
        elif t == "disk":
            if vals["radius"] <= 0:
                raise DesignError(f"{where}.radius must be > 0 rad/s, got {vals['radius']:g}")
            if plane == "s" and vals["center"] - vals["radius"] >= 0:
                raise DesignError(f"{where}: disk has no stable point; use center < radius "
                                  f"(e.g. center = -0.3)")
            reg = disk(vals["center"], vals["radius"], plane)
        else:
            reg = halfplane(vals["alpha"], plane)
    # a lone half plane (or an intersection of them) must give a decay rate
    if plane == "s" and all(p.kind == "halfplane" for p in reg.primitives()):
        if reg.decay_rate() <= 0:
            raise DesignError(f"{where}: halfplane alpha must be > 0 rad/s for a decay "
                              f"guarantee, got {-reg.real_interval()[1]:g}")
    reg.real_interval()  # raises if empty
    return reg


def region_warnings(region: Region) -> tuple:
    """Warnings about a valid but questionable s-region (tuple of str)."""
    w = []
    if region.plane == "s" and region.decay_rate() <= 0:
        w.append(f"region {region.label()} reaches Re s >= 0 (e.g. ra >= c): it guarantees no "
                 f"decay; the discrete design clips it to Re s < -{_clip_alpha(region):.3g} rad/s")
    return tuple(w)


# ------------------------------------------------------------------ z image
def _clip_alpha(region: Region) -> float:
    """Decay floor used when an s-region reaches Re s >= 0: 1 % of the
    region's leftmost extent."""
    lo, _ = region.real_interval()
    if not np.isfinite(lo) or lo >= 0:
        raise DesignError(f"region {region.label()} has no point with Re s < 0")
    return 0.01 * abs(lo)


def z_image(region_s: Region, Ts: float, n_boundary: int = 256) -> Region:
    """Inner approximation (plane "z") of ``exp(Ts * region_s)``.

    Unbounded regions made of half planes: ``disk(0, exp(-alpha Ts))``, the
    image of ``Re s < -alpha`` plus the origin (``s -> -inf``, a deadbeat
    eigenvalue, which is as good as any).

    Bounded regions: ``disk(0, rho_max) & ellipse`` with
    ``rho_max = exp(-alpha_min Ts)`` (``alpha_min = -max Re`` over the
    region) and a z-plane ellipse, centred on the real axis inside
    ``Re z > 0``, subject to every sampled boundary point ``z`` mapping
    back, ``log(z)/Ts``, into the s-region. Its right (slow) end stays
    within a small loss of ``rho_max`` (the slowest decay is what makes a
    design hard), its left end and imaginary radius maximise the area
    (bisection on the imaginary radius). ``exp`` is conformal and one-to-one on the strip
    ``|Im s| < pi/Ts`` and the s-region is convex, so a closed curve of
    the z-region inside the image has its interior inside too.

    If the s-region reaches ``Re s >= 0`` it is first clipped to
    ``Re s < -0.01 |leftmost point|`` so that ``rho_max < 1``.

    Parameters
    ----------
    region_s : Region, plane "s" [rad/s].
    Ts : float [s], sampling period.
    n_boundary : int, boundary samples for the fit.

    Returns
    -------
    Region, plane "z". Its primitives are exactly an ellipse and a disk
    (bounded) or one disk (half planes)."""
    if region_s.plane != "s":
        raise DesignError(f"z_image needs an s-plane region, got plane {region_s.plane!r}")
    if not (np.isfinite(Ts) and Ts > 0):
        raise DesignError(f"sampling period Ts must be > 0 s, got {Ts!r}")
    lo, hi = region_s.real_interval()
    if not region_s.is_bounded():
        if not all(p.kind == "halfplane" for p in region_s.primitives()):
            raise DesignError(f"region {region_s.label()} is unbounded and not a half plane: "
                              f"z_image cannot approximate it; intersect it with an ellipse "
                              f"or disk")
        alpha = -hi
        if alpha <= 0:
            raise DesignError(f"region {region_s.label()} gives no decay (alpha <= 0); "
                              f"use halfplane alpha > 0")
        return disk(0.0, float(np.exp(-alpha * Ts)), plane="z")

    reg = region_s
    if hi >= 0:
        reg = intersection(region_s, halfplane(_clip_alpha(region_s)))
        lo, hi = reg.real_interval()
    rho_max = float(np.exp(hi * Ts))

    pts = reg.boundary_points(n_boundary)
    bmax = float(np.max(np.abs(np.exp(pts * Ts).imag)))
    # the upper half of the samples only: L, M are real, so f(conj z) is
    # conj f(z) and the primitives' closed forms give value(conj z) ==
    # value(z) bit for bit; the lower samples are the conjugates of the
    # upper ones up to the rounding of cos/sin (an ellipse centred on the
    # real axis), and the dense check below covers the whole curve
    th = 2 * np.pi * np.arange(n_boundary // 2 + 1) / n_boundary
    cth, sth = np.cos(th), np.sin(th)
    tol = 1e-9

    first = np.zeros(th.size, dtype=bool)
    first[::16] = True

    def outside(q, a, b, cols) -> np.ndarray:
        """(K, len(cols)) bool: samples ``cols`` of each ellipse not inside."""
        x = q[:, None] + a[:, None] * cth[cols]
        y = b[:, None] * sth[cols]
        # log z in real arithmetic (~4x faster than the complex log; the
        # same angle, the modulus' log within an ulp: it only decides
        # inside / outside against the margin tol)
        with np.errstate(all="ignore"):
            lz = 0.5 * np.log(x * x + y * y) + 1j * np.arctan2(y, x)
            return ~(reg.value(lz / Ts) < -tol)

    def fits(q, a, b) -> np.ndarray:
        """(K,) bool: ellipses ``(q_i, a_i, b_i)`` whose samples map inside
        (vectorised over all K; elementwise the same numbers as one at a
        time). The complex log dominates, so a few samples go first (every
        16th, plus those where an ellipse of the previous call left the
        image: the bisected ellipses leave it at similar angles) and the
        others are mapped only for the ellipses still inside; the answer is
        the same (all samples inside)."""
        ok = ~np.any(outside(q, a, b, first), axis=1)
        if np.any(ok):
            rest = ~first
            bad = outside(q[ok], a[ok], b[ok], rest)
            ok[ok] = ~np.any(bad, axis=1)
            first[np.flatnonzero(rest)[np.any(bad, axis=0)]] = True
        return ok & (q - a > 0)

    def widest(zR: np.ndarray, zL: np.ndarray) -> np.ndarray:
        """Largest imaginary radius b (bisection; feasibility is monotone in b
        for a fixed real extent) of each ellipse spanning [zL_i, zR_i]; 0 if
        none. All candidates bisect side by side."""
        q, a = 0.5 * (zR + zL), 0.5 * (zR - zL)
        ok = (a > 0) & fits(q, a, np.full(q.shape, 1e-6 * bmax))
        full = ok & fits(q, a, np.full(q.shape, bmax))
        blo, bhi = np.full(q.shape, 1e-6), np.ones(q.shape)
        for _ in range(16):
            mid = 0.5 * (blo + bhi)
            f = fits(q, a, mid * bmax)
            blo, bhi = np.where(f, mid, blo), np.where(f, bhi, mid)
        return np.where(full, bmax, np.where(ok, blo * bmax, 0.0))

    # The right (slow) end matters most: it is the guaranteed decay, and a
    # slow plant pole has to be moved past it. So the fit keeps the right end
    # within a small loss delta of the true one, choosing the smallest delta
    # whose best ellipse still has >= 90 % of the best area over all deltas.
    width = hi - lo
    a_ref = -hi if -hi > 0 else width
    deltas = [f * min(a_ref, width) for f in (1e-3, 1e-2, 3e-2, 0.1, 0.3)]
    epss = [f * width for f in (1e-3, 1e-2, 3e-2, 0.1, 0.2, 0.3)]
    pairs = []
    for dl in deltas:
        zR = float(np.exp((hi - dl) * Ts))
        pairs += [(zR, zL) for zL in (float(np.exp((lo + ep) * Ts)) for ep in epss) if zL < zR]
    bs = widest(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])) \
        if pairs else np.zeros(0)
    bfor = dict(zip(pairs, bs.tolist()))
    per_delta = []
    for dl in deltas:
        zR = float(np.exp((hi - dl) * Ts))
        cand = None
        for ep in epss:
            zL = float(np.exp((lo + ep) * Ts))
            if zL >= zR:
                continue
            b = bfor[(zR, zL)]
            area = 0.5 * (zR - zL) * b
            if b > 0 and (cand is None or area > cand[0]):
                cand = (area, 0.5 * (zR + zL), 0.5 * (zR - zL), b)
        if cand is not None:
            per_delta.append(cand)
    best = None
    if per_delta:
        amax_area = max(c[0] for c in per_delta)
        best = next(c for c in per_delta if c[0] >= 0.9 * amax_area)
    if best is None:
        raise DesignError(f"z_image: could not fit a z-plane ellipse inside the image of "
                          f"{region_s.label()} at Ts={Ts:g} s")
    _, q, a, b = best
    # Guard between the fit's samples: re-check 32x denser and shrink the
    # imaginary radius (keeps the real extent, i.e. the decay rates) until
    # every dense boundary point maps inside with a small margin.
    thd = 2 * np.pi * np.arange(32 * n_boundary) / (32 * n_boundary)
    for _ in range(60):
        zd = q + a * np.cos(thd) + 1j * b * np.sin(thd)
        if np.all(reg.value(np.log(zd) / Ts) < -tol):
            break
        b *= 0.99
    else:  # pragma: no cover - the fit already passed on its own samples
        raise DesignError(f"z_image: ellipse fit for {region_s.label()} failed the dense check")
    ez = ellipse(-q, a, b, plane="z")
    return intersection(ez, disk(0.0, rho_max, plane="z"))
