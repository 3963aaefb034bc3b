"""Identification from the commissioning logs (``python -m pybench identify --from-log LOG...``).

Flow characteristics (step a)
    With the carriage against a stop, v = 0 and each chamber's volume is known
    from the geometry and the measured position (eqs. 35-36), so eq. 34 gives
    the net mass flow into each chamber directly::

        q_m = V / (k r T) dp/dt                                        (34, v = 0)

    dp/dt is the derivative of a local quadratic (Savitzky-Golay, 11 ms in the
    dead-volume chamber, 101 ms in the other) of the pressure resampled on
    the 1 ms grid; samples next to a gap in the log
    are dropped. Each (flow step, chamber) gives q at its constant input (u for
    chamber P, -u for N) over the pressures it sweeps, averaged in 5 kPa bins,
    skipping the first 5 ms (transport and valve). Samples where the pressure
    moves more than 8 kPa per sample, or where the slope changes by more
    than 30 % over the window where it changes by more than 10 kPa (the end
    of a fast transient), are not resolved
    by the 1 kHz sampling and are dropped (the dead-volume chamber at a large opening fills in a few
    milliseconds; the other chamber, with the stroke's volume, gives those
    openings). The two valves share one control model (as in the paper), so
    the bins of both chambers and both stops are pooled, and phi, psi(+),
    psi(-) are fitted as :mod:`pybench.rig.identify` fits them (phi from
    u = 0, then each psi with phi fixed), in the same basis and convention.
    Fit error: today's metric, |fit - measured| over the largest |measured|
    flow at the same input, the maximum per branch.

    The simulator needs a valve of its own kind: an ISO 6358 valve (sonic
    conductance, critical ratio, leakage) is fitted to the same bins by
    least squares on the same relative errors, for the rig file.

    Where a branch has no measurement (the first few kPa of a filling from
    exhaust pass in milliseconds in the dead volume), a degree-5 polynomial
    left to itself swings wide. There, and only there (grid pressures more
    than ``GAP_PA`` from any bin of that branch), the polynomial fit also gets
    points of the fitted ISO 6358 valve, whose three physical parameters
    extrapolate the measured shape; how many is reported (``gap_fill_points``).

Segments during which the driver's command watchdog held the safe voltage
(the bench was late: the valve did not get what the log says it was sent)
are left out of both fits; ``hwio_status_t`` in the log gives those times.

Friction (step b)
    On each cruise (constant reference velocity), after its first quarter
    (at least 0.15 s), a quadratic fit of position gives the mean velocity v
    and acceleration a; the force balance (eq. 32) gives the friction::

        F_f(v) = mean(S_P p_P - S_N p_N - (S_P - S_N) P_E) - M a

    and ``F_f(v) = sgn(v) [F_c + (F_s - F_c) exp(-(v / v_s)^2)] + b_v v`` is
    fitted over every cruise (both directions pooled: the model is symmetric,
    the per-direction residuals are reported). Without a cruise slower than
    30 mm/s the Stribeck terms are not identifiable and are fixed at none.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.polynomial import Polynomial
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from pybench.commissioning.config import CommissioningConfig, Geometry, parse_commissioning
from pybench.commissioning.programme import Segment
from pybench.rig.identify import (POLYNOMIAL_DEGREE, PRESSURE_UNIT_PA, WORKING_RANGE_MARGIN_PA, FitErrors,
                                  IdentifiedValveModel, StaticCharacteristics, check_psi_positive,
                                  fit_weighted_polynomial, render_model_block, write_model_block)
from pybench.rig.rig_config import RigConfig, ValveParameters
from pybench.rig.valve import ServoValve

__all__ = [
    "FlowPoints",
    "FrictionEstimate",
    "FrictionPoints",
    "Identification",
    "StepData",
    "errors_against",
    "fit_friction",
    "fit_iso6358_valve",
    "fit_valve_polynomials",
    "gap_fill",
    "flow_points",
    "friction_points",
    "identified_rig",
    "identify",
    "identify_from_logs_main",
    "load_step_logs",
    "rig_toml",
    "step_data_from_arrays",
]

SKIP_AFTER_STEP_S = 0.005  # s: transport (about a sample) and valve after a new command
DERIVATIVE_WINDOW = 11  # samples (1 ms): the Savitzky-Golay window of dp/dt in the dead-volume chamber
LONG_DERIVATIVE_WINDOW = 101  # samples: in the chamber with the stroke's volume
MAX_PRESSURE_STEP_PA = 8.0e3  # Pa per sample: faster is not resolved at 1 kHz
BIN_PA = 5.0e3  # Pa
CURVATURE_FRACTION = 0.3  # the slope may change by this fraction over the derivative's window...
FAST_CHANGE_PA = 10.0e3  # Pa: ...where the pressure changes by more than this over the window
STRIBECK_SPEED_M_PER_S = 0.03  # m/s: without a cruise slower than this, no Stribeck terms
CRUISE_SKIP_FRACTION = 0.25
CRUISE_SKIP_MIN_S = 0.15
GRID_DT_S = 1.0e-3
WATCHDOG_LEAD_S = 0.019  # s: commands were missing for the 20 periods before the driver's watchdog tripped
GAP_PA = 10.0e3  # Pa: a branch with no bin this close to a pressure is filled there by the ISO 6358 fit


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

    def usable(self, seg: Segment) -> bool:
        """No watchdog interval overlaps ``seg`` (widened by the watchdog's 20 periods before it tripped)."""
        return not any(a - WATCHDOG_LEAD_S < seg.last_t_s and seg.first_t_s <= b for a, b in self.watchdog_intervals)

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
        out[setup.step] = dataclasses.replace(data, watchdog_intervals=_watchdog_intervals(watchdog))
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
# (a) flow characteristics
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FlowPoints:
    """Binned flow measurements: input at the chamber's valve (V), pressure (Pa), mass flow (kg/s),
    chamber (``"P"`` or ``"N"``) and end stop (+-1) of each bin."""

    u_v: np.ndarray
    p_pa: np.ndarray
    q_kg_per_s: np.ndarray
    chamber: np.ndarray
    end_stop: np.ndarray

    def select(self, mask) -> FlowPoints:
        return FlowPoints(self.u_v[mask], self.p_pa[mask], self.q_kg_per_s[mask], self.chamber[mask],
                          self.end_stop[mask])


def _uniform(t: np.ndarray, values: np.ndarray, dt: float = GRID_DT_S):
    """Resample on a uniform grid; also a mask of grid points at most 2.5 dt from a real sample."""
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    resampled = np.interp(grid, t, values)
    nearest = np.minimum(np.searchsorted(t, grid), t.size - 1)
    gap = np.minimum(np.abs(t[nearest] - grid), np.abs(t[np.maximum(nearest - 1, 0)] - grid))
    return grid, resampled, gap <= 2.5 * dt


def flow_points(data: StepData) -> FlowPoints:
    """The binned q_m(u, p) of every flow step of a ``flow`` log (see the module docstring)."""
    g = data.config.geometry
    krt = g.polytropic_k * g.gas_constant_j_per_kg_k * g.temperature_k
    dead = max(g.dead_volume_p_m3, g.dead_volume_n_m3)
    cols: list[list] = [[], [], [], [], []]
    for seg in data.segments:
        if seg.kind != "flow_step" or not math.isfinite(seg.u_v) or not data.usable(seg):
            continue
        idx = data.indices(seg, SKIP_AFTER_STEP_S)
        if idx.size < DERIVATIVE_WINDOW + 2:
            continue
        t = data.t_s[idx]
        y_mean = float(np.median(data.y_m[idx]))
        for chamber, p_raw, u, volume in (("P", data.p_p_pa[idx], seg.u_v, g.volume_p_m3(y_mean)),
                                          ("N", data.p_n_pa[idx], -seg.u_v, g.volume_n_m3(y_mean))):
            grid, p, near = _uniform(t, p_raw)
            if grid.size < DERIVATIVE_WINDOW + 2:
                continue
            # The chamber with the stroke's volume changes pressure tens of times slower for the
            # same flow: a longer window there keeps its small dp/dt above the sensor noise.
            window = DERIVATIVE_WINDOW if volume < 4 * dead else LONG_DERIVATIVE_WINDOW
            if grid.size < window + 2:
                continue
            dpdt = savgol_filter(p, window, 2, deriv=1, delta=GRID_DT_S)
            smooth = savgol_filter(p, window, 2)
            half = window // 2
            ok = np.zeros(grid.size, dtype=bool)
            ok[half:-half] = True
            ok &= np.convolve(near, np.ones(window), "same") >= window - 0.5
            ok &= np.abs(dpdt) * GRID_DT_S <= MAX_PRESSURE_STEP_PA
            # A quadratic over the window bends where a fast transient ends (the pressure
            # flattens within milliseconds): keep the samples where the slope changes by less
            # than CURVATURE_FRACTION over the window, or by less than its own noise.
            d2 = savgol_filter(p, window, 2, deriv=2, delta=GRID_DT_S)
            sigma_p = 1.4826 * np.median(np.abs(p - smooth)) + 1.0
            slope_noise = sigma_p * math.sqrt(12.0 / (window * (window * window - 1.0))) / GRID_DT_S
            fast = np.abs(dpdt) * window * GRID_DT_S > FAST_CHANGE_PA  # slow tails are followed well
            ok &= ~fast | (np.abs(d2) * window * GRID_DT_S <= CURVATURE_FRACTION * np.abs(dpdt) + 3.0 * slope_noise)
            if not ok.any():
                continue
            q = volume / krt * dpdt[ok]
            pp = smooth[ok]
            bins = np.floor(pp / BIN_PA).astype(np.int64)
            for b in np.unique(bins):
                in_bin = bins == b
                cols[0].append(u)
                cols[1].append(float(pp[in_bin].mean()))
                cols[2].append(float(q[in_bin].mean()))
                cols[3].append(chamber)
                cols[4].append(seg.end_stop)
    return FlowPoints(np.array(cols[0], float), np.array(cols[1], float), np.array(cols[2], float),
                      np.array(cols[3], dtype="<U1"), np.array(cols[4], dtype=np.int64))


def _relative_errors(u: np.ndarray, model_q: np.ndarray, measured_q: np.ndarray) -> FitErrors:
    """Today's metric on scattered points: |fit - measured| / max |measured| at the same u, max per branch."""
    rel = np.zeros_like(measured_q)
    for level in np.unique(u):
        rows = u == level
        full = np.max(np.abs(measured_q[rows]))
        rel[rows] = np.abs(model_q[rows] - measured_q[rows]) / (full if full > 0 else 1.0)

    def worst(mask) -> float:
        return float(rel[mask].max()) if mask.any() else math.nan

    return FitErrors(phi=worst(u == 0), psi_pos=worst(u > 0), psi_neg=worst(u < 0))


def _gas(geometry: Geometry):
    from pybench.rig.rig_config import GasParameters

    return GasParameters(polytropic_k=geometry.polytropic_k, gas_constant_j_per_kg_k=geometry.gas_constant_j_per_kg_k,
                         temperature_k=geometry.temperature_k, supply_pressure_pa=geometry.supply_pressure_pa,
                         exhaust_pressure_pa=geometry.exhaust_pressure_pa)


def gap_fill(points: FlowPoints, valve: ValveParameters, geometry: Geometry,
             working_range_pa: tuple[float, float]) -> FlowPoints:
    """Points of the ISO 6358 fit where a branch has no bin within GAP_PA (see the module docstring)."""
    flow = ServoValve(valve, _gas(geometry))
    grid = np.arange(working_range_pa[0], working_range_pa[1] + 1.0, BIN_PA)
    cols: list[list] = [[], [], []]
    for branch in (points.u_v == 0, points.u_v > 0, points.u_v < 0):
        levels = np.unique(points.u_v[branch])
        p_have = np.sort(points.p_pa[branch])
        if p_have.size == 0:
            continue
        pos = np.clip(np.searchsorted(p_have, grid), 1, p_have.size - 1)
        distance = np.minimum(np.abs(grid - p_have[pos - 1]), np.abs(grid - p_have[pos]))
        missing = grid[distance > GAP_PA]
        for level in levels:
            cols[0].extend([level] * missing.size)
            cols[1].extend(missing.tolist())
            cols[2].extend(flow.mass_flow(np.full(missing.size, level), missing).tolist())
    n = len(cols[0])
    return FlowPoints(np.array(cols[0], float), np.array(cols[1], float), np.array(cols[2], float),
                      np.full(n, "-", dtype="<U1"), np.zeros(n, dtype=np.int64))


def fit_valve_polynomials(points: FlowPoints, working_range_pa: tuple[float, float],
                          degree: int = POLYNOMIAL_DEGREE, extra: FlowPoints | None = None) -> IdentifiedValveModel:
    """phi, psi(+), psi(-) of eq. 37 fitted to the binned flow points (the identify tool's fit).

    ``extra`` points (the gap fill) join the fit; the fit errors are those on the measured points.

    Raises
    ------
    ValueError
        If a branch has too few points in the working range, or a fitted psi is not positive.
    """
    lo, hi = working_range_pa
    inside = (points.p_pa >= lo) & (points.p_pa <= hi)
    u_meas, p_meas, q_meas = points.u_v[inside], points.p_pa[inside], points.q_kg_per_s[inside]
    u, p, q = u_meas, p_meas, q_meas
    if extra is not None and extra.u_v.size:
        u, p, q = (np.concatenate([a, b]) for a, b in ((u, extra.u_v), (p, extra.p_pa), (q, extra.q_kg_per_s)))
    for name, rows in (("u = 0", u == 0), ("u > 0", u > 0), ("u < 0", u < 0)):
        if np.count_nonzero(rows) < degree + 1:
            raise ValueError(f"the flow logs have {np.count_nonzero(rows)} points with {name} in the working "
                             f"range [{lo:.6g}, {hi:.6g}] Pa, need at least {degree + 1}")
    x = p / PRESSURE_UNIT_PA
    domain = (lo / PRESSURE_UNIT_PA, hi / PRESSURE_UNIT_PA)
    zero = u == 0
    phi = fit_weighted_polynomial(x[zero], np.ones(zero.sum()), q[zero], domain, degree)
    psi = {}
    for positive, rows in ((True, u > 0), (False, u < 0)):
        psi[positive] = fit_weighted_polynomial(x[rows], u[rows], q[rows] - Polynomial(phi)(x[rows]), domain, degree)
    provisional = IdentifiedValveModel(PRESSURE_UNIT_PA, (lo, hi), phi, psi[True], psi[False],
                                       FitErrors(math.nan, math.nan, math.nan))
    errors = _relative_errors(u_meas, provisional.mass_flow(u_meas, p_meas), q_meas)
    model = dataclasses.replace(provisional, errors=errors)
    check_psi_positive(model)
    return model


def errors_against(model: IdentifiedValveModel, flow, u_v: np.ndarray, p_pa: np.ndarray) -> FitErrors:
    """Today's metric of ``model`` against ``flow(u, p)`` (e.g. the true valve) on a u x p grid."""
    uu, pp = np.meshgrid(np.asarray(u_v, float), np.asarray(p_pa, float), indexing="ij")
    return _relative_errors(uu.ravel(), model.mass_flow(uu.ravel(), pp.ravel()), np.asarray(flow(uu, pp)).ravel())


def _valve(params: np.ndarray, template: ValveParameters) -> ValveParameters:
    c_max, leak, b = params
    return dataclasses.replace(template, sonic_conductance_max_m3_per_s_pa=float(c_max), leak_fraction=float(leak),
                               critical_ratio=float(b))


def fit_iso6358_valve(points: FlowPoints, geometry: Geometry) -> ValveParameters:
    """An ISO 6358 valve (C_max, leakage fraction, critical ratio b) for the simulator, fitted to the bins."""
    gas = _gas(geometry)
    template = ValveParameters(input_limit_v=geometry.valve_input_limit_v, sonic_conductance_max_m3_per_s_pa=1e-8,
                               critical_ratio=0.3, leak_fraction=0.02, laminar_ratio=0.999,
                               reference_density_kg_per_m3=1.185, reference_temperature_k=293.15, spool_lag_s=0.002)
    scale = np.ones_like(points.q_kg_per_s)
    for level in np.unique(points.u_v):
        rows = points.u_v == level
        scale[rows] = max(np.max(np.abs(points.q_kg_per_s[rows])), 1e-12)
    # A first guess of C_max from the largest opening's choked flow into a chamber near exhaust.
    k_ref = template.reference_density_kg_per_m3 * math.sqrt(template.reference_temperature_k / geometry.temperature_k)
    big = np.abs(points.u_v) == np.max(np.abs(points.u_v))
    guess = np.max(np.abs(points.q_kg_per_s[big])) / (k_ref * geometry.supply_pressure_pa) \
        * geometry.valve_input_limit_v / max(np.max(np.abs(points.u_v)), 1e-9)

    def residuals(x):
        valve = ServoValve(_valve(x * np.array([guess, 1.0, 1.0]), template), gas)
        return (valve.mass_flow(points.u_v, points.p_pa) - points.q_kg_per_s) / scale

    fit = least_squares(residuals, np.array([1.0, 0.02, 0.3]), bounds=([0.05, 0.0, 0.05], [20.0, 0.5, 0.95]),
                        x_scale=np.array([1.0, 0.02, 0.1]))
    return _valve(fit.x * np.array([guess, 1.0, 1.0]), template)


# ---------------------------------------------------------------------------
# (b) friction
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FrictionPoints:
    """Per cruise: mean velocity (m/s), friction force (N), velocity spread (m/s, RMS about the fit)."""

    v_m_per_s: np.ndarray
    force_n: np.ndarray
    spread_m_per_s: np.ndarray


@dataclass(frozen=True)
class FrictionEstimate:
    """``F_f(v) = sgn(v) [F_c + (F_s - F_c) exp(-(v/v_s)^2)] + b_v v`` and how well it fits (N)."""

    coulomb_friction_n: float
    viscous_friction_n_s_per_m: float
    stribeck_peak_ratio: float
    stribeck_velocity_m_per_s: float
    rms_residual_n: float
    rms_residual_pos_n: float
    rms_residual_neg_n: float
    cruises: int

    def force_n(self, v):
        v = np.asarray(v, float)
        excess = (self.stribeck_peak_ratio - 1.0) * self.coulomb_friction_n
        return np.sign(v) * (self.coulomb_friction_n + excess * np.exp(-(v / self.stribeck_velocity_m_per_s) ** 2)) \
            + self.viscous_friction_n_s_per_m * v


def friction_points(data: StepData) -> FrictionPoints:
    """One friction measurement per cruise segment of a ``friction`` log."""
    g = data.config.geometry
    v_out, f_out, spread = [], [], []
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
        v_out.append(c1)
        f_out.append(force - g.moving_mass_kg * 2 * c2)
        spread.append(float(np.sqrt(np.mean(np.gradient(residual, data.t_s[idx]) ** 2))))
    return FrictionPoints(np.array(v_out), np.array(f_out), np.array(spread))


def fit_friction(points: FrictionPoints) -> FrictionEstimate:
    """Least squares of the friction model over the cruises (see the module docstring)."""
    v, f = points.v_m_per_s, points.force_n
    if v.size < 2 or not (np.any(v > 0) and np.any(v < 0)):
        raise ValueError(f"the friction log needs cruises in both directions, got velocities {v.tolist()}")
    sign = np.sign(v)
    design = np.column_stack([sign, v])
    (fc0, bv0), *_ = np.linalg.lstsq(design, f, rcond=None)
    stribeck = np.min(np.abs(v)) < STRIBECK_SPEED_M_PER_S and v.size >= 4
    if stribeck:
        def residuals(x):
            fc, excess, vs, bv = x
            return sign * (fc + excess * np.exp(-(v / vs) ** 2)) + bv * v - f

        # v_s no lower than half the slowest cruise: a peak confined below every measured
        # speed is not seen by the data, and would be anything.
        vs_min = 0.5 * float(np.min(np.abs(v)))
        fit = least_squares(residuals, [max(fc0, 0.0), 0.1 * max(fc0, 1.0), max(0.01, 2 * vs_min), max(bv0, 0.0)],
                            bounds=([0.0, 0.0, vs_min, 0.0], [np.inf, np.inf, 0.1, np.inf]))
        fc, excess, vs, bv = fit.x
    else:
        fc, excess, vs, bv = max(fc0, 0.0), 0.0, 0.01, max(bv0, 0.0)
    ratio = 1.0 + excess / fc if fc > 0 else 1.0
    est = FrictionEstimate(float(fc), float(bv), float(ratio), float(vs), 0.0, 0.0, 0.0, int(v.size))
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
    valve: ValveParameters
    friction: FrictionEstimate
    rig: RigConfig
    flow: FlowPoints
    friction_data: FrictionPoints
    gap_fill_points: int = 0

    def summary(self) -> dict:
        e = self.model.errors
        return {
            "phi_fit_error": e.phi, "psi_pos_fit_error": e.psi_pos, "psi_neg_fit_error": e.psi_neg,
            "flow_bins": int(self.flow.u_v.size), "gap_fill_points": self.gap_fill_points,
            "coulomb_friction_n": self.friction.coulomb_friction_n,
            "viscous_friction_n_s_per_m": self.friction.viscous_friction_n_s_per_m,
            "stribeck_peak_ratio": self.friction.stribeck_peak_ratio,
            "stribeck_velocity_m_per_s": self.friction.stribeck_velocity_m_per_s,
            "friction_rms_residual_n": self.friction.rms_residual_n,
            "friction_cruises": self.friction.cruises,
            "valve_sonic_conductance_max_m3_per_s_pa": self.valve.sonic_conductance_max_m3_per_s_pa,
            "valve_leak_fraction": self.valve.leak_fraction,
            "valve_critical_ratio": self.valve.critical_ratio,
        }


def identify(steps: dict[str, StepData]) -> Identification:
    """Fit the control model, the simulator's valve and the friction from the flow and friction steps."""
    for needed in ("flow", "friction"):
        if needed not in steps:
            raise ValueError(f"no {needed!r} log among the logs given (have {sorted(steps)})")
    config = steps["flow"].config
    g = config.geometry
    working = (g.exhaust_pressure_pa + WORKING_RANGE_MARGIN_PA, g.supply_pressure_pa - WORKING_RANGE_MARGIN_PA)
    points = flow_points(steps["flow"])
    valve = fit_iso6358_valve(points, g)
    filled = gap_fill(points, valve, g, working)
    model = fit_valve_polynomials(points, working, extra=filled)
    fpoints = friction_points(steps["friction"])
    friction = fit_friction(fpoints)
    rig = identified_rig(g, valve, friction)
    return Identification(config, model, valve, friction, rig, points, fpoints, int(filled.u_v.size))


def _provenance(ident: Identification) -> str:
    n_u = np.unique(ident.flow.u_v).size
    return (f"# the commissioning logs (flow steps at both end stops, {n_u} inputs, {ident.flow.u_v.size} bins of "
            f"{BIN_PA / 1e3:g} kPa; q = V/(kRT) dp/dt).")


def identify_from_logs_main(args: argparse.Namespace) -> int:
    """``python -m pybench identify --from-log LOG... --out CONTROLLER.toml [--rig-out RIG.toml]``.

    Returns 0, or 1 with the reason on stderr (nothing written) when a log or a fit is refused.
    """
    try:
        steps = load_step_logs(args.from_log)
        ident = identify(steps)
        g = ident.config.geometry
        measured = StaticCharacteristics(np.unique(ident.flow.u_v), np.unique(ident.flow.p_pa),
                                         np.zeros((1, 1)))
        block = render_model_block(ident.rig, ident.model, measured, provenance=_provenance(ident))
        write_model_block(args.out, block)
        rig_out = getattr(args, "rig_out", None)
        if rig_out:
            Path(rig_out).write_text(rig_toml(ident.rig, (
                f"Identified by `python -m pybench identify --from-log` from {', '.join(map(str, args.from_log))}.\n"
                f"Geometry from the commissioning file ({ident.config.source}); valve (ISO 6358) and friction\n"
                "identified; end stops, friction smoothing and sensors (noise-free) are not identified.")))
    except (ValueError, OSError) as exc:
        print(f"identify: error: {exc}", file=sys.stderr)
        return 1
    e, fr = ident.model.errors, ident.friction
    print(f"identify: {ident.flow.u_v.size} flow bins from {steps['flow'].source}; geometry bore {g.bore_m} m, "
          f"rod {g.rod_m} m, mass {g.moving_mass_kg} kg")
    print("identify: max relative fit error (vs full-scale flow of each u): "
          f"phi {100 * e.phi:.2f} %, psi_pos {100 * e.psi_pos:.2f} %, psi_neg {100 * e.psi_neg:.2f} %, "
          f"overall {100 * e.overall:.2f} %")
    print(f"identify: friction from {fr.cruises} cruises: Coulomb {fr.coulomb_friction_n:.2f} N, viscous "
          f"{fr.viscous_friction_n_s_per_m:.2f} N s/m, Stribeck peak x{fr.stribeck_peak_ratio:.3f} over "
          f"{1e3 * fr.stribeck_velocity_m_per_s:.1f} mm/s (rms residual {fr.rms_residual_n:.2f} N)")
    print(f"identify: wrote the model block into {args.out}" + (f", the rig file {args.rig_out}"
                                                                 if getattr(args, 'rig_out', None) else ""))
    return 0
