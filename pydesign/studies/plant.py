"""The sampled switched plant: the one simulator of the true system.

Every study that needs "what the machine would do" runs it here: the sweep's
simulated data sets (closed loop, a thermostat on the sensor), the paper's
toy step response, the identification's fitting loop (open loop on a log's
mode / heater sequence) and the tests' synthetic logs. States are
temperature deviations from ambient [K] (``model.py``); per mode ``k`` the
exact ZOH of ``discretize.py``::

    x[k+1] = Phi[m_k] x[k] + Gamma[m_k] u[k],    y[k] = c . x[k]

Two forms of the same recursion:

* :func:`run` -- any sampled model ``(Phi, Gamma)``, inputs given or chosen
  step by step by a policy (closed loop); a Python loop over steps.
* :func:`modal_zoh` + :func:`run_modal` -- a thermal RC network with its
  first-order sensor (``model.rc_network``), sampled in closed form in the
  modal coordinates of the symmetrizable network ``Cap^-1/2 K Cap^-1/2``, so
  each segment of constant mode is N + 1 first-order IIR filters
  (``scipy.signal.lfilter``). A few ms for 2 x 10^4 samples: the inner loop
  of ``identify``. Same numbers as ``discretize.zoh`` + :func:`run` to
  rounding (tested).

The observer (the generated C and its integer model) is simulated elsewhere:
``core/reference.py`` one trajectory, ``sweep/batch.py`` vectorized.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from scipy.signal import lfilter


# ------------------------------------------------------------ generic form
@dataclass(frozen=True)
class PlantRun:
    """A run of :func:`run` over K steps.

    Attributes
    ----------
    x : ndarray (K + 1, n) [K], state before each step, then after the last.
    u : ndarray (K, m) [input units], the inputs applied.
    y : ndarray (K,) [K] or None, output ``c . x[k]`` before each step
        (None without ``c``).
    """

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray | None


def run(Phi: np.ndarray, Gamma: np.ndarray, modes: np.ndarray, x0: np.ndarray, u: np.ndarray | None = None,
        policy: Callable | None = None, c: np.ndarray | None = None) -> PlantRun:
    """Simulate the sampled switched plant for ``K = len(modes)`` steps.

    Parameters
    ----------
    Phi : ndarray (M, n, n)
        Sampled modes' transition matrices (``discretize.SampledModel.Phi``,
        or a perturbed copy for a mismatched plant).
    Gamma : ndarray (M, n, m) [K per input unit]
        Their input matrices (``SampledModel.Gamma``).
    modes : array of int (K,), mode id of each step.
    x0 : array (n,) [K], initial state.
    u : array (K, m) [input units], the inputs (open loop); or None with
        ``policy``.
    policy : callable ``(k, x, y) -> (m,)``, or None
        Closed loop: chooses ``u[k]`` from the state ``x`` (n,) before
        step ``k`` and the output ``y`` (float, ``c . x``; None without
        ``c``). It may keep its own state (hysteresis, a random generator).
    c : array (n,) or None, output row; ``y`` is recorded when given.

    Returns
    -------
    PlantRun
    """
    Phi, Gamma = np.asarray(Phi, float), np.asarray(Gamma, float)
    K, n, m = len(modes), Phi.shape[1], Gamma.shape[2]
    if (u is None) == (policy is None):
        raise ValueError("plant.run: give exactly one of u and policy")
    X = np.empty((K + 1, n))
    U = np.empty((K, m)) if u is None else np.asarray(u, float).reshape(K, m)
    Y = None if c is None else np.empty(K)
    x = np.array(x0, float)
    for k in range(K):
        X[k] = x
        y = None
        if c is not None:
            y = Y[k] = float(c @ x)
        if policy is not None:
            U[k] = policy(k, x, y)
        mk = modes[k]
        x = Phi[mk] @ x + Gamma[mk] @ U[k]
    X[K] = x
    return PlantRun(x=X, u=U, y=Y)


# --------------------------------------------------- RC network, modal form
class ModalMode(NamedTuple):
    """One mode of an RC network + sensor lag, exact ZOH in modal form.

    Plant ``z = Tz x_p``, ``z+ = mu * z + Gz u``, ``x_p = Tx z``; sensor
    ``y+ = a y + phi . x_p + gam . u`` (``x_p`` the N node deviations [K],
    ``y`` the sensor state [K]).

    Attributes
    ----------
    mu : ndarray (N,), sampled modal poles ``exp(lambda_i Ts)``.
    Tz : ndarray (N, N), node to modal coordinates; Tx : (N, N) its inverse.
    Gz : ndarray (N, m) [K per input unit], modal input matrix.
    a : float, sampled sensor pole ``exp(-Ts / T)``.
    phi : ndarray (N,), gam : ndarray (m,) [K per input unit]
        Node and input couplings of the sensor over one period.
    """

    mu: np.ndarray
    Tz: np.ndarray
    Tx: np.ndarray
    Gz: np.ndarray
    a: float
    phi: np.ndarray
    gam: np.ndarray


def _phi1(x):
    """(e^x - 1)/x, elementwise, stable near 0."""
    x = np.asarray(x, float)
    small = np.abs(x) < 1e-5
    xs = np.where(small, 1.0, x)
    return np.where(small, 1 + x / 2 + x * x / 6, np.expm1(xs) / xs)


def _phi2(x):
    """(e^x - 1 - x)/x^2 = exp[0, 0, x] (second divided difference)."""
    x = np.asarray(x, float)
    small = np.abs(x) < 1e-3
    xs = np.where(small, 1.0, x)
    return np.where(small, 0.5 + x / 6 + x * x / 24 + x ** 3 / 120, (np.expm1(xs) - xs) / xs ** 2)


def _phi3(x):
    """(e^x - 1 - x - x^2/2)/x^3 = exp[0, 0, 0, x]."""
    x = np.asarray(x, float)
    small = np.abs(x) < 1e-2
    xs = np.where(small, 1.0, x)
    return np.where(small, 1 / 6 + x / 24 + x * x / 120 + x ** 3 / 720,
                    (np.expm1(xs) - xs - xs * xs / 2) / xs ** 3)


def modal_zoh(cap: np.ndarray, K: np.ndarray, Bw: np.ndarray, T: float, Ts: float) -> ModalMode:
    """Exact ZOH of one mode of an RC network with a unit-gain sensor lag,
    in closed form (no expm).

    Parameters
    ----------
    cap : ndarray (N,) [J/K], heat capacities.
    K : ndarray (N, N) [W/K], symmetric conductance matrix.
    Bw : ndarray (N, m) [W/W], heater gains (``K, Bw`` from
        ``model.rc_network``).
    T : float [s], sensor time constant.
    Ts : float [s], sampling period.

    Returns
    -------
    ModalMode, the same numbers as ``discretize.zoh`` of
    ``model.thermal_ab(cap, K, Bw, T)`` (to rounding).
    """
    sq = np.sqrt(cap)
    lam, U = np.linalg.eigh(K / sq[:, None] / sq[None, :])
    Tz = U.T * sq[None, :]
    Tx = U / sq[:, None]
    beta = Tz @ (Bw / cap[:, None])               # (N, m) modal input matrix [K/s/W]
    h = Ts
    b = lam * h
    mu = np.exp(b)
    Gz = beta * (h * _phi1(b))[:, None]
    sa = -h / T                                    # sensor pole * h
    a = math.exp(sa)
    # c_i = int_0^h e^{s_y (h-s)} e^{lam_i s} ds;  d_i = int_0^h e^{s_y (h-s)} (e^{lam_i s}-1)/lam_i ds
    c = h * a * _phi1(b - sa)
    small = np.abs(b) < 1e-5
    bs = np.where(small, 1.0, b)
    dd = np.where(small, _phi2(sa) + b * _phi3(sa), (a * _phi1(b - sa) - _phi1(sa)) / bs)
    d = h * h * dd
    w0 = Tx[0] / T                                 # node 0 in modal coordinates, / T
    phi = (w0 * c) @ Tz
    gam = (w0 * d) @ beta
    return ModalMode(mu, Tz, Tx, Gz, a, phi, gam)


def segments(modes: np.ndarray) -> list:
    """Runs of constant mode.

    Parameters
    ----------
    modes : array of int (L,), mode id of each step.

    Returns
    -------
    list of (start, end, mode id), covering ``range(L)`` in order.
    """
    cut = np.flatnonzero(np.diff(modes)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(modes)]])
    return [(int(s), int(e), int(modes[s])) for s, e in zip(starts, ends)]


def run_modal(mode: Callable[[int], ModalMode], segs: list, u: np.ndarray,
              x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop run of an RC network + sensor in modal form.

    Parameters
    ----------
    mode : callable ``k -> ModalMode`` (:func:`modal_zoh` of mode ``k``;
        the caller caches it).
    segs : list of (start, end, mode id), :func:`segments` of the log.
    u : ndarray (L, m) [input units], inputs of every step.
    x0 : array (N + 1,) [K], initial node and sensor deviations.

    Returns
    -------
    theta : ndarray (L,) [K], node 0 before each step.
    y : ndarray (L,) [K], sensor state before each step.
    """
    L = len(u)
    n = len(x0) - 1
    th = np.empty(L)
    ys = np.empty(L)
    xp = np.array(x0[:n], float)
    yv = float(x0[n])
    for s, e, k in segs:
        mu, Tz, Tx, Gz, a, phi, gam = mode(k)
        us = u[s:e]
        g = us @ Gz.T
        z0 = Tz @ xp
        Z = np.empty((e - s + 1, n))
        Z[0] = z0
        for i in range(n):
            Z[1:, i] = lfilter([1.0], [1.0, -mu[i]], g[:, i], zi=[mu[i] * z0[i]])[0]
        X = Z @ Tx.T
        w = X[:-1] @ phi + us @ gam
        Y = np.empty(e - s + 1)
        Y[0] = yv
        Y[1:] = lfilter([1.0], [1.0, -a], w, zi=[a * yv])[0]
        th[s:e] = X[:-1, 0]
        ys[s:e] = Y[:-1]
        xp, yv = X[-1], Y[-1]
    return th, ys
