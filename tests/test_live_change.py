"""A live gain change through the real amsmc-controller, in lockstep with the
simulated rig, compared bit for bit with the bound loop given the same samples.

The process runs AMSMC on the rig and, while RUNNING, gets a refused change
(one valid gain and one invalid value), a refused change of a key that is not
live, and then an accepted change of a gain set, each through config_set_t and
answered on config_answer_t before the next sample. Then, in process:

* B, the same file, no change, fed the samples the process got: its commands
  equal the process's up to the change (the refused changes changed nothing);
* C, a file with the new gains from the start, fed the same samples, its law
  given B's state at the change step (``copy_law_state_from``: c_hat, theta_hat,
  the S' filter, the observer): its commands equal the process's
  from the change on, to the bit. So the process took the whole set, at exactly
  that step, and kept the adaptive state.

The dead-time estimator and the oscillation backoff are off in this file: their
state follows the commands the loop sent (the dead-time fit regresses the
command's model jerk, the backoff counts saturated reversals), so C's, which
ran other gains before the change, would be another. The inertia estimator and
the filters see only the samples, which are the same in all three.
"""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys

import numpy as np
import pytest

from pybench.campaign.inproc import load_bindings
from pybench.campaign.tuning import set_values
from pybench.ctl.client import ControllerClient, assignments_text
from pybench.hil.lcm_link import Channels, LockstepLink, free_udpm_url
from pybench.hil.processes import ControllerProcess
from pybench.rig.rig_config import load_rig_config
from pybench.rig.simulator import RigSimulator

T0_US = 1_000_000
DT = 1e-3
WATCHDOG_S = "0.5"  # a Python plant may pause between samples
ENABLE_AT, TRAJECTORY_AT, REFUSED_AT, CHANGE_AT, STEPS = 21, 40, 300, 500, 1300
NEW_GAINS = {"gamma_theta": [3000.0, 1.0e-5], "leakage_c": 0.6, "leakage_theta": 0.2}
REFUSED = ["amsmc.leakage_c=0.6", "amsmc.gamma_theta=[3000.0, -1.0]"]
NOT_LIVE = ["model.mass_kg=20.0"]


@pytest.fixture(scope="module")
def controller_text(repo_dir):
    text = (repo_dir / "config" / "reference_controller.toml").read_text()
    for key in ("dead_time", "oscillation_backoff"):
        text, n = re.subn(rf"^{key} = true", f"{key} = false", text, count=1, flags=re.MULTILINE)
        assert n == 1, key
    return text


@pytest.fixture(scope="module")
def lockstep_run(controller_text, repo_dir, tmp_path_factory):
    """The process's run: every sample it got, every command, every status, the answers, the configs."""
    path = tmp_path_factory.mktemp("live") / "controller.toml"
    path.write_text(controller_text)
    rig = load_rig_config(repo_dir / "config" / "reference_rig.toml")
    sim = RigSimulator(rig, seed=4)
    url, channels = free_udpm_url(), Channels("L_")
    samples, commands, answers = [], [], {}
    with LockstepLink(url, channels) as link:
        configs = []
        link.lc.subscribe(channels.config, lambda _c, data: configs.append(link.types.config_t.decode(data)))
        with ControllerProcess(path, url, ["--channel-prefix", channels.prefix, "--watchdog-timeout", WATCHDOG_S]):
            client = ControllerClient(prefix=channels.prefix, lc=link.lc)
            for k in range(1, STEPS + 1):
                if k == ENABLE_AT:
                    link.request(link.types.request_t.ENABLE)
                if k == TRAJECTORY_AT:
                    y0 = samples[-1][2]
                    link.send_trajectory(_knots(y0))
                if k == REFUSED_AT:
                    answers["refused"] = client.set(REFUSED)
                    answers["not live"] = client.set(NOT_LIVE)
                if k == CHANGE_AT:
                    answers["accepted"] = client.set({f"amsmc.{key}": _literal(v) for key, v in NEW_GAINS.items()})
                s = sim.sample
                row = (T0_US + 1000 * k, k, s.position_m, s.velocity_m_s, s.pressure_p_pa, s.pressure_n_pa)
                command = link.exchange(row[0], k, s.position_m, s.pressure_p_pa, s.pressure_n_pa, s.velocity_m_s)
                samples.append(row)
                commands.append(command)
                sim.advance(command.u_v, DT)
            statuses = [link.status_for(c) for c in commands]
            link.pump(0.1)
            client.close()
    return {"path": path, "samples": samples, "u": np.array([c.u_v for c in commands]), "statuses": statuses,
            "answers": answers, "configs": configs}


def _knots(y0: float):
    return [(0.0, y0, 0.0, 0.0, 0.0), (0.6, y0 + 0.03, 0.0, 0.0, 0.0), (1.2, y0, 0.0, 0.0, 0.0)]


def _literal(value) -> str:
    return "[" + ", ".join(repr(float(v)) for v in value) + "]" if isinstance(value, list) else repr(float(value))


def test_a_gain_set_changed_while_running_is_the_new_gains_from_the_same_state(lockstep_run, controller_text):
    bindings = load_bindings()
    run = lockstep_run
    samples = run["samples"]
    watchdog = float(WATCHDOG_S)
    old = bindings.ControlLoop.from_toml(controller_text, "old", watchdog_timeout_s=watchdog)
    new_text = set_values(controller_text, "amsmc", NEW_GAINS)
    new = bindings.ControlLoop.from_toml(new_text, "new", watchdog_timeout_s=watchdog)

    # B and C step together, so that C takes B's state at the change step.
    u_new, u_old = [], []
    for k, row in enumerate(samples, start=1):
        if k == CHANGE_AT:
            new.copy_law_state_from(old)  # old has taken samples 1..CHANGE_AT-1, as the process had
        u_old.append(_replay_one(old, row, k, samples, bindings))
        u_new.append(_replay_one(new, row, k, samples, bindings))
    u_old, u_new, u = np.array(u_old), np.array(u_new), run["u"]
    change = CHANGE_AT - 1  # index of the change step's command
    assert old.status.state == bindings.RUNNING and run["statuses"][-1].state == bindings.RUNNING
    assert u[:change].tobytes() == u_old[:change].tobytes(), "before the change: the run without it, bit for bit"
    assert u[change:].tobytes() == u_new[change:].tobytes(), \
        "from the change on: the new gains from the same state, bit for bit"
    assert np.count_nonzero(u[change:] != u_old[change:]) > 0.5 * (STEPS - change), \
        "the change made a difference, so either comparison can fail"
    assert np.count_nonzero(u[:change] != u_new[:change]) > 0.5 * (change - ENABLE_AT), \
        "the new gains from the start are another run"


def _replay_one(loop, row, k, samples, bindings):
    utime, seq, y, v, pp, pn = row
    if k == ENABLE_AT:
        loop.on_request("enable")
    if k == TRAJECTORY_AT:
        knots = np.array(_knots(samples[k - 2][2]))
        accepted, reason = loop.on_trajectory(*knots.T, seq=1)
        assert accepted, reason
    sample = bindings.SensorSample(utime=utime, seq=seq, position_m=y, pressure_p_pa=pp, pressure_n_pa=pn,
                                   velocity_m_s=v)
    return loop.on_sensor(sample, utime).u_v


def test_the_answers_the_counters_and_the_hash_say_what_happened(lockstep_run, controller_text):
    run = lockstep_run
    refused, not_live, accepted = (run["answers"][k] for k in ("refused", "not live", "accepted"))
    assert not refused.accepted and "amsmc.gamma_theta[1] must be >= 0, got -1.0" in refused.reason
    assert not not_live.accepted and "model.mass_kg cannot change while the controller runs" in not_live.reason
    assert accepted.accepted and accepted.reason == ""
    assert (accepted.accepted_changes, accepted.refused_changes) == (1, 2)
    start, published = run["configs"]
    assert (start.seq, start.changes, published.seq, published.changes) == (1, 0, 2, 1)
    assert published.change == assignments_text({f"amsmc.{k}": _literal(v) for k, v in NEW_GAINS.items()})
    assert published.sha256 == accepted.sha256 == hashlib.sha256(published.text.encode()).hexdigest()
    assert refused.sha256 == not_live.sha256 == start.sha256, "a refused change leaves the configuration"
    statuses = run["statuses"]
    change = CHANGE_AT - 1
    assert {s.config_sha256 for s in statuses[:change]} == {start.sha256}
    assert {s.config_sha256 for s in statuses[change:]} == {published.sha256}, "the change step's status has it"
    assert [s.config_changes for s in (statuses[change - 1], statuses[change])] == [0, 1]
    assert statuses[REFUSED_AT - 2].refused_config_changes == 0 and statuses[REFUSED_AT - 1].refused_config_changes == 2
    # The published configuration is the file with the new gains (but for the keys the process's command line sets).
    bindings = load_bindings()
    new = bindings.ControlLoop.from_toml(set_values(controller_text, "amsmc", NEW_GAINS), "new",
                                         watchdog_timeout_s=float(WATCHDOG_S))
    differ = {a.split(" = ")[0] for a, b in zip(published.text.splitlines(), new.config_text.splitlines()) if a != b}
    assert differ == {"url", "channel_prefix", "priority", "mlock"}, differ


def test_pybench_ctl_set_changes_a_running_controller_and_says_why_it_refuses(controller_text, tmp_path):
    """The command line a user types, against a real controller (no samples: the first change waits for a
    step, so the second is refused saying so)."""
    path = tmp_path / "controller.toml"
    path.write_text(controller_text)
    url = free_udpm_url()
    ctl = [sys.executable, "-m", "pybench", "ctl", "set", "--lcm-url", url, "--channel-prefix", "Q_"]
    with ControllerProcess(path, url, ["--channel-prefix", "Q_"]):
        ok = subprocess.run(ctl + ["amsmc.leakage_c=0.004", "amsmc.saturated_adaptation=conditional"],
                            capture_output=True, text=True, timeout=60)
        assert ok.returncode == 0, ok.stderr
        assert "in force from its next control step" in ok.stdout
        waits = subprocess.run(ctl + ["amsmc.leakage_c=0.005"], capture_output=True, text=True, timeout=60)
        assert waits.returncode == 1 and "has not been taken by a control step yet" in waits.stderr
        bad = subprocess.run(ctl + ["loop.period_s=0.002"], capture_output=True, text=True, timeout=60)
        assert bad.returncode == 1 and "loop.period_s cannot change while the controller runs" in bad.stderr
    usage = subprocess.run(ctl + ["leakage_c"], capture_output=True, text=True, timeout=60)
    assert usage.returncode == 2 and "expected KEY=VALUE" in usage.stderr
    silent = subprocess.run(ctl + ["--timeout", "0.2", "amsmc.leakage_c=0.004"], capture_output=True, text=True,
                            timeout=60)
    assert silent.returncode == 3 and "no controller answered" in silent.stderr


def test_with_the_internal_clock_the_receive_thread_hands_the_change_to_the_loop_thread(controller_text, tmp_path):
    """--clock internal: the change is checked in the receive thread and taken by the loop thread at one of
    its deadlines; every status after that carries the new hash (nothing here asserts a timing: the loop
    steps on its own clock, with or without samples)."""
    path = tmp_path / "controller.toml"
    path.write_text(controller_text)
    url, channels = free_udpm_url(), Channels("I_")
    with ControllerProcess(path, url, ["--channel-prefix", channels.prefix, "--clock", "internal"]), \
            LockstepLink(url, channels) as link:
        client = ControllerClient(prefix=channels.prefix, lc=link.lc)
        link.pump_until(lambda: link.statuses, 5.0, "a status of the internal clock")
        before = link.statuses[-1].config_sha256
        answer = client.set(["amsmc.leakage_c=0.004"])
        assert answer.accepted, answer.reason
        link.pump_until(lambda: link.statuses[-1].config_changes == 1, 5.0, "the loop taking the change")
        seen = link.statuses[-1]
        assert seen.config_sha256 == answer.sha256 != before
        refused = client.set(["amsmc.leakage_c=-1"])
        assert not refused.accepted and "amsmc.leakage_c must be >= 0 1/s, got -1" in refused.reason
        link.pump_until(lambda: link.statuses[-1].refused_config_changes == 1, 5.0, "the refusal counted")
        assert link.statuses[-1].config_sha256 == answer.sha256, "a refused change leaves the configuration"
        client.close()
