"""Stage 2 -- model: the continuous-time switched linear model.

A lumped thermal RC network (paper eq. 4) with a first-order sensor lag
(eq. 5, with a DC gain), or raw per-mode state-space matrices, becomes one
``(A_k, B_k)`` pair per operation mode with a common output matrix ``C``:

    dx/dt = A_k x + B_k u,    y = C x                                  (paper eqs. 6-7)

States are temperature deviations from ambient [K]; for a thermal network
``x = [dθ_1 .. dθ_N, dy]`` where the last state is the sensor (with
``[sensor] T2``: ``[dθ_1 .. dθ_N, ds, dy]``, ``s`` the first of two sensor
stages in series, ``y`` the reading), followed by the disturbance ``w``
[K] of ``[disturbance]`` when the spec has one. Inputs
``u`` are the heater powers [W] (or the declared units of a raw model).
The estimated quantity is ``x[estimate_index]`` (θ_1 for a network).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError


@dataclass(frozen=True)
class SignalRange:
    """A named scalar signal of the model with its declared range [unit]
    (used for the state bounds and the integer input ranges); the
    user-facing schema of an input is :class:`pydesign.core.spec.InputSignal`."""

    name: str
    unit: str
    lo: float
    hi: float


@dataclass(frozen=True)
class SwitchedModel:
    """Continuous-time switched model with known switching.

    Attributes
    ----------
    mode_names : tuple of str, length M. The index is the mode id.
    state_names : tuple of str, length n.
    A : ndarray (M, n, n) [1/s]
    B : ndarray (M, n, m) [K/s per input unit]
    C : ndarray (1, n) common output matrix (the sensor state).
    Ts : float, sampling period [s].
    inputs : tuple of SignalRange, length m (heater powers, declared ranges).
    sensor : SignalRange, the measured temperature y [degC] and its range.
    ambient : SignalRange, ambient temperature [degC] range.
    ambient_runtime : bool, ambient is a runtime input of the C API (last
        element of ``u``) rather than the constant ``ambient_value``.
    ambient_value : float [degC], used when not ``ambient_runtime``.
    estimate_index : int, state whose absolute temperature is estimated.
    sensor_offset : float [K], constant offset of the reading
        (``[sensor] offset``) rounded to the spec's Q(f_T) grid, so that the
        firmware subtracts exactly this value; the observer's input is
        ``y - sensor_offset`` (range ``sensor.lo/hi - sensor_offset``).
    """

    mode_names: tuple
    state_names: tuple
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ts: float
    inputs: tuple
    sensor: SignalRange
    ambient: SignalRange
    ambient_runtime: bool
    ambient_value: float
    estimate_index: int = 0
    sensor_offset: float = 0.0

    @property
    def n_modes(self) -> int:
        return self.A.shape[0]

    @property
    def n_states(self) -> int:
        return self.A.shape[1]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[2]


def rc_network(G: np.ndarray, loss: np.ndarray, heater_node, heater_gain) -> tuple[np.ndarray, np.ndarray]:
    """The RC network of paper eq. 4 (``C_i dθ_i/dt = sum_j K_ij θ_j + Bw u``)
    from its conductances: the one builder of the network matrices
    (``build`` and ``identify`` use it).

    Parameters
    ----------
    G : ndarray (N, N) [W/K], symmetric node-to-node conductances (zero
        diagonal).
    loss : ndarray (N,) [W/K], conductance of each node to ambient.
    heater_node : array of int (m,), node each heater heats.
    heater_gain : array (m,) [1], fraction of each heater's power reaching
        its node.

    Returns
    -------
    K : ndarray (N, N) [W/K], ``G - diag(G 1 + loss)`` (symmetric).
    Bw : ndarray (N, m) [W/W], heater gains in their nodes' rows.
    """
    K = G - np.diag(G.sum(axis=1) + loss)
    Bw = np.zeros((len(loss), len(heater_gain)))
    Bw[np.asarray(heater_node, dtype=int), np.arange(len(heater_gain))] = heater_gain
    return K, Bw


def thermal_ab(cap: np.ndarray, K: np.ndarray, Bw: np.ndarray, sensor_T: float, sensor_gain: float = 1.0,
               extra_states: int = 0, sensor_T2: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ``(A, B)`` of one mode: the network ``(cap, K, Bw)`` of
    :func:`rc_network` plus the sensor lag (eq. 5, ``T dy/dt = gain dθ_1 - y``),
    or with ``sensor_T2`` two lags in series (``T ds/dt = gain dθ_1 - s``,
    ``T2 dy/dt = s - y``).

    Parameters
    ----------
    cap : ndarray (N,) [J/K], heat capacities.
    K : ndarray (N, N) [W/K], from :func:`rc_network`.
    Bw : ndarray (N, m) [W/W], from :func:`rc_network`.
    sensor_T : float [s], sensor time constant.
    sensor_gain : float [1], sensor DC gain.
    extra_states : int, zero rows/columns appended after the sensor (the
        disturbance state of ``[disturbance]``, filled in by the caller).
    sensor_T2 : float [s] or None, lag of a second sensor stage.

    Returns
    -------
    A : ndarray (n, n) [1/s], B : ndarray (n, m) [K/s/W], ``n = N + 1 +
        (1 with sensor_T2) + extra_states``; states ``[dθ_1 .. dθ_N, dy,
        extra]`` or ``[dθ_1 .. dθ_N, ds, dy, extra]``.
    """
    N = len(cap)
    two = sensor_T2 is not None
    n = N + 1 + two + extra_states
    A = np.zeros((n, n))
    A[:N, :N] = K / cap[:, None]
    # gain 1 keeps 1.0 / T exactly (byte-identical output for existing specs)
    A[N, 0], A[N, N] = (1.0 / sensor_T if sensor_gain == 1.0 else sensor_gain / sensor_T), -1.0 / sensor_T
    if two:
        A[N + 1, N], A[N + 1, N + 1] = 1.0 / sensor_T2, -1.0 / sensor_T2
    B = np.zeros((n, Bw.shape[1]))
    B[:N] = Bw / cap[:, None]
    return A, B


def _thermal_mode(th, mode, sensor_T: float, sensor_gain: float = 1.0,
                  dist_node: str | None = None, sensor_T2: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Paper eq. 4 + eq. 5 (sensor ``T dy/dt = gain dθ_1 - y``, a second
    stage with ``sensor_T2``) for one mode: ``(A (n, n), B (n, m))`` with
    ``n = N + 1`` (+ 1 with ``sensor_T2``), + 1 with the disturbance ``w``
    [K] (``C_i dθ_i/dt += G0_i w``, ``dw/dt = 0``, ``G0_i`` the node's base
    loss + couplings [W/K])."""
    idx = {name: i for i, name in enumerate(th.nodes)}
    N = len(th.nodes)
    Cap = np.array([mode.C.get(nm, c) for nm, c in zip(th.nodes, th.C)], dtype=float)
    loss = np.array([mode.loss.get(nm, r) for nm, r in zip(th.nodes, th.loss)], dtype=float)
    G = np.zeros((N, N))
    for c in list(th.couplings) + list(mode.couplings):  # mode entries replace base ones
        i, j = idx[c.a], idx[c.b]
        G[i, j] = G[j, i] = c.g
    K, Bw = rc_network(G, loss, [idx[h.node] for h in th.heaters],
                       np.array([mode.heater_gain.get(h.name, h.gain) for h in th.heaters], dtype=float))
    A, B = thermal_ab(Cap, K, Bw, sensor_T, sensor_gain, extra_states=int(dist_node is not None),
                      sensor_T2=sensor_T2)
    if dist_node is not None:
        # w in K: the node's heat balance as if its surroundings were w warmer,
        # flux = G0 w with G0 the node's base conductance sum (same for every
        # mode, so w keeps its meaning across switches); K keeps w on the
        # temperatures' scale for the LMI and the fixed-point formats.
        i = idx[dist_node]
        G0 = th.loss[i] + sum(c.g for c in th.couplings if dist_node in (c.a, c.b))
        A[i, A.shape[0] - 1] = (G0 if G0 > 0 else 1.0) / Cap[i]
    return A, B


#: Largest accepted ``|lambda| Ts`` of a plant pole (:func:`build` refuses a
#: faster one: the ZOH and the region design stay well conditioned).
MAX_POLE_TS = 2.0


#: State name of the first sensor stage of a two-pole sensor (``[sensor] T2``).
SENSOR_STAGE1 = "sensor_stage1"


def build(spec) -> SwitchedModel:
    """Continuous switched model from a validated :class:`pydesign.core.spec.Spec`."""
    if spec.thermal is not None:
        th = spec.thermal
        dist = spec.disturbance.node if spec.disturbance is not None else None
        T2 = spec.sensor.T2
        mats = [_thermal_mode(th, m, m.sensor_T if m.sensor_T is not None else spec.sensor.T,
                              spec.sensor.gain, dist, T2) for m in spec.modes]
        sens = ("sensor",) if T2 is None else (SENSOR_STAGE1, "sensor")
        states = tuple(th.nodes) + sens + ((f"{dist}_flux",) if dist else ())
        inputs = tuple(SignalRange(h.name, h.unit, h.min, h.max) for h in th.heaters)
        Cmat = np.zeros((1, len(states)))
        Cmat[0, len(th.nodes) + len(sens) - 1] = 1.0   # the reading: the last sensor stage
        est = 0
    else:
        ss = spec.statespace
        mats = [(np.array(m.A, dtype=float), np.array(m.B, dtype=float)) for m in spec.modes]
        states = tuple(ss.states)
        inputs = tuple(SignalRange(s.name, s.unit, s.min, s.max) for s in ss.inputs)
        Cmat = np.array(ss.C, dtype=float)
        est = states.index(ss.estimate)
        if not np.any(Cmat):
            raise DesignError("statespace.C is zero: nothing is measured")
    A = np.array([m[0] for m in mats])
    B = np.array([m[1] for m in mats])
    amb = spec.ambient
    ts = spec.Ts
    fastest = max(np.max(np.abs(np.linalg.eigvals(a))) for a in A)
    if fastest * ts > MAX_POLE_TS:
        # |lambda| Ts <= MAX_POLE_TS: the ZOH and the region design stay well conditioned
        raise DesignError(f"Ts = {ts:g} s is too long for the fastest plant pole ({fastest:.3g} rad/s); "
                          f"sample at least {fastest * ts / MAX_POLE_TS:.3g}x faster")
    return SwitchedModel(
        mode_names=tuple(m.name for m in spec.modes),
        state_names=states,
        A=A, B=B, C=Cmat, Ts=ts,
        inputs=inputs,
        sensor=SignalRange("y", "degC", spec.sensor.min, spec.sensor.max),
        ambient=SignalRange("ambient", "degC", amb.min, amb.max),
        ambient_runtime=amb.source == "runtime",
        ambient_value=amb.value,
        estimate_index=est,
        sensor_offset=_offset_q(spec),
    )


def _offset_q(spec) -> float:
    """``[sensor] offset`` [K] rounded to the Q(f_T) grid of the spec's
    fixed point (the value the integer observer subtracts exactly)."""
    off = float(spec.sensor.offset)
    if off == 0.0:
        return 0.0
    f = int(spec.fixed_point.temperature_frac_bits)
    return float(np.round(off * 2.0 ** f) * 2.0 ** -f)
