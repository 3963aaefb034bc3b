"""The simulated electropneumatic rig: the truth in every simulated run.

Model (paper section 5.1, made richer the way a real rig is)::

    dy/dt   = v                                                            (31)
    M dv/dt = S_P p_P - S_N p_N - b_v v - F_c tanh(v / v_c)
              - (S_P - S_N) P_E - F_load(t) - F_stop(y, v)
    dp_P/dt = k / V_P(y) [r T q_m( u_s, p_P) - S_P p_P v]                  (34)
    dp_N/dt = k / V_N(y) [r T q_m(-u_s, p_N) + S_N p_N v]
    V_P = V_DP + S_P (l/2 + y),   V_N = V_DN + S_N (l/2 - y)               (35-36)

* q_m is the ISO 6358 net flow of a three-way servovalve with leakage
  (:mod:`pybench.rig.valve`); u is clipped to the input limit; chamber N gets -u.
* u_s is the spool position in volts: u itself, or with the optional
  first-order spool lag ``du_s/dt = (u - u_s) / tau_spool``.
* F_stop is a penalty contact at y = +-l/2: ``K d + C(d) v`` with d the
  penetration and C ramping linearly from 0 to the contact damping over the
  first ``end_stop_damping_depth_m`` of penetration (so the force is
  continuous at touch-down), clamped so that it only pushes.
* F_load(t) is the scenario's external force (:class:`LoadProfile`). Ramp
  and sine loads are evaluated at every RK4 stage; a step load is held over
  each step like u (on for the steps whose midpoint is at or after
  ``start_s``), so that it switches at a sample instant and the integrator
  never straddles the jump.

Mass balance. Eq. 34 is ``V dp/dt = k r T q_m - k p dV/dt``, hence::

    d(p V)/dt = k r T q_m - (k - 1) p dV/dt,
    i.e.  integral(q_m dt) = [Delta(p V) + (k - 1) integral(p dV)] / (k r T).

For k = 1 this is plain conservation of the chamber's mass m = p V / (r T).
For k != 1 the model does not conserve that m exactly (dm/dt = q_m -
(k - 1) p dV/dt / (k r T)): the polytropic closure at the constant temperature
T_s (the paper's assumption iv) lumps the temperature change of compression
into k. The simulator integrates ``integral(q_m dt)`` and ``integral(p dV)``
per chamber alongside the state (:class:`SimulationResult`), and the tests
check the identity above, which is what eq. 34 implies.

Integration. Each :meth:`RigSimulator.advance` call holds u constant over dt
(zero-order hold) and integrates with ``ceil(dt / substep_limit_s)`` equal
fixed-step RK4 sub-steps, all inside one compiled numba call; the sensor
readings (:mod:`pybench.rig.sensors`) are taken at the end of the step.
:meth:`RigSimulator.simulate` runs a whole open-loop input sequence through
the same compiled step and gives bit-identical results. The reference rig uses
0.2 ms sub-steps (5 per 1 ms sample, ``[simulator] max_substep_s``). The
fastest modes (a dead-volume pressure behind a path in its laminar region,
the tanh friction near v = 0, the contact damping and its 767 rad/s spring)
reach about 3.5e3 1/s, so h lambda ~ 0.7, well inside RK4's stability limit
of 2.8; against Radau at rtol 1e-9 the error is < 0.1 LSB of every sensor
outside end-stop impacts and < 1 LSB during them (tests/test_simulator.py).
0.1 ms sub-steps cut the impact error ~5x at ~1.3x the cost per step. The
Stribeck peak falls off with a negative slope of at most 0.86 (F_s - F_c) / v_s
(60 N over 10 mm/s: 5e3 N s/m, 520 1/s on 10 kg), slower than those modes.

Why numba: one plant step is sequential (5 sub-steps x 4 stages of a small
right-hand side), so vectorised numpy cannot help (its per-call overhead is
larger than the whole step), and pure Python runs at about real time; a C
extension would need a compiler and a build step on the Python side. numba
``@njit(cache=True)`` kernels compile once, are cached on disk, and make one
``advance`` a single compiled call: about 300x real time on the reference
machine (``python -m pybench bench``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from pybench.rig.rig_config import RigConfig
from pybench.rig.sensors import (N_SENSOR_PARAMETERS, NoiseStream, measure_channels, sensor_channels,
                             sensor_parameter_array)
from pybench.rig.valve import (N_VALVE_CONSTANTS, V_P_EXHAUST, V_U_LIMIT, ServoValve, chamber_mass_flow,
                           valve_constant_array)

__all__ = [
    "PlantState",
    "RigSimulator",
    "SensorSample",
    "SimulationResult",
    "plant_parameter_array",
    "step_workspace",
]

# The simulator keeps everything its compiled step needs in one float64
# workspace, so that a step is a single compiled call with a single array
# argument (each array argument costs dispatch time):
#   [0, N_VALVE_CONSTANTS)          valve constants (pybench.rig.valve layout)
#   [N_VALVE_CONSTANTS, W_SENSORS)  plant parameters P_*
#   [W_SENSORS, W_STATE)            sensor parameters, 4 x N_SENSOR_PARAMETERS
#   [W_STATE, W_NOISE)              kernel state X_*, relative to W_STATE
#   [W_NOISE, W_RING)               noise block, NOISE_ROWS x 4 standard normals
#   [W_RING, end)                   delay ring of the readings, (L + 1) x 4
(P_MASS_INV, P_HALF_STROKE, P_SP, P_SN, P_VDP, P_VDN, P_BV, P_FC, P_VC_INV, P_KES, P_CES, P_DES,
 P_K, P_RT, P_TAU_SPOOL_INV, P_SPOOL_ON, P_TAU_VEL, P_TAU_VEL_INV, P_LOAD_KIND, P_LOAD_AMP,
 P_LOAD_START, P_LOAD_DURATION_INV, P_LOAD_OMEGA, P_FS_EXCESS, P_VS_INV2) = range(N_VALVE_CONSTANTS,
                                                                                 N_VALVE_CONSTANTS + 25)
W_SENSORS = N_VALVE_CONSTANTS + 25
# Kernel state: physical states, the velocity channel's analog filter, the
# mass-balance integrals, time, the reading counter, the step and sub-steps,
# the noise cursor, the ring size and the last readings.
(X_Y, X_V, X_PP, X_PN, X_SPOOL, X_VFILT, X_MASS_P, X_MASS_N, X_WORK_P, X_WORK_N, X_T,
 X_COUNT, X_DT, X_NSUB, X_NOISE_CURSOR, X_RING_ROWS, X_READINGS) = range(17)
N_X = X_READINGS + 4  # the last 4: the delayed readings of the last sample
W_STATE = W_SENSORS + 4 * N_SENSOR_PARAMETERS
W_NOISE = W_STATE + N_X
NOISE_ROWS = 1024
W_RING = W_NOISE + 4 * NOISE_ROWS

# Columns of one output row of simulate(): PlantState, SensorSample, diagnostics.
N_OUT = 15

LOAD_NONE, LOAD_STEP, LOAD_RAMP, LOAD_SINE = range(4)
# tanh(x) rounds to exactly +-1.0 for |x| >= 19.1: skip the libm call there.
TANH_SATURATION = 19.1


class PlantState(NamedTuple):
    """The rig's true state at one instant (a NamedTuple: made once per step).

    Attributes
    ----------
    t_s : float
        Time, s.
    y_m : float
        Position, m (0 mid-stroke).
    v_m_per_s : float
        Velocity, m/s.
    p_p_pa, p_n_pa : float
        Chamber pressures, Pa abs.
    spool_v : float
        Spool position in volts (the clipped input when the spool lag is off).
    """

    t_s: float
    y_m: float
    v_m_per_s: float
    p_p_pa: float
    p_n_pa: float
    spool_v: float


class SensorSample(NamedTuple):
    """The sensor readings at one sample instant (what the controller gets).

    Attributes
    ----------
    t_s : float
        Sample time, s.
    position_m : float
        Position reading, m.
    velocity_m_s : float
        Velocity channel reading, m/s (NaN when the channel is disabled).
    pressure_p_pa, pressure_n_pa : float
        Chamber pressure readings, Pa abs.
    """

    t_s: float
    position_m: float
    velocity_m_s: float
    pressure_p_pa: float
    pressure_n_pa: float


@dataclass(frozen=True)
class SimulationResult:
    """An open-loop run: every array has shape (n + 1,), index 0 is the start.

    Attributes
    ----------
    t_s, y_m, v_m_per_s, p_p_pa, p_n_pa, spool_v : ndarray
        True state at the sample instants (see :class:`PlantState`).
    position_m, velocity_m_s, pressure_p_pa, pressure_n_pa : ndarray
        Sensor readings at the sample instants (see :class:`SensorSample`).
    mass_in_p_kg, mass_in_n_kg : ndarray
        Integral of the net mass flow into each chamber since construction (or
        reset), kg.
    work_p_j, work_n_j : ndarray
        Integral of p dV of each chamber since construction (or reset), J.
    """

    t_s: np.ndarray
    y_m: np.ndarray
    v_m_per_s: np.ndarray
    p_p_pa: np.ndarray
    p_n_pa: np.ndarray
    spool_v: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    pressure_p_pa: np.ndarray
    pressure_n_pa: np.ndarray
    mass_in_p_kg: np.ndarray
    mass_in_n_kg: np.ndarray
    work_p_j: np.ndarray
    work_n_j: np.ndarray


def plant_parameter_array(rig: RigConfig) -> np.ndarray:
    """The valve and plant parameters as the compiled step reads them (SI, some inverted).

    Shape ``(W_SENSORS,)``: the start of the workspace.
    """
    m, g, v, load = rig.mechanics, rig.gas, rig.valve, rig.load
    par = np.zeros(W_SENSORS)
    par[:N_VALVE_CONSTANTS] = valve_constant_array(v, g)
    par[P_MASS_INV] = 1.0 / m.mass_kg
    par[P_HALF_STROKE] = 0.5 * m.stroke_m
    par[P_SP] = m.piston_area_p_m2
    par[P_SN] = m.piston_area_n_m2
    par[P_VDP] = m.dead_volume_p_m3
    par[P_VDN] = m.dead_volume_n_m3
    par[P_BV] = m.viscous_friction_n_s_per_m
    par[P_FC] = m.coulomb_friction_n
    par[P_VC_INV] = 1.0 / m.coulomb_smoothing_m_per_s
    par[P_FS_EXCESS] = (m.stribeck_peak_ratio - 1.0) * m.coulomb_friction_n
    par[P_VS_INV2] = 1.0 / m.stribeck_velocity_m_per_s**2
    par[P_KES] = m.end_stop_stiffness_n_per_m
    par[P_CES] = m.end_stop_damping_n_s_per_m
    par[P_DES] = m.end_stop_damping_depth_m
    par[P_K] = g.polytropic_k
    par[P_RT] = g.gas_constant_j_per_kg_k * g.temperature_k
    par[P_TAU_SPOOL_INV] = 1.0 / v.spool_lag_s
    par[P_SPOOL_ON] = 1.0 if v.spool_lag_enabled else 0.0
    par[P_TAU_VEL] = rig.sensors.velocity.filter_time_constant_s
    par[P_TAU_VEL_INV] = 1.0 / rig.sensors.velocity.filter_time_constant_s
    par[P_LOAD_KIND] = load.kind_code
    par[P_LOAD_AMP] = load.amplitude_n
    par[P_LOAD_START] = load.start_s
    par[P_LOAD_DURATION_INV] = 1.0 / load.duration_s if load.duration_s > 0 else 0.0
    par[P_LOAD_OMEGA] = 2.0 * math.pi * load.frequency_hz
    return par


# ---------------------------------------------------------------------------
# Compiled kernels (w is the workspace)
# ---------------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def _load_force(t, t_mid_step, w):  # pragma: no cover - compiled
    """F_load at time t; a step load is held over each step, switched on at t_mid_step."""
    kind = w[P_LOAD_KIND]
    if kind == LOAD_NONE:
        return 0.0
    if kind == LOAD_STEP:
        return w[P_LOAD_AMP] if t_mid_step >= w[P_LOAD_START] else 0.0
    if t < w[P_LOAD_START]:
        return 0.0
    if kind == LOAD_RAMP:
        return w[P_LOAD_AMP] * min((t - w[P_LOAD_START]) * w[P_LOAD_DURATION_INV], 1.0)
    return w[P_LOAD_AMP] * math.sin(w[P_LOAD_OMEGA] * (t - w[P_LOAD_START]))


@njit(cache=True, error_model="numpy", inline="always")
def _end_stop_force(y, v, w):  # pragma: no cover - compiled
    """Contact force of the end stops, N, positive when it pushes towards -y."""
    half = w[P_HALF_STROKE]
    if -half <= y <= half:
        return 0.0
    if y > half:
        d = y - half
        sign = 1.0
    else:
        d = -half - y
        sign = -1.0
    damping = w[P_CES]
    if d < w[P_DES]:
        damping *= d / w[P_DES]
    push = w[P_KES] * d + damping * sign * v  # magnitude of the push out of the stop
    return sign * push if push > 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _dry_friction(v, w):  # pragma: no cover - compiled
    """Coulomb friction with the Stribeck peak: (F_c + (F_s - F_c) exp(-(v/v_s)^2)) tanh(v/v_c)."""
    level = w[P_FC]
    if w[P_FS_EXCESS] != 0.0:
        level += w[P_FS_EXCESS] * math.exp(-v * v * w[P_VS_INV2])
    x = v * w[P_VC_INV]
    if x >= TANH_SATURATION:
        return level
    if x <= -TANH_SATURATION:
        return -level
    return level * math.tanh(x)


@njit(cache=True, error_model="numpy", inline="always")
def _derivatives(t, t_mid, y, v, pp, pn, us, z, u_held, w):  # pragma: no cover - compiled
    """Right-hand side: d/dt of (y, v, p_P, p_N, u_s, z) and the mass-balance integrands."""
    u_valve = us if w[P_SPOOL_ON] != 0.0 else u_held
    qp = chamber_mass_flow(u_valve, pp, w)
    qn = chamber_mass_flow(-u_valve, pn, w)
    half = w[P_HALF_STROKE]
    sp = w[P_SP]
    sn = w[P_SN]
    vp = w[P_VDP] + sp * (half + y)
    vn = w[P_VDN] + sn * (half - y)
    k = w[P_K]
    rt = w[P_RT]
    dpp = k * (rt * qp - sp * pp * v) / vp
    dpn = k * (rt * qn + sn * pn * v) / vn
    force = (sp * pp - sn * pn - w[P_BV] * v - _dry_friction(v, w)
             - (sp - sn) * w[V_P_EXHAUST] - _load_force(t, t_mid, w) - _end_stop_force(y, v, w))
    dv = force * w[P_MASS_INV]
    dus = (u_held - us) * w[P_TAU_SPOOL_INV] if w[P_SPOOL_ON] != 0.0 else 0.0
    dz = (y - z) * w[P_TAU_VEL_INV]
    return v, dv, dpp, dpn, dus, dz, qp, qn, sp * pp * v, -sn * pn * v


@njit(cache=True, error_model="numpy")
def _rk4(w, u_held):  # pragma: no cover - compiled
    """Integrate the state over one step with fixed RK4 sub-steps, u held constant."""
    x = w[W_STATE:W_NOISE]
    dt = x[X_DT]
    n_sub = int(x[X_NSUB])
    h = dt / n_sub
    t0 = x[X_T]
    y, v, pp, pn, us, z = x[X_Y], x[X_V], x[X_PP], x[X_PN], x[X_SPOOL], x[X_VFILT]
    mp, mn, wp, wn = x[X_MASS_P], x[X_MASS_N], x[X_WORK_P], x[X_WORK_N]
    t_mid = t0 + 0.5 * dt
    for i in range(n_sub):
        t = t0 + i * h
        a = _derivatives(t, t_mid, y, v, pp, pn, us, z, u_held, w)
        b = _derivatives(t + 0.5 * h, t_mid, y + 0.5 * h * a[0], v + 0.5 * h * a[1], pp + 0.5 * h * a[2],
                         pn + 0.5 * h * a[3], us + 0.5 * h * a[4], z + 0.5 * h * a[5], u_held, w)
        c = _derivatives(t + 0.5 * h, t_mid, y + 0.5 * h * b[0], v + 0.5 * h * b[1], pp + 0.5 * h * b[2],
                         pn + 0.5 * h * b[3], us + 0.5 * h * b[4], z + 0.5 * h * b[5], u_held, w)
        d = _derivatives(t + h, t_mid, y + h * c[0], v + h * c[1], pp + h * c[2], pn + h * c[3],
                         us + h * c[4], z + h * c[5], u_held, w)
        g = h / 6.0
        y += g * (a[0] + 2.0 * (b[0] + c[0]) + d[0])
        v += g * (a[1] + 2.0 * (b[1] + c[1]) + d[1])
        pp += g * (a[2] + 2.0 * (b[2] + c[2]) + d[2])
        pn += g * (a[3] + 2.0 * (b[3] + c[3]) + d[3])
        us += g * (a[4] + 2.0 * (b[4] + c[4]) + d[4])
        z += g * (a[5] + 2.0 * (b[5] + c[5]) + d[5])
        mp += g * (a[6] + 2.0 * (b[6] + c[6]) + d[6])
        mn += g * (a[7] + 2.0 * (b[7] + c[7]) + d[7])
        wp += g * (a[8] + 2.0 * (b[8] + c[8]) + d[8])
        wn += g * (a[9] + 2.0 * (b[9] + c[9]) + d[9])
    x[X_Y], x[X_V], x[X_PP], x[X_PN], x[X_SPOOL], x[X_VFILT] = y, v, pp, pn, us, z
    x[X_MASS_P], x[X_MASS_N], x[X_WORK_P], x[X_WORK_N] = mp, mn, wp, wn
    x[X_T] = t0 + dt


@njit(cache=True, error_model="numpy")
def _measure(w, noise_row):  # pragma: no cover - compiled
    """Take the next reading of the current state; delayed readings into x[X_READINGS:]."""
    x = w[W_STATE:W_NOISE]
    ring = w[W_RING : W_RING + 4 * int(x[X_RING_ROWS])].reshape((int(x[X_RING_ROWS]), 4))
    sensor_par = w[W_SENSORS:W_STATE].reshape((4, N_SENSOR_PARAMETERS))
    velocity_true = (x[X_Y] - x[X_VFILT]) * w[P_TAU_VEL_INV]
    measure_channels((x[X_Y], velocity_true, x[X_PP], x[X_PN]), noise_row, sensor_par, ring,
                     int(x[X_COUNT]), x, X_READINGS)
    x[X_COUNT] += 1.0


@njit(cache=True, error_model="numpy")
def _next_noise_row(w):  # pragma: no cover - compiled
    x = w[W_STATE:W_NOISE]
    i = int(x[X_NOISE_CURSOR])
    x[X_NOISE_CURSOR] = i + 1
    return w[W_NOISE + 4 * i : W_NOISE + 4 * i + 4]


@njit(cache=True, error_model="numpy")
def _step(w, u, noise_row):  # pragma: no cover - compiled
    u_limit = w[V_U_LIMIT]
    u_held = u_limit if u > u_limit else (-u_limit if u < -u_limit else u)
    if w[P_SPOOL_ON] == 0.0:
        w[W_STATE + X_SPOOL] = u_held
    _rk4(w, u_held)
    _measure(w, noise_row)


@njit(cache=True, error_model="numpy", inline="always")
def _state_and_sample(w):  # pragma: no cover - compiled
    x = w[W_STATE:W_NOISE]
    r = X_READINGS
    return ((x[X_T], x[X_Y], x[X_V], x[X_PP], x[X_PN], x[X_SPOOL]),
            (x[X_T], x[r], x[r + 1], x[r + 2], x[r + 3]))


@njit(cache=True, error_model="numpy")
def _advance_kernel(w, u):  # pragma: no cover - compiled
    """One step: returns (PlantState fields, SensorSample fields) as tuples."""
    _step(w, u, _next_noise_row(w))
    return _state_and_sample(w)


@njit(cache=True, error_model="numpy")
def step_workspace(w, u):  # pragma: no cover - compiled
    """One step of a simulator's workspace with u held, from compiled code (pybench.campaign.inproc).

    The same step as :meth:`RigSimulator.advance`; the caller reads the state at
    ``w[W_STATE + X_Y]``... and the readings at ``w[W_STATE + X_READINGS]``...,
    and must have called :meth:`RigSimulator.reserve_steps` first.
    """
    _step(w, u, _next_noise_row(w))


@njit(cache=True, error_model="numpy")
def _measure_kernel(w):  # pragma: no cover - compiled
    """The first reading, at the initial state (returns the SensorSample fields)."""
    _measure(w, _next_noise_row(w))
    return _state_and_sample(w)


@njit(cache=True, error_model="numpy")
def _simulate_kernel(w, noise, u_seq, out):  # pragma: no cover - compiled
    """Steps for each u; row i + 1 of out gets state, sample and diagnostics after step i."""
    x = w[W_STATE:W_NOISE]
    r = X_READINGS
    for i in range(u_seq.size):
        _step(w, u_seq[i], noise[i])
        row = out[i + 1]
        row[0], row[1], row[2], row[3], row[4], row[5] = x[X_T], x[X_Y], x[X_V], x[X_PP], x[X_PN], x[X_SPOOL]
        row[6], row[7], row[8], row[9], row[10] = x[X_T], x[r], x[r + 1], x[r + 2], x[r + 3]
        row[11], row[12], row[13], row[14] = x[X_MASS_P], x[X_MASS_N], x[X_WORK_P], x[X_WORK_N]


_new_tuple = tuple.__new__
_INF = math.inf


class RigSimulator:
    """The simulated rig, stepped one sample at a time or over a whole input sequence.

    Parameters
    ----------
    rig : RigConfig
        The rig (with any scenario overrides already applied).
    initial_state : PlantState, optional
        Start state (its ``t_s`` is the start time). Default: ``rig.initial``,
        whose absent pressures mean the u = 0 leakage equilibrium.
    seed : int, optional
        Seed of the sensor noise; default ``rig.simulator.noise_seed``.

    Raises
    ------
    ValueError
        On a non-finite initial state, a non-positive initial pressure or an
        initial position outside the stroke.

    Notes
    -----
    Right after construction (or :meth:`reset`), :attr:`sample` holds the
    reading taken at the initial state; each :meth:`advance` then returns the
    state and the readings at the end of its step. Not thread-safe.
    """

    def __init__(self, rig: RigConfig, initial_state: PlantState | None = None, seed: int | None = None) -> None:
        self.rig = rig
        self.valve = ServoValve.from_rig(rig)
        self.channels = sensor_channels(rig)
        ring_rows = max(c.delay_samples for c in self.channels) + 2  # L = max delay + 1, plus the first reading
        self._work = np.zeros(W_RING + 4 * ring_rows)
        self._work[:W_SENSORS] = plant_parameter_array(rig)
        self._work[W_SENSORS:W_STATE] = sensor_parameter_array(self.channels).ravel()
        self._x = self._work[W_STATE:W_NOISE]  # a view: the kernel state
        self._x[X_RING_ROWS] = ring_rows
        self._dt = math.nan
        self.reset(initial_state, seed)

    # -- set-up -----------------------------------------------------------------
    def default_initial_state(self) -> PlantState:
        """The initial state from ``rig.initial`` (absent pressures: leakage equilibrium)."""
        init = self.rig.initial
        p_eq = None
        if init.pressure_p_pa is None or init.pressure_n_pa is None:
            p_eq = self.valve.leakage_equilibrium_pressure_pa()
        return PlantState(
            t_s=0.0,
            y_m=init.position_m,
            v_m_per_s=init.velocity_m_per_s,
            p_p_pa=init.pressure_p_pa if init.pressure_p_pa is not None else p_eq,
            p_n_pa=init.pressure_n_pa if init.pressure_n_pa is not None else p_eq,
            spool_v=0.0,
        )

    def reset(self, initial_state: PlantState | None = None, seed: int | None = None) -> None:
        """Restart from ``initial_state`` (default as in the constructor) with a fresh noise stream."""
        s = self.default_initial_state() if initial_state is None else PlantState(*initial_state)
        half = 0.5 * self.rig.mechanics.stroke_m
        for name in PlantState._fields:
            if not math.isfinite(getattr(s, name)):
                raise ValueError(f"initial_state.{name} must be finite, got {getattr(s, name)!r}")
        if not (s.p_p_pa > 0 and s.p_n_pa > 0):
            raise ValueError(f"initial pressures must be > 0, got p_p_pa={s.p_p_pa!r}, p_n_pa={s.p_n_pa!r}")
        if not -half <= s.y_m <= half:
            raise ValueError(f"initial_state.y_m must be inside [{-half}, {half}] m, got {s.y_m!r}")
        x = self._x
        ring_rows = x[X_RING_ROWS]
        x[:] = 0.0
        x[X_RING_ROWS] = ring_rows
        x[X_T], x[X_Y], x[X_V], x[X_PP], x[X_PN], x[X_SPOOL] = s
        # The analog differentiator starts in steady state for the initial velocity.
        x[X_VFILT] = s.y_m - self._work[P_TAU_VEL] * s.v_m_per_s
        self._work[W_RING:] = 0.0
        self._noise = NoiseStream(
            self.rig.simulator.noise_seed if seed is None else seed,
            self._work[W_NOISE:W_RING].reshape((NOISE_ROWS, 4)),
            self._x[X_NOISE_CURSOR : X_NOISE_CURSOR + 1],
        )
        self._dt = math.nan
        state, sample = _measure_kernel(self._work)
        self._noise_left = self._noise.rows_left
        self._state = _new_tuple(PlantState, state)
        self._sample = _new_tuple(SensorSample, sample)

    def _set_dt(self, dt_s: float) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        self._x[X_NSUB] = max(1, math.ceil(dt_s / self.substep_limit_s - 1e-9))
        self._x[X_DT] = dt_s
        self._dt = dt_s

    def end_stop_force_n(self, y_m: float, v_m_per_s: float) -> float:
        """The end stops' contact force at (y, v), N, positive towards -y (the model's F_stop)."""
        return float(_end_stop_force(float(y_m), float(v_m_per_s), self._work))

    # -- stepping ---------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        """The current true state."""
        return self._state

    @property
    def sample(self) -> SensorSample:
        """The latest sensor sample (at the current state's time)."""
        return self._sample

    @property
    def substep_limit_s(self) -> float:
        """The longest RK4 sub-step: ``max_substep_s``, or shorter on a stiff friction.

        While the carriage sticks, the dry friction acts as a damping of slope
        F_s / v_c (the tanh at v = 0) plus b_v, a mode of rate
        lambda_f = (F_s / v_c + b_v) / M. Sub-steps are kept to h lambda_f <= 1,
        well inside RK4's stability limit of 2.8 (which 180 N of breakaway
        friction on 10 kg would otherwise exceed, with a numerical chatter of the
        stuck carriage). On the reference rig lambda_f = 2.4e3 1/s, and the limit
        stays max_substep_s.
        """
        m = self.rig.mechanics
        breakaway = m.coulomb_friction_n * m.stribeck_peak_ratio
        rate = (breakaway / m.coulomb_smoothing_m_per_s + m.viscous_friction_n_s_per_m) / m.mass_kg
        return min(self.rig.simulator.max_substep_s, 1.0 / rate) if rate > 0 else self.rig.simulator.max_substep_s

    @property
    def substeps_per_step(self) -> int:
        """RK4 sub-steps per step for the last dt used (0 before the first step)."""
        return int(self._x[X_NSUB])

    def advance(self, u_v: float, dt_s: float) -> tuple[PlantState, SensorSample]:
        """Hold the valve input u over dt, integrate, and sample the sensors.

        Parameters
        ----------
        u_v : float
            Valve input, V (clipped to the input limit; chamber N gets -u).
        dt_s : float
            Step, s (> 0), integrated with ``ceil(dt / substep_limit_s)`` RK4 sub-steps.

        Returns
        -------
        state : PlantState
            True state at the end of the step.
        sample : SensorSample
            Sensor readings at the end of the step.

        Raises
        ------
        ValueError
            On a non-finite u or a bad dt (the state is then unchanged).
        """
        if dt_s != self._dt:
            self._set_dt(dt_s)
        u = float(u_v)
        if not -_INF < u < _INF:
            raise ValueError(f"u_v must be finite, got {u_v!r}")
        if self._noise_left == 0:
            self._noise.refill()
            self._noise_left = NOISE_ROWS
        self._noise_left -= 1
        state, sample = _advance_kernel(self._work, u)
        self._state = state = _new_tuple(PlantState, state)
        self._sample = sample = _new_tuple(SensorSample, sample)
        return state, sample

    # -- for compiled closed-loop engines (pybench.campaign.inproc) -----------------------
    @property
    def workspace(self) -> np.ndarray:
        """The compiled step's float64 workspace (layout: the module's W_* and X_* constants)."""
        return self._work

    def reserve_steps(self, dt_s: float, wanted: int) -> int:
        """Get ready for up to ``wanted`` :func:`step_workspace` calls of ``dt_s``.

        Returns how many may run before the noise block must be refilled (at
        least 1 when ``wanted`` >= 1); :meth:`commit_steps` must follow with the
        number actually run. Together they do what :meth:`advance` does around
        its compiled step, so that the results are the same, bit for bit.
        """
        if dt_s != self._dt:
            self._set_dt(dt_s)
        if self._noise_left == 0:
            self._noise.refill()
            self._noise_left = NOISE_ROWS
        return min(int(wanted), self._noise_left)

    def commit_steps(self, n: int) -> None:
        """Account for ``n`` :func:`step_workspace` calls since :meth:`reserve_steps`."""
        if not 0 <= n <= self._noise_left:
            raise ValueError(f"n must be in [0, {self._noise_left}] (the steps reserved), got {n!r}")
        self._noise_left -= n
        state, sample = _state_and_sample(self._work)
        self._state = _new_tuple(PlantState, state)
        self._sample = _new_tuple(SensorSample, sample)

    def simulate(self, u_sequence, dt_s: float) -> SimulationResult:
        """Run a whole open-loop input sequence from the current state.

        Equivalent to calling :meth:`advance` for each input (the same results,
        bit for bit), in one compiled loop. The simulator ends in the final state.

        Parameters
        ----------
        u_sequence : array_like, shape (n,)
            Valve inputs, V, each held for one step.
        dt_s : float
            Step, s.

        Returns
        -------
        SimulationResult
            n + 1 rows: the current state and sample, then one per step.
        """
        u = np.ascontiguousarray(u_sequence, dtype=float).ravel()
        if not np.all(np.isfinite(u)):
            raise ValueError("u_sequence must be finite")
        if dt_s != self._dt:
            self._set_dt(dt_s)
        noise = self._noise.take(u.size)
        self._noise_left = self._noise.rows_left
        out = np.empty((u.size + 1, N_OUT))
        x = self._x
        out[0, 0:6] = self._state
        out[0, 6:11] = self._sample
        out[0, 11:15] = x[X_MASS_P], x[X_MASS_N], x[X_WORK_P], x[X_WORK_N]
        _simulate_kernel(self._work, noise, u, out)
        self._state = _new_tuple(PlantState, out[-1, 0:6].tolist())
        self._sample = _new_tuple(SensorSample, out[-1, 6:11].tolist())
        cols = out.T.copy()
        return SimulationResult(
            t_s=cols[0], y_m=cols[1], v_m_per_s=cols[2], p_p_pa=cols[3], p_n_pa=cols[4], spool_v=cols[5],
            position_m=cols[7], velocity_m_s=cols[8], pressure_p_pa=cols[9], pressure_n_pa=cols[10],
            mass_in_p_kg=cols[11], mass_in_n_kg=cols[12], work_p_j=cols[13], work_n_j=cols[14],
        )
