"""The dead-time estimator in the loop ([estimator] dead_time): the dead time
status_t.dead_time_s reports against the rig's own delays, and a rig without delay
left as it was. The estimate gates the oscillation backoff
(tests/test_oscillation_backoff.py); no law's gains are set from it.

In process (the campaign engine's ``run_one``, the same C++ loop as the binary),
deterministic, a few seconds each. The draws come from ``campaigns/robustness.toml``
(seed 2026).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from conftest import amsmc_status, paper_status, switched_off
from pybench.campaign.tuning import set_values


def without_estimator(text: str) -> str:
    """Without the estimator, and without the oscillation backoff it gates."""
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


def test_the_status_reports_the_rigs_dead_time(robustness_campaign, shipped_controller, build_dir):
    # Draw 753: 3 samples of sensor delay and a 5.0 ms spool lag on the 0.3 Hz sinusoid,
    # so about 10.4 ms from the command to the filtered pressures (the window centroid
    # above). Without AMSMC's disturbance observer the estimate must be that by the end
    # of the run, and never negative.
    #
    # With the observer (as shipped) the command also answers the carriage's stick-slip,
    # which the pressures' jerk z shows too: noise fed back through the loop correlates
    # z with w at short lags, so the estimate may only come out short (the header of
    # dead_time_estimator.hpp), never longer than the truth, and it must be trusted.
    #
    # Both without the oscillation backoff: a bound on the model's mass changes what the
    # command excites. This test is the estimator's accuracy on the rig's own delays.
    draw = 753
    params = robustness_campaign.draw(draw)
    truth = loop_dead_time_s(params["rig.valve.spool_lag_s"], params["sensors.delay_samples"])
    shipped = switched_off(shipped_controller, "oscillation_backoff")
    plain = np.asarray(amsmc_status(robustness_campaign, draw, without_observer(shipped))["dead_time_s"])
    dead = np.asarray(amsmc_status(robustness_campaign, draw, shipped)["dead_time_s"])
    print("dead time at the end", dead[-1], "without the observer", plain[-1], "truth", truth)
    assert plain[0] == 0.0 and dead[0] == 0.0, "no dead time until the rig has shown it"
    assert np.all(plain >= 0.0) and np.all(dead >= 0.0)
    assert plain[-1] == pytest.approx(truth, abs=DEAD_TIME_TOLERANCE_S)
    assert 0.0 < dead[-1] <= truth + DEAD_TIME_TOLERANCE_S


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


def test_on_the_paper_rig_no_dead_time_is_applied_and_the_run_is_unchanged(repo_dir, shipped_controller, build_dir):
    # With the shipped settings the command's steps stay under the excitation gate, so
    # no dead time is applied, the backoff it gates counts nothing, and the run is the
    # run without either, command for command.
    on = paper_status(repo_dir, shipped_controller)
    off = paper_status(repo_dir, without_estimator(shipped_controller))
    np.testing.assert_array_equal(np.asarray(on["u_v"]), np.asarray(off["u_v"]))
    assert np.all(np.asarray(on["dead_time_s"]) == 0.0)
    assert np.all(np.asarray(off["dead_time_s"]) == 0.0)
