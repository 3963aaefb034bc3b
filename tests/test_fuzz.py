"""The hostile-input suite (pybench.hil.fuzz) in make test: a smoke run of each
target through the real processes in lockstep, 0 deviations from the reaction
table, and the proof that the suite can fail (a controller or a driver that
does not follow the table the model states deviates).

The long run (20 000 packets, a fixed seed) is `python -m pybench fuzz`; its
summary is results/fuzz_20000.json (docs/results.md, "The hostile-input suite").
"""

from __future__ import annotations

import math

import pytest

from pybench.hil.fuzz import ControllerLimits, _ControllerFuzzer, _HwioFuzzer, fuzz_controller, fuzz_hwio, \
    trajectory_verdict

SMOKE_SEED = 11


def test_the_controller_smoke_run_follows_the_reaction_table(build_dir):
    summary = fuzz_controller(packets=600, seed=SMOKE_SEED)
    print(summary.to_json())
    assert summary.packets >= 600
    assert set(summary.by_kind) == {kind for _, kind in _ControllerFuzzer.KINDS}, "every kind sent"
    assert summary.deviations == 0, summary.deviation_examples
    assert summary.crashes == summary.missing_answers == 0
    assert summary.non_finite_commands == summary.beyond_u_max_commands == 0
    assert summary.commands_checked >= summary.valid_exchanges and summary.statuses_checked >= summary.valid_exchanges
    # The run was not idle: the states the table distinguishes were all visited.
    assert set(summary.states_at_valid_exchanges) == {"IDLE", "RUNNING", "FAULT"}
    for rule in ("ESTOP: FAULT 6 at once, holds until a sample is answered",
                 "utime beyond the watchdog ahead while RUNNING: FAULT 8",
                 "utime beyond max_dt_periods ahead: a gap, one nominal period",
                 "a non-finite or out-of-range field: refused, the safe command, FAULT 2 if RUNNING",
                 "a command_t or status_t of another instance (or undecodable): FAULT 7, counted on",
                 "trajectory within the limits: accepted", "trajectory beyond a rule: refused"):
        assert summary.rules_exercised.get(rule, 0) > 0, rule


def test_the_suite_fails_a_controller_that_does_not_bound_dt(build_dir):
    """The same suite, the controller started without the gap rule (bound at 10 000
    periods, the model still saying 10): the gaps it sends are deviations."""
    summary = fuzz_controller(packets=150, seed=SMOKE_SEED, extra_args=["--max-dt-periods", "10000"])
    assert summary.deviations > 0
    assert any("time_gaps" in m for e in summary.deviation_examples for m in e["mismatches"]), \
        summary.deviation_examples


def test_the_hwio_smoke_run_follows_the_drivers_table(build_dir):
    summary = fuzz_hwio(packets=250, seed=SMOKE_SEED)
    print(summary.to_json())
    assert summary.packets >= 250
    assert set(summary.by_kind) == {kind for _, kind in _HwioFuzzer.KINDS}
    assert summary.deviations == 0, summary.deviation_examples
    assert summary.crashes == summary.missing_answers == 0
    assert summary.commands_checked > summary.rounds, "the valve register read after every round"
    for rule in ("another source: never written, counted, the safe voltage held",
                 "a non-finite voltage: the safe voltage written, counted",
                 "a sensor_seq beyond the last sample: answers nothing",
                 "no command for the watchdog's periods: the safe voltage, unlatched"):
        assert summary.rules_exercised.get(rule, 0) > 0, rule


def test_the_suite_fails_a_driver_that_does_not_wait_for_its_answers(build_dir):
    """amsmc-hwio on the wall clock against the lockstep model: it reads before the
    answers and the register holds other values than the table says."""
    summary = fuzz_hwio(packets=60, seed=SMOKE_SEED, extra_args=["--clock", "wall"])
    assert summary.deviations > 0


LIMITS = ControllerLimits(safe_command_v=0.0, u_max_v=10.0, period_us=1000, watchdog_s=5.0, max_dt_periods=10.0,
                          soft_stroke_m=(-0.24, 0.24), position_range_m=(-0.26, 0.26),
                          pressure_range_pa=(0.0, 1e6), velocity_range_m_s=5.0, velocity_max_m_s=1.0,
                          acceleration_max_m_s2=20.0, start_tolerance_m=0.005)


@pytest.mark.parametrize("knots, n, verdict", [
    ([(0, 0.0, 0, 0, 0), (0.5, 0.003, 0, 0, 0)], 2, True),
    ([(0, 0.0, 0, 0, 0)], 1, True),
    # 35/16 * 0.2 / 0.5 = 0.875 m/s: within 2 % of nothing; 7.51 * 0.2 / 0.25 = 6 m/s^2
    ([(0, 0.0, 0, 0, 0), (0.5, 0.2, 0, 0, 0)], 2, True),
    # 35/16 * 0.2 / 0.43 = 1.017 m/s: beyond 1 m/s, but the limit is checked on samples
    ([(0, 0.0, 0, 0, 0), (0.43, 0.2, 0, 0, 0)], 2, None),
    ([(0, 0.0, 0, 0, 0), (0.5, math.nan, 0, 0, 0)], 2, False),
    ([(0, 0.0, 0, 0, 0), (0.0, 0.001, 0, 0, 0)], 2, False),
    ([(0, 0.01, 0, 0, 0), (0.5, 0.01, 0, 0, 0)], 2, False),
    ([(0, 0.0, 0, 0, 0), (0.5, 0.001, 2.0, 0, 0)], 2, False),
    ([(0, 0.0, 0, 0, 1e308), (0.5, 0.001, 0, 0, 0)], 2, False),
    ([(0, 0.0, 0, 0, 0), (0.5, 0.001, 0.01, 0, 0)], 2, None),
    ([(0, 0.0, 0, 0, 0)], 0, False),
    ([(0, 0.0, 0, 0, 0)], 257, False),
])
def test_the_models_trajectory_rules_on_hand_made_knots(knots, n, verdict):
    """The septic smoothstep's peaks are 35/16 dy/dt and 7.513 dy/dt^2 (its closed form);
    where a limit falls within 2 % of them, or knots move, the model says it cannot tell."""
    assert trajectory_verdict(knots, n, 0.0, LIMITS) is verdict
