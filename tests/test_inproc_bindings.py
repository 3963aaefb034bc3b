"""The amsmc_loop bindings: the controller process's ControlLoop in Python.

Configuration errors carry the process's messages (file, key, value); bad
arguments raise TypeError or ValueError naming the argument; rejected samples
behave as in the process; and, for the same scripted inputs, every status
field equals the one the real amsmc-controller publishes over LCM.
"""

from __future__ import annotations

import re

import math

import numpy as np
import pytest

from pybench.campaign.inproc import load_bindings
from pybench.hil.lcm_link import Channels, LockstepLink, free_udpm_url
from pybench.hil.processes import ControllerProcess
from pybench.rig.rig_config import load_rig_config
from pybench.rig.simulator import RigSimulator

T0_US = 1_000_000
DT_US = 1000


@pytest.fixture(scope="module")
def amsmc_loop(build_dir):
    return load_bindings()


@pytest.fixture
def controller_file(repo_dir):
    return repo_dir / "config" / "reference_controller.toml"


def _sample(amsmc_loop, k: int, position_m: float = 0.0, p: float = 3.0e5):
    return amsmc_loop.SensorSample(utime=T0_US + DT_US * k, seq=k, position_m=position_m, pressure_p_pa=p,
                                   pressure_n_pa=p)


def _running(amsmc_loop, controller_file, samples: int = 5):
    loop = amsmc_loop.ControlLoop.from_file(str(controller_file))
    for k in range(1, samples + 1):
        loop.on_sensor(_sample(amsmc_loop, k), T0_US + DT_US * k)
    loop.on_request("enable")
    loop.on_sensor(_sample(amsmc_loop, samples + 1), T0_US + DT_US * (samples + 1))
    assert loop.state == amsmc_loop.RUNNING, loop.status.reason
    return loop


@pytest.mark.parametrize("old, new, key, value", [
    (r"(\ngamma_c = )\[[^\]]*\]", r"\g<1>[2.0e4, -3.0]", "amsmc.gamma_c[1]", "-3"),  # [amsmc] alone has it
    ("watchdog_timeout_s = 0.05 ", "watchdog_timeout_s = 0.0001 ", "loop.watchdog_timeout_s", "0.0001"),
    ('clock = "sensor"', 'clock = "wall"', "loop.clock", "wall"),
])
def test_a_bad_controller_file_raises_config_error_naming_the_file_the_key_and_the_value(
        amsmc_loop, controller_file, tmp_path, old, new, key, value):
    text = controller_file.read_text()
    if old.startswith("("):  # a pattern: the line's value is the tuner's and moves
        changed, n = re.subn(old, new, text, count=1)
        assert n == 1, old
    else:
        assert old in text
        changed = text.replace(old, new)
    path = tmp_path / "bad.toml"
    path.write_text(changed)
    with pytest.raises(amsmc_loop.ConfigError) as error:
        amsmc_loop.ControlLoop.from_file(str(path))
    message = str(error.value)
    assert str(path) in message and key in message and value in message, message
    # The same text, given as text, names the source it is given.
    with pytest.raises(amsmc_loop.ConfigError,
                       match=rf"^mine.toml:\d+:\d+: .*{key.replace('[', '.').replace(']', '.')}"):
        amsmc_loop.ControlLoop.from_toml(path.read_text(), "mine.toml")
    assert issubclass(amsmc_loop.ConfigError, ValueError)


def test_syntax_errors_missing_files_and_bad_overrides_are_refused(amsmc_loop, controller_file, tmp_path):
    with pytest.raises(amsmc_loop.ConfigError, match=r"^t.toml:2:\d+: "):
        amsmc_loop.ControlLoop.from_toml("[controller]\nlaw = \n", "t.toml")
    with pytest.raises(amsmc_loop.ConfigError, match="nowhere.toml"):
        amsmc_loop.ControlLoop.from_file(str(tmp_path / "nowhere.toml"))
    with pytest.raises(ValueError, match='law must be .* got "pid"'):
        amsmc_loop.ControlLoop.from_file(str(controller_file), law="pid")
    with pytest.raises(amsmc_loop.ConfigError, match="override: loop.watchdog_timeout_s must be > 0 s, got 0.0"):
        amsmc_loop.ControlLoop.from_file(str(controller_file), watchdog_timeout_s=0.0)
    with pytest.raises(amsmc_loop.ConfigError, match="override: loop.watchdog_timeout_s must be > loop.period_s"):
        amsmc_loop.ControlLoop.from_file(str(controller_file), watchdog_timeout_s=0.0005)
    loop = amsmc_loop.ControlLoop.from_file(str(controller_file), law="smc", watchdog_timeout_s=2.0)
    assert loop.status.law == "smc" and loop.watchdog_timeout_s == 2.0


def test_wrong_types_and_shapes_raise_naming_the_argument(amsmc_loop, controller_file):
    loop = _running(amsmc_loop, controller_file)
    with pytest.raises(TypeError, match="sample"):
        loop.on_sensor("not a sample", 0)
    with pytest.raises(TypeError, match="now_us"):
        loop.on_sensor(_sample(amsmc_loop, 100), 1.5)
    knots = [np.array([0.0, 1.0]), np.array([0.0, 0.01]), np.zeros(2), np.zeros(2), np.zeros(2)]
    with pytest.raises(ValueError, match=r"^y_m must be 1-D, got shape \(1, 2\)"):
        loop.on_trajectory(knots[0], knots[1][None, :], *knots[2:])
    with pytest.raises(TypeError, match="^a_m_s2 must be a 1-D array of numbers"):
        loop.on_trajectory(*knots[:3], ["a", "b"], knots[4])
    with pytest.raises(TypeError, match="^t_s must be a 1-D array of numbers"):
        loop.on_trajectory(None, *knots[1:])
    with pytest.raises(ValueError, match="^j_m_s3 has 3 knots but t_s has 2"):
        loop.on_trajectory(*knots[:4], np.zeros(3))
    with pytest.raises(ValueError, match="action must be .* got 300"):
        loop.on_request(300)
    with pytest.raises(ValueError, match='action must be .* got "start"'):
        loop.on_request("start")
    # None of it reached the loop: it is still running, with nothing refused.
    assert loop.state == amsmc_loop.RUNNING and loop.status.rejected_trajectories == 0


def test_a_refused_trajectory_says_why_and_an_accepted_one_becomes_active(amsmc_loop, controller_file):
    loop = _running(amsmc_loop, controller_file)
    far = loop.on_trajectory([0.0, 1.0], [0.05, 0.06], [0, 0], [0, 0], [0, 0], seq=7)
    assert far == (False, "trajectory 7 refused: first knot is 0.05 m from the current position, more than the "
                   "tolerance 0.005 m")
    too_many = loop.on_trajectory(np.arange(300.0), np.zeros(300), np.zeros(300), np.zeros(300), np.zeros(300), seq=8)
    assert not too_many[0] and "num_knots = 300 is outside [1, 256]" in too_many[1]
    assert loop.status.rejected_trajectories == 2 and loop.status.trajectory_seq == -1
    assert loop.on_trajectory([0.0, 1.0], [0.0, 0.01], [0, 0], [0, 0], [0, 0], seq=9) == (True, "")
    assert loop.status.trajectory_seq == 9


def test_a_rejected_sample_behaves_as_in_the_process(amsmc_loop, controller_file):
    loop = _running(amsmc_loop, controller_file)
    before = loop.last_command
    # Repeated seq: refused, answered with the previous command, no step.
    repeat = loop.on_sensor(_sample(amsmc_loop, 6), T0_US + 7 * DT_US)
    assert repeat.u_v == before.u_v and repeat.sensor_seq == 6 and repeat.seq == before.seq + 1
    assert loop.status.rejected_samples == 1 and "out of order or repeated" in loop.status.reason
    assert loop.state == amsmc_loop.RUNNING
    # A NaN position while RUNNING: refused, the safe command, FAULT code 2 naming the field.
    bad = loop.on_sensor(_sample(amsmc_loop, 7, position_m=math.nan), T0_US + 8 * DT_US)
    assert bad.u_v == loop.safe_command and bad.state == amsmc_loop.FAULT
    status = loop.status
    assert status.fault_code == 2 and status.rejected_samples == 2
    assert "position_m = nan is not finite or out of range" in status.reason
    assert np.all(np.isnan(status.reference)) and math.isnan(status.sliding_surface)
    # Latched until RESET; enable is refused while in FAULT.
    loop.on_request("enable")
    assert loop.state == amsmc_loop.FAULT and "reset first" in loop.status.reason
    loop.on_request(amsmc_loop.RESET)
    assert loop.state == amsmc_loop.IDLE and loop.status.fault_code == 0


def test_the_recording_is_taken_once_and_holds_each_step(amsmc_loop, controller_file):
    loop = amsmc_loop.ControlLoop.from_file(str(controller_file))
    loop.start_recording(8)
    for k in range(1, 4):
        loop.on_sensor(_sample(amsmc_loop, k, position_m=1e-3 * k), T0_US + DT_US * k)
    loop.stop_recording()
    data, reasons, hashes = loop.take_recording()
    fields = {name: (offset, kind) for name, kind, count, offset in amsmc_loop.RECORD_FIELDS}
    assert data.nbytes == 3 * amsmc_loop.RECORD_SIZE
    # The fields where RECORD_FIELDS says: each step's sensor seq and utime are the ones given above.
    rows = np.asarray(data).reshape(3, amsmc_loop.RECORD_SIZE)
    offset, kind = fields["sensor_seq"]
    assert kind == "i" and rows[:, offset:offset + 8].copy().view("<i8").ravel().tolist() == [1, 2, 3]
    offset, _ = fields["utime"]
    assert rows[:, offset:offset + 8].copy().view("<i8").ravel().tolist() == [T0_US + DT_US * k for k in (1, 2, 3)]
    assert hashes[-1] == loop.config_sha256
    assert loop.take_recording()[0].nbytes == 0, "taken: the loop keeps no copy"


def test_the_watchdog_runs_on_the_time_the_caller_gives(amsmc_loop, controller_file):
    loop = _running(amsmc_loop, controller_file)  # 50 ms watchdog (the file's)
    last = T0_US + 6 * DT_US
    assert not loop.check_watchdog(last + 50_000)
    assert loop.check_watchdog(last + 50_001)
    assert loop.status.fault_code == 1 and loop.status.watchdog_trips == 1


# -- the same inputs through the process and through the bindings ------------------------

STATUS_TIMING = {"compute_time_us", "latency_us"}  # measured around the process's transport; NaN in process
IDENTITY = {"instance_id"}  # each process and each bound loop draws its own
# The hash of each one's effective configuration: the process's has its own URL, prefix and real-time settings.
CONFIGURATION = {"config_sha256"}


def _script(sim: RigSimulator, n: int):
    """Samples 1..n of an open-loop rig (u = 0), with some that the controller must refuse."""
    rows = []
    for k in range(1, n + 1):
        s = sim.sample
        rows.append([T0_US + DT_US * k, k, s.position_m, s.velocity_m_s, s.pressure_p_pa, s.pressure_n_pa])
        sim.advance(0.0, 1e-3)
    rows[59][1] = 59  # a repeated seq
    rows[80][4] = -5.0  # a negative pressure
    return rows


def test_every_status_field_equals_the_process_for_the_same_inputs(amsmc_loop, controller_file, repo_dir):
    """The real controller over udpm and the bindings get the same samples,
    requests and trajectories; each step's status_t, field by field, must be
    equal (bit for bit for doubles), but for the two wall-clock measurements.
    The controller's answers drive nothing here (the rig runs open loop), so
    both see exactly the same inputs."""
    rig = load_rig_config(repo_dir / "config" / "reference_rig.toml")
    rows = _script(RigSimulator(rig, seed=3), 160)
    loop = amsmc_loop.ControlLoop.from_file(str(controller_file), watchdog_timeout_s=5.0)
    url = free_udpm_url()
    channels = Channels("B_")
    y0 = rows[19][2]
    knots = [(0.0, y0, 0.0, 0.0, 0.0), (0.05, y0 + 0.001, 0.0, 0.0, 0.0)]
    events = {10: [("request", 1)], 20: [("trajectory", None)], 70: [("request", 3)], 90: [("request", 4)],
              100: [("request", 1)], 110: [("request", 99)]}
    with ControllerProcess(controller_file, url, ["--channel-prefix", channels.prefix, "--watchdog-timeout", "5"]):
        with LockstepLink(url, channels) as link:
            process, ours = [], []
            for i, (utime, seq, y, v, pp, pn) in enumerate(rows):
                for kind, action in events.get(i, []):
                    if kind == "request":
                        link.request(action)
                        loop.on_request(action, link._request_seq, 0)
                    else:
                        seq_t = link.send_trajectory(knots, start_utime_us=0)
                        assert loop.on_trajectory(*np.array(knots).T, seq=seq_t)[0], loop.status.reason
                command = link.exchange(utime, seq, y, pp, pn, v)
                process.append(link.status_for(command))
                answer = loop.on_sensor(amsmc_loop.SensorSample(utime=utime, seq=seq, position_m=y,
                                                                pressure_p_pa=pp, pressure_n_pa=pn,
                                                                velocity_m_s=v), 0)
                assert (answer.seq, answer.sensor_seq, answer.u_v, answer.state) == \
                       (command.seq, command.sensor_seq, command.u_v, command.state), i
                ours.append(loop.status)
    compared = 0
    for theirs, mine in zip(process, ours):
        for name in theirs.__slots__:
            if name in STATUS_TIMING:
                assert math.isnan(getattr(mine, name))
                continue
            if name in IDENTITY:
                assert 0 != getattr(theirs, name) != getattr(mine, name) != 0
                continue
            if name in CONFIGURATION:
                assert getattr(mine, name) == loop.config_sha256 and len(getattr(theirs, name)) == 64
                continue
            if name.startswith("auth"):  # the LCM bridge's: signatures and what verification dropped, no key here
                signature = getattr(theirs, name)
                assert (signature.sender, signature.counter, list(signature.mac)) == (0, 0, [0] * 16) if name == "auth" \
                    else signature == 0, name
                continue
            a, b = getattr(theirs, name), getattr(mine, name)
            if isinstance(a, (list, tuple)):
                np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float), err_msg=name)
            elif isinstance(a, float):
                assert (math.isnan(a) and math.isnan(b)) or a == b, (name, a, b)
            else:
                assert a == b, (name, a, b)
            compared += 1
    bridge_only = [name for name in process[0].__slots__ if name.startswith("auth")]
    assert len(bridge_only) == 4  # auth, auth_unsigned, auth_bad_mac, auth_replays
    assert compared == len(rows) * (len(process[0].__slots__) - len(STATUS_TIMING) - len(IDENTITY) -
                                    len(CONFIGURATION) - len(bridge_only))
    # The script did reach what it meant to: a refused sample, a fault, a refused request.
    assert ours[-1].rejected_samples == 2 and ours[75].fault_code == 6 and "unknown action 99" in ours[-1].reason
    assert ours[-1].state == amsmc_loop.RUNNING and ours[40].trajectory_seq == 1
