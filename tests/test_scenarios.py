"""Scenario files are refused, with the key and the value, before anything starts."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pybench.scenario import ScenarioError, load_scenario, scaled_controller_text


def test_a_good_scenario_loads_with_its_defaults(write_scenario):
    s = load_scenario(write_scenario())
    assert s.law == "amsmc" and s.mode == "lockstep" and s.samples == 2000
    assert s.trajectory.duration_s == pytest.approx(1.0)  # one 0.5 s move, one 0.5 s rest
    assert s.enable_at_s < s.trajectory_start_s


@pytest.mark.parametrize(
    "extra, replace, expected",
    [
        ("frobnicate = 1\n", None, "frobnicate is not a known key"),
        ("", ('duration_s = 2.0', 'duration_s = -2.0'), "duration_s must be > 0, got -2.0"),
        ("", ('duration_s = 2.0', 'duration_s = "long"'), "duration_s must be a finite number, got 'long'"),
        ("", ('name = "t"', 'name = "t"\nmode = "fast"'), "mode must be lockstep or realtime, got 'fast'"),
        ("", ('name = "t"', 'name = "t"\nseed = -1'), "seed must be a non-negative integer, got -1"),
        ("", ('reference_rig.toml"', 'nothere.toml"'), "rig.file names a file that does not exist"),
        ("[rig.overrides]\nmechanics = { mass_kg = -17.0 }\n", None, "mass_kg"),
        ("[rig.overrides]\nmechanics = { mass = 47.0 }\n", None, "unknown override key 'mechanics.mass'"),
        ("", ("[controller]\n", "[controller]\nlaw = \"pid\"\n"), "controller.law must be one of"),
        ("", ("[controller]\n", "[controller]\nphi_scale = 0\n"), "controller.phi_scale must be > 0, got 0"),
        ("", ('kind = "points"', 'kind = "spline"'), "trajectory.kind must be one of"),
        ("", ("positions = [0.0, 0.02]", "positions = [0.0, 0.3]"), "would be refused by the controller"),
        ("", ("positions = [0.0, 0.02]", "positions = [0.05, 0.02]"), "first knot is"),
        ("", ("start_s = 0.2", "start_s = 0.2\nfoo = 1"), "trajectory.foo is not a known key"),
        ("[[faults]]\nkind = \"meteor\"\nat_s = 1.0\n", None, "faults[0].kind must be one of"),
        ("[[faults]]\nkind = \"sensor_dropout\"\nat_s = 1.99\nduration_s = 0.1\n", None, "is beyond the run"),
        ("[criteria]\nmax_error_inches = 1.0\n", None, "criteria.max_error_inches is not a metric"),
        ("[criteria]\nfaults = { below = 1 }\n", None, "criteria.faults.below is not a known key"),
        ("[criteria.smc]\nmax_dynamic_error_mm = \"big\"\n", None, "criteria.smc.max_dynamic_error_mm"),
        ("", ('name = "t"', 'name = "t"\nenable_at_s = 0.5'), "enable_at_s must be before trajectory.start_s"),
        ("[disturbance]\nkind = \"ramp\"\namplitude_n = 50.0\n", None, "duration_s"),
    ],
)
def test_a_bad_scenario_is_refused_naming_the_key_and_value(tmp_path, write_scenario, extra, replace, expected):
    with pytest.raises(ScenarioError) as error:
        load_scenario(write_scenario(extra, replace))
    assert expected in str(error.value)
    assert str(tmp_path / "s.toml") in str(error.value)


def test_the_cli_refuses_a_bad_scenario_and_starts_nothing(tmp_path, repo_dir, build_dir, write_scenario):
    path = write_scenario(replace=('name = "t"', 'name = "t"\nmode = "fast"'))
    out = tmp_path / "out"
    result = subprocess.run([sys.executable, "-m", "pybench", "run", str(path), "--out", str(out)],
                            capture_output=True, text=True, timeout=60, cwd=repo_dir)
    assert result.returncode == 2
    assert "mode must be lockstep or realtime" in result.stderr
    assert not out.exists(), "nothing was started, not even the output directory"


def test_per_law_criteria_replace_the_common_ones(write_scenario):
    path = write_scenario("[criteria]\nmax_dynamic_error_mm = 2.0\nfaults = 0\n"
                          "[criteria.smc]\nmax_dynamic_error_mm = 40.0\n")
    s = load_scenario(path)
    assert {c.metric: c.maximum for c in s.criteria} == {"max_dynamic_error_mm": 2.0, "faults": 0.0}
    assert {c.metric: c.maximum for c in s.for_law("smc").criteria} == {"max_dynamic_error_mm": 40.0, "faults": 0.0}


def test_model_error_scales_the_controllers_valve_polynomials_only(repo_dir):
    import tomllib

    path = repo_dir / "config" / "reference_controller.toml"
    original = tomllib.loads(path.read_text())
    scaled = tomllib.loads(scaled_controller_text(path, "smc", 1.15, 0.95))
    v0, v1 = original["model"]["valve"], scaled["model"]["valve"]
    assert v1["phi_kg_per_s"] == pytest.approx([1.15 * x for x in v0["phi_kg_per_s"]], rel=1e-15)
    assert v1["psi_pos_kg_per_s_per_v"] == pytest.approx([0.95 * x for x in v0["psi_pos_kg_per_s_per_v"]], rel=1e-15)
    assert v1["psi_neg_kg_per_s_per_v"] == pytest.approx([0.95 * x for x in v0["psi_neg_kg_per_s_per_v"]], rel=1e-15)
    assert scaled["controller"]["law"] == "smc"
    for table in ("amsmc", "surface", "limits", "loop"):
        assert scaled[table] == original[table]


def test_a_sensor_delay_lags_every_channel_and_keeps_the_other_overrides(write_scenario):
    extra = "[rig.overrides.mechanics]\nmass_kg = 30.0\n[rig.overrides.sensors.position]\nnoise_sigma_m = 1.0e-6\n"
    s = load_scenario(write_scenario(extra))
    lagged = s.with_sensor_delay(3)
    sensors = lagged.rig.sensors
    assert (sensors.position.delay_samples, sensors.pressure.delay_samples, sensors.velocity.delay_samples) == (3, 3, 3)
    assert lagged.rig.mechanics.mass_kg == 30.0 and sensors.position.noise_sigma_m == 1.0e-6
    assert s.rig.sensors.position.delay_samples == 0, "the original scenario is unchanged"
    assert lagged.name == "t-lag3"
    with pytest.raises(ScenarioError, match="-1"):
        s.with_sensor_delay(-1)


def test_a_long_trajectory_is_scheduled_as_segments_that_stay_ahead_of_the_programme(repo_dir):
    """The 120 s sinusoid of scenarios/long_sine.toml (2401 knots): ten segments, the first
    replacing and the others appended, each sent before the programme reaches it, with at
    most LEAD_SEGMENTS not yet played to their end when it goes (the controller queues 8)."""
    from pybench.hil.schedule import LEAD_SEGMENTS, EventSchedule
    from pybench.trajectories import MAX_SEGMENTS

    scenario = load_scenario(repo_dir / "scenarios" / "long_sine.toml")
    schedule = EventSchedule(scenario)
    assert len(scenario.trajectory) == 2401 and len(schedule.segments) == 10  # 2400 intervals, 255 a segment
    sends = [(k, e) for k in schedule.event_samples for e in schedule.events_at(k) if e.kind == "trajectory"]
    assert [e.seq for _, e in sends] == list(range(1, 11))
    period, start_k = schedule.period_s, round(scenario.trajectory_start_s / schedule.period_s)
    for k, event in sends:
        segment, mode, start_utime = schedule.segment(event)
        assert (mode, start_utime > 0) == ((0, True) if event.seq == 1 else (1, False))
        t = (k - start_k) * period  # the programme's time at the sample it goes before
        # Needed from its first knot on: sent at least one segment's length before that.
        assert t <= segment.start_time_s - schedule.segments[event.seq - 2].duration_s if event.seq > 1 else True
        unplayed = sum(1 for s in schedule.segments[:event.seq] if s.end_time_s >= t)
        assert unplayed <= LEAD_SEGMENTS < MAX_SEGMENTS
    assert sends[-1][0] < schedule.samples, "every segment goes within the run"


def test_knots_too_dense_to_stream_are_refused_naming_the_segment(write_scenario):
    knots = ", ".join(f"[{i * 1e-6:.6f}, 0.0, 0.0, 0.0, 0.0]" for i in range(300))  # 256 knots in 0.255 ms
    with pytest.raises(ScenarioError, match=r"segment 0 of its 256-knot segments lasts 0.000255 s, less than two "
                                            r"sample periods \(0.002 s\)"):
        load_scenario(write_scenario(replace=('kind = "points"\npositions = [0.0, 0.02]\nmove_s = 0.5\nrest_s = 0.5',
                                              f'kind = "knots"\nknots = [{knots}]')))
