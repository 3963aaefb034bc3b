"""The oscillation backoff in the loop ([estimator] oscillation_backoff), the loop's
supervisor for every law whose model it may change: campaign draws baseline laws
lose without it and hold with the shipped controller, draws the shipped controller
lost with an estimator switched off, held by the backoff alone; what status_t says
when it acts; and the runs it leaves alone.

In process (the campaign engine's ``run_one``, the same C++ loop as the binary),
deterministic, a few seconds each. The draws come from ``campaigns/robustness.toml``
(seed 2026); the 1000-draw figures are in
docs/results.md, "The robustness campaign". The C++ tests
(test_oscillation_backoff.cpp, test_control_loop.cpp) check the count against its
closed form and the bound the loop applies.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import amsmc_status, assert_lost_without_and_held_with, paper_status, switched_off

# With the dead-time estimator off (so the backoff is not gated): 13.8 kg, 2 samples and
# 4.5 ms late, multi-step (120: a start-up limit cycle). A light rig:
# the backoff lowers the loops around the position, which is what rings there.
DRAWS_AND_ESTIMATOR = ((120, "dead_time"),)

# The backoff's own numbers, as shipped (config/reference_controller.toml).
STEP = 0.8


# Light, late rigs (all 3 samples late with a 4.2-4.8 ms spool lag; 12.5 and 14.8 kg
# against the model's 17 kg) on which the fixed-gain baselines ring at the rails without
# the backoff (35-57 % of the run saturated) and hold with it, dead-time estimator and
# inertia estimator on as shipped.
BASELINE_DRAWS = (("smc-boundary", 816), ("backstepping", 816), ("smc-boundary", 204), ("backstepping", 204))


@pytest.mark.parametrize("law, draw", BASELINE_DRAWS)
def test_a_late_light_rig_a_baseline_loses_without_the_backoff_is_held_with_it(
        robustness_campaign, shipped_controller, law, draw, build_dir):
    params = robustness_campaign.draw(draw)
    assert params["sensors.delay_samples"] >= 3 and params["rig.mechanics.mass_kg"] < 15.0, "the case it is for"
    assert_lost_without_and_held_with(robustness_campaign, draw, switched_off(shipped_controller, "oscillation_backoff"),
                                      shipped_controller, law)


@pytest.mark.parametrize("draw, estimator", DRAWS_AND_ESTIMATOR)
def test_a_light_rig_lost_without_an_estimator_is_held_by_the_backoff_alone(
        robustness_campaign, earlier_gains_controller, draw, estimator, build_dir):
    mass = robustness_campaign.draw(draw)["rig.mechanics.mass_kg"]
    assert mass < 14.0, "a light rig: the case it is for"
    without_estimator = switched_off(earlier_gains_controller, estimator)
    assert_lost_without_and_held_with(robustness_campaign, draw,
                                      switched_off(without_estimator, "oscillation_backoff"), without_estimator)


def test_the_status_says_when_it_backs_off_and_the_bound_never_rises(
        robustness_campaign, shipped_controller, build_dir):
    # Draw 945 with the inertia estimator off: status_t.inertia_ratio is then the
    # backoff's bound alone, 1, 0.8, 0.64, ... (powers of the step), never rising.
    status = amsmc_status(robustness_campaign, 945, switched_off(shipped_controller, "inertia"))
    ratio = np.asarray(status["inertia_ratio"])
    assert ratio[0] == 1.0
    assert ratio[-1] < 1.0, "it backed off"
    assert np.all(np.diff(ratio) <= 0.0), "a bound that only falls"
    levels = np.unique(ratio)
    np.testing.assert_allclose(levels, STEP ** np.round(np.log(levels) / np.log(STEP)), rtol=1e-12)
    first = int(np.argmax(ratio < 1.0))
    reason = str(status["reason"][first])
    assert "saturating oscillation" in reason and "bounded to 0.80 of model.mass_kg" in reason, reason


def test_the_paper_like_run_never_backs_off(repo_dir, shipped_controller, build_dir):
    # The nominal rig: the backoff must not act, so the run is the run without it,
    # step for step.
    on = paper_status(repo_dir, shipped_controller)
    off = paper_status(repo_dir, switched_off(shipped_controller, "oscillation_backoff"))
    assert not any("saturating oscillation" in str(r) for r in on["reason"])
    np.testing.assert_array_equal(np.asarray(on["u_v"]), np.asarray(off["u_v"]))
