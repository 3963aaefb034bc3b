"""The inertia estimator in the loop ([estimator] inertia, issue 11): campaign draws
the shipped controller lost without it, and what status_t.inertia_ratio says.

In process (the campaign engine's ``run_one``, the same C++ loop as the binary),
deterministic, a few seconds each. The draws come from ``campaigns/robustness.toml``
(seed 2026); the README lists the 1000-draw figures.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from pybench.campaign.campaigns import load_campaign, run_one
from pybench.campaign.inproc import run_inproc
from pybench.scenario import scaled_controller_text

# 11.3 kg against the model's 17 kg, every sensor 3 samples late, a 4.6 ms spool lag,
# the 0.3 Hz sinusoid: without the estimator AMSMC falls into a +-10 V limit cycle (58 mm,
# 96 % saturated); 10.5 kg and 2 samples late on the multi-step trajectory (945).
LIGHT_RIG_DRAWS = (694, 945)


@pytest.fixture(scope="module")
def campaign(repo_dir):
    return load_campaign(repo_dir / "campaigns" / "robustness.toml")


@pytest.fixture(scope="module")
def shipped(repo_dir) -> str:
    return (repo_dir / "config" / "reference_controller.toml").read_text()


def without_estimator(text: str) -> str:
    edited, n = re.subn(r"(?m)^inertia = true", "inertia = false", text)
    assert n == 1, "the shipped controller enables the estimator in one line"
    return edited


@pytest.mark.parametrize("draw", LIGHT_RIG_DRAWS)
def test_a_light_rig_the_shipped_gains_lost_is_held_with_the_estimator(campaign, shipped, draw, build_dir):
    mass = campaign.draw(draw)["rig.mechanics.mass_kg"]
    assert mass < 12.0, "a light rig: the case the estimator is for"
    off = run_one(campaign, draw, "amsmc", without_estimator(shipped))
    on = run_one(campaign, draw, "amsmc", shipped)
    print({k: (off.get(k), on.get(k)) for k in ("outcome", "max_dynamic_error_mm", "saturated_fraction")})
    assert off["error"] == "" and on["error"] == ""
    assert off["outcome"] == "loss_of_loop", off["reasons"]
    assert on["outcome"] == "ok", on["reasons"]


def test_the_status_reports_a_ratio_near_the_rigs_over_the_models_mass(campaign, shipped, build_dir):
    # Draw 694's rig is 11.3 kg; the model believes 17 kg. The estimate leaves the prior
    # once it is within 5 % (one standard deviation), so by the end of the 20 s run the
    # ratio must be within 10 % of 11.3 / 17, and it must never leave [ratio_min, 1].
    draw = 694
    scenario = campaign.scenario(draw, "amsmc")
    text = scaled_controller_text(scenario.controller_path, scenario.law, scenario.phi_scale, scenario.psi_scale,
                                  text=shipped)
    status = run_inproc(scenario, text, str(scenario.controller_path)).contents.of_kind("status")
    ratio = np.asarray(status["inertia_ratio"])
    truth = campaign.draw(draw)["rig.mechanics.mass_kg"] / 17.0
    print("ratio at the end", ratio[-1], "truth", truth)
    assert ratio[0] == 1.0, "it starts from the model as configured"
    assert np.all((ratio >= 0.4) & (ratio <= 1.0))
    assert ratio[-1] == pytest.approx(truth, rel=0.10)


def test_without_the_estimator_the_ratio_stays_one(campaign, shipped, build_dir):
    scenario = campaign.scenario(694, "amsmc")
    text = scaled_controller_text(scenario.controller_path, scenario.law, scenario.phi_scale, scenario.psi_scale,
                                  text=without_estimator(shipped))
    status = run_inproc(scenario, text, str(scenario.controller_path)).contents.of_kind("status")
    assert np.all(np.asarray(status["inertia_ratio"]) == 1.0)
