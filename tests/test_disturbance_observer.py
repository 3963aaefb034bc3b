"""AMSMC's disturbance observer in the loop ([amsmc] disturbance_observer_rad_s):
the static error Coulomb friction leaves, against the analytic band it must leave
without the observer, on the paper's rig and on a high-friction campaign draw.

Without the observer, S takes e'' from the pressures, and at rest the pressures
carry the friction force F: the loop settles where c_1 e balances F / M, so
|e| <= F_s / (M c_1) (F_s the breakaway force, M the control model's mass, c_1
the surface's slope), and, since the carriage comes to rest with the friction
near its peak, not far below it. With the observer, S sees a_m + d_hat, the rig's
acceleration, and the error the friction holds is driven out.

In process (the campaign engine's ``run_member``, the same C++ loop as the binary),
deterministic, a few seconds each; the 1000-draw figures are in
docs/results.md, "The robustness campaign".
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from conftest import paper_status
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
                                                                               earlier_gains_controller, build_dir):
    # With AMSMC's earlier gains (conftest.earlier_gains_controller): |d_hat| <= 4 m/s^2.
    # The shipped gains' observer is limited to 2.16 m/s^2, which binds on this draw's
    # friction: there it takes the static error from 1.85 to 1.09 mm (of a 2.93 mm band),
    # and their integral term does part of the observer's work elsewhere.
    draw = robustness_campaign.draw(HIGH_FRICTION_DRAW)
    band = friction_band_mm(earlier_gains_controller, draw["rig.mechanics.coulomb_friction_n"]
                            * draw["rig.mechanics.stribeck_peak_ratio"])
    off = run_one(robustness_campaign, HIGH_FRICTION_DRAW, "amsmc", without_observer(earlier_gains_controller))
    on = run_one(robustness_campaign, HIGH_FRICTION_DRAW, "amsmc", earlier_gains_controller)
    print(f"band {band:.3f} mm; static without {off['mean_static_error_mm']:.3f}, with {on['mean_static_error_mm']:.3f}")
    assert off["error"] == on["error"] == ""
    assert 0.5 * band < off["mean_static_error_mm"] <= 1.05 * band
    assert on["mean_static_error_mm"] < 0.25 * band
    assert on["outcome"] == "ok"


def moving_disturbance(repo_dir, text: str) -> float:
    """The median of d_hat sgn(v_d) over the paper-like run's cruise samples (|v_d| > 0.1 m/s)."""
    status = paper_status(repo_dir, text, law="amsmc")
    d_hat = np.asarray(status["disturbance_m_s2"])
    v_ref = np.asarray(status["reference"])[:, 1]
    moving = np.isfinite(d_hat) & (np.abs(v_ref) > 0.1)
    assert moving.sum() > 1000
    # Idle (before the loop runs) there is no estimate: NaN, not a stale number.
    assert np.isnan(d_hat[0])
    return float(np.median(d_hat[moving] * np.sign(v_ref[moving])))


def test_the_status_reports_the_friction_the_rig_has(repo_dir, earlier_gains_controller, build_dir):
    # The reference rig's model is right but for friction: the same mass, areas and
    # viscous term, and a_m comes from the measured pressures. So while the carriage
    # moves, the acceleration the model does not explain is the Coulomb friction's,
    # d = -F_c sgn(v) / M = -40 / 17 = -2.35 m/s^2 (the rig file's numbers). The
    # observer must report that through status_t.disturbance_m_s2 (median over the
    # cruise samples, |v_d| > 0.1 m/s: the Stribeck and tanh smoothing are over by
    # 0.01 m/s). Tolerance 3 % (0.4 % measured): the pressures' 3 ms low-pass lags
    # a_m behind the force while it changes. With AMSMC's earlier gains
    # (conftest.earlier_gains_controller), whose |d_hat| <= 4 m/s^2 does not bind.
    rig = tomllib.loads((repo_dir / "config" / "reference_rig.toml").read_text())["mechanics"]
    truth = -rig["coulomb_friction_n"] / tomllib.loads(earlier_gains_controller)["model"]["mass_kg"]
    measured = moving_disturbance(repo_dir, earlier_gains_controller)
    print(f"d_hat sgn(v) median {measured:.3f} m/s^2, friction -F_c/M {truth:.3f}")
    assert measured == pytest.approx(truth, rel=0.03)


def test_with_the_shipped_limit_below_the_friction_the_estimate_sits_at_its_bound(
        repo_dir, shipped_controller, build_dir):
    # The tuner's limit (2.16 m/s^2) is below the reference rig's -2.35: while the
    # carriage moves d_hat sits at -limit (the integral term of S holds the rest).
    # Tolerance 1 %: the median cruise sample is at the clamp, up to the samples
    # where the friction's sign changes.
    limit = tomllib.loads(shipped_controller)["amsmc"]["disturbance_observer_limit"]
    rig = tomllib.loads((repo_dir / "config" / "reference_rig.toml").read_text())["mechanics"]
    assert limit < rig["coulomb_friction_n"] / tomllib.loads(shipped_controller)["model"]["mass_kg"], \
        "the case this test is for"
    assert moving_disturbance(repo_dir, shipped_controller) == pytest.approx(-limit, rel=0.01)
