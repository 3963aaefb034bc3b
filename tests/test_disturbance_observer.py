"""AMSMC's disturbance observer in the loop ([amsmc] disturbance_observer_rad_s, issue 11):
the static error Coulomb friction leaves, against the analytic band it must leave
without the observer, on the paper's rig and on a high-friction campaign draw.

Without the observer, S takes e'' from the pressures, and at rest the pressures
carry the friction force F: the loop settles where c_1 e balances F / M, so
|e| <= F_s / (M c_1) (F_s the breakaway force, M the control model's mass, c_1
the surface's slope), and, since the carriage comes to rest with the friction
near its peak, not far below it. With the observer, S sees a_m + d_hat, the rig's
acceleration, and the error the friction holds is driven out.

In process (the campaign engine's ``run_member``, the same C++ loop as the binary),
deterministic, a few seconds each; the README lists the 1000-draw figures.
"""

from __future__ import annotations

import tomllib

import pytest

from pybench.campaign.campaigns import run_member, run_one
from pybench.campaign.tuning import set_values
from pybench.scenario import load_scenario

# 25.3 kg, 116 N of Coulomb friction, no sensor delay, the multi-step trajectory:
# the shipped gains without the observer hold 2.5 mm at every rest.
HIGH_FRICTION_DRAW = 90


def without_observer(text: str) -> str:
    return set_values(text, "amsmc", {"disturbance_observer_rad_s": 0.0})


def friction_band_mm(text: str, breakaway_n: float) -> float:
    """F_s / (M c_1): the static error at which c_1 e balances the breakaway force."""
    config = tomllib.loads(text)
    return 1e3 * breakaway_n / (config["model"]["mass_kg"] * config["amsmc"]["c_initial"][0])


def test_the_shipped_controller_runs_the_observer(shipped_controller):
    amsmc = tomllib.loads(shipped_controller)["amsmc"]
    assert amsmc["disturbance_observer_rad_s"] > 0.0 and amsmc["disturbance_observer_limit"] > 0.0


def test_on_the_paper_rig_the_observer_removes_the_error_friction_holds(repo_dir, shipped_controller, build_dir):
    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml").for_law("amsmc")
    rig = tomllib.loads(scenario.rig_path.read_text())["mechanics"]
    band = friction_band_mm(shipped_controller, rig["coulomb_friction_n"] * rig["stribeck_peak_ratio"])
    off = run_member(scenario, {"max_dynamic_error_mm": 10.0}, without_observer(shipped_controller))
    on = run_member(scenario, {"max_dynamic_error_mm": 10.0}, shipped_controller)
    print(f"band {band:.3f} mm; static without {off['mean_static_error_mm']:.3f}, with {on['mean_static_error_mm']:.3f};"
          f" dynamic {off['max_dynamic_error_mm']:.3f} -> {on['max_dynamic_error_mm']:.3f} mm")
    # Without: inside the band, and held near it (> half: the friction really holds it).
    assert 0.5 * band < off["mean_static_error_mm"] <= 1.05 * band
    # With: the nominal targets, 1 mm dynamic and 0.2 mm static (what is left
    # is stick-slip at the breakaway and the sensor noise, not a friction balance).
    assert on["mean_static_error_mm"] <= 0.2
    assert on["max_dynamic_error_mm"] <= 1.0
    assert on["outcome"] == off["outcome"] == "ok"


def test_on_a_high_friction_draw_the_observer_removes_most_of_the_static_error(robustness_campaign,
                                                                               shipped_controller, build_dir):
    draw = robustness_campaign.draw(HIGH_FRICTION_DRAW)
    band = friction_band_mm(shipped_controller, draw["rig.mechanics.coulomb_friction_n"]
                            * draw["rig.mechanics.stribeck_peak_ratio"])
    off = run_one(robustness_campaign, HIGH_FRICTION_DRAW, "amsmc", without_observer(shipped_controller))
    on = run_one(robustness_campaign, HIGH_FRICTION_DRAW, "amsmc", shipped_controller)
    print(f"band {band:.3f} mm; static without {off['mean_static_error_mm']:.3f}, with {on['mean_static_error_mm']:.3f}")
    assert off["error"] == on["error"] == ""
    assert 0.5 * band < off["mean_static_error_mm"] <= 1.05 * band
    assert on["mean_static_error_mm"] < 0.25 * band
    assert on["outcome"] == "ok"
