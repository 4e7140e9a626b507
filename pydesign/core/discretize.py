"""Stage 3 -- discretize: exact zero-order-hold sampling of every mode.

For each mode ``k`` (inputs held over ``[t, t+Ts)``)::

    Phi_k   = exp(A_k Ts)                                  (n, n)
    Psi_k   = integral_0^Ts exp(A_k s) ds                  (n, n)  [s]
    Gamma_k = Psi_k B_k                                    (n, m)

The discrete LMI design (``design.py``) works on these sampled modes, which
is what makes the emitted observer an unbiased observer of the sampled
plant: its error obeys ``e[k+1] = (Phi_k - L_k C) e[k]`` exactly.

Why this stage comes before the design: the firmware observer is a
discrete-time predictor ``x[k+1] = Phi x + Gamma u + L (y - C x)``.
ZOH-discretizing the continuous observer ODE with ``y`` held instead is
biased (a steady error of order ``Ts``); ``biased_zoh_observer`` builds
that realization only so the report can show the difference.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from .model import SwitchedModel


@dataclass(frozen=True)
class SampledModel:
    """The switched model sampled at ``Ts`` (exact ZOH).

    Attributes
    ----------
    model : SwitchedModel, the continuous model it came from.
    Phi : ndarray (M, n, n), state transition over one period.
    Gamma : ndarray (M, n, m) [K per input unit], input matrix.
    Psi : ndarray (M, n, n) [s], integral of exp(A s) over one period;
        maps a continuous-time gain ``L_c`` to the sampled-data gain
        ``Psi L_c`` (``design.py``, continuous method).
    """

    model: SwitchedModel
    Phi: np.ndarray
    Gamma: np.ndarray
    Psi: np.ndarray

    @property
    def Ts(self) -> float:
        return self.model.Ts

    @property
    def C(self) -> np.ndarray:
        return self.model.C


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH of one mode via the block exponential
    ``expm([[A, I], [0, 0]] Ts) = [[Phi, Psi], [0, I]]``.

    Returns ``(Phi, Gamma, Psi)`` with shapes (n, n), (n, m), (n, n)."""
    n = A.shape[0]
    blk = np.zeros((2 * n, 2 * n))
    blk[:n, :n] = A
    blk[:n, n:] = np.eye(n)
    E = expm(blk * Ts)
    Phi, Psi = E[:n, :n], E[:n, n:]
    return Phi, Psi @ B, Psi


def discretize(model: SwitchedModel) -> SampledModel:
    """Sample every mode of ``model`` at ``model.Ts``."""
    parts = [zoh(model.A[k], model.B[k], model.Ts) for k in range(model.n_modes)]
    Phi = np.array([p[0] for p in parts])
    Gamma = np.array([p[1] for p in parts])
    Psi = np.array([p[2] for p in parts])
    return SampledModel(model=model, Phi=Phi, Gamma=Gamma, Psi=Psi)


def biased_zoh_observer(A: np.ndarray, B: np.ndarray, C: np.ndarray, Lc: np.ndarray,
                        Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of the continuous observer ODE ``dx = (A - Lc C) x + B u + Lc y``
    with ``u`` and ``y`` held: returns ``(F, G)`` with ``G`` acting on
    ``[u; y]``. Biased for the sampled plant -- comparison only."""
    Acl = A - Lc @ C
    F, G, _ = zoh(Acl, np.hstack([B, Lc]), Ts)
    return F, G
