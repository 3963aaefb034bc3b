"""The commissioning programme: what the bench commands, sample by sample.

During commissioning the bench is the valve's only command source: it answers
every ``sensor_t`` of the driver with a ``command_t`` (see
:mod:`pybench.commissioning.chain` for why not the controller). Each of the
three steps is a generator (:func:`flow_step`, :func:`friction_step`,
:func:`validation_step`) that receives a :class:`Sample` and yields the valve
voltage to apply; it is written as the sequence an engineer would follow by
hand. A :class:`StepRunner` drives a generator, checks every sample against the
limits first (:class:`AbortRun` on any breach, or on a breach it predicts,
naming it), and records the segments (:class:`Segment`) that the fit later
reads from the log.

The programme fits the rig it meets. Nothing in it is tuned for one rig: what
the file does not set is derived from the geometry and from what the step has
measured so far.

Every step starts with a probe (:func:`probe`): the carriage at rest, wherever it
is, the sensor noise over 0.3 s, then doublets on the valve (+u, then -u, each
20-200 ms) of growing size, until the pressures answer well above their noise.
From the chambers' mass flows (eq. 34 with the measured volumes, position and
velocity) the probe estimates the valve's sonic conductance per volt
(:class:`ValveEstimate`). Everything after it is scaled by that estimate:

* the bench's loop (:class:`BenchLoop`), designed from the linearised air spring
  at the current position and pressures, sample by sample (gain scheduling);
* the flow step's input levels (the smallest fills the dead volume in about a
  second) and its hold times;
* the friction step's speeds (from a few mm/s, where a Stribeck peak shows, to
  0.6 of the speed the valve can drive the piston at) and its acceleration
  (0.15 of what the weaker side's force can give the mass);
* the validation chirp's top frequency (its peak speed within the same limit).

The steps
    (a) ``flow``: at each end stop in turn (+y, then -y), the carriage is
        pressed into the stop (``hold``: u = +-hold_v until both pressures
        settle), then u steps to -+a and back to +-a for each level a, and
        to 0 from below and from above (phi). The chamber at the stop has only
        its dead volume; the other holds the whole stroke's volume. A step
        ends when both chambers' flows have settled, when it stops making
        progress, at its longest time, or before the force that holds the
        carriage against its stop falls below the margin (which would let it go).
    (b) ``friction``: trapezoidal moves over the travel at each speed, both
        directions, under the bench's loop; each constant-velocity stretch is a
        ``cruise`` segment.
    (c) ``validation``: the bench loop tracks a chirp (or PRBS) position
        reference; the fit never reads it.

Each step's probe is recorded as a ``probe`` segment whose ``detail`` is the
estimate and the loop it gave (JSON), so that the validation report replays the
excitation under the very loop the rig saw.

Limits. Beyond the breaches of the file's limits (position, speed, pressure,
leaving a held end stop), the runner predicts each one a stopping distance
ahead: with the speed v, the worst latency seen so far between two samples and
the braking the air can give, a carriage that would cross the soft stroke, or a
speed or a pressure that would cross its limit within that time, aborts the
step before the breach, with the prediction in the reason.

The same runner is driven by the real-time chain and, for unit tests,
campaigns and the validation replay, by the simulated rig directly
(:func:`run_on_simulator`).
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Callable, Generator
from dataclasses import asdict, dataclass, field

import numpy as np

from pybench.commissioning.config import CommissioningConfig, Geometry

__all__ = [
    "AbortRun",
    "is_limit_abort",
    "BenchLoop",
    "ProgrammePlan",
    "Sample",
    "Segment",
    "StepRunner",
    "StepProgramme",
    "STEPS",
    "ValveEstimate",
    "flow_step",
    "friction_step",
    "make_step",
    "plan_programme",
    "probe",
    "run_on_simulator",
    "trapezoid",
    "validation_reference",
    "validation_step",
]

STEPS = ("flow", "friction", "validation")
SETTLE_WINDOW = 10  # samples averaged at each end of the settle test
SETTLE_SPAN = 50  # samples between the two averages
DWELL_S = 0.4  # s: rest between the friction moves
VELOCITY_FILTER_TAU_S = 0.01  # s: the monitor's differentiator of position
REFERENCE_DENSITY = 1.185  # kg/m^3: ISO 6358 rho_0
REFERENCE_TEMPERATURE_K = 293.15  # K: ISO 6358 T_0
NOMINAL_CRITICAL_RATIO = 0.3  # the ISO 6358 shape the loop's scheduling assumes (not identified here)
SOURCE_BAND = 0.03  # of the pressure ratio, next to 1, over which the scheduled gain of a path falls to 0

# The probe (see probe()).
REST_SAMPLES = 200  # samples: the carriage rests when these lie within...
REST_SPREAD_M = 2e-4  # m: ...this of a line (a few LSB of a 16-bit sensor over a metre)...
REST_CREEP_M_PER_S = 5e-3  # m/s: ...whose slope is below this (a leaky valve creeps at the safe voltage)
REST_WAIT_S = 15.0  # s: the longest wait for the rest
PROBE_REST_S = 0.3  # s: at rest before the doublets: the sensors' noise
PROBE_SKIP_S = 0.008  # s: of each pulse, before the flow is read (transport, spool)
PROBE_GAP_S = 0.1  # s: at u = 0 between two doublets
PROBE_SNR = 25.0  # the pressure change over a pulse must be this many noise sigmas
PROBE_MAX_SPEED_FRACTION = 0.5  # of the approach speed: a doublet moving the carriage faster ends the ladder
PROBE_LADDER = ((0.05, 0.02), (0.1, 0.02), (0.2, 0.02), (0.5, 0.02), (1.0, 0.02), (2.0, 0.02), (4.0, 0.02),
                (10.0, 0.02), (10.0, 0.05), (10.0, 0.1), (10.0, 0.2))  # (fraction x 10 of u_lim, V / 10; s)

# The loop (see BenchLoop).
LOOP_OMEGA_RAD_S = 12.0  # rad/s: the error dynamics' triple pole (limited by the chain's delay)
LOOP_VELOCITY_TAU_S = 0.005  # s: low-pass of the loop's position differentiator
LOOP_FORCE_HIGHPASS_CYCLES = 4.0  # the acceleration estimate's high-pass corner is omega / this
LOOP_FORCE_WINDUP_FRACTION = 0.2  # the force asked for leads the force by at most this of the largest force
LOOP_FORCE_INTEGRAL = 0.25  # the force servo's integral gain, times w^2 (its zero at w / 4)

# The flow step's levels and durations (see plan_programme()).
SWEEP_S = 1.0  # s: the smallest level fills the dead volume from exhaust to supply in about this long
MIN_LEVEL_FRACTION = 0.01  # of u_lim: the smallest level is no smaller...
MAX_LEVEL_FRACTION = 0.1  # ...and no larger than this
FLOW_STEP_MAX_FACTOR = 8.0  # a flow step lasts at most this many times flow.step_max_s
PROGRESS_WINDOW_S = 0.5  # s: a flow step past step_max_s ends when its dead chamber moved...
PROGRESS_FRACTION = 0.005  # ...less than this fraction of (P_S - P_E) over the window

LEAVE_WAIT_S = 10.0  # s: after its move, the longest a carriage may take to be back inside the soft stroke
PHI_PRESET_MAX_S = 3.0  # s: the longest fill to a rung
PHI_DWELL_S = 0.6  # s: at u = 0 on each rung

# The friction step's speeds (see plan_programme()).
SLOWEST_CRUISE_M_PER_S = 0.004  # m/s: under a typical Stribeck velocity (5-20 mm/s)
CRUISE_SPEEDS = 8  # speeds, geometric from the slowest to the fastest
SPEED_CAPACITY_FRACTION = 0.6  # the fastest cruise: this fraction of what the valve can drive
ACCELERATION_FORCE_FRACTION = 0.15  # of the weaker side's largest force, over the mass
HOLDING_MARGIN_FRACTION = 0.1  # the holding margin is at most this fraction of the largest holding force

# Predicted breaches (see StepRunner).
BRAKING_FORCE_FRACTION = 0.5  # of the weaker side's largest force: what braking can count on
LATENCY_FLOOR_S = 0.003  # s: the latency assumed until a worse one is seen
STALL_NOTE_S = 0.02  # s: a worst latency above this is named in a predicted limit's abort (a stalled chain)


class AbortRun(RuntimeError):
    """The run stops at once: a limit was exceeded, the link was lost, or the operator stopped it."""


LIMIT_ABORTS = ("stopped before", "position ", "speed ", "p_P = ", "p_N = ", "the carriage left")


def is_limit_abort(reason: str) -> bool:
    """An abort for a limit (breached or predicted): the runner stopped the motion itself and the
    carriage rests at the safe voltage, so that a gentler retry (``caution`` 0.5) is safe."""
    return reason.startswith(LIMIT_ABORTS)


@dataclass(frozen=True)
class Sample:
    """One reading from the driver: time (s, rig clock), sequence, position (m), pressures (Pa abs)."""

    t_s: float
    seq: int
    y_m: float
    p_p_pa: float
    p_n_pa: float


@dataclass(frozen=True)
class Segment:
    """A stretch of samples with one purpose (see ``commission_segment_t``)."""

    step: str
    kind: str
    first_seq: int
    last_seq: int
    first_t_s: float
    last_t_s: float
    u_v: float = math.nan
    end_stop: int = 0
    velocity_m_per_s: float = math.nan
    ended_by: str = ""
    detail: str = ""


def _k_ref(geometry: Geometry) -> float:
    """rho_0 sqrt(T_0 / T), kg/m^3 (ISO 6358)."""
    return REFERENCE_DENSITY * math.sqrt(REFERENCE_TEMPERATURE_K / geometry.temperature_k)


def _shape(r: float, b: float = NOMINAL_CRITICAL_RATIO) -> float:
    """The ISO 6358 subsonic factor at pressure ratio r (1 when choked), brought to 0 linearly over the
    last SOURCE_BAND of the ratio: a chamber at its source's pressure takes no more flow from it, and a
    gain that says otherwise (times a dead volume's S/V, hundreds of 1/m) swamps the other chamber's."""
    if r <= b:
        return 1.0
    x = (min(r, 1.0) - b) / (1.0 - b)
    return math.sqrt(max(1.0 - x * x, 0.0)) * min(1.0, max(0.0, (1.0 - r) / SOURCE_BAND))


@dataclass(frozen=True)
class ValveEstimate:
    """What the probe found: enough to scale the programme, not the identification.

    Attributes
    ----------
    conductance_per_v : float
        Sonic conductance per volt of opening, m^3/(s Pa V) (C_max / u_lim of ISO 6358).
    sigma_position_m, sigma_pressure_pa : float
        The sensors' noise at rest (RMS about a line over the rest).
    estimates : int
        How many chamber flows the median was taken over.
    probe_u_v, probe_s : float
        The doublet the estimate comes from: its amplitude (V) and the length of each pulse (s).
    response_s : float
        How long the pressures take to follow a command step (transport, sensor delay and
        spool lag together), s; NaN when unknown.
    """

    conductance_per_v: float
    sigma_position_m: float
    sigma_pressure_pa: float
    estimates: int = 0
    probe_u_v: float = math.nan
    probe_s: float = math.nan
    response_s: float = math.nan

    def gain_fill(self, geometry: Geometry, p_pa: float) -> float:
        """d q / d u into a chamber at p through its supply path, kg/(s V)."""
        ps = geometry.supply_pressure_pa
        return self.conductance_per_v * _k_ref(geometry) * ps * _shape(p_pa / ps)

    def gain_exhaust(self, geometry: Geometry, p_pa: float) -> float:
        """-d q / d u out of a chamber at p through its exhaust path, kg/(s V)."""
        return self.conductance_per_v * _k_ref(geometry) * p_pa * _shape(geometry.exhaust_pressure_pa / max(p_pa, 1.0))

    def gain(self, geometry: Geometry, p_pa: float) -> float:
        """The mean of both paths' gains at p: what a loop that commands both signs sees, kg/(s V)."""
        return 0.5 * (self.gain_fill(geometry, p_pa) + self.gain_exhaust(geometry, p_pa))

    def speed_capacity_m_per_s(self, geometry: Geometry, u_limit_v: float) -> float:
        """The speed the valve can drive the piston at, fully open, mid-stroke at the mean pressure.

        The filling chamber's flow sets it (q = S p v / (r T) at constant pressure);
        the lower of the two sides.
        """
        rt = geometry.gas_constant_j_per_kg_k * geometry.temperature_k
        p = 0.5 * (geometry.supply_pressure_pa + geometry.exhaust_pressure_pa)
        q = u_limit_v * min(self.gain_fill(geometry, p), self.gain_exhaust(geometry, p))
        return q * rt / (max(geometry.area_p_m2, geometry.area_n_m2) * p)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ValveEstimate:
        return cls(**json.loads(text)["valve"]) if "valve" in json.loads(text) else cls(**json.loads(text))


def trapezoid(y0: float, y1: float, speed: float, accel: float):
    """A trapezoidal velocity move from y0 to y1 (m) at ``speed`` (m/s), ``accel`` (m/s^2).

    Returns ``(duration_s, reference, (cruise_start_s, cruise_end_s))`` with
    ``reference(t) -> (y_m, v_m_per_s, a_m_per_s2)``; a move too short to reach
    ``speed`` is a triangle (an empty cruise).
    """
    d = y1 - y0
    sign = 1.0 if d >= 0 else -1.0
    dist = abs(d)
    t_acc = speed / accel
    if accel * t_acc * t_acc > dist:  # triangle
        t_acc = math.sqrt(dist / accel)
        speed = accel * t_acc
    t_cruise = (dist - accel * t_acc * t_acc) / speed if speed > 0 else 0.0
    total = 2 * t_acc + t_cruise

    def reference(t: float) -> tuple[float, float, float]:
        if t <= 0.0:
            return y0, 0.0, 0.0
        if t >= total:
            return y1, 0.0, 0.0
        if t < t_acc:
            return y0 + sign * 0.5 * accel * t * t, sign * accel * t, sign * accel
        if t < t_acc + t_cruise:
            return y0 + sign * (0.5 * accel * t_acc**2 + speed * (t - t_acc)), sign * speed, 0.0
        r = total - t
        return y1 - sign * 0.5 * accel * r * r, sign * accel * r, -sign * accel

    return total, reference, (t_acc, t_acc + t_cruise)


@dataclass
class BenchLoop:
    """The bench's position loop, scheduled on the measured state (no model beyond the probe's).

    The air spring, linearised at the measured position and pressures, with the
    valve's gain psi from the probe (:class:`ValveEstimate`)::

        dF/dt = G_F u - K v,   G_F = k r T (S_P psi_P / V_P + S_N psi_N / V_N)
                               K   = k (S_P^2 p_P / V_P + S_N^2 p_N / V_N)
        M dv/dt = F - F_f

    with F the pneumatic force from the pressures, F_f the friction and any
    load, and psi_P, psi_N the gains of the paths that u's sign opens (supply
    into P and N to exhaust for u > 0: see :meth:`state_gains`). The loop asks
    for the force rate that gives the position error e = y_ref - y the dynamics
    ``e''' + 3 w e'' + a1 e' + a0 e = 0``::

        dF/dt wanted = M (3 w (a_ref - a) + c_v (v_ref - v) + c_p e) + K (v_ref - v)
        u = [dF/dt wanted + K v + servo] / G_F

    clipped to the valve's range. The air spring is not cancelled: it is part
    of the velocity gain, a1 = c_v + K / M with c_v = max(3 w^2 - K / M, 0), so
    a1 = max(3 w^2, w_n^2), and c_p = w a1 / 3 keeps the slowest pole at -w (a
    triple pole at -w where the spring is soft). Cancelling it with K v fed the
    motion back once the valve saturated, and kept a light carriage running at
    the valve's full speed. v is the filtered derivative of position and
    a = (F - F_bar) / M, where F_bar is the force that friction (and any load)
    takes: one estimate per direction of the reference's motion, each following
    F - M a_ref through a low-pass at w / 4 while the reference moves that way
    and the carriage is clear of the stops. When the reference turns round, the
    loop takes the other direction's estimate at once: Coulomb friction changes
    sign with the motion, and waiting for the low-pass to learn it again would
    leave a heavy carriage stuck for a second (it did, at 121 N on 30 kg).

    A force servo closes the loop on the force itself: the force asked for,
    F_want, integrates the rate the error dynamics ask for, and u carries
    ``w (F_want - F) + (w^2 / 4) integral(F_want - F)`` besides, so that leakage
    (tenths of a volt of the valve's flow near its null, which can hold a
    chamber at its pressure) or a gain error cannot stall the force while the
    carriage does not move. Against a stop (within ``contact_zone_m`` of it) the
    carriage does not accelerate whatever the force: there a = a_ref, and
    F_want starts, on entering the contact, from M a_ref + F_bar, the force a
    free carriage would need, so that leaving a stop first takes the holding
    force off (kilonewtons, which the error dynamics of a few-kilogram mass
    would take seconds to ask for); the error's demand then accumulates on it,
    so that static friction cannot keep the carriage at the stop.

    ``omega_rad_s`` is w: what the chain's delay allows (a few ms of transport,
    sensor delay and spool lag: 3 w = 36 rad/s of force-loop crossover at the
    default 12 rad/s).
    """

    geometry: Geometry
    valve: ValveEstimate
    u_limit_v: float
    omega_rad_s: float = LOOP_OMEGA_RAD_S
    contact_zone_m: float = 0.004
    _v: float = 0.0
    _y_prev: float = math.nan
    _f_bar: list = field(default_factory=lambda: [0.0, 0.0])  # for motion towards -y, +y
    _direction: int = 1
    _f_want: float = math.nan
    _f_int: float = 0.0
    _in_contact: bool = False

    def reset(self) -> None:
        self._v, self._y_prev, self._f_bar, self._direction = 0.0, math.nan, [0.0, 0.0], 1
        self._f_want, self._f_int, self._in_contact = math.nan, 0.0, False

    def state_gains(self, s: Sample, sign: float) -> tuple[float, float]:
        """(G_F in N/(s V), K in N/m) at the sample's position and pressures, for a command of ``sign``.

        u > 0 fills P through its supply path and empties N through its exhaust
        path; u < 0 the other way round (the paper's branch choice: the sign of the
        numerator first, then the gain of that branch).
        """
        g, valve = self.geometry, self.valve
        half = g.half_stroke_m
        y = min(max(s.y_m, -half), half)
        vp, vn = g.volume_p_m3(y), g.volume_n_m3(y)
        k = g.polytropic_k
        rt = g.gas_constant_j_per_kg_k * g.temperature_k
        if sign >= 0:
            psi_p, psi_n = valve.gain_fill(g, s.p_p_pa), valve.gain_exhaust(g, s.p_n_pa)
        else:
            psi_p, psi_n = valve.gain_exhaust(g, s.p_p_pa), valve.gain_fill(g, s.p_n_pa)
        gf = k * rt * (g.area_p_m2 * psi_p / vp + g.area_n_m2 * psi_n / vn)
        kk = k * (g.area_p_m2**2 * s.p_p_pa / vp + g.area_n_m2**2 * s.p_n_pa / vn)
        return max(gf, 1e-9), kk

    def command(self, s: Sample, y_ref: float, v_ref: float, a_ref: float, dt_s: float) -> float:
        g, w = self.geometry, self.omega_rad_s
        m = g.moving_mass_kg
        force = g.pneumatic_force_n(s.p_p_pa, s.p_n_pa)
        if v_ref != 0.0:
            self._direction = 1 if v_ref > 0 else 0
        d = self._direction
        in_contact = abs(s.y_m) >= g.half_stroke_m - self.contact_zone_m
        if math.isnan(self._y_prev) or not dt_s > 0:
            self._y_prev, self._f_want = s.y_m, force
            dt_s = 0.0
        else:
            raw = (s.y_m - self._y_prev) / dt_s
            self._y_prev = s.y_m
            self._v += (raw - self._v) * min(1.0, dt_s / LOOP_VELOCITY_TAU_S)
        if v_ref != 0.0 and dt_s > 0 and not in_contact:
            self._f_bar[d] += (force - m * a_ref - self._f_bar[d]) * min(1.0, dt_s * w / LOOP_FORCE_HIGHPASS_CYCLES)
        # Against a stop, the stop takes whatever the air gives: the carriage does not accelerate,
        # and the force a free carriage would need is the reference's plus the friction.
        a = a_ref if in_contact else (force - self._f_bar[d]) / m
        was_in_contact, self._in_contact = self._in_contact, in_contact
        _, kk = self.state_gains(s, 1.0)
        spring = kk / m
        c_v = max(3 * w * w - spring, 0.0)
        c_p = w * max(3 * w * w, spring) / 3.0
        want = m * (3 * w * (a_ref - a) + c_v * (v_ref - self._v) + c_p * (y_ref - s.y_m)) + kk * (v_ref - self._v)
        # the force servo: the force asked for integrates the rate asked for, and its error is fed
        # back, so that leakage, the valve's gain error and a stuck carriage cannot stall it
        lead = LOOP_FORCE_WINDUP_FRACTION * largest_holding_force_n(g)
        if in_contact:
            # from the force a free carriage would need, on entering the contact; then the
            # error's demand accumulates, so that static friction cannot hold the carriage there
            free = m * a_ref + self._f_bar[d]
            if not was_in_contact:
                self._f_want = free
            full = largest_holding_force_n(g)
            self._f_want = min(max(self._f_want + want * dt_s, free - full), free + full)
        else:
            self._f_want = min(max(self._f_want + want * dt_s, force - lead), force + lead)
        error = self._f_want - force
        rate = want + kk * self._v + w * error + LOOP_FORCE_INTEGRAL * w * w * self._f_int  # = G_F u
        gf, _ = self.state_gains(s, rate)
        u = rate / gf
        # the servo's integral: what leakage takes near the valve's null is put back; it stops
        # where u saturates in the error's direction (no windup)
        if not (abs(u) >= self.u_limit_v and u * error > 0):
            self._f_int += error * dt_s
        return min(max(u, -self.u_limit_v), self.u_limit_v)

    def state(self) -> dict:
        """The loop's internal state (its filters, friction estimates, force servo), to restore a replay's."""
        return {"v": self._v, "y_prev": self._y_prev, "f_bar": list(self._f_bar), "direction": self._direction,
                "f_want": self._f_want, "f_int": self._f_int, "in_contact": self._in_contact}

    def restore(self, state: dict) -> None:
        """Take up :meth:`state`'s values."""
        self._v, self._y_prev, self._f_bar = state["v"], state["y_prev"], list(state["f_bar"])
        self._direction, self._f_want, self._f_int = state["direction"], state["f_want"], state["f_int"]
        self._in_contact = state["in_contact"]

    def describe(self) -> dict:
        return {"omega_rad_s": self.omega_rad_s, "velocity_tau_s": LOOP_VELOCITY_TAU_S,
                "force_highpass_rad_s": self.omega_rad_s / LOOP_FORCE_HIGHPASS_CYCLES}


@dataclass(frozen=True)
class ProgrammePlan:
    """The programme a probe's estimate gives (see :func:`plan_programme`); every figure is in the log."""

    flow_levels_v: tuple[float, ...]
    flow_step_max_s: float
    holding_force_margin_n: float
    approach_speed_m_per_s: float
    cruise_speeds_m_per_s: tuple[float, ...]
    acceleration_m_per_s2: float
    travel_m: tuple[float, float]
    validation_amplitude_m: float
    validation_frequency_hz: tuple[float, float]
    speed_capacity_m_per_s: float
    loop_omega_rad_s: float


def largest_holding_force_n(geometry: Geometry) -> float:
    """The weaker side's largest pneumatic force: S_N (P_S - P_E), N."""
    return min(geometry.area_p_m2, geometry.area_n_m2) * (geometry.supply_pressure_pa - geometry.exhaust_pressure_pa)


def plan_programme(config: CommissioningConfig, valve: ValveEstimate, caution: float = 1.0) -> ProgrammePlan:
    """What the file leaves open, from the geometry and the probe; the file's values where it sets them.

    ``caution`` (<= 1) scales the speeds, the acceleration and the loop down: a
    retry after a limit abort runs with 0.5.
    """
    g, lim, flow, fr, val = config.geometry, config.limits, config.flow, config.friction, config.validation
    u_lim = g.valve_input_limit_v
    krt = g.polytropic_k * g.gas_constant_j_per_kg_k * g.temperature_k
    # The smallest level fills the smaller dead volume from exhaust to supply in about SWEEP_S.
    choked = max(valve.conductance_per_v * _k_ref(g) * g.supply_pressure_pa, 1e-30)
    sweep_rate = min(g.dead_volume_p_m3, g.dead_volume_n_m3) * (g.supply_pressure_pa - g.exhaust_pressure_pa) / krt
    lowest = min(max(sweep_rate / (choked * SWEEP_S), MIN_LEVEL_FRACTION * u_lim), MAX_LEVEL_FRACTION * u_lim)
    if flow.u_v is not None:
        levels = tuple(flow.u_v)
    else:
        levels, u = [], lowest
        while u < 0.7 * u_lim:
            levels.append(float(f"{u:.3g}"))
            u *= 2.5
        levels.append(u_lim)
        levels = tuple(levels)
    margin = min(lim.holding_force_margin_n, HOLDING_MARGIN_FRACTION * largest_holding_force_n(g))
    capacity = valve.speed_capacity_m_per_s(g, u_lim)
    fastest = caution * min(SPEED_CAPACITY_FRACTION * capacity, 0.5 * lim.max_speed_m_per_s)
    approach = min(flow.approach_speed_m_per_s, 0.25 * fastest) if fastest > 0 else flow.approach_speed_m_per_s
    accel_cap = caution * ACCELERATION_FORCE_FRACTION * largest_holding_force_n(g) / g.moving_mass_kg
    accel = min(fr.acceleration_m_per_s2, accel_cap) if fr.acceleration_m_per_s2 is not None else accel_cap
    lo, hi = fr.travel(lim)
    if fr.speeds_m_per_s is not None:
        speeds = tuple(min(v, fastest) for v in fr.speeds_m_per_s)
    else:
        slow = min(SLOWEST_CRUISE_M_PER_S, 0.1 * fastest)
        ratio = (fastest / slow) ** (1.0 / (CRUISE_SPEEDS - 1)) if fastest > slow else 1.0
        speeds = tuple(float(f"{slow * ratio**k:.3g}") for k in range(CRUISE_SPEEDS))
    # a cruise must fit: speeding up and stopping within half the travel
    speeds = tuple(v for v in speeds if v * v / accel < 0.5 * (hi - lo)) or (math.sqrt(0.25 * (hi - lo) * accel),)
    amplitude = val.amplitude_m if val.amplitude_m is not None else 0.3 * (hi - lo) / 2
    amplitude = min(amplitude, 0.45 * (hi - lo))
    f0, f1 = val.frequency_hz if val.frequency_hz is not None else (0.2, 2.0)
    f1 = min(f1, fastest / (2 * math.pi * amplitude))
    f0 = min(f0, 0.5 * f1)
    return ProgrammePlan(levels, flow.step_max_s, margin, approach, speeds, accel, (lo, hi), amplitude, (f0, f1),
                         capacity, caution * LOOP_OMEGA_RAD_S)


@dataclass
class StepProgramme:
    """What a step generator shares with its runner: the config, the limits in force, the segments."""

    config: CommissioningConfig
    step: str
    on_segment: Callable[[Segment], None] | None = None
    segments: list[Segment] = field(default_factory=list)
    allowed_stroke_m: tuple[float, float] = (math.nan, math.nan)
    held_at_stop: int = 0  # +-1: the carriage must stay at that stop
    velocity_m_per_s: float = 0.0
    last: Sample | None = None
    caution: float = 1.0
    valve: ValveEstimate | None = None  # a known estimate: the probe is skipped (the validation replay)
    plan: ProgrammePlan | None = None
    loop: BenchLoop | None = None
    predict: bool = True  # the runner predicts breaches (off in the replay on a model)
    replay: bool = False  # the validation replay: straight to the excitation, from the state it started in
    loop_state: dict | None = None  # the replay's loop state at the excitation's start
    settling: bool = False  # at the safe voltage until the carriage rests (the probe's start)
    _open: tuple | None = None

    def __post_init__(self) -> None:
        self.allowed_stroke_m = self.config.limits.soft_stroke_m

    def begin(self, kind: str, sample: Sample, u_v: float = math.nan, end_stop: int = 0,
              velocity_m_per_s: float = math.nan) -> None:
        self._open = (kind, sample.seq, sample.t_s, u_v, end_stop, velocity_m_per_s)

    def end(self, sample: Sample, ended_by: str, detail: str = "") -> None:
        if self._open is None:
            return
        kind, seq0, t0, u, stop, v = self._open
        self._open = None
        seg = Segment(self.step, kind, seq0, sample.seq, t0, sample.t_s, u, stop, v, ended_by, detail)
        self.segments.append(seg)
        if self.on_segment is not None:
            self.on_segment(seg)

    def abort(self, sample: Sample | None, reason: str) -> None:
        """Close the open segment as ended by ``reason`` and record an ``abort`` segment."""
        sample = sample or self.last
        if sample is None:
            return
        if self._open is not None:
            self.end(sample, f"abort: {reason}")
        self.begin("abort", sample)
        self.end(sample, reason)

    def stop_position_m(self, stop: int) -> float:
        return stop * self.config.geometry.half_stroke_m


Gen = Generator[float, Sample, Sample]


class _Settle:
    """Has a chamber's flow settled? Compares the pressure means of two windows SETTLE_SPAN samples apart."""

    def __init__(self, threshold_pa: float) -> None:
        self.threshold_pa = threshold_pa
        self.history: deque[float] = deque(maxlen=SETTLE_SPAN + SETTLE_WINDOW)

    def add(self, p: float) -> bool:
        self.history.append(p)
        if len(self.history) < self.history.maxlen:
            return False
        h = list(self.history)
        return abs(sum(h[-SETTLE_WINDOW:]) - sum(h[:SETTLE_WINDOW])) / SETTLE_WINDOW < self.threshold_pa


def _chamber_flows(g: Geometry, t: np.ndarray, y: np.ndarray, pp: np.ndarray, pn: np.ndarray):
    """Mean net mass flows into chambers P and N over samples (eq. 34 with the volume change), kg/s."""
    tc = t - t.mean()
    v = float(np.polyfit(tc, y, 1)[0])
    dpp = float(np.polyfit(tc, pp, 1)[0])
    dpn = float(np.polyfit(tc, pn, 1)[0])
    ym = float(np.mean(y))
    k, rt = g.polytropic_k, g.gas_constant_j_per_kg_k * g.temperature_k
    q_p = (g.volume_p_m3(ym) * dpp / k + g.area_p_m2 * float(np.mean(pp)) * v) / rt
    q_n = (g.volume_n_m3(ym) * dpn / k - g.area_n_m2 * float(np.mean(pn)) * v) / rt
    return q_p, q_n, v


def _response_time(pulse: np.ndarray) -> float:
    """How long after a command step the pressure of the chamber that moves most follows it, s.

    The pressure's straight line over the pulse after PROBE_SKIP_S, extended back
    to the pressure at the step: where they meet is the transport, sensor delay and
    spool lag together (a first-order lag tau and a dead time T give T + tau). NaN
    when the pressure did not move clearly.
    """
    t = pulse[:, 0]
    late = t >= PROBE_SKIP_S
    if late.sum() < 4:
        return math.nan
    col = 2 if np.ptp(pulse[:, 2]) >= np.ptp(pulse[:, 3]) else 3
    slope, intercept = np.polyfit(t[late], pulse[late, col], 1)
    if slope == 0:
        return math.nan
    return float(min(max((pulse[0, col] - intercept) / slope, 0.0), PROBE_SKIP_S + t[-1]))


def _rest_line(recent: deque) -> tuple[float, float]:
    """(slope, largest distance from the line) of the (t, y) pairs in ``recent``."""
    a = np.asarray(recent)
    t = a[:, 0] - a[:, 0].mean()
    slope, intercept = np.polyfit(t, a[:, 1], 1)
    return float(slope), float(np.max(np.abs(a[:, 1] - (slope * t + intercept))))


def _await_rest(prog: StepProgramme, s: Sample) -> Gen:
    """The safe voltage until the carriage rests or creeps steadily: REST_SAMPLES samples within
    REST_SPREAD_M of a line slower than REST_CREEP_M_PER_S (a rig just powered, or a simulated one
    started with its pressures at the leakage equilibrium, may still be on its way to a stop; a
    leaky valve creeps at the safe voltage, often for longer than the wait, and the probe's
    noise and flows are taken about that creep); AbortRun after REST_WAIT_S."""
    recent: deque[tuple[float, float]] = deque(maxlen=REST_SAMPLES)
    t0 = s.t_s
    prog.settling = True
    while True:
        recent.append((s.t_s, s.y_m))
        if len(recent) == recent.maxlen:
            slope, off_line = _rest_line(recent)
            if abs(slope) < REST_CREEP_M_PER_S and off_line < 0.5 * REST_SPREAD_M:
                break
            if s.t_s - t0 > REST_WAIT_S:
                prog.settling = False
                raise AbortRun(f"the carriage did not come to rest at the safe voltage within {REST_WAIT_S:g} s: "
                               f"over the last {REST_SAMPLES} samples it moved at {1e3 * slope:+.1f} mm/s, "
                               f"{1e3 * off_line:.2f} mm off a steady motion (a load that moves it, or a "
                               "carriage that bounces at a stop?)")
        s = yield 0.0
    prog.settling = False
    return s


def probe(prog: StepProgramme, s: Sample) -> Gen:
    """The probe that starts every step (see the module docstring); sets ``prog.valve``, ``prog.plan``
    and ``prog.loop``, and records a ``probe`` segment with them."""
    cfg = prog.config
    g, u_lim = cfg.geometry, cfg.geometry.valve_input_limit_v
    prog.begin("probe", s)
    if prog.valve is None:
        s = yield from _await_rest(prog, s)
        rows: list[tuple] = []
        t0 = s.t_s
        while s.t_s - t0 < PROBE_REST_S:
            rows.append((s.t_s, s.y_m, s.p_p_pa, s.p_n_pa))
            s = yield 0.0
        rest = np.array(rows)
        tc = rest[:, 0] - rest[:, 0].mean()

        def sigma(col: int) -> float:
            fit = np.polyval(np.polyfit(tc, rest[:, col], 1), tc)
            return float(np.sqrt(np.mean((rest[:, col] - fit) ** 2)))

        sigma_y, sigma_p = sigma(1), max(sigma(2), sigma(3), 1.0)
        estimate, used, response = math.nan, (math.nan, math.nan, 0), math.nan
        speed_cap = PROBE_MAX_SPEED_FRACTION * cfg.flow.approach_speed_m_per_s
        for fraction, duration in PROBE_LADDER:
            u = fraction * u_lim / 10.0
            windows = []
            whole = []
            for sign in (1.0, -1.0):
                rows = []
                t1 = s.t_s
                while s.t_s - t1 < duration:
                    rows.append((s.t_s - t1, s.y_m, s.p_p_pa, s.p_n_pa))
                    s = yield sign * u
                pulse = np.array(rows)
                whole.append(pulse)
                windows.append((sign, pulse[pulse[:, 0] >= PROBE_SKIP_S]))
            rows = []
            t1 = s.t_s
            while s.t_s - t1 < PROBE_GAP_S:
                rows.append((s.t_s, s.y_m, s.p_p_pa, s.p_n_pa))
                s = yield 0.0
            gap = np.array(rows)
            if any(w.shape[0] < 4 for _, w in windows):
                continue
            q_rest_p, q_rest_n, _ = _chamber_flows(g, gap[:, 0], gap[:, 1], gap[:, 2], gap[:, 3])
            values, moved, strong = [], 0.0, False
            valve_one = ValveEstimate(1.0, sigma_y, sigma_p)
            for sign, w in windows:
                q_p, q_n, v = _chamber_flows(g, w[:, 0], w[:, 1], w[:, 2], w[:, 3])
                moved = max(moved, abs(v))
                span = max(np.ptp(w[:, 2]), np.ptp(w[:, 3]))
                strong = strong or span > PROBE_SNR * sigma_p
                pp, pn = float(np.mean(w[:, 2])), float(np.mean(w[:, 3]))
                # +u fills P and exhausts N; -u the other way (conductance 1: the shape alone)
                gp = valve_one.gain_fill(g, pp) if sign > 0 else valve_one.gain_exhaust(g, pp)
                gn = valve_one.gain_exhaust(g, pn) if sign > 0 else valve_one.gain_fill(g, pn)
                for dq, gain in ((sign * (q_p - q_rest_p), gp), (-sign * (q_n - q_rest_n), gn)):
                    if gain > 0 and dq > 0:
                        values.append(dq / (u * gain))
            if values:
                estimate, used = float(np.median(values)), (u, duration, len(values))
                response = _response_time(whole[0])
            if values and (strong or moved > speed_cap):
                break
        if not math.isfinite(estimate) or estimate <= 0:
            raise AbortRun("the probe found no valve: the pressures did not answer doublets of up to "
                           f"{u_lim:g} V for {PROBE_LADDER[-1][1]:g} s (is the valve powered, and wired to the "
                           "chambers as the register map says?)")
        prog.valve = ValveEstimate(estimate, sigma_y, sigma_p, used[2], used[0], used[1], response)
    prog.plan = prog.plan or plan_programme(cfg, prog.valve, prog.caution)
    prog.loop = BenchLoop(g, prog.valve, u_lim, prog.plan.loop_omega_rad_s, cfg.limits.end_stop_tolerance_m)
    detail = json.dumps({"valve": asdict(prog.valve), "plan": asdict(prog.plan), "loop": prog.loop.describe()},
                        sort_keys=True)
    prog.end(s, "estimated", detail)
    return s


def _hold_command(prog: StepProgramme, s: Sample, stop: int, u: float, kind: str, max_s: float,
                  min_s: float = 0.2, progress: bool = False) -> Gen:
    """Apply a constant u at a stop until both chambers settle, ``max_s``, no progress, or the holding margin.

    With ``progress``, a step past ``plan.flow_step_max_s`` also ends when the chamber at the
    stop has moved less than PROGRESS_FRACTION of (P_S - P_E) over PROGRESS_WINDOW_S.
    """
    geometry = prog.config.geometry
    margin = prog.plan.holding_force_margin_n
    prog.begin(kind, s, u_v=u, end_stop=stop)
    t0 = s.t_s
    sigma = prog.valve.sigma_pressure_pa
    # settled: the 10-sample means 50 samples apart differ by less than the noise of that
    # difference could make (0.45 sigma) plus 20 Pa (about 400 Pa/s: a slow leak's tail)
    threshold = 3.0 * sigma * math.sqrt(2.0 / SETTLE_WINDOW) + 20.0
    settle_p, settle_n = _Settle(threshold), _Settle(threshold)
    window = int(round(PROGRESS_WINDOW_S / 1e-3))
    small: deque[float] = deque(maxlen=window)
    span = PROGRESS_FRACTION * (geometry.supply_pressure_pa - geometry.exhaust_pressure_pa)
    ended = "duration"
    while True:
        s = yield u
        settled = settle_p.add(s.p_p_pa) & settle_n.add(s.p_n_pa)
        small.append(s.p_n_pa if stop > 0 else s.p_p_pa)
        # Only a command against the stop (stop * u <= 0) can let the carriage go; one into it
        # raises the holding force even when it starts below the margin.
        if stop * u <= 0 and stop * geometry.pneumatic_force_n(s.p_p_pa, s.p_n_pa) < margin:
            ended = "force margin"
            break
        elapsed = s.t_s - t0
        if elapsed >= max_s:
            ended = "duration"
            break
        if settled and elapsed >= min_s:
            ended = "settled"
            break
        if progress and elapsed >= prog.plan.flow_step_max_s and len(small) == window \
                and abs(small[-1] - small[0]) < span:
            ended = "no progress"
            break
    prog.end(s, ended)
    return s


def _phi_ladder(prog: StepProgramme, s: Sample, stop: int) -> Gen:
    """phi at rungs up the range of the chamber at the stop (its dead volume): filled at the smallest
    level to each rung (a ``preset``), then u = 0 for PHI_DWELL_S (a ``flow_step``).

    A valve that hardly leaks moves no pressure at u = 0, and one that leaks slowly
    takes minutes to approach its leakage equilibrium from either side: the rungs
    give phi over the whole range either way. The ladder ends at the first rung the
    holding margin does not allow (at the -y stop, chamber P's rungs end below
    supply: S_N / S_P of it).
    """
    g = prog.config.geometry
    ps, pe = g.supply_pressure_pa, g.exhaust_pressure_pa
    u_fill = -stop * prog.plan.flow_levels_v[0]  # fills N at +y (it gets -u), P at -y
    rungs = prog.config.flow.phi_rungs
    for fraction in (np.arange(1, rungs + 1) / (rungs + 1)):
        target = pe + fraction * (ps - pe)
        prog.begin("preset", s, u_v=u_fill, end_stop=stop)
        t0 = s.t_s
        ended = "at the rung"
        while (s.p_n_pa if stop > 0 else s.p_p_pa) < target:
            if stop * g.pneumatic_force_n(s.p_p_pa, s.p_n_pa) < prog.plan.holding_force_margin_n:
                ended = "force margin"
                break
            if s.t_s - t0 > PHI_PRESET_MAX_S:
                ended = "duration"
                break
            s = yield u_fill
        prog.end(s, ended)
        if ended == "force margin":
            break
        s = yield from _hold_command(prog, s, stop, 0.0, "flow_step", PHI_DWELL_S, min_s=PHI_DWELL_S)
    return s


def _move(prog: StepProgramme, s: Sample, y1: float, speed: float, kind: str = "move",
          cruise_kind: str | None = None, settle_s: float = 0.3) -> Gen:
    """Move from the current position to ``y1`` on a trapezoid, then rest ``settle_s``."""
    loop = prog.loop
    duration, reference, (c0, c1) = trapezoid(s.y_m, y1, speed, prog.plan.acceleration_m_per_s2)
    t0 = t_prev = s.t_s
    phase = None
    while True:
        t = s.t_s - t0
        want = cruise_kind if (cruise_kind and c0 <= t < c1) else kind
        if want != phase:
            if phase is not None:
                prog.end(s, "profile")
            prog.begin(want, s, velocity_m_per_s=(math.copysign(speed, y1 - reference(0.0)[0])
                                                  if want == cruise_kind else math.nan))
            phase = want
        y_ref, v_ref, a_ref = reference(t)
        u = loop.command(s, y_ref, v_ref, a_ref, s.t_s - t_prev)
        t_prev = s.t_s
        if t >= duration + settle_s:
            break
        s = yield u
    prog.end(s, "profile")
    return s


def _approach_stop(prog: StepProgramme, s: Sample, stop: int) -> Gen:
    """Drive the carriage slowly into the stop under the loop, until it rests there."""
    cfg = prog.config
    edge = prog.stop_position_m(stop)
    lo, hi = cfg.limits.soft_stroke_m
    tol = cfg.limits.end_stop_tolerance_m
    prog.allowed_stroke_m = (lo, edge + tol) if stop > 0 else (edge - tol, hi)
    speed = prog.plan.approach_speed_m_per_s
    target = edge + stop * 0.002  # aim 2 mm into the stop: the loop presses once the carriage is there
    duration, reference, _ = trapezoid(s.y_m, target, speed, prog.plan.acceleration_m_per_s2)
    prog.begin("approach", s, end_stop=stop, velocity_m_per_s=stop * speed)
    prog.loop.reset()
    t0 = t_prev = s.t_s
    recent: deque[float] = deque(maxlen=50)
    # resting: 50 samples within half the tolerance of the stop, spread no wider than the noise allows
    still = 6.0 * prog.valve.sigma_position_m + 2.0 * cfg.geometry.stroke_m / 65536.0
    while True:
        y_ref, v_ref, a_ref = reference(s.t_s - t0)
        u = prog.loop.command(s, y_ref, v_ref, a_ref, s.t_s - t_prev)
        t_prev = s.t_s
        s = yield u
        recent.append(s.y_m)
        if len(recent) == recent.maxlen and abs(s.y_m - edge) < 0.5 * tol and max(recent) - min(recent) < still:
            break
        if s.t_s - t0 > duration + 5.0:
            raise AbortRun(f"the carriage did not reach the {'+' if stop > 0 else '-'}y end stop "
                           f"({edge:+.4f} m) within {duration + 5.0:.1f} s: at {s.y_m:+.4f} m")
    prog.end(s, "at the stop")
    prog.held_at_stop = stop
    return s


def _leave_stop(prog: StepProgramme, s: Sample, y1: float) -> Gen:
    """Back into the soft stroke, slowly, from a stop; then hold ``y1`` until the carriage is there.

    A carriage whose static friction is most of what the air can push (190 N of
    220 N) lags its reference by centimetres: the step goes on only once it is
    inside the soft stroke again (by the end-stop tolerance), or aborts after LEAVE_WAIT_S.
    """
    prog.held_at_stop = 0
    prog.loop.reset()
    s = yield from _move(prog, s, y1, 3 * prog.plan.approach_speed_m_per_s, kind="leave")
    lo, hi = prog.config.limits.soft_stroke_m
    margin = prog.config.limits.end_stop_tolerance_m
    t0 = t_prev = s.t_s
    prog.begin("leave", s)
    while not lo + margin < s.y_m < hi - margin:
        if s.t_s - t0 > LEAVE_WAIT_S:
            raise AbortRun(f"the carriage did not come back inside the soft stroke by the end-stop tolerance "
                           f"([{lo + margin:+.4f}, {hi - margin:+.4f}] m) within "
                           f"{LEAVE_WAIT_S:g} s of leaving the stop: at {s.y_m:+.4f} m (is its friction close to "
                           f"what the air can push, {largest_holding_force_n(prog.config.geometry):.0f} N?)")
        u = prog.loop.command(s, y1, 0.0, 0.0, s.t_s - t_prev)
        t_prev = s.t_s
        s = yield u
    prog.end(s, "inside the soft stroke")
    prog.allowed_stroke_m = prog.config.limits.soft_stroke_m
    return s


def flow_step(prog: StepProgramme) -> Gen:
    """Step (a): the flow characteristics at both end stops (see the module docstring)."""
    cfg = prog.config
    s = yield 0.0
    s = yield from probe(prog, s)
    plan = prog.plan
    hold, step_max = cfg.flow.hold_v, plan.flow_step_max_s
    longest = FLOW_STEP_MAX_FACTOR * step_max
    for stop in (+1, -1):
        s = yield from _approach_stop(prog, s, stop)
        for a in plan.flow_levels_v:
            s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
            s = yield from _hold_command(prog, s, stop, -stop * a, "flow_step", longest, progress=True)
            s = yield from _hold_command(prog, s, stop, stop * a, "flow_step", longest, progress=True)
        # phi: u = 0 from the exhausted side of the chamber at the stop, then at rungs up its range
        s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
        s = yield from _hold_command(prog, s, stop, 0.0, "flow_step", longest, progress=True)
        s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
        s = yield from _phi_ladder(prog, s, stop)
        s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
        lo, hi = cfg.limits.soft_stroke_m
        s = yield from _leave_stop(prog, s, 0.5 * (hi if stop > 0 else lo))
    return s


def friction_step(prog: StepProgramme) -> Gen:
    """Step (b): constant-velocity moves, both directions, every speed."""
    cfg = prog.config
    s = yield 0.0
    s = yield from probe(prog, s)
    plan = prog.plan
    lo, hi = plan.travel_m
    prog.loop.reset()
    s = yield from _move(prog, s, lo, 3 * plan.approach_speed_m_per_s, kind="move")
    # fastest first: the loop's friction estimate is learnt where the motion is steadiest,
    # before the slow cruises, where an unlearnt Coulomb force holds a heavy carriage still
    for v in sorted(plan.cruise_speeds_m_per_s, reverse=True):
        distance = min(hi - lo, v * cfg.friction.cruise_max_s + v * v / plan.acceleration_m_per_s2)
        s = yield from _move(prog, s, lo + distance, v, cruise_kind="cruise", settle_s=DWELL_S)
        s = yield from _move(prog, s, lo, v, cruise_kind="cruise", settle_s=DWELL_S)
    return s


def validation_reference(config: CommissioningConfig, plan: ProgrammePlan):
    """The validation excitation as ``reference(t) -> (y_ref, v_ref, a_ref)`` and its duration, s.

    chirp: ``c + A w(t) sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T)))`` with a
    raised-cosine fade ``w`` over the first and last quarter (at most a second;
    no jump in the reference speed). prbs: levels c +- A switched at random
    (seeded) every 1/f1 s, smoothed by a critically damped second-order filter
    at 2 pi f0 * 5. The acceleration is the reference's own (the chirp's
    derivative; the filter's for prbs).
    """
    val = config.validation
    centre = 0.5 * sum(plan.travel_m)
    a, (f0, f1), big_t = plan.validation_amplitude_m, plan.validation_frequency_hz, val.duration_s
    fade = min(1.0, 0.25 * big_t)
    if val.kind == "chirp":
        def position(t: float) -> float:
            t = min(max(t, 0.0), big_t)
            w = 1.0
            for edge in (t, big_t - t):
                if edge < fade:
                    w = 0.5 - 0.5 * math.cos(math.pi * edge / fade)
            return centre + a * w * math.sin(2 * math.pi * (f0 * t + (f1 - f0) * t * t / (2 * big_t)))

        h = 1e-4

        def reference(t: float) -> tuple[float, float, float]:
            y0, yp, ym = position(t), position(t + h), position(t - h)
            return y0, (yp - ym) / (2 * h), (yp - 2 * y0 + ym) / (h * h)
        return reference, big_t
    rng = np.random.default_rng(val.seed)
    n = int(math.ceil(big_t * f1))
    levels = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    levels[0] = levels[-1] = 0.0
    dt = 1e-3
    omega = 2 * math.pi * f0 * 5
    times = np.arange(0.0, big_t + dt, dt)
    y = np.full_like(times, centre)
    v = np.zeros_like(times)
    acc = np.zeros_like(times)
    for i in range(1, times.size):  # the filter, integrated once (semi-implicit Euler, 1 ms)
        target = centre + a * levels[min(int(times[i] * f1), n - 1)]
        acc[i] = omega * omega * (target - y[i - 1]) - 2 * omega * v[i - 1]
        v[i] = v[i - 1] + acc[i] * dt
        y[i] = y[i - 1] + v[i] * dt

    def reference(t: float) -> tuple[float, float, float]:
        i = min(max(int(round(t / dt)), 0), times.size - 1)
        return float(y[i]), float(v[i]), float(acc[i])
    return reference, big_t


def validation_step(prog: StepProgramme) -> Gen:
    """Step (c): the bench loop tracks the validation reference (in a replay, from where it started)."""
    s = yield 0.0
    s = yield from probe(prog, s)
    reference, duration = validation_reference(prog.config, prog.plan)
    if prog.replay:
        # from the state at the excitation's first sample, the loop as it was then
        prog.loop.restore(prog.loop_state)
    else:
        prog.loop.reset()
        s = yield from _move(prog, s, reference(0.0)[0], 3 * prog.plan.approach_speed_m_per_s, kind="move")
    state = json.dumps({"loop": prog.loop.state()}, allow_nan=True)
    prog.begin("excitation", s)
    t0 = t_prev = s.t_s
    while s.t_s - t0 < duration:
        y_ref, v_ref, a_ref = reference(s.t_s - t0)
        u = prog.loop.command(s, y_ref, v_ref, a_ref, s.t_s - t_prev)
        t_prev = s.t_s
        s = yield u
    prog.end(s, "duration", state)
    return s


def loop_state_from_segments(segments) -> dict | None:
    """The bench loop's state at the start of a validation log's excitation, or None."""
    for seg in segments:
        if seg.kind == "excitation" and seg.detail:
            return json.loads(seg.detail)["loop"]
    return None


_STEP_FUNCTIONS = {"flow": flow_step, "friction": friction_step, "validation": validation_step}


def make_step(config: CommissioningConfig, step: str, on_segment: Callable[[Segment], None] | None = None,
              caution: float = 1.0, valve: ValveEstimate | None = None,
              plan: ProgrammePlan | None = None) -> tuple[StepProgramme, Gen]:
    """The shared state and the generator of one step (``"flow"``, ``"friction"`` or ``"validation"``)."""
    if step not in _STEP_FUNCTIONS:
        raise ValueError(f"step must be one of {list(STEPS)}, got {step!r}")
    if not 0 < caution <= 1:
        raise ValueError(f"caution must be in (0, 1], got {caution!r}")
    prog = StepProgramme(config, step, on_segment, caution=caution, valve=valve, plan=plan)
    return prog, _STEP_FUNCTIONS[step](prog)


class StepRunner:
    """Drives one step sample by sample: limits first, then the programme's command.

    :meth:`on_sample` returns the voltage to send, or raises :class:`AbortRun`
    (after recording an ``abort`` segment) on a breach of the limits, or on one
    it predicts (see the module docstring); the caller then writes the safe
    voltage. :attr:`done` turns true when the programme has finished; its
    command is then the safe voltage.
    """

    def __init__(self, config: CommissioningConfig, step: str,
                 on_segment: Callable[[Segment], None] | None = None, safe_voltage_v: float = 0.0,
                 caution: float = 1.0, valve: ValveEstimate | None = None, predict: bool = True,
                 plan: ProgrammePlan | None = None, replay: bool = False, loop_state: dict | None = None) -> None:
        self.config = config
        self.prog, self._gen = make_step(config, step, on_segment, caution, valve, plan)
        self.prog.predict, self.prog.replay, self.prog.loop_state = predict, replay, loop_state
        self.safe_voltage_v = safe_voltage_v
        self.done = False
        next(self._gen)  # to the programme's first yield: it waits for the first sample
        self._y_filtered = math.nan
        self._t_prev = math.nan
        self._p_prev = (math.nan, math.nan)
        self._p_rate = (0.0, 0.0)
        self._accel = 0.0
        self.worst_latency_s = LATENCY_FLOOR_S
        self._start_band: tuple[float, float] | None = None
        self._rested = False
        g = config.geometry
        self._braking_m_per_s2 = BRAKING_FORCE_FRACTION * largest_holding_force_n(g) / g.moving_mass_kg

    def _check(self, s: Sample) -> None:
        lim, prog = self.config.limits, self.prog
        values = (s.y_m, s.p_p_pa, s.p_n_pa)
        if not all(math.isfinite(v) for v in values):
            raise AbortRun(f"a non-finite reading at sample {s.seq}: y {s.y_m}, p_P {s.p_p_pa}, p_N {s.p_n_pa}")
        if math.isfinite(self._t_prev) and s.t_s > self._t_prev:
            dt = s.t_s - self._t_prev
            self.worst_latency_s = max(self.worst_latency_s, dt)
            y_prev, v_prev = self._y_filtered, prog.velocity_m_per_s
            self._y_filtered += (s.y_m - self._y_filtered) * min(1.0, dt / VELOCITY_FILTER_TAU_S)
            prog.velocity_m_per_s = (self._y_filtered - y_prev) / dt
            self._accel += ((prog.velocity_m_per_s - v_prev) / dt - self._accel) * min(1.0, dt / 0.02)
            self._p_rate = tuple(r + ((p - q) / dt - r) * min(1.0, dt / 0.01)
                                 for r, p, q in zip(self._p_rate, (s.p_p_pa, s.p_n_pa), self._p_prev))
        elif not math.isfinite(self._t_prev):
            self._y_filtered = s.y_m
        if prog.settling:
            # the programme holds the safe voltage until the carriage rests: an abort would hold
            # the same voltage, so the motion's limits wait for the rest (the readings' do not)
            self._t_prev = s.t_s
            self._p_prev = (s.p_p_pa, s.p_n_pa)
            self._check_pressures(s)
            return
        if not self._rested:
            self._rested = True
            slo, shi = lim.soft_stroke_m
            if not slo <= s.y_m <= shi:
                # A rig left at the safe voltage rests where the air took it, often against a
                # stop: from there to the soft stroke is allowed too, until it is back inside.
                tol = lim.end_stop_tolerance_m
                self._start_band = (s.y_m - tol, slo) if s.y_m < slo else (shi, s.y_m + tol)
        if self._start_band is not None and lim.soft_stroke_m[0] <= s.y_m <= lim.soft_stroke_m[1]:
            self._start_band = None
        self._t_prev = s.t_s
        self._p_prev = (s.p_p_pa, s.p_n_pa)
        lo, hi = prog.allowed_stroke_m
        band = self._start_band
        if not (lo <= s.y_m <= hi or (band is not None and band[0] <= s.y_m <= band[1])):
            raise AbortRun(f"position {s.y_m:+.4f} m outside the allowed stroke [{lo:+.4f}, {hi:+.4f}] m "
                           f"(limits.soft_stroke_m, or the end stop being approached)")
        if prog.held_at_stop and abs(s.y_m - prog.stop_position_m(prog.held_at_stop)) > lim.end_stop_tolerance_m:
            raise AbortRun(f"the carriage left the {'+' if prog.held_at_stop > 0 else '-'}y end stop: at "
                           f"{s.y_m:+.4f} m, more than limits.end_stop_tolerance_m = {lim.end_stop_tolerance_m} m "
                           "from it")
        v = prog.velocity_m_per_s
        if abs(v) > lim.max_speed_m_per_s:
            raise AbortRun(f"speed {v:+.3f} m/s above limits.max_speed_m_per_s = {lim.max_speed_m_per_s}")
        self._check_pressures(s)
        if prog.predict:
            self._predict(s, v, band)

    def _check_pressures(self, s: Sample) -> None:
        plo, phi = self.config.limits.pressure_range_pa
        for name, p in (("p_P", s.p_p_pa), ("p_N", s.p_n_pa)):
            if not plo <= p <= phi:
                raise AbortRun(f"{name} = {p:.6g} Pa outside limits.pressure_range_pa = [{plo:.6g}, {phi:.6g}] Pa")

    def _predict(self, s: Sample, v: float, band: tuple[float, float] | None) -> None:
        """Abort before a breach: where the carriage, the speed and the pressures are in a latency and
        a braking distance (see the module docstring)."""
        lim, prog = self.config.limits, self.prog
        lat = 2.0 * self.worst_latency_s
        # a latency far above the period is a stall of the chain, which the operator must hear of
        stall = (f"; the worst gap between two samples was {1e3 * self.worst_latency_s:.0f} ms: run on a quieter "
                 "machine, the chain at a real-time priority") if self.worst_latency_s > STALL_NOTE_S else ""
        lo, hi = prog.allowed_stroke_m
        stopping = v * lat + math.copysign(v * v / (2.0 * self._braking_m_per_s2), v)
        # the end stops stop the carriage: nothing is ahead beyond them (a reading there is a breach)
        ahead = min(max(s.y_m + stopping, prog.stop_position_m(-1)), prog.stop_position_m(1))
        if band is not None:
            lo, hi = min(lo, band[0]), max(hi, band[1])
        if not prog.held_at_stop and not lo <= ahead <= hi:
            raise AbortRun(f"stopped before the stroke limit: at {s.y_m:+.4f} m and {v:+.3f} m/s the carriage "
                           f"would reach {ahead:+.4f} m (latency {lat * 1e3:.1f} ms, braking "
                           f"{self._braking_m_per_s2:.2f} m/s^2), outside [{lo:+.4f}, {hi:+.4f}] m{stall}")
        v_ahead = v + self._accel * lat
        if abs(v_ahead) > lim.max_speed_m_per_s:
            raise AbortRun(f"stopped before the speed limit: {v:+.3f} m/s accelerating at {self._accel:+.2f} m/s^2 "
                           f"would reach {v_ahead:+.3f} m/s within {lat * 1e3:.1f} ms, above "
                           f"limits.max_speed_m_per_s = {lim.max_speed_m_per_s}{stall}")
        plo, phi = lim.pressure_range_pa
        g = self.config.geometry
        for name, p, rate in (("p_P", s.p_p_pa, self._p_rate[0]), ("p_N", s.p_n_pa, self._p_rate[1])):
            # the valve alone cannot take a chamber beyond exhaust or supply: only motion can
            ahead = min(max(p + rate * lat, min(p, g.exhaust_pressure_pa)), max(p, g.supply_pressure_pa))
            if not plo <= ahead <= phi:
                raise AbortRun(f"stopped before the pressure limit: {name} = {p:.6g} Pa changing at {rate:.3g} Pa/s "
                               f"would leave limits.pressure_range_pa = [{plo:.6g}, {phi:.6g}] Pa within "
                               f"{lat * 1e3:.1f} ms{stall}")

    def on_sample(self, s: Sample) -> float:
        if self.done:
            return self.safe_voltage_v
        try:
            self._check(s)
            self.prog.last = s
            u = self._gen.send(s)
        except StopIteration:
            self.done = True
            return self.safe_voltage_v
        except AbortRun as error:
            self.prog.abort(s, str(error))
            self.done = True
            raise
        return u

    def abort(self, reason: str) -> None:
        """Stop from outside (Ctrl-C, a lost link): records the ``abort`` segment."""
        if not self.done:
            self.prog.abort(None, reason)
            self.done = True


def run_on_simulator(config: CommissioningConfig, step: str, simulator, max_s: float = 1800.0,
                     delay_samples: int = 1, caution: float = 1.0, valve: ValveEstimate | None = None,
                     predict: bool = True, io=None, plan: ProgrammePlan | None = None, replay: bool = False,
                     loop_state: dict | None = None):
    """Drive one step against a :class:`~pybench.rig.simulator.RigSimulator` directly, no transport.

    The command answering sample k is applied from sample k + ``delay_samples`` on
    (0: over the period that ends at sample k + 1, as the lockstep chain does; 1:
    a sample of transport delay, as the real-time chain has). ``io`` (a
    :class:`pybench.commissioning.inprocess.ChainIO`) passes the readings and the
    command through the chain's register conversions and sample clock, so that a
    run equals the lockstep chain's bit for bit. Returns ``(samples, commands,
    segments, abort_reason)`` with samples and commands as arrays (t, seq, y, p_P,
    p_N) and (seq, u).
    """
    runner = StepRunner(config, step, caution=caution, valve=valve, predict=predict, plan=plan, replay=replay,
                        loop_state=loop_state)
    dt = simulator.rig.sampling.period_s
    pending = deque([0.0] * delay_samples)
    rows, cmds = [], []
    reading = simulator.sample
    seq, reason = 0, ""
    while seq * dt < max_s:
        seq += 1
        if io is None:
            sample = Sample(reading.t_s, seq, reading.position_m, reading.pressure_p_pa, reading.pressure_n_pa)
        else:
            sample = io.sample(reading, seq)
        rows.append((sample.t_s, seq, sample.y_m, sample.p_p_pa, sample.p_n_pa))
        try:
            u = runner.on_sample(sample)
        except AbortRun as error:
            reason = str(error)
            u = runner.safe_voltage_v
        cmds.append((seq, u))
        if runner.done:
            break
        pending.append(u if io is None else io.valve(u))
        _, reading = simulator.advance(pending.popleft(), dt)
    return np.array(rows), np.array(cmds), runner.prog.segments, reason


# A probe's record in a log, read back (the validation replay's loop).
def valve_from_segments(segments) -> ValveEstimate | None:
    """The ValveEstimate of a step's ``probe`` segment, or None when it has none."""
    for seg in segments:
        if seg.kind == "probe" and seg.detail:
            return ValveEstimate(**json.loads(seg.detail)["valve"])
    return None


def plan_from_segments(segments) -> ProgrammePlan | None:
    """The ProgrammePlan a step ran with (its ``probe`` segment), or None."""
    for seg in segments:
        if seg.kind == "probe" and seg.detail:
            raw = json.loads(seg.detail)["plan"]
            return ProgrammePlan(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()})
    return None

