"""The commissioning fit and its quality gates, on runs of the programme in process
(:mod:`pybench.commissioning.inprocess`, the lockstep chain's conversions), against the
simulated rig's truth: the ISO 6358 valve's intervals and their stability, the probe,
the bins' uncertainty, the data-quality checks, a valve the control model cannot
describe, and ``identify``'s refusal and ``--accept-failed-gates``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from pybench.commissioning.config import load_commissioning, parse_commissioning
from pybench.commissioning.fit import step_data_from_arrays
from pybench.commissioning.inprocess import ChainIO, commission_in_process
from pybench.commissioning.programme import Segment, plan_programme
from pybench.commissioning.valve_fit import fit_iso6358_valve, flow_points, valve_intervals
from pybench.rig.rig_config import load_rig_config

REPO = Path(__file__).resolve().parents[1]
RIGS = {"reference": ("config/reference_rig.toml", "config/commissioning/reference_rig.toml"),
        "other": ("config/other_rig.toml", "config/commissioning/other_rig.toml")}


@pytest.fixture(scope="module")
def reference_flow():
    """The flow step on the reference rig, in process (the chain's conversions), once for the module."""
    rig = load_rig_config(REPO / RIGS["reference"][0])
    config = load_commissioning(REPO / RIGS["reference"][1])
    run = commission_in_process(rig, config, seed=3, steps=("flow",))
    assert not run.aborted, run.abort_reason
    return rig, config, run.steps["flow"]


def test_the_probe_finds_the_valve_and_the_programme_follows_from_it(reference_flow):
    """The probe's conductance per volt against the truth's C_max / u_lim; the levels from it."""
    import json

    rig, config, data = reference_flow
    probe = [s for s in data.segments if s.kind == "probe"]
    assert len(probe) == 1 and probe[0].first_seq == data.seq[0]  # the step starts with it
    detail = json.loads(probe[0].detail)
    truth = rig.valve.sonic_conductance_max_m3_per_s_pa / rig.valve.input_limit_v
    # The probe assumes the ISO shape with b = 0.3 and measures over a doublet of tens of ms
    # with the carriage free: a quarter of error leaves the loop's gain margin.
    assert detail["valve"]["conductance_per_v"] == pytest.approx(truth, rel=0.25)
    # noise at rest: the rig's sigmas (5 um, 300 Pa) within the ADC's quantisation and a short window
    assert detail["valve"]["sigma_pressure_pa"] == pytest.approx(rig.sensors.pressure.noise_sigma_pa, rel=0.3)
    from pybench.commissioning.programme import ValveEstimate

    plan = plan_programme(config, ValveEstimate(**detail["valve"]))
    assert list(plan.flow_levels_v) == detail["plan"]["flow_levels_v"]
    # the smallest level fills the smaller dead volume from exhaust to supply in about a second
    g = config.geometry
    k_ref = 1.185 * math.sqrt(293.15 / g.temperature_k)
    sweep = (g.dead_volume_p_m3 * (g.supply_pressure_pa - g.exhaust_pressure_pa)
             / (g.polytropic_k * g.gas_constant_j_per_kg_k * g.temperature_k)
             / (detail["valve"]["conductance_per_v"] * k_ref * g.supply_pressure_pa * plan.flow_levels_v[0]))
    assert sweep == pytest.approx(1.0, rel=0.01)
    assert plan.flow_levels_v[-1] == g.valve_input_limit_v


def test_the_iso_valve_is_recovered_with_intervals_that_hold_the_truth(reference_flow):
    rig, config, data = reference_flow
    points = flow_points(data)
    fit = valve_intervals(points, config.geometry, fit_iso6358_valve(points, config.geometry))
    truth = {"c_max_m3_per_s_pa": rig.valve.sonic_conductance_max_m3_per_s_pa,
             "critical_ratio": rig.valve.critical_ratio, "leak_fraction": rig.valve.leak_fraction}
    print(fit.parameters, fit.intervals)
    assert not fit.at_bound
    for name, value in truth.items():
        lo, hi = fit.intervals[name]
        # the 95 % interval (the bootstrap's, and for C_max the flows' 2 % scale), widened by a
        # tenth of its width for the simulator's integration and the sensors' quantisation
        margin = 0.1 * (hi - lo)
        assert lo - margin <= value <= hi + margin, (name, value, lo, hi)
        assert fit.parameters[name] == pytest.approx(value, rel=0.03 if name != "leak_fraction" else 0.1)


def test_dropping_any_one_input_level_moves_every_parameter_less_than_its_interval(reference_flow):
    """The fit does not hang on any one level (the old one: C_max 9.7e-9 against 2e-8 when four bins
    of -10 V carried 2029.7 of a cost of 2030)."""
    _, config, data = reference_flow
    points = flow_points(data)
    fit = valve_intervals(points, config.geometry, fit_iso6358_valve(points, config.geometry))
    levels = np.unique(points.u_v)
    assert levels.size >= 9  # both signs of the levels and u = 0
    for level in levels:
        refit = fit_iso6358_valve(points.select(points.u_v != level), config.geometry)
        for name, value in refit.parameters.items():
            lo, hi = fit.intervals[name]
            half = 0.5 * (hi - lo)
            assert abs(value - fit.parameters[name]) < half, (level, name, value, fit.parameters[name], half)


def test_a_bins_sigma_has_the_derivatives_floor(reference_flow):
    """The flow is a derivative of a filtered pressure: its error has an absolute floor set by the
    sensor noise, sigma_p sqrt(12 / (W (W^2 - 1))) / dt V / (k r T) over sqrt(n / W)."""
    rig, config, data = reference_flow
    points = flow_points(data)
    g = config.geometry
    krt = g.polytropic_k * g.gas_constant_j_per_kg_k * g.temperature_k
    dead = g.volume_n_m3(g.half_stroke_m)  # chamber N at the +y stop: the 11-sample window
    sigma_p = rig.sensors.pressure.noise_sigma_pa
    rows = (points.chamber == "N") & (points.end_stop == 1)
    w = 11
    floor = dead / krt * sigma_p * math.sqrt(12.0 / (w * (w * w - 1))) / 1e-3 / np.sqrt(np.maximum(1, points.samples[rows] / w))
    # the floor is estimated from the pressure's own wander (median absolute deviation), a few tens of % off
    assert np.all(points.sigma_kg_per_s[rows] >= 0.6 * floor)


def _segments_data(t: np.ndarray, commands_delay: np.ndarray | None = None, watchdog=()):
    config = load_commissioning(REPO / RIGS["reference"][1])
    n = t.size
    rows = np.column_stack([t, np.arange(1, n + 1), np.zeros(n), np.full(n, 5e5), np.full(n, 5e5)])
    seg = Segment("friction", "cruise", 1, n, float(t[0]), float(t[-1]), velocity_m_per_s=0.1)
    data = step_data_from_arrays("friction", config, rows, np.column_stack([np.arange(1, n + 1), np.zeros(n)]),
                                 [seg])
    return dataclasses.replace(data, command_delay_s=commands_delay, watchdog_intervals=tuple(watchdog)), seg


def test_a_segment_the_valve_did_not_see_as_logged_is_left_out_and_named():
    t = np.arange(2000) * 1e-3
    clean, seg = _segments_data(t, np.full(t.size, -8e-4))
    assert clean.usable(seg) and clean.dropped(("cruise",)) == []
    stalled, seg = _segments_data(np.where(t > 1.0, t + 0.004, t))  # 4 ms without a sample
    assert "stall" in stalled.problem(seg) and "5.0 ms" in stalled.problem(seg)
    delay = np.full(t.size, -8e-4)  # each command 0.2 ms after its sample, 0.8 ms before the next
    delay[:100] = 2e-3  # 100 of 2000 commands after the next read: 5 % > 2 %
    late, seg = _segments_data(t, delay)
    assert "100 of 2000 commands reached the driver after its next read" in late.problem(seg)
    late_dropped = late.dropped(("cruise",))
    delay[:100] = -8e-4
    delay[:30] = 2e-3  # 1.5 %: kept
    assert _segments_data(t, delay)[0].usable(seg)
    tripped, seg = _segments_data(t, watchdog=[(1.2, 1.3)])
    assert "watchdog" in tripped.problem(seg)
    assert tripped.dropped(("cruise",))[0]["reason"] == tripped.problem(seg)
    # what a fit refusal says of them: a count by cause, the stalls' range
    from pybench.commissioning.gates import dropped_summary

    left_out = stalled.dropped(("cruise",)) * 2 + tripped.dropped(("cruise",)) + late_dropped
    assert dropped_summary("friction", left_out, 9) == (
        "4 of 9 friction segments were left out (2 with a stall of 5.0-5.0 ms, 1 with a watchdog trip, "
        "1 with commands that reached the driver late)")


class _OverlappedValve(ChainIO):
    """The chain's conversions in front of an overlapped spool: a dead band of 0.6 V and an opening
    that grows with the square of the input beyond it, as the valves that sent 207 % through."""

    def valve(self, u_v: float) -> float:
        u = super().valve(u_v)
        beyond = max(abs(u) - 0.6, 0.0) / 9.4
        return math.copysign(10.0 * beyond * beyond, u)


def test_a_valve_the_control_model_cannot_describe_fails_the_gates_and_nothing_is_written(tmp_path, capsys,
                                                                                          monkeypatch):
    """The overlapped valve through in-process commissioning, its logs written as the chain writes them,
    then ``identify --from-log``: exit 1, one line per failed gate, no file; with
    --accept-failed-gates the files, the failures stamped in them."""
    import pybench.commissioning.inprocess as inprocess
    from pybench.cli import main
    from pybench.commissioning.inprocess import write_step_logs

    rig = load_rig_config(REPO / RIGS["other"][0])
    text = (REPO / RIGS["other"][1]).read_text().replace("duration_s = 12.0", "duration_s = 4.0")
    config = parse_commissioning(text, "overlapped.toml")
    monkeypatch.setattr(inprocess, "ChainIO", _OverlappedValve)
    run = commission_in_process(rig, config, seed=1)
    assert not run.aborted, run.abort_reason
    logs = write_step_logs(run.steps, tmp_path)
    controller = tmp_path / "controller.toml"
    original = (REPO / "config" / "reference_controller.toml").read_text()
    controller.write_text(original)
    code = main(["identify", "--from-log", *map(str, logs), "--out", str(controller), "--rig-out",
                 str(tmp_path / "rig.toml"), "--report", str(tmp_path / "report")])
    err = capsys.readouterr().err
    assert code == 1, err
    failed = [line for line in err.splitlines() if line.startswith("identify: GATE FAILED ")]
    assert any("GATE FAILED fit.psi" in line for line in failed), err
    assert all(" by " in line or "interval" in line or "bound" in line or "bins" in line or "%" in line
               for line in failed), failed  # each says by how much
    assert controller.read_text() == original and not (tmp_path / "rig.toml").exists()
    assert (tmp_path / "report" / "report.json").exists()  # the report is where a failure is read
    code = main(["identify", "--from-log", *map(str, logs), "--out", str(controller), "--rig-out",
                 str(tmp_path / "rig.toml"), "--accept-failed-gates"])
    assert code == 0
    assert "WRITTEN WITH" in controller.read_text() and "fit.psi" in controller.read_text()
    assert (tmp_path / "rig.toml").read_text().startswith("# WRITTEN WITH")
    load_rig_config(tmp_path / "rig.toml")  # and it still loads


def test_an_iso_valve_passes_every_gate_through_its_logs(tmp_path, capsys):
    """The other rig in process, written as logs, through ``identify --from-log``: exit 0, every gate."""
    from pybench.cli import main
    from pybench.commissioning.inprocess import write_step_logs

    rig = load_rig_config(REPO / RIGS["other"][0])
    config = load_commissioning(REPO / RIGS["other"][1])
    run = commission_in_process(rig, config, seed=1)
    assert not run.aborted, run.abort_reason
    logs = write_step_logs(run.steps, tmp_path)
    controller = tmp_path / "controller.toml"
    controller.write_text((REPO / "config" / "reference_controller.toml").read_text())
    code = main(["identify", "--from-log", *map(str, logs), "--out", str(controller), "--report",
                 str(tmp_path / "report")])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "GATE FAILED" not in out.err and "quality gates passed" in out.out
    import json

    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["gates_passed"] and all(g["passed"] for g in report["gates"])
    assert {g["name"] for g in report["gates"]} >= {"fit.phi", "bound.critical_ratio", "interval.c_max_m3_per_s_pa",
                                                     "coverage.psi_pos.low_end", "validation_nrmse_force",
                                                     "friction.viscous_jackknife", "data.flow"}


def test_the_shipped_model_is_the_fitted_valves_and_holds_where_no_bin_reaches():
    """A drawn rig whose fills start 0.3 bar above exhaust: the fast levels' bins lie next to
    supply, so no bin gives psi(+) at high u near exhaust. The model that ships (the fitted
    ISO valve's, on the controller's grid) is as close to the truth there as the truth's own
    degree-5 polynomials are (their misfit, 0.03-0.04, is the model structure's floor) plus
    0.02 (the ISO parameters' intervals are about 1-2 %); the bins' own polynomials, which
    hold each branch flat beyond its last bin and stretch the smallest levels to 10 V, miss
    it by more than 0.1 on a branch.
    """
    from pybench.commissioning.campaign import draw_rig, load_commissioning_campaign
    from pybench.commissioning.fit import identify
    from pybench.commissioning.valve_fit import errors_against
    from pybench.rig.identify import default_input_grid_v, default_pressure_grid_pa, default_working_range_pa
    from pybench.rig.identify import identify_rig
    from pybench.rig.valve import ServoValve

    campaign = load_commissioning_campaign(REPO / "campaigns" / "commissioning.toml")
    rig, text, _ = draw_rig(campaign, 77)
    run = commission_in_process(rig, parse_commissioning(text, "draw 77"), seed=campaign.noise_seed(77),
                                steps=("flow", "friction"))
    assert not run.aborted, run.abort_reason
    ident = identify(run.steps, intervals=False)
    span = ident.working_range_pa[1] - ident.working_range_pa[0]
    assert ident.coverage["psi_pos"]["low_end_gap_pa"] > 0.04 * span  # the case this test is about
    truth = ServoValve.from_rig(rig).mass_flow
    u, p = default_input_grid_v(rig), default_pressure_grid_pa(default_working_range_pa(rig))
    floor = errors_against(identify_rig(rig)[0], truth, u, p)
    shipped = errors_against(ident.model, truth, u, p)
    data = errors_against(ident.data_model, truth, u, p)
    for name in ("phi", "psi_pos", "psi_neg"):
        assert getattr(shipped, name) <= getattr(floor, name) + 0.02, (name, shipped, floor)
    assert max(data.phi, data.psi_pos, data.psi_neg) > 0.1, data


def test_in_process_data_read_back_from_its_logs_is_the_same(tmp_path):
    """write_step_logs + load_step_logs give the StepData commission_in_process made, to the bit."""
    from pybench.commissioning.fit import load_step_logs
    from pybench.commissioning.inprocess import write_step_logs

    rig = load_rig_config(REPO / RIGS["reference"][0])
    text = (REPO / RIGS["reference"][1]).read_text()
    config = parse_commissioning(text[:text.index("[flow]")] + "[friction]\nspeeds_m_per_s = [0.1]\n",
                                 "short.toml")
    run = commission_in_process(rig, config, seed=2, steps=("friction",))
    back = load_step_logs(write_step_logs(run.steps, tmp_path))["friction"]
    made = run.steps["friction"]
    for name in ("t_s", "seq", "y_m", "p_p_pa", "p_n_pa", "u_v"):
        assert np.array_equal(getattr(back, name), getattr(made, name)), name
    assert repr(back.segments) == repr(made.segments)  # repr: NaN fields compare equal, floats to the bit



@pytest.mark.parametrize("speed_m_per_s, rests", [(0.0, True), (1.5e-3, True), (3e-3, True), (2e-2, False)])
def test_the_probe_starts_on_a_resting_or_creeping_carriage_and_waits_out_a_moving_one(speed_m_per_s, rests):
    """A leaky valve creeps at the safe voltage (1.5-3 mm/s on 16 % of the campaign's drawn rigs,
    for longer than the wait): that carriage is steady, the probe takes its noise and flows about
    the creep, and it starts after REST_SAMPLES samples. One still on its way to a stop at 20 mm/s
    is waited for, and after REST_WAIT_S the step aborts saying how it moved."""
    from pybench.commissioning.programme import REST_SAMPLES, REST_WAIT_S, AbortRun, Sample, StepProgramme, \
        _await_rest

    config = load_commissioning(REPO / "config" / "commissioning" / "reference_rig.toml")
    prog = StepProgramme(config, "flow")
    rng = np.random.default_rng(7)
    noise = 2e-5  # m RMS: twice the reference sensor's, within the line's 0.1 mm

    def sample(k):
        t = 1e-3 * k
        return Sample(t, k + 1, -0.1 + speed_m_per_s * t + noise * rng.standard_normal(), 3e5, 3e5)

    gen = _await_rest(prog, sample(0))
    assert next(gen) == 0.0 and prog.settling
    k = 0
    try:
        while True:
            k += 1
            assert gen.send(sample(k)) == 0.0
    except StopIteration as done:
        assert rests and done.value.seq == REST_SAMPLES and not prog.settling
    except AbortRun as error:
        assert not rests and k > REST_WAIT_S / 1e-3 and "+20.0 mm/s" in str(error)


def test_a_predicted_limit_stops_at_the_end_stops_and_names_a_stall():
    """The prediction looks a stopping distance ahead, with twice the worst latency seen. A carriage
    heading into the stop that the step is approaching cannot be ahead of that stop: no abort, however
    late the samples came (a 0.1 s gap made a flow step abort 0.2 mm short of its stop). Heading
    for the soft stroke instead, it aborts, and the reason names the stall."""
    from pybench.commissioning.programme import AbortRun, Sample, StepRunner

    config = load_commissioning(REPO / "config" / "commissioning" / "reference_rig.toml")
    runner = StepRunner(config, "flow")
    runner.worst_latency_s = 0.15
    half, tol = config.geometry.half_stroke_m, config.limits.end_stop_tolerance_m
    lo = config.limits.soft_stroke_m[0]
    runner.prog.allowed_stroke_m = (lo, half + tol)  # approaching the +y stop
    # 12 mm ahead in 0.3 s: 8 mm beyond the stop, 4 mm beyond the stop's tolerance, had it no stop
    runner._predict(Sample(0.0, 1, half - 0.0044, 3e5, 3e5), 0.041, None)
    runner.prog.allowed_stroke_m = config.limits.soft_stroke_m
    with pytest.raises(AbortRun, match="stopped before the stroke limit.*worst gap between two samples was 150 ms"):
        runner._predict(Sample(0.0, 1, config.limits.soft_stroke_m[1] - 0.0044, 3e5, 3e5), 0.041, None)


def _friction_points(speeds, fc, ratio, vs, bv, noise_n=0.0, seed=0):
    """Steady cruises at +-speeds with the analytic friction F = sgn(v) [F_c + (F_s - F_c) e^-(v/v_s)^2] + b_v v."""
    from pybench.commissioning.fit import FrictionPoints

    v = np.concatenate([np.asarray(speeds, float), -np.asarray(speeds, float)])
    f = np.sign(v) * fc * (1.0 + (ratio - 1.0) * np.exp(-(v / vs) ** 2)) + bv * v
    f = f + np.random.default_rng(seed).normal(0.0, noise_n, v.size)
    return FrictionPoints(v, v, f, np.zeros_like(v), np.ones_like(v, bool))


@pytest.mark.parametrize("speeds, structure", [
    # a slow rig (a wide bore on a small valve): one cruise a direction above 60 mm/s
    ((0.004, 0.006, 0.009, 0.014, 0.021, 0.031, 0.047, 0.071), "stribeck"),
    # slower still: none above 50 mm/s; the cruises beyond twice the peak's speed give the slope
    ((0.004, 0.006, 0.008, 0.012, 0.017, 0.024, 0.034, 0.048), "stribeck"),
    # no cruise slow enough for a peak: Coulomb and viscous from the fast ones
    ((0.07, 0.1, 0.15, 0.2, 0.3), "fast-linear"),
])
def test_the_friction_fit_recovers_an_analytic_friction_on_slow_and_fast_programmes(speeds, structure):
    """Noise-free cruises of the analytic model (a peak of 1.28 over 12 mm/s where the cruises
    can see it): Coulomb and viscous to 1 % and the peak ratio to 0.02 (least squares on exact
    data: the tolerance is the solver's, and the bound on v_s); the jackknife under 2 %. On the
    first two, a fit that took the slope from every cruise (the peak among them) finds no
    viscous term at all."""
    from pybench.commissioning.fit import fit_friction, friction_structure

    with_peak = structure == "stribeck"
    fc, ratio, vs, bv = 33.6, (1.28 if with_peak else 1.0), 0.012, 55.4
    points = _friction_points(speeds, fc, ratio, vs, bv)
    assert friction_structure(points.v_m_per_s, points.force_n)[0] == structure
    est = fit_friction(points)
    assert est.coulomb_friction_n == pytest.approx(fc, rel=0.01)
    assert est.viscous_friction_n_s_per_m == pytest.approx(bv, rel=0.01)
    assert est.stribeck_peak_ratio == pytest.approx(ratio, abs=0.02)
    assert est.stribeck_observable == with_peak
    assert est.coulomb_jackknife_n < 0.02 * fc and est.viscous_jackknife_n_s_per_m < 0.02 * bv


def test_the_friction_jackknife_measures_the_spread_that_the_noise_gives():
    """0.3 N of force noise on the slow programme, 40 noise draws: the estimates of b_v scatter by
    their standard deviation (the reference, by Monte Carlo), and the jackknife's largest move,
    its median over the draws, is that spread within a factor of 2 (a leave-one-out move is of
    the order of one standard error). The estimates' mean is within 3 standard errors of the truth."""
    from pybench.commissioning.fit import fit_friction

    speeds = (0.004, 0.006, 0.008, 0.012, 0.017, 0.024, 0.034, 0.048)
    fits = [fit_friction(_friction_points(speeds, 46.0, 1.13, 0.012, 28.5, noise_n=0.3, seed=s)) for s in range(40)]
    bv = np.array([e.viscous_friction_n_s_per_m for e in fits])
    jackknife = np.median([e.viscous_jackknife_n_s_per_m for e in fits])
    spread = float(np.std(bv))
    assert spread / 2 < jackknife < 2 * spread, (jackknife, spread)
    assert abs(bv.mean() - 28.5) < 3 * spread / math.sqrt(bv.size), (bv.mean(), spread)
    assert all(e.stribeck_observable for e in fits)


def test_a_doubled_friction_fails_the_validation_gate_and_a_small_valve_the_fit_gate():
    """The other rig's run in process: its identification passes the validation and fit gates.
    The same identification with twice the friction, replayed on the same held-back
    excitation, fails the validation gate (the force, over its limit); with a valve 30 % too
    small the replay's loop makes up for it (the validation passes), and the fit gate, which
    holds the model against the bins, fails."""
    from pybench.commissioning.fit import identified_rig, identify
    from pybench.commissioning.gates import GATE_DEFAULTS, band_fit_errors
    from pybench.commissioning.report import validate
    from pybench.commissioning.valve_fit import valve_control_model

    rig = load_rig_config(REPO / RIGS["other"][0])
    run = commission_in_process(rig, load_commissioning(REPO / RIGS["other"][1]), seed=1)
    assert not run.aborted, run.abort_reason
    ident = identify(run.steps, intervals=False)

    def validation_fails(friction_scale: float, valve) -> bool:
        friction = dataclasses.replace(ident.friction,
                                       coulomb_friction_n=friction_scale * ident.friction.coulomb_friction_n,
                                       viscous_friction_n_s_per_m=friction_scale
                                       * ident.friction.viscous_friction_n_s_per_m)
        result = validate(dataclasses.replace(ident, rig=identified_rig(ident.config.geometry, valve, friction)),
                          run.steps["validation"])
        return (result["validation_nrmse_position"] > GATE_DEFAULTS.max_validation_nrmse_position
                or result["validation_nrmse_force"] > GATE_DEFAULTS.max_validation_nrmse_force)

    def fit_fails(valve) -> bool:
        model = valve_control_model(valve, ident.config.geometry, ident.flow, ident.working_range_pa)
        return max(band_fit_errors(ident.flow, model).values()) > GATE_DEFAULTS.max_fit_error

    small = dataclasses.replace(ident.valve, sonic_conductance_max_m3_per_s_pa=0.7
                                * ident.valve.sonic_conductance_max_m3_per_s_pa)
    assert not validation_fails(1.0, ident.valve) and not fit_fails(ident.valve)
    assert validation_fails(2.0, ident.valve)
    assert not validation_fails(1.0, small) and fit_fails(small)


def _gap_ident(branch: str, end: str, last_bin_pa: float, critical_ratio: float = 0.3):
    """The reference rig's file (7 bar supply, 1 bar exhaust) with an ISO valve of critical ratio
    ``critical_ratio`` (no intervals) and bins everywhere but between ``last_bin_pa`` and the
    working range's ``end`` on ``branch``: what :func:`end_gap_changes` and the gates read."""
    from types import SimpleNamespace

    from pybench.commissioning.valve_fit import ValveFit, _template

    config = load_commissioning(REPO / RIGS["reference"][1])
    valve = dataclasses.replace(_template(config.geometry), sonic_conductance_max_m3_per_s_pa=2e-8,
                                critical_ratio=critical_ratio, leak_fraction=0.02)
    working = (1.05e5, 6.95e5)
    full = {"bins": 50, "low_end_gap_pa": 0.0, "high_end_gap_pa": 0.0, "largest_gap_pa": 5e3,
            "largest_gap_at_pa": 3e5, "largest_gap_flow_fraction": 0.0}
    gap = last_bin_pa - working[0] if end == "low" else working[1] - last_bin_pa
    coverage = {"phi": full, "psi_pos": full, "psi_neg": full}
    coverage[branch] = dict(full, **{f"{end}_end_gap_pa": gap})
    return SimpleNamespace(config=config, valve_fit=ValveFit(valve, 0.0, 100, ()), working_range_pa=working,
                           coverage=coverage)


def _elliptic_drop(ratio: float, b: float) -> float:
    """1 - the ISO 6358 subsonic shape at a pressure ratio: how far a path's flow is below its choked flow."""
    return 1.0 - math.sqrt(1.0 - ((ratio - b) / (1.0 - b)) ** 2) if ratio > b else 0.0


@pytest.mark.parametrize("last_bin_pa, b, passes", [(1.9e5, 0.3, True), (2.2e5, 0.3, True), (2.2e5, 0.1, False),
                                                    (2.5e5, 0.3, False)])
def test_an_end_gap_passes_where_the_fitted_valve_is_flat_across_it(last_bin_pa, b, passes):
    """psi(+)'s low end: across the gap from the last bin down to 1.05 bar the fill's flow rises
    from its subsonic value at the last bin to the choked flow, so the change is the elliptic
    shape's drop at the last bin's ratio: 0 at 1.9 bar with b P_S = 2.1 bar (inside the choked
    flow), 0.02 % at 2.2 bar, but 2.9 % there with b = 0.1 (the curve leaves the choked flow at
    0.7 bar and is still falling). The fill path's leak is the same at 0 and 1 V and cancels in
    psi(+), so the figure is the formula's to rounding (1e-9). The gap passes where the change
    is within max_end_gap_change (2 %) and the gap within max_inner_gap (20 %; from 2.5 bar it is
    25 %, however flat)."""
    from pybench.commissioning.gates import GATE_DEFAULTS, _coverage_gates, end_gap_changes

    ident = _gap_ident("psi_pos", "low", last_bin_pa, critical_ratio=b)
    changes = end_gap_changes(ident)
    # the full scale is psi(+) at the working range's low end, where b = 0.1 is not yet choked
    shape_low, shape_last = 1.0 - _elliptic_drop(1.05e5 / 7e5, b), 1.0 - _elliptic_drop(last_bin_pa / 7e5, b)
    expected = (shape_low - shape_last) / shape_low
    assert changes[("psi_pos", "low")] == pytest.approx(expected, abs=1e-9)
    gates = {g.name: g for g in _coverage_gates(ident.coverage, ident.working_range_pa, GATE_DEFAULTS, changes)}
    gate = gates["coverage.psi_pos.low_end"]
    assert gate.value > GATE_DEFAULTS.max_end_gap  # every case is a gap the 8 % alone would fail
    assert gate.passed == passes
    assert all(g.passed for name, g in gates.items() if name != "coverage.psi_pos.low_end")


@pytest.mark.parametrize("last_bin_pa, passes", [(3.9e5, True), (4.5e5, False)])
def test_an_end_gap_wider_than_the_inner_gap_limit_passes_only_inside_the_choked_flow(last_bin_pa, passes):
    """A valve with b = 0.6 is choked below 4.2 bar: psi(+)'s gap from 3.9 bar down (48 % of the
    range) lies wholly in the choked flow, which does not depend on the chamber's pressure, and
    passes. From 4.5 bar (58 %) the curve changes by 0.6 % across it, flat enough, but the bins
    then rest on the ISO curve's shape beyond max_inner_gap (20 %), which no bin confirms."""
    from pybench.commissioning.gates import GATE_DEFAULTS, _coverage_gates, choked_ends_pa, end_gap_changes

    ident = _gap_ident("psi_pos", "low", last_bin_pa, critical_ratio=0.6)
    changes = end_gap_changes(ident)
    assert changes[("psi_pos", "low")] == pytest.approx(_elliptic_drop(last_bin_pa / 7e5, 0.6), abs=1e-9)
    assert changes[("psi_pos", "low")] <= GATE_DEFAULTS.max_end_gap_change
    gates = {g.name: g for g in _coverage_gates(ident.coverage, ident.working_range_pa, GATE_DEFAULTS, changes,
                                                choked_ends_pa(ident))}
    gate = gates["coverage.psi_pos.low_end"]
    assert gate.value > GATE_DEFAULTS.max_inner_gap and gate.passed == passes


@pytest.mark.parametrize("branch, end, last_bin_pa", [("phi", "low", 1.7e5), ("psi_neg", "low", 1.7e5)])
def test_an_end_gap_where_the_valve_is_steep_fails(branch, end, last_bin_pa):
    """Next to exhaust the exhaust path's subsonic flow rises from 0 at P_E as the square root of
    the pressure difference: phi (the leak's part of it) and psi(-) change by more than twice the
    2 % over 65 kPa (11 % of the range), so the bins at 1.7 bar do not confirm the model down to
    1.05 bar. psi(-) is the exhaust path's flow, upstream pressure p times the shape at P_E / p:
    0.91 at 1.7 bar, 0.36 at 1.05 bar with b = 0.3, against the choked 6.95 bar at the range's
    top: 17 % of full scale."""
    from pybench.commissioning.gates import GATE_DEFAULTS, _coverage_gates, end_gap_changes

    ident = _gap_ident(branch, end, last_bin_pa)
    changes = end_gap_changes(ident)
    if branch == "psi_neg":
        def exhaust(p):
            return p * (1.0 - _elliptic_drop(1e5 / p, 0.3))
        expected = (exhaust(last_bin_pa) - exhaust(1.05e5)) / exhaust(6.95e5)
        assert changes[(branch, end)] == pytest.approx(expected, rel=1e-6)
    assert changes[(branch, end)] > 2 * GATE_DEFAULTS.max_end_gap_change
    gates = {g.name: g for g in _coverage_gates(ident.coverage, ident.working_range_pa, GATE_DEFAULTS, changes)}
    gate = gates[f"coverage.{branch}.{end}_end"]
    assert GATE_DEFAULTS.max_end_gap < gate.value < GATE_DEFAULTS.max_inner_gap and not gate.passed
