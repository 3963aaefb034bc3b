"""Hardware-in-the-loop scenarios: the real controller, the real lcm-logger and
the simulated rig, in lockstep (deterministic), judged from the log.

Each run takes ~2 s of wall time for ~10 s of simulated time.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pybench.hil.logs import read_log
from pybench.hil.runner import run_scenario
from pybench.scenario import LAWS, load_scenario


@pytest.fixture(scope="module")
def scenario_path(request):
    from pathlib import Path

    return Path(__file__).resolve().parents[1] / "scenarios" / "paper_like.toml"


@pytest.fixture(scope="module")
def paper_runs(scenario_path, tmp_path_factory, build_dir):
    """Every law on the paper-like scenario, once for the module."""
    out = tmp_path_factory.mktemp("paper")
    base = load_scenario(scenario_path)
    return {law: run_scenario(base.for_law(law), out / law, progress=False, figures=False, verbose=False)
            for law in LAWS}


@pytest.mark.parametrize("law", LAWS)
def test_each_law_tracks_the_paper_like_trajectory_within_its_criteria(paper_runs, law):
    result = paper_runs[law]
    assert result.complete, result.missing
    assert result.passed, f"{law}: " + "; ".join(result.failures)
    assert result.metrics["faults"] == 0 and result.metrics["sequence_gaps"] == 0


def test_amsmc_beats_classic_smc_where_the_paper_says_it_does(paper_runs):
    """The paper's claim, on our rig: AMSMC tracks at least as well as SMC
    (eta = 50) in the dynamic stage, better in the static stage, and chatters
    less on both measures."""
    a, s = paper_runs["amsmc"].metrics, paper_runs["smc"].metrics
    assert a["max_dynamic_error_mm"] <= 1.1 * s["max_dynamic_error_mm"]
    assert a["mean_static_error_mm"] <= s["mean_static_error_mm"]
    assert a["chatter_tv_v_per_s"] < s["chatter_tv_v_per_s"]
    assert a["chatter_hf_rms_v"] < s["chatter_hf_rms_v"]


ROBUSTNESS = list(itertools.product((17.0, 47.0), (0.85, 1.15), (0.95, 1.05)))


@pytest.mark.parametrize("mass_kg, phi_scale, psi_scale", ROBUSTNESS)
def test_amsmc_meets_the_robustness_set(scenario_path, tmp_path, mass_kg, phi_scale, psi_scale):
    """The project's robustness set: the true mass 17 to 47 kg while the controller
    believes 17 kg, and the controller's phi off by +-15 %, psi by +-5 %. The
    bound is 2.5 mm, above what the shipped gains (config/reference_controller.toml) do at
    47 kg in process (docs/results.md, "The HIL scenarios' criteria")."""
    repo = scenario_path.parents[1]
    scenario = load_scenario(
        scenario_path,
        rig={"file": str(repo / "config" / "reference_rig.toml"), "overrides": {"mechanics": {"mass_kg": mass_kg}}},
        controller={"file": str(repo / "config" / "reference_controller.toml"), "law": "amsmc",
                    "phi_scale": phi_scale, "psi_scale": psi_scale},
    )
    result = run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    assert result.complete, result.missing
    assert result.metrics["faults"] == 0
    assert result.metrics["max_dynamic_error_mm"] <= 2.5, result.metrics


@pytest.mark.parametrize("delay_samples", (2, 3))
def test_amsmc_keeps_tracking_with_sensors_that_lag(scenario_path, tmp_path, delay_samples):
    """Delay margin: every sensor 2 or 3 samples (ms) late, which the lockstep runs
    never see but a real chain has (the Modbus/TCP chain adds about one sample).
    With the pressure low-pass at 6 ms the former AMSMC gains lost the loop at 2
    and 3 samples (35.8 and 50.0 mm, a +-10 V limit cycle), so both values here
    can fail; the 2 mm bound is the robustness set's and the tuning's delay
    margin (pybench/campaign/tuning.py)."""
    scenario = load_scenario(scenario_path).for_law("amsmc").with_sensor_delay(delay_samples)
    assert all(c.delay_samples == delay_samples for c in
               (scenario.rig.sensors.position, scenario.rig.sensors.pressure, scenario.rig.sensors.velocity))
    result = run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    assert result.complete, result.missing
    assert result.metrics["faults"] == 0
    assert result.metrics["max_dynamic_error_mm"] <= 2.0, result.metrics


def _commands(path):
    """The logged commands in seq order, as a packed array of their own fields only
    (a multi-field view would keep the other fields' bytes, the wall-clock log time among them)."""
    from numpy.lib.recfunctions import repack_fields

    c = read_log(path).of_kind("command")
    c = c[np.argsort(c["seq"], kind="stable")]
    return repack_fields(c[["utime", "seq", "sensor_seq", "sensor_utime", "u_v", "state"]])


def test_a_repeated_run_gives_an_identical_command_log(scenario_path, tmp_path):
    scenario = load_scenario(scenario_path, duration_s=4.0)
    first = run_scenario(scenario, tmp_path / "a", progress=False, figures=False, verbose=False)
    second = run_scenario(scenario, tmp_path / "b", progress=False, figures=False, verbose=False)
    a, b = _commands(first.out_dir / "run.lcmlog"), _commands(second.out_dir / "run.lcmlog")
    assert len(a) == len(b) == 4001  # one per sample, plus the safe command on the way out
    assert a.tobytes() == b.tobytes(), "bit for bit"
    # The comparison can fail: another noise seed gives another log.
    other = run_scenario(load_scenario(scenario_path, duration_s=4.0, seed=7), tmp_path / "c", progress=False,
                         figures=False, verbose=False)
    assert _commands(other.out_dir / "run.lcmlog").tobytes() != a.tobytes()


def test_a_sensor_dropout_is_counted_and_ridden_through(scenario_path, tmp_path):
    scenario = load_scenario(scenario_path, duration_s=6.0,
                             faults=[{"kind": "sensor_dropout", "at_s": 3.0, "duration_s": 0.005}])
    result = run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    assert result.metrics["sequence_gaps"] == 5
    assert result.metrics["faults"] == 0
    assert result.metrics["max_dynamic_error_mm"] <= 2.0


def test_an_estop_faults_the_controller_and_the_valve_goes_safe(scenario_path, tmp_path):
    scenario = load_scenario(scenario_path, duration_s=3.0, faults=[{"kind": "estop", "at_s": 2.0}])
    result = run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    assert result.metrics["faults"] == 1
    commands = _commands(result.out_dir / "run.lcmlog")
    after = commands[commands["utime"] > 1_000_000 + 2_000_000]
    assert len(after) > 900 and np.all(after["u_v"] == 0.0) and np.all(after["state"] == 2)


def test_amsmc_rejects_a_step_load(scenario_path, tmp_path):
    """A 100 N step against the carriage in the middle of the +125 mm rest. The
    shipped gains (config/reference_controller.toml) let it push the carriage 3.1 mm, and
    hold a mean static error of 1.6 mm under it (their observer's |d_hat| is bounded at
    2.16 m/s^2, below the 5.9 m/s^2 the load asks). The
    bound is 6 mm: a regression guard on the load's peak, no FAULT."""
    scenario = load_scenario(scenario_path, disturbance={"kind": "step", "amplitude_n": 100.0, "start_s": 2.5})
    result = run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    assert result.metrics["faults"] == 0
    assert result.metrics["max_error_mm"] <= 6.0, result.metrics


def test_realtime_mode_runs_on_the_plants_own_clock(scenario_path, tmp_path):
    """mode = realtime: the plant keeps a 1 kHz clock and applies the newest
    command. Only that the mode works is checked, never a timing."""
    scenario = load_scenario(scenario_path, mode="realtime", duration_s=1.5, watchdog_s=0.5,
                             trajectory={"kind": "points", "positions": [0.0, 0.01], "move_s": 0.5, "rest_s": 0.3,
                                         "start_s": 0.2})
    result = run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    # The metrics come from the log whatever the load: samples the controller missed are
    # gaps in its sample time, which pause its trajectory (status_t.trajectory_time_s).
    assert result.metrics["faults"] == 0 and result.metrics["samples"] > 0, result.failures
    # No timing is asserted: how well it tracks depends on the machine's load (on a busy
    # machine the error can exceed the move). That the loop closed on the plant's own
    # clock: the carriage went more than half way to the 10 mm point.
    assert np.max(result.arrays.y_m[result.arrays.tracking_mask]) > 0.005
