"""The valve from the commissioning flow step: binned flows with their uncertainty, an ISO 6358
valve with confidence intervals, the control model's polynomials (the valve's, and the bins'
own), and what the bins cover.

Flows
    With the carriage against a stop, v = 0 and each chamber's volume is known
    from the geometry and the measured position (eqs. 35-36), so eq. 34 gives
    the net mass flow into each chamber directly::

        q_m = V / (k r T) dp/dt                                        (34, v = 0)

    dp/dt is the derivative of a local quadratic (Savitzky-Golay, 11 ms in the
    dead-volume chamber, 101 ms in the other) of the pressure resampled on
    the 1 ms grid, from the samples' own times; samples next to a gap in the
    log are dropped. Each (flow step, chamber) gives q at its constant input
    (u for chamber P, -u for N) over the pressures it sweeps, averaged in 5 kPa
    bins, skipping the step's first few milliseconds: transport, sensor delay
    and the spool's lag, from the response time the step's probe measured
    (:func:`skip_after_step_s`). Samples where the pressure moves more than 8 kPa
    per sample, or where the slope changes by more than 30 % over the window
    while the pressure changes by more than 10 kPa (the end of a fast
    transient), are not resolved by the 1 kHz sampling and are dropped.

Uncertainty of a bin (``sigma``)
    The flow is a derivative of a filtered pressure, so its error has an
    absolute floor set by the pressure sensor, not a relative one. A local
    quadratic over W samples of white noise sigma_p has a slope error
    ``sigma_p sqrt(12 / (W (W^2 - 1))) / dt``; neighbouring slopes share most
    of their samples, so a bin of n samples holds about n / W independent
    ones. A bin's sigma is the larger of that floor and the scatter of its
    slopes, each over sqrt(n / W), in quadrature with 2 % of the bin's flow
    (the measured volumes and k, whose errors scale the flow; see
    ``RELATIVE_FLOW_SIGMA``). sigma_p is measured: the RMS of the pressure about
    its own local quadratic.

The control model (eq. 37)
    The model that ships is the fitted ISO 6358 valve's (below,
    :func:`valve_control_model`): its static characteristics on the
    controller's grid over the whole working range, fitted as those of a known
    valve, the same path as a simulated rig's truth. The bins cannot reach every
    corner of the map (a fill at the largest level crosses the chamber's range in
    a few samples, so psi at high u next to exhaust comes only from the smallest
    levels, stretched in u), and the valve's three parameters are what every
    level measures. The gates of :mod:`pybench.commissioning.gates` hold that
    model against every bin, and refuse it where the bins cover too little of
    the working range.

    The bins' own polynomials (:func:`fit_valve_polynomials`) are fitted beside
    it and reported: the bins of both chambers and both stops are pooled (both
    valves share one control model, as in the paper), and phi, psi(+), psi(-)
    are fitted by least squares weighted by 1 / sigma^2, phi from u = 0, then
    each psi with phi fixed, in the basis and convention of
    :mod:`pybench.rig.identify`; beyond the last bin of a branch it is held at
    its value there. :func:`coverage` says how much of the working range each
    branch covers.

The ISO 6358 valve, for the control model and the simulator's rig file
    C_max, the critical ratio b and the leakage fraction are fitted to the same
    bins by least squares on residuals over an effective sigma::

        sigma_eff^2 = sigma^2 + (dq/dp sigma_p,sys)^2,    sigma_p,sys = 1 kPa

    where the curve is steep (a chamber next to exhaust or supply) a pressure
    error of a sensor's calibration (``PRESSURE_SYSTEMATIC_PA``) moves the
    model's flow by more than the measurement's own error, and those bins
    count for less (dq/dp from the current fit, three times reweighted). Bins
    whose opening path runs at a pressure ratio above ``MAX_PATH_RATIO``
    (supply to a chamber within 3 % of supply, a chamber within 3 % of
    exhaust to exhaust) say more about the sensors than about b and are left
    out. The fit starts from four critical ratios and keeps the best.
    Confidence intervals (95 %) come from a bootstrap over the flow steps (a
    step's bins share its errors, so they are resampled together); C_max's
    also holds the flows' common scale (``RELATIVE_FLOW_SIGMA``: the volumes
    and k, which no resampling sees).
    The same fit on the filling bins alone (u > 0 at the chamber, and u = 0)
    and on the exhausting bins alone (u < 0, and u = 0) gives each path its
    own C_max, b and leakage, reported beside the joint fit.

Fit errors: :func:`relative_errors`, the metric of :mod:`pybench.rig.identify`
(|fit - measured| over the full-scale measured flow of the same input, the
largest per branch), with one change: for phi the full scale is at least the
flow of a ``PHI_FLOOR_V`` opening, so that a valve with almost no leakage
(phi ~ 0 everywhere) is judged by how far off its phi puts the valve's input,
not by a ratio of two numbers near zero.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from pybench.commissioning.config import Geometry
from pybench.commissioning.programme import valve_from_segments
from pybench.rig.identify import (POLYNOMIAL_DEGREE, PRESSURE_UNIT_PA, FitErrors, IdentifiedValveModel,
                                  check_psi_positive, default_pressure_grid_pa, fit_control_model,
                                  fit_weighted_polynomial, input_grid_v, measure_static_characteristics)
from pybench.rig.rig_config import GasParameters, ValveParameters
from pybench.rig.valve import ServoValve

__all__ = [
    "FlowPoints",
    "ValveFit",
    "branch_coverage",
    "coverage",
    "errors_against",
    "errors_against_bins",
    "fit_iso6358_valve",
    "fit_valve_by_direction",
    "fit_valve_polynomials",
    "flow_points",
    "iso_valve",
    "phi_floor_kg_per_s",
    "relative_errors",
    "valve_control_model",
    "valve_intervals",
]

SKIP_AFTER_STEP_S = 0.025  # s: without the probe's response time: 2 samples of delay and 5 x a 5 ms spool lag
SKIP_MIN_S, SKIP_MAX_S = 0.005, 0.08  # s: the skip from the probe's response time T: 3 ms + n T, within these

DERIVATIVE_WINDOW = 11  # samples (1 ms): the Savitzky-Golay window of dp/dt in the dead-volume chamber
LONG_DERIVATIVE_WINDOW = 101  # samples: in the chamber with the stroke's volume
MAX_PRESSURE_STEP_PA = 8.0e3  # Pa per sample: faster is not resolved at 1 kHz
BIN_PA = 5.0e3  # Pa
CURVATURE_FRACTION = 0.3  # the slope may change by this fraction over the derivative's window...
FAST_CHANGE_PA = 10.0e3  # Pa: ...where the pressure changes by more than this over the window
GRID_DT_S = 1.0e-3
RELATIVE_FLOW_SIGMA = 0.02  # the measured volumes (a few %) and k scale every flow of a chamber
PRESSURE_SYSTEMATIC_PA = 1.0e3  # Pa: a pressure sensor's calibration, and the exhaust's pressure
MAX_PATH_RATIO = 0.97  # bins whose opening path runs above this pressure ratio are left out of the ISO fit
CRITICAL_RATIO_STARTS = (0.2, 0.35, 0.5, 0.65)
CRITICAL_RATIO_BOUNDS = (0.02, 0.95)
LEAK_BOUNDS = (0.0, 0.5)
C_MAX_BOUNDS = (0.05, 20.0)  # times the first guess
BOOTSTRAP_RESAMPLES = 40
PHI_FLOOR_V = 0.05  # V: phi's full scale is at least the flow of this opening (see the module docstring)
BAND_SIGMA_FLOOR = 0.01  # of a branch's full scale: the smallest error a 5 kPa band is weighted with
REFERENCE_DENSITY = 1.185  # kg/m^3: ISO 6358 rho_0
REFERENCE_TEMPERATURE_K = 293.15


@dataclass(frozen=True)
class FlowPoints:
    """Binned flow measurements (see the module docstring), one entry per bin.

    Attributes
    ----------
    u_v : input at the chamber's valve, V.   p_pa : mean pressure, Pa.   q_kg_per_s : mean flow, kg/s.
    chamber : "P" or "N".   end_stop : +-1.   sigma_kg_per_s : the bin's uncertainty, kg/s.
    segment : index of the flow step the bin comes from.   samples : samples in the bin.
    """

    u_v: np.ndarray
    p_pa: np.ndarray
    q_kg_per_s: np.ndarray
    chamber: np.ndarray
    end_stop: np.ndarray
    sigma_kg_per_s: np.ndarray
    segment: np.ndarray
    samples: np.ndarray

    def select(self, mask) -> FlowPoints:
        return FlowPoints(*(getattr(self, f.name)[mask] for f in dataclasses.fields(self)))

    @property
    def size(self) -> int:
        return int(self.u_v.size)

    @classmethod
    def empty(cls) -> FlowPoints:
        f = np.zeros(0)
        return cls(f, f, f, np.zeros(0, dtype="<U1"), np.zeros(0, dtype=np.int64), f, np.zeros(0, dtype=np.int64),
                   np.zeros(0, dtype=np.int64))


def _uniform(t: np.ndarray, values: np.ndarray, dt: float = GRID_DT_S):
    """Resample on a uniform grid; also a mask of grid points at most 2.5 dt from a real sample."""
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    resampled = np.interp(grid, t, values)
    nearest = np.minimum(np.searchsorted(t, grid), t.size - 1)
    gap = np.minimum(np.abs(t[nearest] - grid), np.abs(t[np.maximum(nearest - 1, 0)] - grid))
    return grid, resampled, gap <= 2.5 * dt


def skip_after_step_s(segments, index: int | None = None) -> float:
    """How much of flow step ``segments[index]`` the fit skips: 3 ms + n times the probe's response
    time T, within [SKIP_MIN_S, SKIP_MAX_S]; SKIP_AFTER_STEP_S when the log has no probe.

    T is at least the spool's time constant, and a first-order lag from the previous
    segment's u to this one's leaves ``|du| e^(-t/T)`` of the step: it is within 1 % of
    the step's opening ``|u|`` (at least PHI_FLOOR_V, for u = 0) after
    ``n = ln(|du| / (0.01 |u|))`` time constants, and at least 5 (4.6 is 1 % of the
    step itself). From a hold at the full opening to the smallest level (a step a hundred
    times the opening) n is 9: with 5, the first bins of such a fill had a third of the
    opening still to come, and read a third low. Without ``index`` (or a previous u), n = 5.
    """
    valve = valve_from_segments(segments)
    if valve is None or not math.isfinite(valve.response_s):
        return SKIP_AFTER_STEP_S
    n = 5.0
    if index is not None and index > 0:
        u, before = segments[index].u_v, segments[index - 1].u_v
        if math.isfinite(u) and math.isfinite(before):
            n = max(n, math.log(max(abs(u - before), 1e-12) / (0.01 * max(abs(u), PHI_FLOOR_V))))
    return min(max(0.003 + n * valve.response_s, SKIP_MIN_S), SKIP_MAX_S)


def flow_points(data) -> FlowPoints:
    """The binned q_m(u, p), with sigma, of every usable flow step of a ``flow`` log (a StepData)."""
    g = data.config.geometry
    krt = g.polytropic_k * g.gas_constant_j_per_kg_k * g.temperature_k
    dead = max(g.dead_volume_p_m3, g.dead_volume_n_m3)
    cols: list[list] = [[] for _ in range(8)]
    for index, seg in enumerate(data.segments):
        if seg.kind != "flow_step" or not math.isfinite(seg.u_v) or not data.usable(seg):
            continue
        idx = data.indices(seg, skip_after_step_s(data.segments, index))
        if idx.size < DERIVATIVE_WINDOW + 2:
            continue
        t = data.t_s[idx]
        y_mean = float(np.median(data.y_m[idx]))
        for chamber, p_raw, u, volume in (("P", data.p_p_pa[idx], seg.u_v, g.volume_p_m3(y_mean)),
                                          ("N", data.p_n_pa[idx], -seg.u_v, g.volume_n_m3(y_mean))):
            grid, p, near = _uniform(t, p_raw)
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
            d2 = savgol_filter(p, window, 2, deriv=2, delta=GRID_DT_S)
            sigma_p = 1.4826 * np.median(np.abs(p - smooth)) + 1.0
            slope_noise = sigma_p * math.sqrt(12.0 / (window * (window * window - 1.0))) / GRID_DT_S
            fast = np.abs(dpdt) * window * GRID_DT_S > FAST_CHANGE_PA  # slow tails are followed well
            ok &= ~fast | (np.abs(d2) * window * GRID_DT_S <= CURVATURE_FRACTION * np.abs(dpdt) + 3.0 * slope_noise)
            if not ok.any():
                continue
            q = volume / krt * dpdt[ok]
            pp = smooth[ok]
            q_floor = volume / krt * slope_noise
            bins = np.floor(pp / BIN_PA).astype(np.int64)
            for b in np.unique(bins):
                in_bin = bins == b
                n = int(in_bin.sum())
                independent = max(1.0, n / window)
                q_mean = float(q[in_bin].mean())
                scatter = float(q[in_bin].std()) if n > 1 else q_floor
                sigma = math.hypot(max(scatter, q_floor) / math.sqrt(independent), RELATIVE_FLOW_SIGMA * q_mean)
                for col, value in zip(cols, (u, float(pp[in_bin].mean()), q_mean, chamber, seg.end_stop, sigma,
                                             index, n)):
                    col.append(value)
    return FlowPoints(np.array(cols[0], float), np.array(cols[1], float), np.array(cols[2], float),
                      np.array(cols[3], dtype="<U1"), np.array(cols[4], dtype=np.int64), np.array(cols[5], float),
                      np.array(cols[6], dtype=np.int64), np.array(cols[7], dtype=np.int64))


# ---------------------------------------------------------------------------
# The control model's polynomials and their errors
# ---------------------------------------------------------------------------
def phi_floor_kg_per_s(psi_pos: np.ndarray, psi_neg: np.ndarray) -> float:
    """phi's smallest full scale: the flow of a PHI_FLOOR_V opening at the median psi, kg/s."""
    return PHI_FLOOR_V * float(np.median(0.5 * (np.abs(psi_pos) + np.abs(psi_neg))))


def relative_errors(u: np.ndarray, model_q: np.ndarray, measured_q: np.ndarray, phi_floor: float = 0.0) -> FitErrors:
    """|fit - measured| / full scale at the same u, the largest per branch (see the module docstring)."""
    rel = np.zeros_like(measured_q)
    for level in np.unique(u):
        rows = u == level
        full = np.max(np.abs(measured_q[rows]))
        if level == 0:
            full = max(full, phi_floor)
        rel[rows] = np.abs(model_q[rows] - measured_q[rows]) / (full if full > 0 else 1.0)

    def worst(mask) -> float:
        return float(rel[mask].max()) if mask.any() else math.nan

    return FitErrors(phi=worst(u == 0), psi_pos=worst(u > 0), psi_neg=worst(u < 0))


def _bands(p: np.ndarray, value: np.ndarray, sigma: np.ndarray, full_scale_floor: float):
    """A branch's bins merged into BIN_PA bands: (scaled pressure, value, weight) per band.

    Within a band the bins are averaged over 1 / sigma^2 (every level of a branch
    measures the same function: phi, or psi per volt). Across bands the weight is
    1 / hypot(sigma_band, BAND_SIGMA_FLOOR x full scale): the fit then spreads its
    misfit over the pressure range as the fit of the true characteristics does on
    its uniform grid, instead of giving the working range's end, where one slow
    level gives a few bins, to the tens of bins of the fast levels elsewhere (0.1-0.3
    of the full scale at the start of a fill, against 0.04 with the truth's
    characteristics). The full scale is at least ``full_scale_floor`` (phi's).
    """
    band = np.floor(p / BIN_PA).astype(np.int64)
    keys, index = np.unique(band, return_inverse=True)
    inv = 1.0 / sigma**2
    total = np.bincount(index, inv)
    mean_value = np.bincount(index, inv * value) / total
    mean_p = np.bincount(index, inv * p) / total
    sigma_band = 1.0 / np.sqrt(total)
    floor = BAND_SIGMA_FLOOR * max(float(np.max(np.abs(mean_value))), full_scale_floor, 1e-30)
    return mean_p / PRESSURE_UNIT_PA, mean_value, 1.0 / np.hypot(sigma_band, floor)


def _held_ends(x: np.ndarray, value: np.ndarray, weight: np.ndarray, domain: tuple[float, float]):
    """Pseudo-bands that hold a branch flat beyond its data, or None where the data reach both ends.

    A degree-5 polynomial left to itself beyond its data swings (by 0.1-0.45 of the
    full scale, at the start of a fill from exhaust, which a leaky valve runs
    through in milliseconds); the controller holds every branch at its value at the
    working range's ends, and the fit holds a branch the same way at the ends of
    its data: at the weighted mean of its three bands nearest that end, spacing
    BIN_PA, each with the median weight of those bands. ``x`` in the fit's scaled
    pressure, sorted or not.
    """
    step = BIN_PA / PRESSURE_UNIT_PA
    xs, ws, vs = [], [], []
    order = np.argsort(x)
    for lo_side in (True, False):
        nearest = order[:3] if lo_side else order[-3:]
        end = x[order[0]] if lo_side else x[order[-1]]
        edge = domain[0] if lo_side else domain[1]
        if abs(edge - end) < step:
            continue
        grid = np.arange(end - step, edge - 1e-12, -step) if lo_side else np.arange(end + step, edge + 1e-12, step)
        xs.append(grid)
        ws.append(np.full(grid.size, float(np.median(weight[nearest]))))
        vs.append(np.full(grid.size, float(np.average(value[nearest], weights=weight[nearest] ** 2))))
    if not xs:
        return None
    return np.concatenate(xs), np.concatenate(ws), np.concatenate(vs)


def fit_valve_polynomials(points: FlowPoints, working_range_pa: tuple[float, float],
                          degree: int = POLYNOMIAL_DEGREE) -> IdentifiedValveModel:
    """phi, psi(+), psi(-) of eq. 37, weighted least squares on the measured bins in the working range.

    The fit errors are :func:`relative_errors` against the bins.

    Raises
    ------
    ValueError
        If a branch has too few bins in the working range, or a fitted psi is not positive.
    """
    lo, hi = working_range_pa
    inside = (points.p_pa >= lo) & (points.p_pa <= hi)
    u, p, q = points.u_v[inside], points.p_pa[inside], points.q_kg_per_s[inside]
    for name, rows in (("u = 0", u == 0), ("u > 0", u > 0), ("u < 0", u < 0)):
        if np.count_nonzero(rows) < degree + 1:
            raise ValueError(f"the flow logs have {np.count_nonzero(rows)} bins with {name} in the working "
                             f"range [{lo:.6g}, {hi:.6g}] Pa, need at least {degree + 1}")
    x = p / PRESSURE_UNIT_PA
    domain = (lo / PRESSURE_UNIT_PA, hi / PRESSURE_UNIT_PA)

    sigma = points.sigma_kg_per_s[inside]
    nonzero = u != 0
    psi_scale = float(np.median(np.abs(q[nonzero] / u[nonzero]))) if nonzero.any() else 0.0

    def fit(rows, base, full_scale_floor):
        """One branch from its 5 kPa bands (see :func:`_bands`), its uncovered ends held flat."""
        gain = np.where(u[rows] == 0, 1.0, u[rows])
        xb, vb, wb = _bands(p[rows], (q[rows] - Polynomial(base)(x[rows])) / gain, sigma[rows] / np.abs(gain),
                            full_scale_floor)
        coef = fit_weighted_polynomial(xb, wb, vb * wb, domain, degree)
        held = _held_ends(xb, vb, wb, domain)
        if held is None:
            return coef
        hx, hw, hv = held
        return fit_weighted_polynomial(np.concatenate([xb, hx]), np.concatenate([wb, hw]),
                                       np.concatenate([vb * wb, hv * hw]), domain, degree)

    phi = fit(u == 0, (0.0,), PHI_FLOOR_V * psi_scale)
    psi = {positive: fit(rows, phi, 0.0) for positive, rows in ((True, u > 0), (False, u < 0))}
    model = IdentifiedValveModel(PRESSURE_UNIT_PA, (lo, hi), phi, psi[True], psi[False],
                                 FitErrors(math.nan, math.nan, math.nan))
    model = dataclasses.replace(model, errors=errors_against_bins(model, points))
    check_psi_positive(model)
    return model


def errors_against_bins(model: IdentifiedValveModel, points: FlowPoints) -> FitErrors:
    """:func:`relative_errors` of ``model`` against the bins inside its working range (phi's floor from its psi)."""
    lo, hi = model.working_range_pa
    inside = (points.p_pa >= lo) & (points.p_pa <= hi)
    u, p, q = points.u_v[inside], points.p_pa[inside], points.q_kg_per_s[inside]
    grid = np.linspace(lo, hi, 50)
    floor = phi_floor_kg_per_s(model.psi(grid, True), model.psi(grid, False))
    return relative_errors(u, model.mass_flow(u, p), q, floor)


def valve_control_model(valve: ValveParameters, geometry: Geometry, points: FlowPoints,
                        working_range_pa: tuple[float, float]) -> IdentifiedValveModel:
    """The control model of a fitted ISO 6358 valve: phi, psi(+), psi(-) of its static characteristics.

    The characteristics are taken on the controller's grid over the whole working
    range and fitted as those of a known valve (:func:`pybench.rig.identify.fit_control_model`,
    the same path as the truth's model of a simulated rig); the fit errors are
    :func:`relative_errors` against the bins, so that they say how far the data
    are from the model that ships.

    Raises
    ------
    ValueError
        If a fitted psi is not positive over the working range.
    """
    flow = iso_valve(valve, geometry).mass_flow
    measured = measure_static_characteristics(flow, input_grid_v(geometry.valve_input_limit_v),
                                              default_pressure_grid_pa(working_range_pa))
    model = fit_control_model(measured, working_range_pa)
    return dataclasses.replace(model, errors=errors_against_bins(model, points))


def errors_against(model: IdentifiedValveModel, flow, u_v: np.ndarray, p_pa: np.ndarray,
                   psi_reference=None) -> FitErrors:
    """:func:`relative_errors` of ``model`` against ``flow(u, p)`` (e.g. the true valve) on a u x p grid.

    phi's floor is taken from ``flow``'s own psi (the reference's, not the model's).
    """
    uu, pp = np.meshgrid(np.asarray(u_v, float), np.asarray(p_pa, float), indexing="ij")
    p = np.asarray(p_pa, float)
    psi_pos = np.asarray(flow(np.ones_like(p), p)) - np.asarray(flow(np.zeros_like(p), p))
    psi_neg = np.asarray(flow(np.zeros_like(p), p)) - np.asarray(flow(-np.ones_like(p), p))
    floor = phi_floor_kg_per_s(psi_pos, psi_neg)
    return relative_errors(uu.ravel(), model.mass_flow(uu.ravel(), pp.ravel()), np.asarray(flow(uu, pp)).ravel(),
                           floor)


# ---------------------------------------------------------------------------
# Coverage
# ---------------------------------------------------------------------------
def branch_coverage(p_pa: np.ndarray, working_range_pa: tuple[float, float]) -> dict:
    """What a branch's bin pressures cover of the working range: the gaps at each end and inside, Pa."""
    lo, hi = working_range_pa
    p = np.sort(p_pa[(p_pa >= lo - BIN_PA) & (p_pa <= hi + BIN_PA)])
    if p.size == 0:
        return {"bins": 0, "low_end_gap_pa": hi - lo, "high_end_gap_pa": hi - lo, "largest_gap_pa": hi - lo,
                "largest_gap_at_pa": 0.5 * (lo + hi)}
    gaps = np.diff(p)
    k = int(np.argmax(gaps)) if gaps.size else 0
    return {"bins": int(p.size), "low_end_gap_pa": float(max(p[0] - lo, 0.0)),
            "high_end_gap_pa": float(max(hi - p[-1], 0.0)),
            "largest_gap_pa": float(gaps[k]) if gaps.size else 0.0,
            "largest_gap_at_pa": float(0.5 * (p[k] + p[k + 1])) if gaps.size else float(p[0])}


def coverage(points: FlowPoints, working_range_pa: tuple[float, float]) -> dict:
    """:func:`branch_coverage` of phi (u = 0), psi(+) (u > 0) and psi(-) (u < 0), and the levels measured.

    phi's bins approach the leakage equilibrium from both sides, ever more slowly:
    its largest inner gap, where the flow crosses zero, is reported with the
    largest measured |flow| next to it (``largest_gap_flow_fraction``, of phi's
    full scale) so that a gate can tell a gap across the zero from one across
    the curve.
    """
    out = {}
    for name, rows in (("phi", points.u_v == 0), ("psi_pos", points.u_v > 0), ("psi_neg", points.u_v < 0)):
        c = branch_coverage(points.p_pa[rows], working_range_pa)
        c["levels_v"] = sorted(float(v) for v in np.unique(points.u_v[rows]))
        out[name] = c
    rows = points.u_v == 0
    if rows.any():
        p, q = points.p_pa[rows], points.q_kg_per_s[rows]
        full = float(np.max(np.abs(q)))
        at = out["phi"]["largest_gap_at_pa"]
        gap = out["phi"]["largest_gap_pa"]
        near = np.abs(p - at) <= 0.5 * gap + 2 * BIN_PA
        out["phi"]["largest_gap_flow_fraction"] = float(np.max(np.abs(q[near])) / full) if near.any() and full > 0 \
            else 1.0
    return out


# ---------------------------------------------------------------------------
# The ISO 6358 valve
# ---------------------------------------------------------------------------
def _gas(geometry: Geometry) -> GasParameters:
    return GasParameters(polytropic_k=geometry.polytropic_k, gas_constant_j_per_kg_k=geometry.gas_constant_j_per_kg_k,
                         temperature_k=geometry.temperature_k, supply_pressure_pa=geometry.supply_pressure_pa,
                         exhaust_pressure_pa=geometry.exhaust_pressure_pa)


def iso_valve(valve: ValveParameters, geometry: Geometry) -> ServoValve:
    """The ISO 6358 valve ``valve`` on ``geometry``'s supply, exhaust and gas: its ``mass_flow(u, p)``."""
    return ServoValve(valve, _gas(geometry))


def _template(geometry: Geometry) -> ValveParameters:
    return ValveParameters(input_limit_v=geometry.valve_input_limit_v, sonic_conductance_max_m3_per_s_pa=1e-8,
                           critical_ratio=0.3, leak_fraction=0.02, laminar_ratio=0.999,
                           reference_density_kg_per_m3=REFERENCE_DENSITY,
                           reference_temperature_k=REFERENCE_TEMPERATURE_K, spool_lag_s=0.002)


def _valve(params, template: ValveParameters) -> ValveParameters:
    c_max, leak, b = (float(x) for x in params)
    return dataclasses.replace(template, sonic_conductance_max_m3_per_s_pa=c_max, leak_fraction=leak,
                               critical_ratio=b)


@dataclass(frozen=True)
class ValveFit:
    """An ISO 6358 fit: the valve, its cost, which parameters sit at a bound, and the bins it used.

    ``intervals`` (filled by :func:`valve_intervals`): name -> (low, high), the 95 % bootstrap interval.
    """

    valve: ValveParameters
    cost: float
    bins: int
    at_bound: tuple[str, ...]
    intervals: dict | None = None

    @property
    def parameters(self) -> dict:
        v = self.valve
        return {"c_max_m3_per_s_pa": v.sonic_conductance_max_m3_per_s_pa, "critical_ratio": v.critical_ratio,
                "leak_fraction": v.leak_fraction}


def _informative(points: FlowPoints, geometry: Geometry) -> np.ndarray:
    """Bins whose opening path runs below MAX_PATH_RATIO (u = 0 bins all count: both paths leak)."""
    ratio = np.where(points.u_v > 0, points.p_pa / geometry.supply_pressure_pa,
                     geometry.exhaust_pressure_pa / np.maximum(points.p_pa, 1.0))
    return (points.u_v == 0) | (ratio <= MAX_PATH_RATIO)


def _guess(points: FlowPoints, geometry: Geometry) -> float:
    """C_max from the bins: the largest flow per volt of opening over every level, taken as choked from
    supply (a lower bound of C_max: the flow is at most choked). The largest level alone says little:
    its fills are resolved only in the stroke's chamber, near supply, where the flow has all but stopped."""
    k_ref = REFERENCE_DENSITY * math.sqrt(REFERENCE_TEMPERATURE_K / geometry.temperature_k)
    opening = points.u_v != 0
    per_volt = np.abs(points.q_kg_per_s[opening]) / np.abs(points.u_v[opening])
    return float(np.max(per_volt) / (k_ref * geometry.supply_pressure_pa) * geometry.valve_input_limit_v)


def fit_iso6358_valve(points: FlowPoints, geometry: Geometry, start: ValveParameters | None = None) -> ValveFit:
    """C_max, leakage and b for the simulator (see the module docstring); ``start`` skips the multi-start.

    Raises
    ------
    ValueError
        If fewer than 6 informative bins remain.
    """
    points = points.select(_informative(points, geometry))
    if points.size < 6:
        raise ValueError(f"the ISO 6358 fit needs at least 6 informative flow bins, got {points.size}")
    gas, template = _gas(geometry), _template(geometry)
    guess = _guess(points, geometry)
    scale = np.array([guess, 1.0, 1.0])
    lower = np.array([C_MAX_BOUNDS[0], LEAK_BOUNDS[0], CRITICAL_RATIO_BOUNDS[0]])
    upper = np.array([C_MAX_BOUNDS[1], LEAK_BOUNDS[1], CRITICAL_RATIO_BOUNDS[1]])

    def flows(x, p):
        return ServoValve(_valve(x * scale, template), gas).mass_flow(points.u_v, p)

    def solve(x0):
        x = np.array(x0, float)
        sigma = points.sigma_kg_per_s
        for _ in range(3):  # reweight by the curve's slope at the current fit
            h = 0.5 * BIN_PA
            slope = (flows(x, points.p_pa + h) - flows(x, points.p_pa - h)) / (2 * h)
            sigma = np.hypot(points.sigma_kg_per_s, slope * PRESSURE_SYSTEMATIC_PA)
            fit = least_squares(lambda z: (flows(z, points.p_pa) - points.q_kg_per_s) / sigma, x,
                                bounds=(lower, upper), x_scale=np.array([1.0, 0.02, 0.1]))
            x = fit.x
        return x, float(np.sum(((flows(x, points.p_pa) - points.q_kg_per_s) / sigma) ** 2))

    if start is not None:
        x0s = [np.array([start.sonic_conductance_max_m3_per_s_pa / guess, start.leak_fraction, start.critical_ratio])]
    else:
        x0s = [np.array([1.0, 0.02, b]) for b in CRITICAL_RATIO_STARTS]
    best = min((solve(np.clip(x0, lower, upper)) for x0 in x0s), key=lambda r: r[1])
    x, cost = best
    names = ("c_max_m3_per_s_pa", "leak_fraction", "critical_ratio")
    span = upper - lower
    at_bound = tuple(n for n, xi, lo, hi, sp in zip(names, x, lower, upper, span)
                     if (xi - lo < 1e-3 * sp and n != "leak_fraction") or hi - xi < 1e-3 * sp)
    return ValveFit(_valve(x * scale, template), cost, points.size, at_bound)


def valve_intervals(points: FlowPoints, geometry: Geometry, fit: ValveFit, resamples: int = BOOTSTRAP_RESAMPLES,
                    seed: int = 0) -> ValveFit:
    """``fit`` with 95 % intervals of C_max, b and the leakage: a bootstrap over the flow steps.

    Each resample draws the flow steps (all the bins of a step together) with
    replacement and refits from ``fit``'s valve. Deterministic for a seed.
    """
    rng = np.random.default_rng(seed)
    segments = np.unique(points.segment)
    values: dict[str, list[float]] = {"c_max_m3_per_s_pa": [], "critical_ratio": [], "leak_fraction": []}
    for _ in range(resamples):
        chosen = rng.choice(segments, size=segments.size, replace=True)
        rows = np.concatenate([np.flatnonzero(points.segment == s) for s in chosen])
        sample = points.select(rows)
        try:
            refit = fit_iso6358_valve(sample, geometry, start=fit.valve)
        except ValueError:
            continue
        for name, value in refit.parameters.items():
            values[name].append(value)
    intervals = {name: (float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))) if len(v) >= 10
                 else (math.nan, math.nan) for name, v in values.items()}
    # C_max scales with every flow, and so with the volumes and k the flows come from: their
    # RELATIVE_FLOW_SIGMA joins the bootstrap's spread (b and the leakage fraction are ratios of
    # flows, which a common scale leaves alone)
    c = fit.parameters["c_max_m3_per_s_pa"]
    lo, hi = intervals["c_max_m3_per_s_pa"]
    scale = 1.96 * RELATIVE_FLOW_SIGMA * c
    intervals["c_max_m3_per_s_pa"] = (c - math.hypot(c - lo, scale), c + math.hypot(hi - c, scale))
    return dataclasses.replace(fit, intervals=intervals)


def fit_valve_by_direction(points: FlowPoints, geometry: Geometry) -> dict:
    """The ISO fit on the filling bins (u >= 0) and on the exhausting bins (u <= 0) apart: each path's
    C_max, b and leakage (``{"fill": {...}, "exhaust": {...}}``; a path without 6 bins is absent)."""
    out = {}
    for name, rows in (("fill", points.u_v >= 0), ("exhaust", points.u_v <= 0)):
        try:
            fit = fit_iso6358_valve(points.select(rows), geometry)
        except ValueError:
            continue
        out[name] = {**fit.parameters, "at_bound": list(fit.at_bound), "bins": fit.bins}
    return out
