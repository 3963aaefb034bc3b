"""Quality gates: ``identify`` checks every estimate before it writes anything.

Each gate compares one figure of the identification with a limit from the
commissioning file's ``[gates]`` table (every key has a default, below), and a
failed gate says what failed, by how much, and what to do. ``identify`` writes
the controller's model block and the rig file only when every gate passed, or
with ``--accept-failed-gates``, the failures stamped in a comment at the top.

The gates and why each default is what it is (the commissioning campaign,
``python -m pybench commission-campaign``, measures them on rigs drawn far
wider than the shipped ones; ``results/commissioning_campaign.json``):

``max_fit_error`` (0.15)
    How far the control model that ships (the fitted ISO valve's) misses the
    measured flow beyond the measurement's own error (:func:`band_fit_errors`),
    per branch (phi, psi(+), psi(-)), relative to the full scale of each input
    level. A valve that is not ISO 6358-like or not affine in u (a dead band,
    an overlapped spool) puts it near or over 1; a well-measured ISO valve
    keeps it at the degree-5 polynomial's own misfit (a few %).
``parameter_at_bound``
    C_max or the critical ratio b of the ISO 6358 fit at a bound of the fit (b
    at 0.02 or 0.95, C_max at 1/20 or 20 times the first guess), or the
    leakage at 0.5: the data did not determine it.
``max_interval``
    The 95 % bootstrap intervals' half-widths: C_max within 10 % of its value
    (``max_interval_c_max``, 0.10), b within 0.05 (``max_interval_critical_ratio``)
    and the leakage within 0.01 of C_max (``max_interval_leak``).
``coverage``
    Each branch's bins must reach each end of the working range within
    ``max_end_gap`` (0.08) of its span, or leave at that end a gap across
    which the fitted ISO valve's branch changes by at most
    ``max_end_gap_change`` (0.02) of its full scale at every corner of the
    fit's intervals (:func:`end_gap_changes`): the bins at the gap's edge then
    confirm the model across it. Such a gap may be as wide as
    ``max_inner_gap``, or wider where it lies wholly in the choked flow
    (:func:`choked_ends_pa`: psi(+) below b P_S, psi(-) above P_E / b, b the
    low end of its interval), where the flow does not depend on the chamber's
    pressure at all. That is psi(+) next to exhaust and psi(-) next to supply:
    the first bins of a fill from exhaust are the spool's transient, which the
    fit skips, and a small dead volume crosses much of that end in it; their
    curve leaves the choked flow with zero slope. phi next to exhaust is steep
    (the exhaust leak's subsonic flow) and gets no such bridge. The bins must
    leave no inner gap wider than ``max_inner_gap`` (0.2): across a gap the
    model is not confirmed by any bin. phi's inner
    gap across its zero (the leakage equilibrium, which every sweep approaches
    ever more slowly) is allowed where the measured flow next to it is under
    ``phi_gap_flow_fraction`` (0.25) of phi's full scale.
``validation``
    The held-back excitation replayed on the identified rig: NRMSE within
    ``max_validation_nrmse_position`` (10 %) in position and
    ``max_validation_nrmse_force`` (15 %) in the pneumatic force, the
    pressures' combination that moves the carriage (the chambers' own NRMSEs
    are reported; their common mode is an internal state no loop holds, see
    :mod:`pybench.commissioning.report`). A doubled friction fails it; a valve
    30 % too small does not (the replay's loop makes up for it), and fails
    ``max_fit_error`` instead: a test holds both.
``friction``
    At least ``min_steady_cruises`` (2) steady cruises in each direction, and
    estimates the cruises pin down: leaving any one steady cruise out moves
    the Coulomb friction by at most ``max_jackknife_coulomb`` (10 %) and the
    viscous by at most ``max_jackknife_viscous`` (15 %).
``data``
    At most ``max_dropped_fraction`` (0.25) of the flow steps, or of the
    cruises, left out because the valve did not get what was logged
    (the driver's watchdog, a stall, late commands): beyond that the run
    measured the chain's jitter more than the rig.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from pybench.commissioning.config import GateLimits
from pybench.commissioning.valve_fit import BIN_PA, FlowPoints, iso_valve, phi_floor_kg_per_s

__all__ = ["GATE_DEFAULTS", "FitRefused", "Gate", "GateLimits", "assess", "choked_ends_pa", "dropped_summary",
           "end_gap_changes", "evaluate_gates", "failed_gates_header"]


GATE_DEFAULTS = GateLimits()


@dataclass(frozen=True)
class Gate:
    """One gate's verdict: its name, pass or fail, the figure and the limit, and a line to act on."""

    name: str
    passed: bool
    value: float | str
    limit: float | str
    message: str

    def to_dict(self) -> dict:
        return {"name": self.name, "passed": self.passed, "value": self.value, "limit": self.limit,
                "message": self.message}


def band_fit_errors(points: FlowPoints, model) -> dict:
    """How far the control model misses its measured flow beyond the measurement's own error, per branch.

    The bins of each input level are merged into 5 kPa bands (1 / sigma^2 means);
    a band's miss is ``max(0, |fit - mean| - 3 sigma_band)``, over the model's full
    scale at that level over the working range (phi's at least its floor, as in
    :func:`relative_errors`), and a branch's figure is its largest band's. Noise alone gives 0; a valve that is not affine
    in u, or a polynomial that cannot follow the curve, gives its misfit.
    """
    lo, hi = model.working_range_pa
    inside = (points.p_pa >= lo) & (points.p_pa <= hi)
    u, p, q, sigma = (a[inside] for a in (points.u_v, points.p_pa, points.q_kg_per_s, points.sigma_kg_per_s))
    band = np.floor(p / BIN_PA).astype(np.int64)
    keys = np.stack([u, band.astype(float)], axis=1)
    uniq, index = np.unique(keys, axis=0, return_inverse=True)
    index = index.ravel()
    w = 1.0 / sigma**2
    total = np.bincount(index, w)
    qb = np.bincount(index, w * q) / total
    pb = np.bincount(index, w * p) / total
    sb = 1.0 / np.sqrt(total)
    ub = uniq[:, 0]
    grid = np.linspace(lo, hi, 100)
    floor = phi_floor_kg_per_s(model.psi(grid, True), model.psi(grid, False))
    fit = model.mass_flow(ub, pb)
    miss = np.maximum(np.abs(fit - qb) - 3.0 * sb, 0.0)
    # each level's full scale is the model's over the whole working range (what the controller
    # meets), not the measured bands', which a fast opening resolves only over part of it
    full = {level: max(float(np.max(np.abs(model.mass_flow(np.full(grid.size, level), grid)))),
                       floor if level == 0 else 0.0, 1e-30) for level in np.unique(ub)}
    rel = miss / np.array([full[level] for level in ub])

    def worst(mask) -> float:
        return float(rel[mask].max()) if mask.any() else math.nan

    return {"phi": worst(ub == 0), "psi_pos": worst(ub > 0), "psi_neg": worst(ub < 0)}


def choked_ends_pa(ident) -> dict:
    """Where the fitted valve's flow is choked, and so independent of the chamber's pressure, by
    branch end: psi(+)'s low end below b P_S (the fill from supply), psi(-)'s high end above
    P_E / b (the exhaust), with b the low end of its 95 % interval (the fit's b without
    intervals): the conservative side of both. {(branch, end): bound, Pa}."""
    g, fit = ident.config.geometry, ident.valve_fit
    b = (fit.intervals or {}).get("critical_ratio", (fit.parameters["critical_ratio"],))[0]
    if not (math.isfinite(b) and b > 0):
        return {}
    return {("psi_pos", "low"): b * g.supply_pressure_pa, ("psi_neg", "high"): g.exhaust_pressure_pa / b}


def _last_bin_pa(c: dict, end: str, working_range_pa) -> float:
    """The last bin towards ``end`` ("low" or "high") of a branch's coverage ``c``, Pa."""
    return working_range_pa[0] + c["low_end_gap_pa"] if end == "low" else working_range_pa[1] - c["high_end_gap_pa"]


def end_gap_changes(ident, points: int = 40) -> dict:
    """How much the fitted ISO valve's branch changes across each end gap: {(branch, end): change}.

    A branch is phi (the flow at u = 0), psi(+) (the flow of 1 V of filling opening
    over phi) or psi(-) (of 1 V of exhausting opening); across the gap between
    the working range's end and the last bin towards it, the change is the
    largest ``|f(p) - f(last bin)|`` over the branch's full scale on the working
    range (phi's at least its floor, as in :func:`band_fit_errors`), the largest
    over every corner of the fit's 95 % intervals of C_max, b and the leakage (the
    fit alone without intervals). A gap next to the choked flow (psi(+) below b P_S,
    psi(-) above P_E / b) or where the ISO curve leaves it with zero slope changes
    by a few 0.1 %; phi next to exhaust, where the exhaust leak's subsonic flow
    is steepest, by several % over a few tens of kPa.
    """
    g, fit = ident.config.geometry, ident.valve_fit
    lo, hi = ident.working_range_pa
    grid = np.linspace(lo, hi, 100)
    intervals = fit.intervals or {}
    corners = [fit.valve]
    axes = []
    for name, field in (("c_max_m3_per_s_pa", "sonic_conductance_max_m3_per_s_pa"),
                        ("critical_ratio", "critical_ratio"), ("leak_fraction", "leak_fraction")):
        a, b = intervals.get(name, (math.nan, math.nan))
        axes.append([(field, x) for x in (a, b) if math.isfinite(x) and x > 0])
    for combination in itertools.product(*[axis or [None] for axis in axes]):
        changes = dict(c for c in combination if c is not None)
        if changes:
            corners.append(dataclasses.replace(fit.valve, **changes))
    out: dict = {}
    for valve in corners:
        flow = iso_valve(valve, g).mass_flow

        def branches(p):
            q0 = np.asarray(flow(np.zeros_like(p), p))
            return {"phi": q0, "psi_pos": np.asarray(flow(np.ones_like(p), p)) - q0,
                    "psi_neg": q0 - np.asarray(flow(-np.ones_like(p), p))}

        on_grid = branches(grid)
        floor = phi_floor_kg_per_s(on_grid["psi_pos"], on_grid["psi_neg"])
        for name, c in ident.coverage.items():
            if name not in on_grid or not c.get("bins"):
                continue
            full = max(float(np.max(np.abs(on_grid[name]))), floor if name == "phi" else 0.0, 1e-30)
            for end in ("low", "high"):
                gap = c[f"{end}_end_gap_pa"]
                if gap <= 0:
                    continue
                last = _last_bin_pa(c, end, ident.working_range_pa)
                p = np.linspace(lo, last, points) if end == "low" else np.linspace(last, hi, points)
                f = branches(p)[name]
                edge = f[-1] if end == "low" else f[0]
                change = float(np.max(np.abs(f - edge))) / full
                out[(name, end)] = max(out.get((name, end), 0.0), change)
    return out


def _coverage_gates(coverage: dict, working_range_pa, limits: GateLimits, changes: dict | None = None,
                    choked: dict | None = None) -> list[Gate]:
    span = working_range_pa[1] - working_range_pa[0]
    changes, choked = changes or {}, choked or {}
    gates = []
    advice = {
        "phi": "lengthen the u = 0 steps (flow.step_max_s) so that the chamber's pressure travels further, "
               "or enlarge the dead volume at the stops (a small one crosses this end within the spool's transient)",
        "psi_pos": "add smaller flow levels (flow.u_v), so that a fill from exhaust is slow enough to resolve, "
                   "or enlarge the dead volume at the stops",
        "psi_neg": "add smaller flow levels (flow.u_v), so that an exhaust from supply is slow enough to resolve",
    }
    for name in ("phi", "psi_pos", "psi_neg"):
        c = coverage[name]
        for end in ("low", "high"):
            gap = c[f"{end}_end_gap_pa"] / span
            # a gap across which the fitted valve is flat (within max_end_gap_change, at every
            # corner of its intervals) is confirmed by the bins at its edge: up to max_inner_gap
            # where that rests on the ISO curve's shape, at any width where the whole gap is choked
            change = changes.get((name, end), math.inf)
            last = _last_bin_pa(c, end, working_range_pa)
            bound = choked.get((name, end))
            inside = bound is not None and (last <= bound if end == "low" else last >= bound)
            bridged = c["bins"] > 0 and change <= limits.max_end_gap_change and (gap <= limits.max_inner_gap
                                                                                or inside)
            flat = (f"; the fitted valve changes {100 * change:.1f} % of full scale across it "
                    f"(gates.max_end_gap_change = {100 * limits.max_end_gap_change:g} %)") if math.isfinite(change) \
                else ""
            gates.append(Gate(f"coverage.{name}.{end}_end", gap <= limits.max_end_gap or bridged, gap,
                              limits.max_end_gap,
                              f"{name}'s bins stop {c[f'{end}_end_gap_pa'] / 1e3:.1f} kPa ({100 * gap:.1f} % of the "
                              f"working range) short of its {end} end (gates.max_end_gap = "
                              f"{100 * limits.max_end_gap:g} %){flat}: {advice[name]}"))
        gap = c["largest_gap_pa"] / span
        bridged = name == "phi" and c.get("largest_gap_flow_fraction", 1.0) <= limits.phi_gap_flow_fraction
        gates.append(Gate(f"coverage.{name}.inner", gap <= limits.max_inner_gap or bridged, gap, limits.max_inner_gap,
                          f"{name} has no bin over {c['largest_gap_pa'] / 1e3:.1f} kPa around "
                          f"{c['largest_gap_at_pa'] / 1e5:.2f} bar ({100 * gap:.1f} % of the working range, "
                          f"gates.max_inner_gap = {100 * limits.max_inner_gap:g} %): {advice[name]}"))
    return gates


def evaluate_gates(ident, validation: dict | None, limits: GateLimits = GATE_DEFAULTS,
                   dropped: dict | None = None) -> list[Gate]:
    """Every gate of the module docstring on an :class:`~pybench.commissioning.fit.Identification`.

    ``validation``: :func:`pybench.commissioning.report.validate`'s result, or None
    when no validation log was given (that gate then fails: nothing was held back).
    ``dropped``: {"flow": (dropped, total), "friction": (dropped, total)} segments.
    """
    gates: list[Gate] = []
    errors = band_fit_errors(ident.flow, ident.model)
    for name, value in errors.items():
        gates.append(Gate(f"fit.{name}", bool(value <= limits.max_fit_error), value, limits.max_fit_error,
                          f"the control model's {name} misses its measured flow by {100 * value:.1f} % of full scale "
                          f"(gates.max_fit_error = {100 * limits.max_fit_error:g} %): the valve is not affine in u "
                          "(a dead band, an overlapped spool) or the flow log is noisy; look at flow_fit.png"))
    fit = ident.valve_fit
    bound_advice = {
        "critical_ratio": "the bins do not show the subsonic end of the flow: add flow levels between the "
                          "smallest and 1 V (flow.u_v) and lengthen the holds at the stops (flow.step_max_s)",
        "c_max_m3_per_s_pa": "the largest level's flow did not settle: lengthen the holds at the stops "
                             "(flow.step_max_s) and check the valve's input range (geometry.valve_input_limit_v)",
        "leak_fraction": "the leakage is not that of a valve: check for a leak in the tubing or the cylinder",
    }
    for name in ("c_max_m3_per_s_pa", "critical_ratio", "leak_fraction"):
        at = name in fit.at_bound
        gates.append(Gate(f"bound.{name}", not at, fit.parameters[name], "inside the fit's bounds",
                          f"the ISO 6358 fit's {name} = {fit.parameters[name]:.4g} sits at a bound of the fit: "
                          f"{bound_advice[name]}"))
    intervals = fit.intervals or {}
    for name, limit, relative in (("c_max_m3_per_s_pa", limits.max_interval_c_max, True),
                                  ("critical_ratio", limits.max_interval_critical_ratio, False),
                                  ("leak_fraction", limits.max_interval_leak, False)):
        lo, hi = intervals.get(name, (math.nan, math.nan))
        value = fit.parameters[name]
        half = 0.5 * (hi - lo) / (abs(value) if relative else 1.0)
        ok = bool(math.isfinite(half) and half <= limit)
        unit = " of its value" if relative else ""
        gates.append(Gate(f"interval.{name}", ok, half, limit,
                          f"{name}'s 95 % interval [{lo:.4g}, {hi:.4g}] is +-{half:.3g}{unit}, wider than "
                          f"gates.max_interval_{'c_max' if name.startswith('c_max') else name.replace('_fraction', '')}"
                          f" = {limit:g}: the flow steps disagree with each other; lengthen the holds "
                          "(flow.step_max_s) or add levels (flow.u_v), and look for stalls in the run"))
    gates.extend(_coverage_gates(ident.coverage, ident.working_range_pa, limits, end_gap_changes(ident),
                                 choked_ends_pa(ident)))
    if validation is None:
        gates.append(Gate("validation", False, "no validation log", "a validation log",
                          "no validation step was given: run it (pybench commission --steps validation) so that "
                          "the model is checked against an excitation it was not fitted to"))
    else:
        for key, limit in (("validation_nrmse_position", limits.max_validation_nrmse_position),
                           ("validation_nrmse_force", limits.max_validation_nrmse_force)):
            value = validation[key]
            gates.append(Gate(key, bool(value <= limit), value, limit,
                              f"{key} = {value:.1f} % exceeds {limit:g} % (gates.max_{key}): the identified rig does "
                              "not reproduce the held-back excitation; check the geometry you measured (dead volumes, "
                              "mass, bore) and look at validation.png"))
    fp = ident.friction_data
    for sign, direction in ((1, "+y"), (-1, "-y")):
        n = int(np.sum(fp.steady & (np.sign(fp.v_m_per_s) == sign)))
        gates.append(Gate(f"friction.steady_cruises{direction}", n >= limits.min_steady_cruises, n,
                          limits.min_steady_cruises,
                          f"{n} steady cruises towards {direction} (gates.min_steady_cruises = "
                          f"{limits.min_steady_cruises}): the carriage stuck and slipped; add faster speeds "
                          "(friction.speeds_m_per_s) or lower the load"))
    fr = ident.friction
    for name, value, scale, limit, key in (
            ("coulomb", fr.coulomb_jackknife_n, fr.coulomb_friction_n, limits.max_jackknife_coulomb,
             "max_jackknife_coulomb"),
            ("viscous", fr.viscous_jackknife_n_s_per_m, fr.viscous_friction_n_s_per_m, limits.max_jackknife_viscous,
             "max_jackknife_viscous")):
        relative = value / scale if scale > 0 else math.inf
        gates.append(Gate(f"friction.{name}_jackknife", bool(relative <= limit), relative, limit,
                          f"the {name} friction moves by {100 * relative:.0f} % when one steady cruise is left out "
                          f"(gates.{key} = {100 * limit:g} %): the cruises do not pin it down; add speeds "
                          "(friction.speeds_m_per_s), faster ones for the viscous term, and look for stick-slip "
                          "in friction_fit.png"))
    for step, (n_dropped, total) in (dropped or {}).items():
        share = n_dropped / total if total else 0.0
        gates.append(Gate(f"data.{step}", share <= limits.max_dropped_fraction, share, limits.max_dropped_fraction,
                          f"{n_dropped} of {total} {step} segments were left out (the driver's watchdog, stalls or "
                          f"late commands: see the report's dropped segments): run again on a quieter machine, "
                          "with the bench at a real-time priority (--rt-priority)"))
    return gates


class FitRefused(ValueError):
    """The data cannot give a fit at all (before any gate): the message says why and what to do."""


def dropped_summary(step: str, dropped: list[dict], total: int) -> str:
    """One line for a step's left-out segments, by cause: ``"15 of 16 friction segments were left out
    (13 with a stall of 4.3-7.2 ms, 2 with a watchdog trip)"``."""
    stalls = [float(d["reason"].split("for ")[1].split(" ms")[0]) for d in dropped
              if d["reason"].startswith("a stall: no sample for ")]
    trips = sum(d["reason"].startswith("the driver's command watchdog") for d in dropped)
    late = len(dropped) - len(stalls) - trips
    parts = [f"{len(stalls)} with a stall of {min(stalls):.1f}-{max(stalls):.1f} ms"] if stalls else []
    parts += [f"{trips} with a watchdog trip"] if trips else []
    parts += [f"{late} with commands that reached the driver late"] if late else []
    return f"{len(dropped)} of {total} {step} segments were left out ({', '.join(parts)})"


def failed_gates_header(gates: list[Gate]) -> str:
    """The comment stamped at the top of files written with ``--accept-failed-gates``."""
    failed = [g for g in gates if not g.passed]
    lines = [f"WRITTEN WITH {len(failed)} FAILED QUALITY GATE{'S' if len(failed) != 1 else ''} "
             "(identify --accept-failed-gates):"]
    lines.extend(f"  {g.name}: {g.message}" for g in failed)
    return "\n".join(lines)


@dataclass(frozen=True)
class Assessment:
    """What ``identify --from-log`` found and what the gates made of it."""

    ident: object  # Identification
    validation: dict | None
    gates: tuple[Gate, ...]
    dropped: dict  # step -> list of the dropped segments (kind, time, reason)

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    @property
    def failed(self) -> list[Gate]:
        return [g for g in self.gates if not g.passed]

    def report(self) -> dict:
        """The whole of it as report.json holds it."""
        out = dict(self.ident.summary())
        if self.validation is not None:
            out.update(self.validation)
        fr = self.ident.friction
        out.update({"stribeck_observable": fr.stribeck_observable, "slowest_steady_cruise_m_per_s":
                    fr.slowest_steady_m_per_s, "unsteady_cruises": fr.unsteady,
                    "worst_cruise_speed_error": fr.worst_speed_error})
        out["gates_passed"] = self.passed
        out["gates"] = [g.to_dict() for g in self.gates]
        out["dropped_segments"] = self.dropped
        return out


def assess(steps: dict, out_dir=None, intervals: bool = True) -> Assessment:
    """Identify from the steps' data, replay the validation (figures into ``out_dir`` when given) and
    run every gate with the commissioning file's limits.

    Raises
    ------
    FitRefused
        What the fit itself refuses (a branch without bins, a non-positive psi, no steady cruise),
        with the segments left out by cause when there are any.
    """
    from pybench.commissioning.fit import identify
    from pybench.commissioning.report import validate

    dropped, counts = {}, {}
    for step, kinds in (("flow", ("flow_step",)), ("friction", ("cruise",))):
        data = steps[step]
        dropped[step] = data.dropped(kinds)
        counts[step] = (len(dropped[step]), data.count(kinds))
    try:
        ident = identify(steps, intervals=intervals)
    except ValueError as error:
        left_out = [dropped_summary(step, dropped[step], counts[step][1]) for step in dropped if dropped[step]]
        advice = f"; {'; '.join(left_out)}: run again on a quieter machine, with the bench at a real-time " \
                 "priority (--rt-priority)" if left_out else ""
        raise FitRefused(f"{error}{advice}") from error
    validation = validate(ident, steps["validation"], out_dir) if "validation" in steps else None
    gates = evaluate_gates(ident, validation, ident.config.gates, counts)
    return Assessment(ident, validation, tuple(gates), dropped)
