"""The dead-time estimator in the loop ([estimator] dead_time): campaign draws
AMSMC's earlier gains lost without it (conftest.earlier_gains_controller: the
shipped gains, tuned with every estimator on, hold them even without it),
the dead time status_t.dead_time_s reports against the rig's own delays, and a
rig without delay left as it was.

In process (the campaign engine's ``run_one``, the same C++ loop as the binary),
deterministic, a few seconds each. The draws come from ``campaigns/robustness.toml``
(seed 2026); the 1000-draw figures are in
docs/results.md, "The robustness campaign".
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from conftest import amsmc_status, assert_lost_without_and_held_with, paper_status, switched_off
from pybench.campaign.tuning import set_values

# Every sensor 3 samples late and a 4.1 ms spool lag on a 47.9 kg rig, multi-step
# trajectory: without the estimator AMSMC holds position in a +-10 V chatter (12 % of
# the steps saturated); 13.1 kg, 3 samples and 5.0 ms on the 0.3 Hz sinusoid (753,
# 47 % saturated); 13.8 kg, 2 samples and 4.5 ms, multi-step (120, a start-up limit
# cycle).
LONG_DEAD_TIME_DRAWS = (376, 753, 120)


def without_estimator(text: str) -> str:
    """Without the estimator, and without the oscillation backoff that would otherwise
    catch one of the same rigs (tests/test_oscillation_backoff.py): each alone."""
    return switched_off(switched_off(text, "dead_time"), "oscillation_backoff")


def without_observer(text: str) -> str:
    return set_values(text, "amsmc", {"disturbance_observer_rad_s": 0.0})


def loop_dead_time_s(spool_lag_s: float, delay_samples: int, period_s: float = 1e-3,
                     pressure_filter_tau_s: float = 0.003, lags: int = 24) -> float:
    """What the estimator must find, from the rig's own numbers: the centroid, over its
    24-lag window, of the chain from the command to the pressures the law uses. That
    chain is the sensor delay plus one period of hold, then two first-order lags (the
    spool, the pressure low-pass), here discretised at the period."""
    n = 400
    h = np.zeros(n)
    h[delay_samples + 1] = 1.0
    for tau in (spool_lag_s, pressure_filter_tau_s):
        if tau > 0.0:
            a = np.exp(-period_s / tau)
            h = np.convolve(h, (1.0 - a) * a ** np.arange(n))[:n]
    j = np.arange(1, lags + 1)
    return float(period_s * (j * h[j]).sum() / h[j].sum())


# Half a sample: the spool is a continuous lag and the chamber a nonlinear one, the
# reference above a discrete linear chain.
DEAD_TIME_TOLERANCE_S = 0.5e-3


@pytest.mark.parametrize("draw", LONG_DEAD_TIME_DRAWS)
def test_a_long_dead_time_the_earlier_gains_lost_is_held_with_the_estimator(
        robustness_campaign, earlier_gains_controller, draw, build_dir):
    params = robustness_campaign.draw(draw)
    assert params["sensors.delay_samples"] >= 2 and params["rig.valve.spool_lag_s"] >= 0.004, "the case it is for"
    assert_lost_without_and_held_with(robustness_campaign, draw, without_estimator(earlier_gains_controller),
                                      switched_off(earlier_gains_controller, "oscillation_backoff"))


def test_the_status_reports_the_rigs_dead_time(
        robustness_campaign, earlier_gains_controller, build_dir):
    # Draw 376: 3 samples of sensor delay and a 4.1 ms spool lag, so 9.8 ms from the
    # command to the filtered pressures (the window centroid above). The estimate must
    # be that by the end of the run, and never negative. The gain U uses, k_p, must be
    # the cap bandwidth_product / T - c_2 wherever that is below the adapted k_p.
    #
    # AMSMC's disturbance observer makes the command answer the carriage's stick-slip,
    # which the pressures' jerk z shows too, and that correlation can bias the fit (at
    # 80 rad/s, before the observer started at rest, 10.7 ms here and 5.0 ms on the
    # paper rig's 3.5). As shipped both runs, with and without it, must find the truth.
    #
    # Both without the oscillation backoff: on this rig it acts in the first second (the
    # model's mass bounded to 0.8, then 0.64), which changes what the command excites,
    # and the estimate then ends 0.8 ms long (10.7 ms), on the side that caps harder.
    # This test is the estimator's accuracy on the rig's own delays.
    draw = 376
    params = robustness_campaign.draw(draw)
    truth = loop_dead_time_s(params["rig.valve.spool_lag_s"], params["sensors.delay_samples"])
    shipped = switched_off(earlier_gains_controller, "oscillation_backoff")
    plain = np.asarray(amsmc_status(robustness_campaign, draw, without_observer(shipped))["dead_time_s"])
    status = amsmc_status(robustness_campaign, draw, shipped)
    dead = np.asarray(status["dead_time_s"])
    print("dead time at the end", dead[-1], "without the observer", plain[-1], "truth", truth)
    assert plain[-1] == pytest.approx(truth, abs=DEAD_TIME_TOLERANCE_S)
    assert dead[0] == 0.0, "no cap until the rig has shown its dead time"
    assert np.all(dead >= 0.0)
    assert dead[-1] == pytest.approx(truth, abs=DEAD_TIME_TOLERANCE_S)
    # A step's k_p was capped with the dead time of the step before (the estimate is
    # updated after the command): compare step k's gain with step k-1's cap.
    kp = np.asarray(status["theta_hat"])[1:, 0]
    c2 = np.asarray(status["c_hat"])[1:, 1]
    previous = dead[:-1]
    running = np.isfinite(kp) & (previous > 0.0)
    cap = 1.3 / previous[running] - c2[running]  # bandwidth_product of config/reference_controller.toml
    assert running.sum() > 10_000, "the cap is in force for most of the run"
    assert np.all(kp[running] <= np.maximum(cap, 0.0) + 1e-9)
    assert kp[-1] < 0.9 * 109.6, "the cap is active on this rig"


def test_on_the_paper_rig_the_estimate_is_the_hold_and_the_low_pass(repo_dir, earlier_gains_controller, build_dir):
    # The reference rig has no sensor delay and no spool lag: 1 ms of hold and the 3 ms
    # pressure low-pass, 3.5 ms over the window. Its noise is low and its moves smooth,
    # so the command's steps stay below the shipped min_excitation (20 m/s^3) and the
    # estimate is never used there (next test); with the threshold at 2 m/s^3 it is
    # learnt, and must be that, with AMSMC's disturbance observer (as shipped) and
    # without it.
    for text in (earlier_gains_controller, without_observer(earlier_gains_controller)):
        text, n = re.subn(r"(?m)^dead_time_min_excitation = .*$", "dead_time_min_excitation = 2.0", text)
        assert n == 1
        dead = np.asarray(paper_status(repo_dir, text)["dead_time_s"])
        print("dead time at the end", dead[-1], "truth", loop_dead_time_s(0.0, 0))
        assert dead[-1] == pytest.approx(loop_dead_time_s(0.0, 0), abs=DEAD_TIME_TOLERANCE_S)


def test_on_the_paper_rig_the_cap_never_bites(repo_dir, shipped_controller, build_dir):
    # With the shipped settings the run is the run without the estimator, step for step
    # (and were the estimate used, 1.3 / 3.5 ms = 371 1/s is far above c_2 + k_p ~ 184).
    on = paper_status(repo_dir, shipped_controller)
    off = paper_status(repo_dir, without_estimator(shipped_controller))
    np.testing.assert_array_equal(np.asarray(on["u_v"]), np.asarray(off["u_v"]))
    assert np.all(np.asarray(on["dead_time_s"]) == 0.0)
    assert np.all(np.asarray(off["dead_time_s"]) == 0.0)
