"""The inertia estimator in the loop ([estimator] inertia): campaign draws
AMSMC's earlier gains lost without it (conftest.earlier_gains_controller: the
shipped gains, tuned with every estimator on, hold them even without it), and what status_t.inertia_ratio says.

In process (the campaign engine's ``run_one``, the same C++ loop as the binary),
deterministic, a few seconds each. The draws come from ``campaigns/robustness.toml``
(seed 2026); the 1000-draw figures are in
docs/results.md, "The robustness campaign".
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import amsmc_status, assert_lost_without_and_held_with, switched_off

# 11.3 kg against the model's 17 kg, every sensor 3 samples late, a 4.6 ms spool lag,
# the 0.3 Hz sinusoid: without the estimator AMSMC falls into a +-10 V limit cycle (58 mm,
# 96 % saturated); 10.5 kg and 2 samples late on the multi-step trajectory (945).
LIGHT_RIG_DRAWS = (694, 945)


def without_estimator(text: str) -> str:
    """Without the estimator, and without the oscillation backoff that would otherwise
    catch some of the same rigs (tests/test_oscillation_backoff.py): each alone."""
    return switched_off(switched_off(text, "inertia"), "oscillation_backoff")


@pytest.mark.parametrize("draw", LIGHT_RIG_DRAWS)
def test_a_light_rig_the_earlier_gains_lost_is_held_with_the_estimator(
        robustness_campaign, earlier_gains_controller, draw, build_dir):
    mass = robustness_campaign.draw(draw)["rig.mechanics.mass_kg"]
    assert mass < 12.0, "a light rig: the case the estimator is for"
    assert_lost_without_and_held_with(robustness_campaign, draw, without_estimator(earlier_gains_controller),
                                      switched_off(earlier_gains_controller, "oscillation_backoff"))


def test_the_status_reports_a_ratio_near_the_rigs_over_the_models_mass(
        robustness_campaign, shipped_controller, build_dir):
    # Draw 694's rig is 11.3 kg; the model believes 17 kg. The estimate leaves the prior
    # once it is within 5 % (one standard deviation), so by the end of the 20 s run the
    # ratio must be within 10 % of 11.3 / 17, and it must never leave [ratio_min, 1].
    draw = 694
    status = amsmc_status(robustness_campaign, draw, shipped_controller)
    ratio = np.asarray(status["inertia_ratio"])
    truth = robustness_campaign.draw(draw)["rig.mechanics.mass_kg"] / 17.0
    print("ratio at the end", ratio[-1], "truth", truth)
    assert ratio[0] == 1.0, "it starts from the model as configured"
    assert np.all((ratio >= 0.4) & (ratio <= 1.0))
    assert ratio[-1] == pytest.approx(truth, rel=0.10)


def test_without_the_estimator_the_ratio_stays_one(
        robustness_campaign, shipped_controller, build_dir):
    status = amsmc_status(robustness_campaign, 694, without_estimator(shipped_controller))
    assert np.all(np.asarray(status["inertia_ratio"]) == 1.0)
