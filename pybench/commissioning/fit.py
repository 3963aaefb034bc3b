"""Identification from the commissioning logs (``python -m pybench identify --from-log LOG...``).

Flow characteristics (step a): :mod:`pybench.commissioning.valve_fit` bins the
flows measured at the end stops, with their uncertainty, fits an ISO 6358 valve
(with 95 % intervals) to them, and takes the control model's phi, psi(+), psi(-)
from that valve (the bins' own polynomials are fitted too, and reported).

Segments the valve did not see as logged are left out of every fit, and
counted (:meth:`StepData.quality`): those during which the driver's command
watchdog held the safe voltage (the bench was late; ``hwio_status_t`` in the
log gives those times, on the sample clock), those with a stall (samples more
than ``MAX_STALL_S`` apart), and those where more than ``MAX_LATE_FRACTION``
of the commands reached the logger after the next sample did (the driver read
again before the command came: the valve held the previous one over a period).

Friction (step b)
    On each cruise (constant reference velocity), after its first quarter
    (at least 0.15 s), a quadratic fit of position gives the mean velocity v
    and acceleration a; the force balance (eq. 32) gives the friction::

        F_f(v) = mean(S_P p_P - S_N p_N - (S_P - S_N) P_E) - M a

    and ``F_f(v) = sgn(v) [F_c + (F_s - F_c) exp(-(v / v_s)^2)] + b_v v`` is
    fitted over every steady cruise (both directions pooled: the model is
    symmetric, the per-direction residuals are reported). A cruise that stuck
    and slipped (its velocity's spread over a quarter of its mean), or ran a
    quarter off its reference, is left out and counted. Without steady cruises slower than 30 mm/s in both directions the
    Stribeck terms are not identifiable: they are fixed at none and the report
    says the peak was not observable.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from pybench.commissioning.config import CommissioningConfig, Geometry, parse_commissioning
from pybench.commissioning.programme import Segment
from pybench.commissioning.valve_fit import (BIN_PA, FlowPoints, ValveFit, coverage, errors_against,
                                             fit_iso6358_valve, fit_valve_by_direction, fit_valve_polynomials,
                                             flow_points, valve_control_model, valve_intervals)
from pybench.rig.identify import (WORKING_RANGE_MARGIN_PA, IdentifiedValveModel, StaticCharacteristics,
                                  render_model_block, write_model_block)
from pybench.rig.rig_config import RigConfig, ValveParameters

__all__ = [
    "FlowPoints",
    "FrictionEstimate",
    "FrictionPoints",
    "Identification",
    "StepData",
    "errors_against",
    "fit_friction",
    "flow_points",
    "friction_points",
    "identified_rig",
    "identify",
    "print_identification",
    "load_step_logs",
    "rig_toml",
    "write_identification",
    "step_data_from_arrays",
]

STRIBECK_SPEED_M_PER_S = 0.03  # m/s: without steady cruises slower than this, no Stribeck terms
STRIBECK_CRUISES = 3  # steady cruises below that speed, in each direction, for the Stribeck terms
CRUISE_SKIP_FRACTION = 0.25
STEADY_SPREAD = 0.25  # a cruise whose velocity spreads more than this fraction of its mean stuck and slipped
SPEED_TOLERANCE = 0.25  # ...and one more than this off its reference speed was not the cruise planned
SPREAD_WINDOW = 51  # samples: the local quadratic the velocity's spread is measured with
CRUISE_SKIP_MIN_S = 0.15
WATCHDOG_LEAD_S = 0.019  # s: commands were missing for the 20 periods before the driver's watchdog tripped
MAX_STALL_S = 0.0035  # s: samples further apart are a stall (the fit's resampling bridges 2.5 periods)
MAX_LATE_FRACTION = 0.02  # a segment whose commands came after the next read this often is left out


@dataclass(frozen=True)
class StepData:
    """One step's samples, commands and segments, and the commissioning file it ran with.

    Arrays: ``t_s``, ``seq``, ``y_m``, ``p_p_pa``, ``p_n_pa`` per sample (sorted by seq);
    ``u_v`` the command that answered each sample (NaN where none was logged).
    """

    step: str
    config: CommissioningConfig
    t_s: np.ndarray
    seq: np.ndarray
    y_m: np.ndarray
    p_p_pa: np.ndarray
    p_n_pa: np.ndarray
    u_v: np.ndarray
    segments: tuple[Segment, ...]
    source: str = ""
    #: (start, end) times, s, while the driver's command watchdog held the safe voltage: the
    #: valve did not get the bench's command, so segments that overlap them are not used.
    watchdog_intervals: tuple[tuple[float, float], ...] = ()
    #: per sample, s: when the logger got the command answering it, less when it got the next
    #: sample; > 0: the driver read the next sample before the command came, so the valve held
    #: the previous command over that period (never in lockstep, where the read waits for the
    #: answer). NaN where either is missing, or for data that did not go through a log.
    command_delay_s: np.ndarray | None = None

    def problem(self, seg: Segment) -> str:
        """Why the valve did not get what the log says over ``seg``, or "" (see the module docstring)."""
        if any(a - WATCHDOG_LEAD_S < seg.last_t_s and seg.first_t_s <= b for a, b in self.watchdog_intervals):
            return "the driver's command watchdog held the safe voltage"
        idx = self.indices(seg)
        if idx.size > 1:
            stall = float(np.max(np.diff(self.t_s[idx])))
            if stall > MAX_STALL_S:
                return f"a stall: no sample for {1e3 * stall:.1f} ms"
        if self.command_delay_s is not None and idx.size:
            delay = self.command_delay_s[idx]
            late = int(np.sum(delay > 0.0))
            if late > MAX_LATE_FRACTION * idx.size:
                return (f"{late} of {idx.size} commands reached the driver after its next read (the valve held "
                        f"the previous command; the worst {1e3 * float(np.nanmax(delay)):.1f} ms after it)")
        return ""

    def usable(self, seg: Segment) -> bool:
        """The valve got what the log says over ``seg``: :meth:`problem` finds nothing."""
        return not self.problem(seg)

    def dropped(self, kinds: tuple[str, ...]) -> list[dict]:
        """The segments of ``kinds`` that are not usable, each with its time and reason."""
        return [{"kind": seg.kind, "first_t_s": seg.first_t_s, "u_v": seg.u_v, "reason": reason}
                for seg in self.segments if seg.kind in kinds and (reason := self.problem(seg))]

    def count(self, kinds: tuple[str, ...]) -> int:
        return sum(seg.kind in kinds for seg in self.segments)

    def indices(self, seg: Segment, skip_s: float = 0.0) -> np.ndarray:
        """Indices of the samples of ``seg`` after its first ``skip_s`` seconds."""
        inside = (self.seq >= seg.first_seq) & (self.seq <= seg.last_seq)
        return np.flatnonzero(inside & (self.t_s >= seg.first_t_s + skip_s))


def step_data_from_arrays(step: str, config: CommissioningConfig, rows: np.ndarray, commands: np.ndarray,
                          segments, source: str = "") -> StepData:
    """StepData from ``run_on_simulator``-like arrays: rows (t, seq, y, p_P, p_N), commands (seq, u)."""
    order = np.argsort(rows[:, 1], kind="stable")
    rows = rows[order]
    seq = rows[:, 1].astype(np.int64)
    u = np.full(seq.size, np.nan)
    if commands.size:
        pos = np.searchsorted(seq, commands[:, 0].astype(np.int64))
        ok = (pos < seq.size) & (seq[np.minimum(pos, seq.size - 1)] == commands[:, 0].astype(np.int64))
        u[pos[ok]] = commands[ok, 1]
    return StepData(step, config, rows[:, 0], seq, rows[:, 2], rows[:, 3], rows[:, 4], u, tuple(segments), source)


def load_step_logs(paths) -> dict[str, StepData]:
    """Read commissioning logs (one per step) into :class:`StepData`, keyed by step.

    Raises
    ------
    ValueError
        If a log has no ``commission_setup_t`` (not a commissioning log), or two logs hold the same step.
    """
    import lcm

    from pybench.commissioning.chain import SEGMENT_CHANNEL, SETUP_CHANNEL
    from pybench.hil.lcm_link import import_lcmtypes

    types = import_lcmtypes()
    out: dict[str, StepData] = {}
    for path in paths:
        setup, segments, rows, commands, watchdog = None, [], [], [], []
        received: dict[int, int] = {}  # seq -> the logger's receipt time, us
        answered: dict[int, float] = {}  # seq -> its first command's receipt, s
        log = lcm.EventLog(str(path), "r")
        for event in log:
            ch = event.channel
            if ch.endswith(SETUP_CHANNEL):
                setup = types.commission_setup_t.decode(event.data)
            elif ch.endswith(SEGMENT_CHANNEL):
                m = types.commission_segment_t.decode(event.data)
                segments.append(Segment(m.step, m.kind, m.first_sensor_seq, m.last_sensor_seq,
                                        m.first_sensor_utime * 1e-6, m.last_sensor_utime * 1e-6, m.u_v, m.end_stop,
                                        m.velocity_m_s, m.ended_by, m.detail))
            elif ch.endswith("AMSMC_SENSOR"):
                m = types.sensor_t.decode(event.data)
                rows.append((m.utime * 1e-6, m.seq, m.position_m, m.pressure_p_pa, m.pressure_n_pa))
                received[m.seq] = event.timestamp
            elif ch.endswith("AMSMC_HWIO_STATUS"):
                try:
                    m = types.hwio_status_t.decode(event.data)
                except ValueError:
                    continue
                watchdog.append((m.utime * 1e-6, bool(m.watchdog_active)))
            elif ch.endswith("AMSMC_COMMAND"):
                try:
                    m = types.command_t.decode(event.data)
                except ValueError:
                    continue
                commands.append((m.sensor_seq, m.u_v))
                if m.sensor_seq not in answered:
                    answered[m.sensor_seq] = event.timestamp * 1e-6
        log.close()
        if setup is None:
            raise ValueError(f"{path}: no commission_setup_t on *{SETUP_CHANNEL}: not a commissioning log")
        if setup.step in out:
            raise ValueError(f"{path}: a second log of step {setup.step!r} (the first: {out[setup.step].source})")
        config = parse_commissioning(setup.commissioning_toml, f"{path} ({setup.source_path})")
        _, uniq = np.unique(np.array([r[1] for r in rows], dtype=np.int64), return_index=True)
        rows_arr = np.array(rows, dtype=float)[uniq] if rows else np.zeros((0, 5))
        data = step_data_from_arrays(setup.step, config, rows_arr, np.array(commands, dtype=float).reshape(-1, 2),
                                     segments, str(path))
        # the command answering sample k against the next sample's receipt (NaN for the last)
        delay = np.array([answered.get(int(k), math.nan) - received.get(int(k) + 1, math.nan) * 1e-6
                          for k in data.seq])
        out[setup.step] = dataclasses.replace(data, watchdog_intervals=_watchdog_intervals(watchdog),
                                              command_delay_s=delay)
    return out


def _watchdog_intervals(statuses: list[tuple[float, bool]]) -> tuple[tuple[float, float], ...]:
    """From (driver time, watchdog active) of each hwio_status_t: the intervals it was active.

    The driver publishes at once when the watchdog changes, so the edges are the change times
    (its clock is the sensor_t clock).
    """
    intervals, start = [], None
    for t, active in sorted(statuses):
        if active and start is None:
            start = t
        elif not active and start is not None:
            intervals.append((start, t))
            start = None
    if start is not None:
        intervals.append((start, math.inf))
    return tuple(intervals)


# ---------------------------------------------------------------------------
# (b) friction
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FrictionPoints:
    """Per cruise: the reference velocity and the mean one (m/s), the friction force (N), the velocity's
    spread about its mean (m/s, RMS below ~10 Hz), and whether it was steady enough to count (see
    :func:`friction_points`)."""

    target_m_per_s: np.ndarray
    v_m_per_s: np.ndarray
    force_n: np.ndarray
    spread_m_per_s: np.ndarray
    steady: np.ndarray

    def select(self, mask) -> FrictionPoints:
        return FrictionPoints(*(getattr(self, f.name)[mask] for f in dataclasses.fields(self)))


@dataclass(frozen=True)
class FrictionEstimate:
    """``F_f(v) = sgn(v) [F_c + (F_s - F_c) exp(-(v/v_s)^2)] + b_v v`` and how well it fits (N).

    ``stribeck_observable``: enough steady cruises below ``STRIBECK_SPEED_M_PER_S`` in
    both directions (and above twice it) for a peak there to be seen and told from
    the viscous slope; otherwise the Stribeck terms are fixed at none and the report
    says so. ``slowest_steady_m_per_s`` is the slowest steady cruise's speed;
    ``unsteady`` the cruises left out (stick-slip); ``coulomb_jackknife_n`` and
    ``viscous_jackknife_n_s_per_m`` the largest moves of each estimate with one steady
    cruise left out; ``speed_span`` the fastest steady speed over the slowest.
    """

    coulomb_friction_n: float
    viscous_friction_n_s_per_m: float
    stribeck_peak_ratio: float
    stribeck_velocity_m_per_s: float
    rms_residual_n: float
    rms_residual_pos_n: float
    rms_residual_neg_n: float
    cruises: int
    stribeck_observable: bool = False
    slowest_steady_m_per_s: float = math.nan
    unsteady: int = 0
    worst_speed_error: float = math.nan
    coulomb_jackknife_n: float = math.nan
    viscous_jackknife_n_s_per_m: float = math.nan
    speed_span: float = math.nan

    def force_n(self, v):
        v = np.asarray(v, float)
        excess = (self.stribeck_peak_ratio - 1.0) * self.coulomb_friction_n
        return np.sign(v) * (self.coulomb_friction_n + excess * np.exp(-(v / self.stribeck_velocity_m_per_s) ** 2)) \
            + self.viscous_friction_n_s_per_m * v


def friction_points(data: StepData) -> FrictionPoints:
    """One friction measurement per usable cruise segment of a ``friction`` log.

    A cruise is steady when the velocity's spread about its mean is under
    ``STEADY_SPREAD`` of the mean (a carriage that sticks and slips averages
    static and sliding friction, which is neither) and its mean within
    ``SPEED_TOLERANCE`` of its reference (a loop that overshot its speed by a
    third carried a force of acceleration the quadratic does not see: 5 N,
    and 47 % of the viscous term). How far the steady cruises' speeds are from
    their references is reported (``worst_speed_error``).
    """
    g = data.config.geometry
    rows = []
    for seg in data.segments:
        if seg.kind != "cruise" or not data.usable(seg):
            continue
        duration = seg.last_t_s - seg.first_t_s
        idx = data.indices(seg, max(CRUISE_SKIP_MIN_S, CRUISE_SKIP_FRACTION * duration))
        if idx.size < 100:
            continue
        t = data.t_s[idx] - data.t_s[idx].mean()
        c2, c1, c0 = np.polyfit(t, data.y_m[idx], 2)
        residual = data.y_m[idx] - np.polyval([c2, c1, c0], t)
        force = g.pneumatic_force_n(data.p_p_pa[idx], data.p_n_pa[idx]).mean()
        # the velocity's wander about the cruise's mean, below ~10 Hz: a local quadratic over 51 ms
        # (the position's quantization, a few mm/s in a 1 ms difference, is then 0.1 mm/s)
        window = min(SPREAD_WINDOW, idx.size // 2 * 2 - 1)
        wander = savgol_filter(residual, window, 2, deriv=1, delta=float(np.median(np.diff(data.t_s[idx]))))
        spread = float(np.sqrt(np.mean(wander**2)))
        target = seg.velocity_m_per_s
        steady = spread < STEADY_SPREAD * abs(c1) and (
            not math.isfinite(target) or abs(c1 / target - 1.0) <= SPEED_TOLERANCE)
        rows.append((target, c1, force - g.moving_mass_kg * 2 * c2, spread, steady))
    arr = np.array(rows, dtype=float).reshape(-1, 5)
    return FrictionPoints(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4].astype(bool))


def friction_structure(v: np.ndarray, f: np.ndarray) -> tuple[str, tuple[float, float, float, float]]:
    """Which friction model the steady cruises at velocities ``v`` with friction ``f`` pin down, and
    its fit (:func:`_fit_friction_model`'s, made once here).

    ``"stribeck"``: STRIBECK_CRUISES cruises under STRIBECK_SPEED_M_PER_S in each direction,
    and two (over both directions: the model is symmetric) beyond twice the fitted peak's
    speed v_s, where the peak has fallen to 2 % of itself, so that they give the viscous
    slope; ``"fast-linear"``: Coulomb and viscous alone from the cruises above twice
    STRIBECK_SPEED_M_PER_S, where each direction has two; else ``"linear"``: Coulomb and
    viscous from every cruise.
    """
    sign, speed = np.sign(v), np.abs(v)
    slow = speed < STRIBECK_SPEED_M_PER_S
    if all(np.sum(slow & (sign == d)) >= STRIBECK_CRUISES for d in (1, -1)):
        fit = _fit_friction_model(v, f, "stribeck")
        if np.sum(speed > 2 * fit[2]) >= 2:
            return "stribeck", fit
    fast = speed > 2 * STRIBECK_SPEED_M_PER_S
    structure = "fast-linear" if all(np.sum(fast & (sign == d)) >= 2 for d in (1, -1)) else "linear"
    return structure, _fit_friction_model(v, f, structure)


def _fit_friction_model(v: np.ndarray, f: np.ndarray, structure: str) -> tuple[float, float, float, float]:
    """(F_c, F_s - F_c, v_s, b_v) over cruises at velocities ``v`` with friction ``f``, in the
    model ``structure`` (:func:`friction_structure`), which the jackknife keeps for every
    cruise it leaves out: it measures how well the cruises pin the parameters, not whether
    leaving one out changes the model."""
    sign = np.sign(v)
    speed = np.abs(v)
    linear = np.ones_like(v, bool)
    if structure == "fast-linear":
        linear = speed > 2 * STRIBECK_SPEED_M_PER_S
    elif structure == "stribeck":
        linear = speed >= STRIBECK_SPEED_M_PER_S
        if np.sum(linear) < 2 or np.unique(np.round(v[linear], 12)).size < 2:
            linear = np.ones_like(v, bool)
    design = np.column_stack([sign[linear], v[linear]])
    (fc0, bv0), *_ = np.linalg.lstsq(design, f[linear], rcond=None)
    if structure != "stribeck":
        return max(fc0, 0.0), 0.0, 0.01, max(bv0, 0.0)

    def residuals(x):
        fc, excess, vs, bv = x
        return sign * (fc + excess * np.exp(-(v / vs) ** 2)) + bv * v - f

    # v_s no lower than half the slowest cruise: a peak confined below every measured
    # speed is not seen by the data, and would be anything; and no higher than the slow
    # cruises' bound, so that the peak cannot stand in for the viscous slope.
    vs_min = min(0.5 * float(np.min(speed)), 0.5 * STRIBECK_SPEED_M_PER_S)
    start = [max(fc0, 0.0), 0.1 * max(fc0, 1.0), float(np.clip(2 * vs_min, vs_min, STRIBECK_SPEED_M_PER_S)),
             max(bv0, 0.0)]
    fit = least_squares(residuals, start, bounds=([0.0, 0.0, vs_min, 0.0], [np.inf, np.inf, STRIBECK_SPEED_M_PER_S,
                                                                           np.inf]))
    fc, excess, vs, bv = fit.x
    return float(fc), float(excess), float(vs), float(bv)


def fit_friction(points: FrictionPoints) -> FrictionEstimate:
    """Least squares of the friction model over the steady cruises (see :func:`_fit_friction_model`),
    and a jackknife over them (each steady cruise left out in turn) for the spread of F_c and b_v."""
    steady = points.select(points.steady)
    v, f = steady.v_m_per_s, steady.force_n
    if v.size < 2 or not (np.any(v > 0) and np.any(v < 0)):
        raise ValueError(f"the friction log needs steady cruises in both directions, got {v.size} at "
                         f"{np.round(v, 4).tolist()} m/s ({int((~points.steady).sum())} more stuck and slipped)")
    structure, (fc, excess, vs, bv) = friction_structure(v, f)
    observable = structure == "stribeck"
    ratio = 1.0 + excess / fc if fc > 0 else 1.0
    finite = np.isfinite(steady.target_m_per_s)
    worst = float(np.max(np.abs(steady.v_m_per_s[finite] / steady.target_m_per_s[finite] - 1.0))) \
        if finite.any() else math.nan
    # jackknife: the largest move of each estimate when one cruise is left out
    moves = []
    for k in range(v.size):
        keep = np.arange(v.size) != k
        if not (np.any(v[keep] > 0) and np.any(v[keep] < 0)):
            continue
        fck, _, _, bvk = _fit_friction_model(v[keep], f[keep], structure)
        moves.append((abs(fck - fc), abs(bvk - bv)))
    spread = np.max(np.array(moves), axis=0) if moves else np.array([math.inf, math.inf])
    est = FrictionEstimate(float(fc), float(bv), float(ratio), float(vs), 0.0, 0.0, 0.0, int(v.size), observable,
                           float(np.min(np.abs(v))), int((~points.steady).sum()), worst,
                           float(spread[0]), float(spread[1]), float(np.max(np.abs(v)) / np.min(np.abs(v))))
    r = est.force_n(v) - f

    def rms(mask) -> float:
        return float(np.sqrt(np.mean(r[mask] ** 2))) if mask.any() else math.nan

    return dataclasses.replace(est, rms_residual_n=rms(np.ones_like(v, bool)), rms_residual_pos_n=rms(v > 0),
                               rms_residual_neg_n=rms(v < 0))


# ---------------------------------------------------------------------------
# Outputs: the rig file for the simulator, the [model] block
# ---------------------------------------------------------------------------
def identified_rig(geometry: Geometry, valve: ValveParameters, friction: FrictionEstimate,
                   sampling_period_s: float = 1e-3) -> RigConfig:
    """A simulator rig from the measured geometry and the identified valve and friction.

    End stops, the friction's tanh smoothing and the sensors are not identified:
    the reference rig's contact values, 1 mm/s, and noise-free 16-bit sensors
    over the stroke and 0..1.05 P_S (the rig file says so).
    """
    half = geometry.half_stroke_m
    mapping = {
        "mechanics": {
            "mass_kg": geometry.moving_mass_kg, "stroke_m": geometry.stroke_m,
            "piston_area_p_m2": geometry.area_p_m2, "piston_area_n_m2": geometry.area_n_m2,
            "dead_volume_p_m3": geometry.dead_volume_p_m3, "dead_volume_n_m3": geometry.dead_volume_n_m3,
            "viscous_friction_n_s_per_m": friction.viscous_friction_n_s_per_m,
            "coulomb_friction_n": friction.coulomb_friction_n, "coulomb_smoothing_m_per_s": 1e-3,
            "stribeck_peak_ratio": friction.stribeck_peak_ratio,
            "stribeck_velocity_m_per_s": friction.stribeck_velocity_m_per_s,
            "end_stop_stiffness_n_per_m": 1e7, "end_stop_damping_n_s_per_m": 2e4, "end_stop_damping_depth_m": 1e-4,
        },
        "gas": {"polytropic_k": geometry.polytropic_k, "gas_constant_j_per_kg_k": geometry.gas_constant_j_per_kg_k,
                "temperature_k": geometry.temperature_k, "supply_pressure_pa": geometry.supply_pressure_pa,
                "exhaust_pressure_pa": geometry.exhaust_pressure_pa},
        "valve": dataclasses.asdict(valve),
        "sensors": {
            "position": {"range_m": (-half, half), "bits": 16, "noise_sigma_m": 0.0, "delay_samples": 0},
            "pressure": {"range_pa": (0.0, 1.05 * geometry.supply_pressure_pa), "bits": 16, "noise_sigma_pa": 0.0,
                         "delay_samples": 0},
        },
        "sampling": {"period_s": sampling_period_s},
    }
    return RigConfig.from_mapping(mapping)


def rig_toml(rig: RigConfig, header: str) -> str:
    """The rig as a TOML file that :func:`pybench.rig.rig_config.load_rig_config` reads back."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else repr(v)

    def table(name: str, mapping: dict) -> None:
        scalars = {k: v for k, v in mapping.items() if not isinstance(v, dict) and v is not None}
        if scalars:
            lines.append("")
            lines.append(f"[{name}]")
            lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in mapping.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for name, mapping in rig.to_mapping().items():
        table(name, mapping)
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Identification:
    """Everything ``identify --from-log`` found."""

    config: CommissioningConfig
    model: IdentifiedValveModel
    valve_fit: ValveFit
    friction: FrictionEstimate
    rig: RigConfig
    flow: FlowPoints
    friction_data: FrictionPoints
    coverage: dict
    valve_directions: dict
    working_range_pa: tuple[float, float]
    #: phi, psi(+), psi(-) fitted to the bins alone (:func:`fit_valve_polynomials`): reported beside
    #: the model that ships, which is the ISO valve's (``model``)
    data_model: IdentifiedValveModel

    @property
    def valve(self) -> ValveParameters:
        return self.valve_fit.valve

    def summary(self) -> dict:
        e = self.model.errors
        fit = self.valve_fit
        d = self.data_model.errors
        return {
            "phi_fit_error": e.phi, "psi_pos_fit_error": e.psi_pos, "psi_neg_fit_error": e.psi_neg,
            "data_polynomials_fit_error": {"phi": d.phi, "psi_pos": d.psi_pos, "psi_neg": d.psi_neg},
            "flow_bins": int(self.flow.u_v.size),
            "flow_levels_v": sorted(float(u) for u in np.unique(np.abs(self.flow.u_v)) if u > 0),
            "coulomb_friction_n": self.friction.coulomb_friction_n,
            "viscous_friction_n_s_per_m": self.friction.viscous_friction_n_s_per_m,
            "stribeck_peak_ratio": self.friction.stribeck_peak_ratio,
            "stribeck_velocity_m_per_s": self.friction.stribeck_velocity_m_per_s,
            "friction_rms_residual_n": self.friction.rms_residual_n,
            "friction_cruises": self.friction.cruises,
            "valve_sonic_conductance_max_m3_per_s_pa": self.valve.sonic_conductance_max_m3_per_s_pa,
            "valve_leak_fraction": self.valve.leak_fraction,
            "valve_critical_ratio": self.valve.critical_ratio,
            "valve_fit_bins": fit.bins,
            "valve_at_bound": list(fit.at_bound),
            "valve_intervals": {k: list(v) for k, v in (fit.intervals or {}).items()},
            "valve_by_direction": self.valve_directions,
            "coverage": self.coverage,
            "working_range_pa": list(self.working_range_pa),
        }


def identify(steps: dict[str, StepData], intervals: bool = True) -> Identification:
    """Fit the control model, the simulator's valve and the friction from the flow and friction steps.

    ``intervals``: bootstrap the ISO valve's 95 % intervals (a few seconds; the gates need them).
    """
    for needed in ("flow", "friction"):
        if needed not in steps:
            raise ValueError(f"no {needed!r} log among the logs given (have {sorted(steps)})")
    config = steps["flow"].config
    g = config.geometry
    working = (g.exhaust_pressure_pa + WORKING_RANGE_MARGIN_PA, g.supply_pressure_pa - WORKING_RANGE_MARGIN_PA)
    points = flow_points(steps["flow"])
    data_model = fit_valve_polynomials(points, working)
    valve = fit_iso6358_valve(points, g)
    if intervals:
        valve = valve_intervals(points, g, valve)
    model = valve_control_model(valve.valve, g, points, working)
    fpoints = friction_points(steps["friction"])
    friction = fit_friction(fpoints)
    rig = identified_rig(g, valve.valve, friction)
    return Identification(config, model, valve, friction, rig, points, fpoints, coverage(points, working),
                          fit_valve_by_direction(points, g), working, data_model)


def _provenance(ident: Identification) -> str:
    n_u = np.unique(ident.flow.u_v).size
    v = ident.valve
    return (f"# the ISO 6358 valve fitted to the commissioning logs (C_max {v.sonic_conductance_max_m3_per_s_pa:.4g} "
            f"m^3/(s Pa), b {v.critical_ratio:.3f}, leakage {v.leak_fraction:.4f}; flow steps at both end stops, "
            f"{n_u} inputs, {ident.flow.u_v.size} bins of {BIN_PA / 1e3:g} kPa, q = V/(kRT) dp/dt).")


def write_identification(ident: Identification, controller_path, rig_path=None, sources=(),
                         header: str = "") -> None:
    """The model block into ``controller_path`` (between its markers) and the rig file at ``rig_path``;
    ``header`` (the failed gates, with ``--accept-failed-gates``) is stamped as a comment at the top of
    each: the block's first lines, and the rig file's."""
    stamp = "".join(f"# {line}\n" for line in header.splitlines())
    measured = StaticCharacteristics(np.unique(ident.flow.u_v), np.unique(ident.flow.p_pa), np.zeros((1, 1)))
    block = render_model_block(ident.rig, ident.model, measured, provenance=_provenance(ident))
    write_model_block(controller_path, stamp + block)
    if rig_path:
        Path(rig_path).write_text(stamp + rig_toml(ident.rig, (
            f"Identified by `python -m pybench identify --from-log` from {', '.join(map(str, sources))}.\n"
            f"Geometry from the commissioning file ({ident.config.source}); valve (ISO 6358) and friction\n"
            "identified; end stops, friction smoothing and sensors (noise-free) are not identified.")))


def print_identification(ident: Identification, source: str) -> None:
    """What identify found, in a few lines."""
    g, e, fr, v = ident.config.geometry, ident.model.errors, ident.friction, ident.valve_fit
    print(f"identify: {ident.flow.u_v.size} flow bins from {source}; geometry bore {g.bore_m} m, rod {g.rod_m} m, "
          f"mass {g.moving_mass_kg} kg")
    d = ident.data_model.errors
    print("identify: the control model (the fitted ISO valve's) against the bins, max relative error (vs full-scale "
          f"flow of each u): phi {100 * e.phi:.2f} %, psi_pos {100 * e.psi_pos:.2f} %, psi_neg {100 * e.psi_neg:.2f} %; "
          f"the bins' own polynomials: {100 * d.phi:.2f} %, {100 * d.psi_pos:.2f} %, {100 * d.psi_neg:.2f} %")
    iv = v.intervals or {}

    def interval(name: str) -> str:
        lo, hi = iv.get(name, (math.nan, math.nan))
        return f"[{lo:.4g}, {hi:.4g}]"

    print(f"identify: valve (ISO 6358): C_max {v.valve.sonic_conductance_max_m3_per_s_pa:.4g} m^3/(s Pa) "
          f"{interval('c_max_m3_per_s_pa')}, b {v.valve.critical_ratio:.3f} {interval('critical_ratio')}, "
          f"leakage {v.valve.leak_fraction:.4f} {interval('leak_fraction')} (95 % intervals)")
    stribeck = (f"Stribeck peak x{fr.stribeck_peak_ratio:.3f} over {1e3 * fr.stribeck_velocity_m_per_s:.1f} mm/s"
                if fr.stribeck_observable else
                f"no Stribeck peak observable (slowest steady cruise {1e3 * fr.slowest_steady_m_per_s:.1f} mm/s)")
    print(f"identify: friction from {fr.cruises} steady cruises ({fr.unsteady} stuck and slipped): Coulomb "
          f"{fr.coulomb_friction_n:.2f} N, viscous {fr.viscous_friction_n_s_per_m:.2f} N s/m, {stribeck} "
          f"(rms residual {fr.rms_residual_n:.2f} N)")
