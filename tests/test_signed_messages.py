"""Signed messages between the real processes (real LCM, udpm with ttl=0, a port
per test, a key file in tmp_path): with a key, the controller and the driver act
only on messages signed with it, and count each one they drop by kind in their
status (auth_unsigned, auth_bad_mac, auth_replays). Off the host (ttl > 0) no
process starts without a key: checked through --check-config only, so that no
test ever opens a socket on a URL that leaves the host.
"""

from __future__ import annotations

import os
import stat
import subprocess
import struct
import sys
import time

import numpy as np
import pytest

from pybench.cli import main as pybench_main
from pybench.hil.auth import KeyFileError, Signer, leaves_host, read_key, tag
from pybench.hil.hwio_chain import HWIO_CONFIG, HwioProcess, VirtualRigProcess, free_tcp_port, hwio_binary
from pybench.hil.lcm_link import Channels, LockstepLink, free_udpm_url
from pybench.hil.lockstep_plant import LockstepPlant as Plant
from pybench.hil.logs import read_log
from pybench.hil.processes import ControllerProcess, controller_binary
from pybench.rig.rig_config import load_rig_config

OFF_HOST_URL = "udpm://239.255.76.67:7667?ttl=1"  # only given to what refuses it before a socket opens


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "lcm.key"
    assert pybench_main(["keygen", str(path)]) == 0
    return path


@pytest.fixture
def controller_config(repo_dir):
    return repo_dir / "config" / "reference_controller.toml"


@pytest.fixture
def rig(repo_dir):
    return load_rig_config(repo_dir / "config" / "reference_rig.toml")


# --- the key file -------------------------------------------------------------------------------

def test_keygen_writes_a_fresh_0600_key_and_never_overwrites_one(tmp_path, key_file):
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    key = read_key(key_file)
    assert len(key) == 32
    other = tmp_path / "other.key"
    assert pybench_main(["keygen", str(other)]) == 0
    assert read_key(other) != key, "each key is drawn afresh"
    before = key_file.read_bytes()
    assert pybench_main(["keygen", str(key_file)]) == 2
    assert key_file.read_bytes() == before


def test_a_key_readable_by_others_is_refused_naming_the_file_and_its_mode(key_file, controller_config):
    os.chmod(key_file, 0o644)
    with pytest.raises(KeyFileError, match=r"has mode 0644"):
        read_key(key_file)
    for binary, config in ((controller_binary(), controller_config), (hwio_binary(), HWIO_CONFIG)):
        out = subprocess.run([str(binary), "--check-config", str(config), "--key-file", str(key_file)],
                             capture_output=True, text=True, timeout=10)
        assert out.returncode == 2, out.stdout
        assert str(key_file) in out.stderr and "mode 0644" in out.stderr and "chmod 600" in out.stderr


def test_the_tag_is_hmac_sha256_of_the_channel_and_the_encoding_as_the_controller_makes_it(key_file, tmp_path):
    """An independent computation of the tag (hashlib's SHA-256 in the RFC 2104 construction, not the
    hmac module) agrees with pybench's, which the controller's tags are checked against below."""
    import hashlib

    key = read_key(key_file)
    data = bytes(range(200))
    inner = hashlib.sha256(bytes(b ^ 0x36 for b in key.ljust(64, b"\0")) + b"CH\0" + data).digest()
    outer = hashlib.sha256(bytes(b ^ 0x5C for b in key.ljust(64, b"\0")) + inner).digest()
    assert tag(key, "CH", data) == outer[:16]


def test_the_bench_signer_writes_its_sender_an_increasing_counter_and_the_independent_tag(key_file):
    """The bench signs with the processes' code (the amsmc_auth module); every trailer it writes
    carries its sender, a counter above the last, and the tag :func:`tag` computes with hmac.
    Its verdicts: valid once, a replay the second time, bad_mac for one flipped bit, unsigned
    for a zero trailer. Exact comparisons: the tags are bytes."""
    key = read_key(key_file)
    signer, receiver = Signer(key, sender=12345), Signer(key)
    counters = []
    for channel, size in (("AMSMC_SENSOR", 88), ("AMSMC_REQUEST", 64), ("X", 8 + 32), ("AMSMC_TRAJECTORY", 9000)):
        body = bytes((7 * i + size) % 256 for i in range(size - 32))
        signed = signer.sign(channel, body + bytes(32))
        assert len(signed) == size and signed[:-32] == body
        sender, counter = struct.unpack(">qq", signed[-32:-16])
        assert sender == 12345
        counters.append(counter)
        assert signed[-16:] == tag(key, channel, signed[:-16])
        assert receiver.verify(channel, signed) == "valid"
        assert receiver.verify(channel, signed) == "replay"
        flipped = bytearray(signed)
        flipped[-1] ^= 0x01
        assert receiver.verify(channel, bytes(flipped)) == "bad_mac"
        assert receiver.verify("OTHER_CHANNEL", signed) == "bad_mac"  # the channel is under the tag
        assert receiver.verify(channel, body + bytes(32)) == "unsigned"
    assert counters == sorted(set(counters))
    with pytest.raises(ValueError, match="39 bytes on CH: not an amsmc message"):
        signer.sign("CH", bytes(39))
    with pytest.raises(ValueError, match="39 bytes on CH: not an amsmc message"):
        Signer(None).sign("CH", bytes(39))


# --- off the host: no start without a key ---------------------------------------------------------

def test_leaving_the_host_is_udpm_with_a_ttl_above_zero():
    assert leaves_host("udpm://239.255.76.67:7667?ttl=1")
    assert leaves_host("udpm://239.255.76.67:7667?recv_buf_size=100&ttl=3")
    assert not leaves_host("udpm://239.255.76.67:7667?ttl=0")
    assert not leaves_host("udpm://239.255.76.67:7667")
    assert not leaves_host("memq://")


@pytest.mark.parametrize("program", ["controller", "hwio"])
def test_check_config_refuses_a_url_off_the_host_without_a_key_with_the_keygen_hint(program, controller_config,
                                                                                        key_file):
    binary, config = ((controller_binary(), controller_config) if program == "controller"
                      else (hwio_binary(), HWIO_CONFIG))
    base = [str(binary), "--check-config", str(config), "--lcm-url", OFF_HOST_URL]
    out = subprocess.run(base, capture_output=True, text=True, timeout=10)
    assert out.returncode == 2, out.stdout
    assert "leaves this host" in out.stderr and "python -m pybench keygen" in out.stderr
    assert OFF_HOST_URL in out.stderr
    # With a key the same URL is a valid configuration, and the key's file is in the listing.
    ok = subprocess.run(base + ["--key-file", str(key_file)], capture_output=True, text=True, timeout=10)
    assert ok.returncode == 0, ok.stderr
    assert f'key_file = "{key_file}"' in ok.stdout
    # On the host, no key is needed: as before.
    local = subprocess.run([str(binary), "--check-config", str(config)], capture_output=True, text=True, timeout=10)
    assert local.returncode == 0, local.stderr


# --- the controller -------------------------------------------------------------------------------

@pytest.fixture
def signed_session(controller_config, key_file):
    """A controller with a key, a link that signs with it, and one that does not sign."""
    url = free_udpm_url()
    channels = Channels("S_")
    key = read_key(key_file)
    proc = ControllerProcess(controller_config, url, ["--channel-prefix", channels.prefix, "--watchdog-timeout",
                                                      "0.5", "--key-file", str(key_file)]).start()
    link = LockstepLink(url, channels, signer=Signer(key))
    forger = LockstepLink(url, channels)  # the same messages, unsigned
    yield proc, link, forger, key
    forger.close()
    link.close()
    proc.stop()


def test_a_signed_run_steps_and_everything_the_controller_publishes_is_signed(signed_session, rig):
    proc, link, _, key = signed_session
    raw = []
    link.lc.subscribe(link.channels.command, lambda c, d: raw.append((c, d)))
    link.lc.subscribe(link.channels.status, lambda c, d: raw.append((c, d)))
    plant = Plant(rig, link).run_enabled(10, 40)
    status = plant.last_status()
    assert status.state == link.types.status_t.RUNNING, status.reason
    assert (status.auth_unsigned, status.auth_bad_mac, status.auth_replays) == (0, 0, 0)
    assert "signed: yes" in proc.stdout_lines[0]
    verifier = Signer(key)
    assert len(raw) >= 100 and {verifier.verify(c, d) for c, d in raw} == {"valid"}
    senders = {link.types.command_t.decode(d).auth.sender for c, d in raw if c == link.channels.command}
    assert senders == {status.instance_id}, "the controller signs as its instance"


def test_an_unsigned_enable_is_ignored_and_counted(signed_session, rig):
    _, link, forger, _ = signed_session
    plant = Plant(rig, link)
    plant.run(10)
    forger.request(forger.types.request_t.ENABLE)
    plant.run(10)  # the forged request came first on the one socket: the controller has read it
    status = plant.last_status()
    assert status.state == link.types.status_t.IDLE
    assert status.auth_unsigned == 1 and status.requests_received == 0
    link.request(link.types.request_t.ENABLE)  # the same request, signed: honoured
    plant.run(10)
    assert plant.last_status().state == link.types.status_t.RUNNING


def test_an_unsigned_trajectory_is_ignored_and_counted(signed_session, rig):
    _, link, forger, _ = signed_session
    plant = Plant(rig, link).run_enabled(10, 10)
    before = plant.last_status().trajectory_seq  # none taken yet
    y0 = plant.sample.position_m
    forger.send_trajectory([(0.0, y0, 0, 0, 0), (0.5, y0 + 0.02, 0, 0, 0)])
    plant.run(10)
    status = plant.last_status()
    assert status.trajectory_seq == before and status.rejected_trajectories == 0 and status.auth_unsigned == 1
    seq = link.send_trajectory([(0.0, y0, 0, 0, 0), (0.5, y0 + 0.02, 0, 0, 0)])
    plant.run(10)
    assert plant.last_status().trajectory_seq == seq != before


def test_an_unsigned_sample_is_ignored_and_counted(signed_session, rig):
    _, link, forger, _ = signed_session
    plant = Plant(rig, link).run_enabled(10, 10)
    seq = plant.seq + 1
    values = plant.values()
    forged = forger.types.sensor_t()
    forged.utime, forged.seq = plant.utime(seq), seq
    for name, value in values.items():
        setattr(forged, name, value)
    forged.position_m += 0.05  # a forged position 50 mm off
    forger.publish(forger.channels.sensor, forged)
    plant.run(5)  # the genuine samples go on from seq + 1: the forged one, read first, answered nothing
    status = plant.last_status()
    assert seq not in link.commands and [c.sensor_seq for c in plant.commands[-5:]] == list(range(seq, seq + 5))
    assert status.auth_unsigned == 1 and status.rejected_samples == 0
    assert status.state == link.types.status_t.RUNNING


def _enable(link):
    msg = link.types.request_t()
    msg.utime, msg.seq, msg.action = 1, 1, link.types.request_t.ENABLE
    return msg


def test_a_flipped_bit_of_the_tag_is_ignored_and_counted(signed_session, rig):
    _, link, _, _ = signed_session
    plant = Plant(rig, link)
    plant.run(10)
    data = bytearray(link.signer.sign(link.channels.request, _enable(link).encode()))
    data[-5] ^= 0x10  # one bit of the 16-byte tag
    link.lc.publish(link.channels.request, bytes(data))
    plant.run(10)
    status = plant.last_status()
    assert status.state == link.types.status_t.IDLE
    assert status.auth_bad_mac == 1 and status.auth_unsigned == 0


def test_a_captured_signed_message_resent_later_is_ignored_and_counted(signed_session, rig):
    _, link, _, _ = signed_session
    plant = Plant(rig, link)
    plant.run(10)
    captured = link.publish(link.channels.request, _enable(link))  # what an eavesdropper records
    plant.run(10)
    assert plant.last_status().state == link.types.status_t.RUNNING
    link.request(link.types.request_t.DISABLE)
    plant.run(10)
    assert plant.last_status().state == link.types.status_t.IDLE
    link.lc.publish(link.channels.request, captured)  # the replay: the same bytes, tag right
    plant.run(10)
    status = plant.last_status()
    assert status.state == link.types.status_t.IDLE
    assert status.auth_replays == 1 and status.auth_bad_mac == 0 and status.auth_unsigned == 0


@pytest.mark.parametrize("unsigned_estop", [False, True])
def test_an_unsigned_estop_is_honoured_only_when_the_configuration_says_so(controller_config, key_file, rig,
                                                                          tmp_path, unsigned_estop):
    url = free_udpm_url()
    config = tmp_path / "controller.toml"
    text = controller_config.read_text()
    assert "[lcm]" in text
    config.write_text(text.replace("[lcm]", f"[lcm]\nunsigned_estop = {str(unsigned_estop).lower()}", 1))
    with ControllerProcess(config, url, ["--watchdog-timeout", "0.5", "--key-file", str(key_file)]), \
            LockstepLink(url, signer=Signer(read_key(key_file))) as link, LockstepLink(url) as forger:
        plant = Plant(rig, link).run_enabled(10, 10)
        forger.request(forger.types.request_t.ESTOP)
        forger.request(forger.types.request_t.DISABLE)  # never honoured unsigned
        plant.run(10)
        status = plant.last_status()
    if unsigned_estop:
        assert status.state == link.types.status_t.FAULT and status.auth_unsigned == 1
    else:
        assert status.state == link.types.status_t.RUNNING and status.auth_unsigned == 2


# --- the driver -----------------------------------------------------------------------------------

class SignedController:
    """The controller's side of the driver's lockstep, in Python: answers each sample (verified)
    with a signed command of u_v; `extra` commands go out before an answer."""

    def __init__(self, link: LockstepLink, instance_id: int = 77) -> None:
        self.link, self.instance_id = link, instance_id
        self.samples, self.hwio = [], None
        self.verdicts = []
        self.seq = 0
        self.valid = 0  # the validly signed commands sent so far
        self.valid_before = {}  # sample utime -> valid commands sent before its answer
        link.lc.subscribe(link.channels.sensor, self._on_sensor)
        link.lc.subscribe("AMSMC_HWIO_STATUS", self._on_status)

    def _on_sensor(self, channel, data):
        self.verdicts.append(self.link.signer.verify(channel, data))
        self.samples.append(self.link.types.sensor_t.decode(data))

    def _on_status(self, channel, data):
        self.verdicts.append(self.link.signer.verify(channel, data))
        self.hwio = self.link.types.hwio_status_t.decode(data)

    def command(self, u_v: float, sensor_seq: int):
        self.seq += 1
        m = self.link.types.command_t()
        m.utime, m.seq, m.instance_id, m.sensor_seq, m.u_v = 0, self.seq, self.instance_id, sensor_seq, u_v
        m.state = self.link.types.status_t.RUNNING
        return m

    def answer(self, n: int, u_v: float) -> None:
        for _ in range(n):
            have = len(self.samples)
            self.link.pump_until(lambda: len(self.samples) > have, 5.0, "a sample from the driver")
            self.valid_before[self.samples[-1].utime] = self.valid
            self.link.publish(self.link.channels.command, self.command(u_v, self.samples[-1].seq))
            self.valid += 1

    def answer_until(self, condition, u_v: float, max_samples: int = 2000):
        """Answer samples until a status meets ``condition`` (the driver publishes one every
        100 samples): answered, the driver never free-runs into its watchdog meanwhile."""
        self.hwio = None
        for _ in range(max_samples):
            self.answer(1, u_v)
            if self.hwio is not None and condition(self.hwio):
                return self.hwio
        raise AssertionError(f"no status of the driver met the condition in {max_samples} samples")


@pytest.fixture
def signed_driver(key_file):
    port, url = free_tcp_port(), free_udpm_url()
    with VirtualRigProcess(port, lockstep=True), \
            HwioProcess(port, url, ["--key-file", str(key_file)], lockstep=True) as hwio, \
            LockstepLink(url, signer=Signer(read_key(key_file))) as link, LockstepLink(url) as forger:
        yield SignedController(link), forger, hwio


def test_the_driver_writes_signed_commands_and_signs_what_it_publishes(signed_driver):
    ctl, _, hwio = signed_driver
    status = ctl.answer_until(lambda s: s.commands_written >= 50, 0.5)
    assert status.commands_written == ctl.valid_before[status.utime]
    assert abs(status.last_u_v - 0.5) < 1e-3  # the valve's 16-bit count: 10 V / 65536 = 0.15 mV steps
    assert (status.auth_unsigned, status.auth_bad_mac, status.auth_replays) == (0, 0, 0)
    assert set(ctl.verdicts) == {"valid"} and "signed: yes" in hwio.stdout_lines[0]


@pytest.mark.parametrize("forgery", ["unsigned", "bad_mac", "replay"])
def test_the_driver_ignores_and_counts_a_forged_command(signed_driver, forgery):
    ctl, forger, _ = signed_driver
    ctl.answer(20, 0.5)
    link = ctl.link
    if forgery == "unsigned":
        forger.publish(link.channels.command, ctl.command(3.0, ctl.samples[-1].seq))
    elif forgery == "bad_mac":
        data = bytearray(link.signer.sign(link.channels.command, ctl.command(3.0, ctl.samples[-1].seq).encode()))
        data[-1] ^= 0x01
        link.lc.publish(link.channels.command, bytes(data))
    else:
        captured = link.publish(link.channels.command, ctl.command(3.0, ctl.samples[-1].seq))
        ctl.valid += 1  # signed and fresh: written
        ctl.answer(20, 0.5)  # the 3 V one was written, then 0.5 V again
        link.lc.publish(link.channels.command, captured)  # resent later: the same bytes
    counter = "auth_" + ("replays" if forgery == "replay" else forgery)
    status = ctl.answer_until(lambda s: getattr(s, counter) >= 1, 0.5)
    assert abs(status.last_u_v - 0.5) < 1e-3, "the valve holds the signed commands' voltage"
    counts = (status.auth_unsigned, status.auth_bad_mac, status.auth_replays)
    assert counts == {"unsigned": (1, 0, 0), "bad_mac": (0, 1, 0), "replay": (0, 0, 1)}[forgery]
    assert status.foreign_commands == 0 and status.foreign_fault == 0 and status.watchdog_active == 0
    # The status of a sample counts the commands written before that sample's answer (lockstep): exactly
    # the validly signed ones sent by then, so the forged one was never written.
    assert status.commands_written == ctl.valid_before[status.utime]


# --- the bench's tools ----------------------------------------------------------------------------

def test_a_live_change_is_taken_signed_and_dropped_unsigned(signed_session, rig):
    from pybench.ctl.client import ControllerClient

    _, link, _, key = signed_session
    plant = Plant(rig, link)
    plant.run(5)
    with ControllerClient(lc=link.lc, prefix=link.channels.prefix) as unsigned, \
            ControllerClient(lc=link.lc, prefix=link.channels.prefix, signer=Signer(key)) as signed:
        unsigned.send_set("amsmc.leakage_c = 0.02\n")
        plant.run(5)  # read after the change: the one socket keeps the order
        status = plant.last_status()
        assert status.auth_unsigned == 1 and status.config_changes == 0 and status.refused_config_changes == 0
        answer = signed.set(["amsmc.leakage_c=0.02"])
    assert answer.accepted, answer.reason
    plant.run(5)
    assert plant.last_status().config_changes == 1


def test_ctl_refuses_a_url_off_the_host_without_a_key(capsys):
    assert pybench_main(["ctl", "set", "amsmc.leakage_c=0.02", "--lcm-url", OFF_HOST_URL]) == 2
    err = capsys.readouterr().err
    assert "leaves this host" in err and "pybench keygen" in err


def test_a_signed_run_commands_bit_for_bit_what_the_unsigned_run_commands(controller_config, key_file, rig):
    """The same lockstep session (seeded plant, ENABLE after sample 10, a 10 mm move) against a
    controller with a key and one without: signing changes the messages' trailers, never a command."""
    import struct

    runs = {}
    for kind in ("signed", "unsigned"):
        url = free_udpm_url()
        extra = ["--watchdog-timeout", "0.5"] + (["--key-file", str(key_file)] if kind == "signed" else [])
        signer = Signer(read_key(key_file) if kind == "signed" else None)
        with ControllerProcess(controller_config, url, extra), LockstepLink(url, signer=signer) as link:
            plant = Plant(rig, link).run_enabled(10, 10)
            y0 = plant.sample.position_m
            link.send_trajectory([(0.0, y0, 0, 0, 0), (0.3, y0 + 0.01, 0, 0, 0)])
            plant.run(300)
            assert plant.last_status().state == link.types.status_t.RUNNING
            runs[kind] = [struct.pack("<d", c.u_v) for c in plant.commands]
    assert len(runs["signed"]) == 320 and len(set(runs["signed"])) > 100, "the controller really commanded"
    assert runs["signed"] == runs["unsigned"]


# --- pybench run ----------------------------------------------------------------------------------

def test_a_signed_scenario_run_logs_only_signed_messages_and_commands_what_the_unsigned_run_does(repo_dir, key_file,
                                                                                                 tmp_path):
    """``pybench run --key-file``: the controller gets the key, the plant signs what it sends
    and applies only commands signed with it. In the log, every sample, request, trajectory,
    command and status verifies with the key (each sender's counter increasing); the commands
    are the unsigned run's, bit for bit (lockstep is deterministic; signing touches only the
    trailer)."""
    import lcm
    from numpy.lib.recfunctions import repack_fields

    from pybench.hil.runner import run_scenario
    from pybench.scenario import load_scenario

    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml", duration_s=1.2,
                             trajectory={"kind": "points", "positions": [0.0, 0.01], "move_s": 0.5, "rest_s": 0.3,
                                         "start_s": 0.2})
    signed = run_scenario(scenario, tmp_path / "signed", progress=False, figures=False, verbose=False,
                          key_file=key_file)
    plain = run_scenario(scenario, tmp_path / "plain", progress=False, figures=False, verbose=False)
    assert signed.metrics["signed"] and not plain.metrics["signed"]
    assert signed.metrics["refused_commands"] == 0 and signed.metrics["faults"] == 0, signed.failures

    verifier = Signer(read_key(key_file))
    verdicts: dict[str, dict[str, int]] = {}
    for event in lcm.EventLog(str(signed.out_dir / "run.lcmlog"), "r"):
        kinds = verdicts.setdefault(event.channel, {})
        verdict = verifier.verify(event.channel, event.data)
        kinds[verdict] = kinds.get(verdict, 0) + 1
    for channel in ("AMSMC_SENSOR", "AMSMC_COMMAND", "AMSMC_STATUS", "AMSMC_REQUEST", "AMSMC_TRAJECTORY"):
        assert set(verdicts[channel]) == {"valid"}, (channel, verdicts[channel])
    assert verdicts["AMSMC_SENSOR"]["valid"] == 1200

    def commands(result):
        c = read_log(result.out_dir / "run.lcmlog").of_kind("command")
        c = c[np.argsort(c["seq"], kind="stable")]
        return repack_fields(c[["utime", "seq", "sensor_seq", "sensor_utime", "u_v", "state"]])

    a, b = commands(signed), commands(plain)
    assert a.size > 1000 and a.tobytes() == b.tobytes()


def test_pybench_run_refuses_a_key_file_others_can_read_before_anything_starts(repo_dir, key_file, tmp_path):
    os.chmod(key_file, 0o644)
    out = subprocess.run([sys.executable, "-m", "pybench", "run", "scenarios/paper_like.toml", "--out",
                          str(tmp_path / "run"), "--key-file", str(key_file)], cwd=repo_dir, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and "mode 0644" in out.stderr, out.stderr
    assert not (tmp_path / "run").exists(), "nothing started"


# --- pybench commission ---------------------------------------------------------------------------

def test_the_commissioning_link_signs_its_commands_and_uses_only_signed_samples(key_file, tmp_path):
    """The bench's end of ``pybench commission --key-file`` against a driver with the key, in
    lockstep: every answered sample's command is written (none refused); a link with another
    key refuses every sample the driver signs, and the driver refuses the commands it sends."""
    from pybench.commissioning.chain import _Link

    other_key = tmp_path / "other.key"
    assert pybench_main(["keygen", str(other_key)]) == 0
    port, url = free_tcp_port(), free_udpm_url()
    with VirtualRigProcess(port, lockstep=True), \
            HwioProcess(port, url, ["--key-file", str(key_file)], lockstep=True):
        link = _Link(url, Channels(), Signer.from_file(key_file))
        stranger = _Link(url, Channels(), Signer.from_file(other_key))
        try:
            def answer(s, utime):  # ours, and the stranger's 3 V beside it (signed with its own key)
                link.command(0.5, s.seq, utime)
                stranger.command(3.0, s.seq, utime)

            link.on_sample = answer
            deadline = time.monotonic() + 30
            # The stranger drains its socket after ours, so it may be a sample or two behind: wait for
            # both counts rather than reading one at the moment the other is reached.
            while time.monotonic() < deadline and (link.hwio is None or link.hwio.commands_written < 300
                                                   or link.hwio.auth_bad_mac < 50
                                                   or stranger.refused_samples < 300):
                link.handle(5)
                stranger.handle(0)
            status = link.hwio
            assert status is not None and status.commands_written >= 300 and link.refused_samples == 0
            assert abs(status.last_u_v - 0.5) < 1e-3, "only the signed 0.5 V commands reach the valve"
            assert status.auth_unsigned == 0 and status.auth_bad_mac >= 50  # the stranger's, each refused
            assert stranger.sample_count == 0 and stranger.refused_samples >= 300
        finally:
            link.close()
            stranger.close()


def test_pybench_commission_refuses_a_url_off_the_host_without_a_key_before_anything_opens(repo_dir, tmp_path):
    out = subprocess.run([sys.executable, "-m", "pybench", "commission", "config/commissioning/reference_rig.toml",
                          "--out", str(tmp_path / "c"), "--lcm-url", OFF_HOST_URL], cwd=repo_dir,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "leaves this host" in out.stderr and "pybench keygen" in out.stderr, out.stderr
    assert not (tmp_path / "c").exists()
