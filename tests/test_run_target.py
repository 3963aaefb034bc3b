"""``pybench run SCENARIO --target URL``: a scenario against a live rig, here the real
chain (the virtual rig over Modbus/TCP, amsmc-hwio, amsmc-controller, each its own
process, in lockstep on the rig's simulation time), with no simulated plant in the
bench: the events on the rig's clock, amsmc-logger's log, metrics from the measured
position; and the refusals before anything is sent.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pybench.hil.lcm_link import free_udpm_url
from pybench.hil.logs import read_log
from pybench.hil.processes import ControllerProcess


def run(repo_dir, *args, timeout=600, answer_s="30"):
    cmd = [sys.executable, "-m", "pybench", "run", *args, "--no-progress", "--timeout", answer_s]
    return subprocess.run(cmd, cwd=repo_dir, capture_output=True, text=True, timeout=timeout)


def ctl(repo_dir, url, *args):
    done = subprocess.run([sys.executable, "-m", "pybench", "ctl", *args, "--lcm-url", url, "--timeout", "30"],
                          cwd=repo_dir, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr


def test_the_paper_like_scenario_runs_on_the_chain_with_metrics_from_the_measured_position(chain, repo_dir, tmp_path):
    url, client, _ = chain
    out = tmp_path / "target"
    # The virtual rig's carriage rests at 10 mm and the trajectory starts at 0: refused,
    # saying where to move; the operator moves there, and the run goes.
    done = run(repo_dir, "scenarios/paper_like.toml", "--target", url, "--out", str(out))
    assert done.returncode == 2 and "move there first: pybench ctl move --to 0, then pybench ctl disable" \
        in done.stderr, done.stderr
    for args in (["enable"], ["move", "--to", "0", "--in", "1"], ["disable"]):
        ctl(repo_dir, url, *args)
    done = run(repo_dir, "scenarios/paper_like.toml", "--target", url, "--out", str(out))
    record = json.loads((out / "metrics.json").read_text())
    assert done.returncode in (0, 1), done.stderr
    assert record["engine"] == "target" and record["target"] == url and record["log_complete"], record
    assert record["faults"] == 0 and record["rejected_trajectories"] == 0, record
    # The metrics are the log's: measured position (Modbus-quantised, 7.6 um) against the
    # reference the controller logged. Through this chain AMSMC tracks the paper-like moves
    # to a few mm (test_hwio_chain.py's bound for the same chain is 5 mm; a loop that does
    # not close errs by the 250 mm moves).
    assert record["max_dynamic_error_mm"] < 5.0 and record["mean_static_error_mm"] < 2.0, record
    contents = read_log(out / "run.lcmlog")
    sensors, statuses = contents.of_kind("sensor"), contents.of_kind("status")
    assert sensors.size > 9000 and statuses.size > 9000  # the 10 s run at 1 kHz, logged whole
    trajectories = contents.of_kind("trajectory")
    assert trajectories.size == 1 and trajectories["mode"][0] == 0
    # The scenario's start time, on the rig's clock: 0.5 s after the run's sample 0, and the
    # ENABLE at 0.002 s went after sample 1: the first RUNNING step is about 0.498 s before
    # the start (within the bench's reaction on that clock: the chain does not wait for it).
    running = statuses["utime"][statuses["state"] == 1].min()
    assert trajectories["start_utime"][0] - running == pytest.approx(0.498e6, abs=50e3)
    s = client.wait_status(timeout_s=10, after=client.statuses_seen)
    assert s.state == 0, "left IDLE, at its safe command"
    assert done.returncode == (0 if record["passed"] else 1)


def test_refusals_name_the_reason_and_send_nothing(chain, repo_dir, tmp_path, write_scenario):
    url, client, _ = chain
    loaded = write_scenario(extra="[disturbance]\nkind = \"step\"\namplitude_n = 50.0\nstart_s = 0.5\n"
                                  "[[faults]]\nkind = \"sensor_nan\"\nat_s = 1.0\n")
    done = run(repo_dir, str(loaded), "--target", url, "--out", str(tmp_path / "a"))
    assert done.returncode == 2, done.stderr
    assert "cannot run on a live rig: it has a load ([disturbance] kind = 'step')" in done.stderr
    assert "a sensor_nan fault at 1 s: the samples are the driver's" in done.stderr
    assert not (tmp_path / "a").exists()
    done = run(repo_dir, "scenarios/paper_like.toml", "--law", "smc", "--target", url, "--out", str(tmp_path / "b"))
    assert done.returncode == 2 and "the controller runs 'amsmc' and the scenario asks for 'smc'" in done.stderr
    client.send_request(client.types.request_t.ENABLE)
    client.wait_status(lambda s: s.state == 1, 30)
    done = run(repo_dir, "scenarios/paper_like.toml", "--target", url, "--out", str(tmp_path / "c"))
    assert done.returncode == 2 and "the controller is RUNNING" in done.stderr, done.stderr
    s = client.wait_status(timeout_s=10, after=client.statuses_seen)
    assert s.state == 1 and s.trajectory_seq == -1, "nothing was sent: it still holds where it was enabled"


def test_without_the_driver_the_run_is_refused(repo_dir, build_dir, tmp_path):
    url = free_udpm_url()
    controller = ControllerProcess(repo_dir / "config" / "reference_controller.toml", url).start()
    try:
        done = run(repo_dir, "scenarios/paper_like.toml", "--target", url, "--out", str(tmp_path / "a"), answer_s="3")
    finally:
        controller.stop()
    assert done.returncode == 2
    assert "no driver status on AMSMC_HWIO_STATUS within 3 s: a run on a live rig needs amsmc-hwio" in done.stderr
    assert not (tmp_path / "a").exists()
