"""Physical sanity of the simulated rig: pressure bounds, equilibrium, mass balance, end stops."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pybench.rig.rig_config import load_rig_config
from pybench.rig.simulator import PlantState, RigSimulator

RIG = load_rig_config(Path(__file__).resolve().parent.parent / "config" / "reference_rig.toml")
DT = 1e-3
HALF = 0.5 * RIG.mechanics.stroke_m
P_S = RIG.gas.supply_pressure_pa
P_E = RIG.gas.exhaust_pressure_pa
BANG_BANG = np.r_[np.full(1500, 10.0), np.full(1500, -10.0), np.full(1500, 10.0)]


def volumes(rig, y):
    m = rig.mechanics
    return (m.dead_volume_p_m3 + m.piston_area_p_m2 * (0.5 * m.stroke_m + y),
            m.dead_volume_n_m3 + m.piston_area_n_m2 * (0.5 * m.stroke_m - y))


@pytest.mark.parametrize(
    "name, overrides, u, tolerance_pa",
    [
        # Full-stroke bang-bang, three end-stop impacts at ~0.6-0.7 m/s. The compressed chamber is
        # open to exhaust and the expanding one to supply, so the exact model stays inside
        # [P_E, P_S] (observed 100658 .. 699750 Pa); 1 kPa covers the RK4 error during the
        # impacts (<= 400 Pa against Radau, see test_simulator).
        ("bang-bang from the - stop", {"initial": {"position_m": -HALF}}, BANG_BANG, 1.0e3),
        ("bang-bang from the + stop", {"initial": {"position_m": HALF}}, -BANG_BANG, 1.0e3),
        # 47 kg reversed at full speed 80 mm before the + stop: chamber N turns to supply while the
        # piston still compresses it at S_N v ~ 2.7e-3 m^3/s, faster than the valve can return
        # the air to supply, so p_N overshoots P_S (observed +11 kPa, 1.6 %). Bound: were all the
        # kinetic energy (1/2 M v^2 = 8.5 J) stored in the ~4e-4 m^3 chamber without any flow
        # back, the rise would be ~sqrt(2 E k p / V) ~ 1.9e5 Pa; the reverse flow through the
        # supply path keeps it an order of magnitude below that. 25 kPa (3.6 %) holds with room.
        ("47 kg reversed at full speed", {"mechanics": {"mass_kg": 47.0}, "initial": {"position_m": -HALF}},
         np.r_[np.full(700, 10.0), np.full(800, -10.0)], 25.0e3),
    ],
)
def test_pressures_stay_between_exhaust_and_supply(name, overrides, u, tolerance_pa):
    result = RigSimulator(RIG.with_overrides(overrides)).simulate(u, DT)
    pressures = np.concatenate([result.p_p_pa, result.p_n_pa])
    assert np.all(np.isfinite(pressures))
    assert pressures.min() >= P_E - tolerance_pa, name
    assert pressures.max() <= P_S + tolerance_pa, name
    if name.startswith("47 kg"):
        assert pressures.max() > P_S  # the compression overshoot is real, and small


def test_with_zero_input_and_no_load_the_chambers_settle_at_the_leakage_equilibrium():
    # From mid-stroke, (S_P - S_N)(p - P_E) ~ 211 N pushes the carriage slowly (against the
    # pneumatic spring and 40 N of Coulomb friction) onto the + stop, where it arrives after
    # ~250 s; the chambers' leak flows then relax them to p_eq with time constants V / (k r T
    # dq/dp) of ~17 s for the large chamber. By 700 s the offsets are < 1e-4 Pa (the rest of
    # the 1e-3 Pa tolerance is the brentq root's and the floating-point stall's).
    sim = RigSimulator(RIG)
    p_eq = sim.valve.leakage_equilibrium_pressure_pa()
    result = sim.simulate(np.zeros(700), 1.0)
    assert_allclose([result.p_p_pa[-1], result.p_n_pa[-1]], [p_eq, p_eq], rtol=0, atol=1e-3)
    assert abs(sim.valve.mass_flow(0.0, result.p_p_pa[-1])) < 1e-12
    # The carriage rests against the + stop with the contact force balancing the pistons:
    # penetration = (S_P p_P - S_N p_N - (S_P - S_N) P_E) / K (v = 0, so no friction, no damping).
    m = RIG.mechanics
    force = (m.piston_area_p_m2 * result.p_p_pa[-1] - m.piston_area_n_m2 * result.p_n_pa[-1]
             - (m.piston_area_p_m2 - m.piston_area_n_m2) * P_E)
    # rtol 1e-6: the residual velocity is ~1e-13 m/s (a floating-point stall of y near 0.25 m).
    assert_allclose(result.y_m[-1] - HALF, force / m.end_stop_stiffness_n_per_m, rtol=1e-6)


@pytest.mark.parametrize(
    "name, overrides, u",
    [
        ("bang-bang with three impacts", {"initial": {"position_m": -HALF}}, BANG_BANG),
        ("sine with spool lag", {"valve": {"spool_lag_enabled": True}},
         6.0 * np.sin(2 * np.pi * 3 * DT * np.arange(3000))),
        ("isothermal k = 1", {"gas": {"polytropic_k": 1.0}, "initial": {"position_m": -HALF}}, BANG_BANG),
        ("step load, heavy mass", {"mechanics": {"mass_kg": 47.0},
                                   "load": {"kind": "step", "amplitude_n": 600.0, "start_s": 0.5}},
         np.full(2000, 3.0)),
    ],
)
def test_each_chamber_balances_mass_as_eq_34_implies(name, overrides, u):
    # Eq. 34 is V dp/dt = k r T q_m - k p dV/dt, so d(pV)/dt = k r T q_m - (k - 1) p dV/dt:
    #     integral(q_m dt) = [Delta(p V) + (k - 1) integral(p dV)] / (k r T).
    # The simulator integrates integral(q_m dt) and integral(p dV) along with the state. The
    # identity is exact for the ODE; the RK4 solution keeps it to its integration error of the
    # products p V (observed 1.7e-9 of the transferred mass, at the impacts). 2e-8 relative.
    rig = RIG.with_overrides(overrides)
    result = RigSimulator(rig).simulate(u, DT)
    k = rig.gas.polytropic_k
    rt = rig.gas.gas_constant_j_per_kg_k * rig.gas.temperature_k
    v_p, v_n = volumes(rig, result.y_m)
    for p, v, mass_in, work in ((result.p_p_pa, v_p, result.mass_in_p_kg, result.work_p_j),
                                (result.p_n_pa, v_n, result.mass_in_n_kg, result.work_n_j)):
        implied = (p * v - p[0] * v[0] + (k - 1) * work) / (k * rt)
        scale = np.abs(mass_in).max()
        assert scale > 1e-4  # air did flow
        assert_allclose(mass_in, implied, rtol=0, atol=2e-8 * scale, err_msg=name)
        naive = (p * v - p[0] * v[0]) / rt  # Delta(p V / r T): plain mass conservation
        if k == 1.0:
            assert_allclose(mass_in, naive, rtol=0, atol=2e-8 * scale)
        else:
            assert np.abs(mass_in - naive).max() > 0.01 * scale  # the (k - 1) p dV term matters


@pytest.mark.parametrize("mass_kg", [17.0, 47.0])
def test_end_stops_stop_the_carriage_without_blowing_up(mass_kg):
    rig = RIG.with_overrides({"mechanics": {"mass_kg": mass_kg}, "initial": {"position_m": -HALF}})
    result = RigSimulator(rig).simulate(BANG_BANG, DT)
    assert np.all(np.isfinite(result.y_m)) and np.all(np.isfinite(result.v_m_per_s))
    # Bound on the penetration: with no damping, the impact at v_max stores 1/2 M v^2 in the
    # contact spring, d = v sqrt(M / K), on top of the static push of the pressures,
    # S_P P_S / K (0.35 mm).
    m = rig.mechanics
    v_max = np.abs(result.v_m_per_s).max()
    bound = v_max * math.sqrt(m.mass_kg / m.end_stop_stiffness_n_per_m) + m.piston_area_p_m2 * P_S / \
        m.end_stop_stiffness_n_per_m
    penetration = np.maximum(result.y_m - HALF, -HALF - result.y_m).max()
    assert 0 < penetration < bound
    # At the end of each 1.5 s push the carriage has stopped against the stop: it only creeps
    # (< 0.2 mm/s, against 0.6 m/s during the stroke) while the chamber pressures finish
    # building up and the contact spring takes the growing force.
    for k in (1500, 3000, 4500):
        assert abs(result.v_m_per_s[k]) < 2e-4
        assert abs(abs(result.y_m[k]) - HALF) < 1e-3


def test_external_load_shifts_the_resting_force_balance():
    # Against the + stop at rest, a constant external force F_load (positive opposes +y) is taken
    # by the contact: the penetration drops by F_load / K relative to the no-load rest.
    start = PlantState(0.0, HALF, 0.0, 6.0e5, 2.0e5, 10.0)
    runs = {}
    for load in (0.0, 500.0):
        rig = RIG.with_overrides({"load": {"kind": "step", "amplitude_n": load}})
        result = RigSimulator(rig, initial_state=start).simulate(np.full(1000, 10.0), DT)
        m = rig.mechanics
        force = (m.piston_area_p_m2 * result.p_p_pa[-1] - m.piston_area_n_m2 * result.p_n_pa[-1]
                 - (m.piston_area_p_m2 - m.piston_area_n_m2) * P_E - load)
        # At rest (|v| ~ 1e-9 m/s: Coulomb tanh(v/1e-3) < 1e-6 of 40 N, damping ~2e-5 N) the contact
        # carries the rest: rtol 1e-6 of the ~3 kN force.
        assert abs(result.v_m_per_s[-1]) < 1e-7
        assert_allclose((result.y_m[-1] - HALF) * m.end_stop_stiffness_n_per_m, force, rtol=1e-6)
        runs[load] = result
    assert runs[500.0].y_m[-1] < runs[0.0].y_m[-1]
