"""The simulated rig (pybench.rig.simulator, pybench.rig.sensors) against independent references.

The whole-model reference is ``rig_reference.ReferenceRig``: the same
equations written again in plain Python and integrated by scipy's Radau at
rtol 1e-9, restarted at every input change. The simulator runs its default
fixed-step RK4 (0.2 ms sub-steps, 5 per 1 ms sample). Comparisons are at the
sample instants.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pybench.rig.rig_config import load_rig_config
from pybench.rig.sensors import sensor_channels
from pybench.rig.simulator import PlantState, RigSimulator
from rig_reference import ReferenceRig

RIG = load_rig_config(Path(__file__).resolve().parent.parent / "config" / "reference_rig.toml")
DT = 1e-3
T200 = DT * np.arange(200)
HALF = 0.5 * RIG.mechanics.stroke_m


def _deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for key, value in b.items():
        out[key] = _deep_merge(out[key], value) if isinstance(value, dict) and key in out else value
    return out


def noise_free(rig=RIG, **more):
    """The rig with the sensor noise off (plus other overrides)."""
    overrides = {"sensors": {"position": {"noise_sigma_m": 0.0}, "pressure": {"noise_sigma_pa": 0.0},
                             "velocity": {"noise_sigma_m_per_s": 0.0}}}
    return rig.with_overrides(_deep_merge(overrides, more))


def run_both(rig, u, breaks=()):
    sim = RigSimulator(rig)
    s = sim.state
    x0 = [s.y_m, s.v_m_per_s, s.p_p_pa, s.p_n_pa] + ([s.spool_v] if rig.valve.spool_lag_enabled else [])
    result = sim.simulate(u, DT)
    reference = ReferenceRig(rig).simulate(x0, u, DT, breaks=breaks)
    mine = np.column_stack([result.y_m, result.v_m_per_s, result.p_p_pa, result.p_n_pa]
                           + ([result.spool_v] if rig.valve.spool_lag_enabled else []))
    return mine, reference


# Runs without contact. Where the ISO flow and the tanh Coulomb friction are smooth across
# a sub-step, RK4 is far below any sensor resolution: observed worst 1.5e-7 m, 6e-6 m/s,
# 0.37 Pa (the step-load run, whose carriage crosses the 1 mm/s tanh region again, curvature
# 1/v_c^2). SMOOTH allows ~3x on that: 5e-7 m is 0.07 LSB of the position sensor, 1.5 Pa 0.14
# LSB of the pressure sensors.
SMOOTH = (5e-7, 3e-5, 1.5, 1.5)
# With the spool lag, the spool position crosses u = 0 inside sub-steps, where q_m has a kink
# in u (max(+-u, 0) in the conductances); RK4 loses order over those sub-steps: observed
# 5.6e-7 m, 2.4e-5 m/s, 1.5 Pa, 6.6e-7 V. About 4x on that: still 0.26 LSB and 0.5 LSB.
SPOOL = (2e-6, 1e-4, 5.0, 5.0, 3e-6)
T300 = DT * np.arange(300)
STRIBECK_RIG = RIG.with_overrides({"mechanics": {"coulomb_friction_n": 120.0, "stribeck_peak_ratio": 1.5,
                                                 "stribeck_velocity_m_per_s": 0.01}})
SMOOTH_CASES = {
    "step 4 V": (RIG, np.r_[np.zeros(20), np.full(280, 4.0)], (), SMOOTH),
    "sine 3 V 5 Hz": (RIG, 3.0 * np.sin(2 * np.pi * 5 * T200), (), SMOOTH),
    "sine -6..6 V 10 Hz with spool lag": (RIG.with_overrides({"valve": {"spool_lag_enabled": True}}),
                                         6.0 * np.sin(2 * np.pi * 10 * T200), (), SPOOL),
    "ramp load 300 N": (RIG.with_overrides({"load": {"kind": "ramp", "amplitude_n": 300.0, "start_s": 0.02,
                                                     "duration_s": 0.08}}), np.full(200, 2.0), (), SMOOTH),
    "sine load 150 N 8 Hz": (RIG.with_overrides({"load": {"kind": "sine", "amplitude_n": 150.0,
                                                          "frequency_hz": 8.0}}), np.full(200, -1.5), (), SMOOTH),
    "step load 400 N at 50 ms": (RIG.with_overrides({"load": {"kind": "step", "amplitude_n": 400.0,
                                                              "start_s": 0.05}}), np.full(150, 1.0), (50,), SMOOTH),
    # Stick-slip: a slow sine on a carriage with 120 N Coulomb friction and a 1.5x
    # breakaway peak over v_s = 10 mm/s, so the carriage sticks, breaks away and sticks
    # again across the Stribeck curve (the same SMOOTH tolerances: the curve is smooth).
    "Stribeck stick-slip 0.6 V 4 Hz": (STRIBECK_RIG, 0.6 * np.sin(2 * np.pi * 4 * T300), (), SMOOTH),
}


@pytest.mark.parametrize("name", list(SMOOTH_CASES))
def test_open_loop_run_matches_the_reference_integrator(name):
    rig, u, breaks, atol = SMOOTH_CASES[name]
    mine, reference = run_both(rig, u, breaks)
    assert mine.shape[1] == len(atol)
    for column in range(mine.shape[1]):
        assert_allclose(mine[:, column], reference[:, column], rtol=0, atol=atol[column],
                        err_msg=f"{name}, state {column}")
    assert np.abs(reference[:, 0]).max() < HALF  # no contact in these runs


def test_the_stribeck_peak_changes_the_motion_well_beyond_the_reference_tolerance():
    # The reference comparison above could only pass with the peak ignored on both sides
    # if the peak did not matter; it does: against plain Coulomb friction the stick-slip
    # run moves differently by far more than the tolerance.
    u = 0.6 * np.sin(2 * np.pi * 4 * T300)
    with_peak = RigSimulator(STRIBECK_RIG).simulate(u, DT).y_m
    plain = RigSimulator(STRIBECK_RIG.with_overrides({"mechanics": {"stribeck_peak_ratio": 1.0}})).simulate(u, DT).y_m
    assert np.abs(with_peak - plain).max() > 100 * SMOOTH[0]


# Bang-bang into an end stop at ~0.2 m/s. The penalty contact is stiff (sqrt(K/M) = 767
# rad/s) and only C0 (kink where the contact ends, clamp), so RK4's error jumps during the
# ~10 ms impact: observed 7.4e-6 m (< 1 position LSB, 7.6e-6 m), 6.4e-3 m/s, 370 Pa (~1 sigma
# of the pressure noise) transiently. Tolerances: 2.5x that over the whole run; and once the
# impact is over (the last sample, 100 ms later) back near the smooth-run level.
IMPACT_ATOL = [2e-5, 2e-2, 1.5e3, 1.5e3]
AFTER_IMPACT_ATOL = [1e-6, 1e-5, 2.0, 2.0]


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_bang_bang_into_an_end_stop_matches_the_reference_integrator(side):
    rig = RIG.with_overrides({"initial": {"position_m": 0.15 * side}})
    u = side * np.r_[np.full(300, 10.0), np.full(100, -10.0)]
    mine, reference = run_both(rig, u)
    assert side * reference[:, 0].max() > HALF if side > 0 else reference[:, 0].min() < -HALF  # it hits
    for column in range(4):
        assert_allclose(mine[:, column], reference[:, column], rtol=0, atol=IMPACT_ATOL[column])
        assert_allclose(mine[-1, column], reference[-1, column], rtol=0, atol=AFTER_IMPACT_ATOL[column])


class _ReferenceWithDifferentiator(ReferenceRig):
    """The reference plus the velocity channel's analog filter, dz/dt = (y - z)/tau."""

    def __call__(self, t, x, u, t_segment_mid=0.0):
        return super().__call__(t, x[:4], u, t_segment_mid) + [
            (x[0] - x[4]) / self.rig.sensors.velocity.filter_time_constant_s]


def test_velocity_channel_is_the_analog_differentiator_of_the_position():
    rig = noise_free(sensors={"velocity": {"enabled": True, "bits": 32}})
    u = 3.0 * np.sin(2 * np.pi * 5 * T200)
    sim = RigSimulator(rig)
    s = sim.state
    result = sim.simulate(u, DT)
    reference = _ReferenceWithDifferentiator(rig).simulate([s.y_m, s.v_m_per_s, s.p_p_pa, s.p_n_pa, s.y_m], u, DT)
    tau = rig.sensors.velocity.filter_time_constant_s
    # (y - z)/tau amplifies the integration errors of y and z (both ~1e-8 m, largely common) by
    # 1/tau = 333/s; observed 9e-7 m/s. 5e-6 m/s leaves 5x; the 32-bit LSB is 1e-9 m/s.
    assert_allclose(result.velocity_m_s, (reference[:, 0] - reference[:, 4]) / tau, rtol=0, atol=5e-6)
    assert np.abs(result.velocity_m_s).max() > 0.05  # it does measure a motion


def test_velocity_reading_is_nan_when_the_channel_is_disabled():
    result = RigSimulator(RIG).simulate(np.full(10, 2.0), DT)
    assert np.all(np.isnan(result.velocity_m_s))
    assert np.all(np.isfinite(result.position_m)) and np.all(np.isfinite(result.pressure_p_pa))


def test_simulate_equals_repeated_advance_bit_for_bit():
    rig = RIG.with_overrides({"sensors": {"velocity": {"enabled": True}, "position": {"delay_samples": 2}},
                              "valve": {"spool_lag_enabled": True}})
    u = 5.0 * np.sin(2 * np.pi * 2 * DT * np.arange(2600))  # crosses two noise-block refills (1024 rows)
    batch = RigSimulator(rig).simulate(u, DT)
    stepper = RigSimulator(rig)
    steps = [stepper.advance(uk, DT) for uk in u]
    states = np.array([stepper_state for stepper_state, _ in steps])
    samples = np.array([sample for _, sample in steps])
    assert_array_equal(states[:, 1:5], np.column_stack([batch.y_m, batch.v_m_per_s, batch.p_p_pa, batch.p_n_pa])[1:])
    assert_array_equal(samples[:, 1:], np.column_stack([batch.position_m, batch.velocity_m_s, batch.pressure_p_pa,
                                                        batch.pressure_n_pa])[1:])
    assert_allclose(samples[:, 0], DT * np.arange(1, u.size + 1), rtol=1e-12)  # sample times


def test_default_initial_state_is_mid_stroke_at_rest_at_the_leakage_equilibrium():
    sim = RigSimulator(RIG)
    p_eq = sim.valve.leakage_equilibrium_pressure_pa()
    assert sim.state == PlantState(0.0, 0.0, 0.0, p_eq, p_eq, 0.0)
    assert sim.sample.t_s == 0.0  # the reading taken at the initial state
    given = PlantState(0.0, -0.1, 0.0, 3.0e5, 4.0e5, 0.0)
    assert RigSimulator(RIG, initial_state=given).state == given


@pytest.mark.parametrize("dt, substeps", [(1e-3, 5), (1.1e-3, 6), (2e-4, 1), (1e-4, 1), (1e-2, 50)])
def test_each_step_is_split_into_equal_substeps_no_longer_than_the_maximum(dt, substeps):
    sim = RigSimulator(RIG)
    state, sample = sim.advance(1.0, dt)
    assert sim.substeps_per_step == substeps
    assert state.t_s == sample.t_s == dt


@pytest.mark.parametrize("mass_kg, coulomb_n, ratio", [(10.0, 120.0, 1.5), (17.0, 120.0, 1.0), (60.0, 80.0, 1.2)])
def test_a_stiff_sticking_friction_shortens_the_substeps_to_one_over_its_rate(mass_kg, coulomb_n, ratio):
    # A stuck carriage sees a damping F_s / v_c + b_v: its rate on M bounds the sub-step
    # (h lambda <= 1) wherever that is below max_substep_s.
    rig = RIG.with_overrides({"mechanics": {"mass_kg": mass_kg, "coulomb_friction_n": coulomb_n,
                                            "stribeck_peak_ratio": ratio}})
    m = rig.mechanics
    rate = (coulomb_n * ratio / m.coulomb_smoothing_m_per_s + m.viscous_friction_n_s_per_m) / mass_kg
    sim = RigSimulator(rig)
    sim.advance(0.0, DT)
    assert sim.substeps_per_step == max(5, math.ceil(DT * rate))


def test_input_saturates_at_the_valve_limit():
    rig = RIG.with_overrides({"sensors": {"velocity": {"enabled": True}}})  # no NaN: tuples compare equal
    a, b = RigSimulator(rig), RigSimulator(rig)
    for _ in range(20):
        assert a.advance(25.0, DT) == b.advance(10.0, DT)
    assert a.state.spool_v == 10.0


def test_spool_lag_is_a_first_order_lag():
    rig = RIG.with_overrides({"valve": {"spool_lag_enabled": True}})
    result = RigSimulator(rig).simulate(np.full(20, 10.0), DT)
    tau = rig.valve.spool_lag_s
    # RK4 on du/dt = -u/tau with h/tau = 0.1: 9e-8 relative per sub-step, < 4e-6 V in all.
    assert_allclose(result.spool_v, 10.0 * (1 - np.exp(-result.t_s / tau)), rtol=0, atol=2e-5)


@pytest.mark.parametrize(
    "y, v, force",
    [
        (0.0, 1.0, 0.0),  # inside the stroke
        (HALF, 1.0, 0.0),  # touching, not penetrating
        (HALF + 1e-3, 0.0, 1e7 * 1e-3),  # stiffness only
        (HALF + 1e-3, 0.1, 1e7 * 1e-3 + 2e4 * 0.1),  # deeper: damping adds
        (HALF + 1e-3, -1.0, 0.0),  # fast rebound: the damping would pull, the force is clamped to 0
        (HALF + 5e-5, 0.1, 1e7 * 5e-5 + 0.5 * 2e4 * 0.1),  # damping ramps in over the first 0.1 mm
        (-HALF - 1e-3, 0.0, -1e7 * 1e-3),  # lower stop pushes towards +y
        (-HALF - 1e-3, -0.1, -(1e7 * 1e-3 + 2e4 * 0.1)),
        (-HALF - 1e-3, 1.0, 0.0),
    ],
)
def test_end_stop_contact_force_only_pushes(y, v, force):
    # rtol: the penetration y - l/2 is computed from y, losing ~1e-13 relative of 1e-3 m.
    assert_allclose(RigSimulator(RIG).end_stop_force_n(y, v), force, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_refused(bad):
    sim = RigSimulator(RIG)
    before = sim.state
    with pytest.raises(ValueError, match="u_v must be finite"):
        sim.advance(bad, DT)
    assert sim.state == before


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan])
def test_bad_step_is_refused(dt):
    with pytest.raises(ValueError, match="dt_s must be finite and > 0"):
        RigSimulator(RIG).advance(1.0, dt)


def test_initial_state_outside_the_stroke_is_refused():
    with pytest.raises(ValueError, match=r"initial_state.y_m must be inside"):
        RigSimulator(RIG, initial_state=PlantState(0.0, 0.3, 0.0, 3e5, 3e5, 0.0))


# ---------------------------------------------------------------------------
# Sensors
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("index, lsb", [(0, 0.5 / 2**16), (1, 4.0 / 2**16), (2, 7e5 / 2**16), (3, 7e5 / 2**16)])
def test_quantization_step_is_the_range_over_2_to_the_16(index, lsb):
    assert sensor_channels(RIG)[index].lsb == lsb


def test_noise_free_readings_are_the_nearest_code_of_the_true_value():
    rig = noise_free(sensors={"velocity": {"enabled": True}})
    result = RigSimulator(rig).simulate(3.0 * np.sin(2 * np.pi * 5 * T200), DT)
    channels = sensor_channels(rig)
    for channel, reading, true in zip(channels, (result.position_m, result.velocity_m_s, result.pressure_p_pa,
                                                 result.pressure_n_pa),
                                      (result.y_m, None, result.p_p_pa, result.p_n_pa)):
        codes = (reading - channel.range_lo) / channel.lsb
        assert_array_equal(codes, np.round(codes))  # on the ADC grid (lsb is a power-of-2 fraction)
        if true is not None:
            # Nearest code: within half an LSB (plus the rounding of lo + code * lsb).
            assert np.all(np.abs(reading - true) <= channel.lsb * (0.5 + 1e-9))


def test_readings_clip_to_the_sensor_range():
    rig = noise_free(sensors={"position": {"range_m": [-0.05, 0.05]}}, initial={"position_m": -0.1})
    result = RigSimulator(rig).simulate(np.full(600, 10.0), DT)
    top = -0.05 + (2**16 - 1) * (0.1 / 2**16)  # the top code reads hi - lsb
    assert result.position_m[0] == -0.05  # below the range: code 0
    assert result.position_m[-1] == top  # above the range: the top code
    assert result.y_m[-1] > 0.05
    channel = sensor_channels(rig)[0]
    assert_array_equal(channel.quantize([-1.0, 1.0]), [-0.05, top])


@pytest.mark.parametrize("index, sigma_key", [(0, "noise_sigma_m"), (1, "noise_sigma_m_per_s"),
                                               (2, "noise_sigma_pa"), (3, "noise_sigma_pa")])
def test_noise_standard_deviation_matches_the_config(index, sigma_key):
    rig = RIG.with_overrides({"sensors": {"velocity": {"enabled": True}}})
    n = 20000
    sim = RigSimulator(rig)
    s = sim.state
    reading_names = ("position_m", "velocity_m_s", "pressure_p_pa", "pressure_n_pa")
    result = sim.simulate(3.0 * np.sin(2 * np.pi * 0.5 * DT * np.arange(n)), DT)
    if index == 1:  # the true value of the velocity channel is the filter's output: use a noise-free twin
        true = RigSimulator(noise_free(rig), initial_state=s).simulate(
            3.0 * np.sin(2 * np.pi * 0.5 * DT * np.arange(n)), DT).velocity_m_s
    else:
        true = getattr(result, ("y_m", None, "p_p_pa", "p_n_pa")[index])
    error = getattr(result, reading_names[index]) - true
    channel = sensor_channels(rig)[index]
    sigma = {"noise_sigma_m": rig.sensors.position.noise_sigma_m, "noise_sigma_pa": rig.sensors.pressure.noise_sigma_pa,
             "noise_sigma_m_per_s": rig.sensors.velocity.noise_sigma_m_per_s}[sigma_key]
    # The reading is Q(x + sigma n). While x moves across the LSBs the quantization error is
    # uniform and independent of the noise: Var = sigma^2 + lsb^2/12 (for the position,
    # lsb = 7.6e-6 m is larger than sigma = 5e-6 m, so this matters). For the velocity channel
    # the twin's own quantization adds another lsb^2/12. The std of a std estimate from n
    # samples is ~std / sqrt(2 n) = 0.5 %: rtol 3 % is 6 of those. Mean: 6 std / sqrt(n).
    extra = 2 if index == 1 else 1
    expected = math.sqrt(sigma**2 + extra * channel.lsb**2 / 12)
    assert_allclose(error.std(), expected, rtol=0.03)
    assert abs(error.mean()) < 6 * expected / math.sqrt(n)


def test_same_seed_gives_the_same_samples_and_another_seed_other_samples():
    u = np.full(300, 2.0)
    a = RigSimulator(RIG, seed=7).simulate(u, DT)
    b = RigSimulator(RIG, seed=7).simulate(u, DT)
    c = RigSimulator(RIG, seed=8).simulate(u, DT)
    assert_array_equal(a.position_m, b.position_m)
    assert_array_equal(a.pressure_n_pa, b.pressure_n_pa)
    assert not np.array_equal(a.pressure_p_pa, c.pressure_p_pa)
    assert_array_equal(a.y_m, c.y_m)  # the noise never feeds back into the plant
    sim = RigSimulator(RIG, seed=7)
    sim.simulate(u, DT)
    sim.reset(seed=7)
    assert_array_equal(sim.simulate(u, DT).pressure_p_pa, a.pressure_p_pa)


@pytest.mark.parametrize("channel, delay", [("position", 1), ("position", 5), ("pressure", 3), ("velocity", 7)])
def test_delay_shifts_the_readings_by_exactly_n_samples(channel, delay):
    base = RIG.with_overrides({"sensors": {"velocity": {"enabled": True}}})
    delayed_rig = base.with_overrides({"sensors": {channel: {"delay_samples": delay}}})
    u = 4.0 * np.sin(2 * np.pi * 3 * DT * np.arange(400))
    plain = RigSimulator(base).simulate(u, DT)
    delayed = RigSimulator(delayed_rig).simulate(u, DT)
    names = {"position": ["position_m"], "pressure": ["pressure_p_pa", "pressure_n_pa"],
             "velocity": ["velocity_m_s"]}
    for name in ("position_m", "velocity_m_s", "pressure_p_pa", "pressure_n_pa"):
        p, d = getattr(plain, name), getattr(delayed, name)
        if name in names[channel]:
            assert_array_equal(d[delay:], p[:-delay])
            assert_array_equal(d[:delay], np.full(delay, p[0]))  # before that: the first reading
        else:
            assert_array_equal(d, p)
    assert_array_equal(plain.y_m, delayed.y_m)
