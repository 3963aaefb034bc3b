"""Logs: messages recorded by the real lcm-logger (and written directly with
lcm.EventLog for the fast cases) are read back field by field, and a log's
missing sequence numbers are reported exactly.

The logger runs on its own udpm port with ttl=0 (traffic stays on this host).
Values cross LCM as big-endian IEEE doubles and fixed-width integers, so the
round trip is exact: every comparison below is equality (NaN equal to NaN).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from pathlib import Path

import lcm
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pybench.hil.lcm_link import Channels, free_udpm_url, import_lcmtypes
from pybench.hil.logs import (
    LogContents,
    channel_kind,
    check_complete,
    message_dtype,
    read_log,
    seq_ranges,
)

TYPES = import_lcmtypes()
PREFIX = "LT_"
CH = Channels(PREFIX)
PROBE = "LOGTEST_PROBE"
END = "LOGTEST_END"


# ---------------------------------------------------------------- known messages


def sensor(seq: int):
    m = TYPES.sensor_t()
    m.utime, m.seq = 1_000_000 + 1000 * seq, seq
    m.position_m = 0.001 * seq - 0.1
    m.velocity_m_s = math.nan if seq % 3 == 0 else 0.01 * seq
    m.pressure_p_pa, m.pressure_n_pa = 3e5 + seq, 4e5 - 0.5 * seq
    return m


def command(seq: int, sensor_seq: int | None = None):
    m = TYPES.command_t()
    m.sensor_seq = seq if sensor_seq is None else sensor_seq
    m.utime, m.seq, m.sensor_utime = 1_000_000 + 1000 * m.sensor_seq, seq, 1_000_000 + 1000 * m.sensor_seq
    m.u_v = math.sin(seq) * 10.0
    m.state = seq % 3
    return m


def status(seq: int):
    m = TYPES.status_t()
    m.utime, m.seq, m.sensor_seq, m.trajectory_seq = 1_000_000 + 1000 * seq, seq, seq, -1 if seq < 5 else 1
    m.state, m.law, m.order = seq % 3, "amsmc" if seq % 2 else "smc-boundary", 3
    m.reference = [0.001 * seq, 0.1, -0.2, 3.0, math.nan]
    m.error = [1e-4 * seq, -2e-3, 5e-2, math.nan]
    m.sliding_surface, m.sliding_surface_dot = 0.5 - seq, -1.5 * seq
    m.c_hat = [1600.0 + seq, 80.0 - seq, math.nan]
    m.theta_hat = [100.0 + 0.25 * seq, 0.01 * seq]
    m.f, m.g, m.u_v, m.u_unsaturated_v = -3.0, 250.0 + seq, 2.5, 12.5
    m.compute_time_us, m.period_us, m.latency_us = 3.25, 1000.0, 40.0 + seq
    (m.missed_deadlines, m.stale_samples, m.rejected_samples, m.decode_failures, m.sequence_gaps,
     m.watchdog_trips, m.rejected_trajectories) = (seq, 2 * seq, 3, 4, 5, 6, 7)
    m.rt_memory_locked, m.rt_priority, m.rt_cpu, m.status_drops, m.fault_code = 1, 80, -1, 9, seq % 4
    m.reason = f"reason {seq}: ä"
    return m


def trajectory(seq: int):
    m = TYPES.trajectory_t()
    m.utime, m.seq, m.start_utime, m.num_knots = 123, seq, 0, 2
    m.t_s[1], m.y_m[1] = 1.5, 0.125
    return m


def request(seq: int):
    m = TYPES.request_t()
    m.utime, m.seq, m.action = 77, seq, TYPES.request_t.ENABLE
    return m


def assert_rows_equal(array: np.ndarray, messages: list, label: str) -> None:
    """Every field of every row equals the message's (exact: see the module docstring)."""
    assert array.shape == (len(messages),), f"{label}: {array.shape[0]} rows, {len(messages)} messages"
    columns = []  # (column, the value's getter); a nested type (the auth_t signature) as <field>_<its field>
    for name in messages[0].__slots__:
        if hasattr(getattr(messages[0], name), "__slots__"):
            columns += [(f"{name}_{sub}", lambda m, n=name, s=sub: getattr(getattr(m, n), s))
                        for sub in getattr(messages[0], name).__slots__]
        else:
            columns.append((name, lambda m, n=name: getattr(m, n)))
    assert {c for c, _ in columns} | {"log_utime"} == set(array.dtype.names), f"{label}: columns"
    for name, get in columns:
        expected = [get(m) for m in messages]
        if array.dtype[name] == object:
            assert list(array[name]) == expected, f"{label}.{name}"
        else:
            assert_array_equal(array[name], np.array(expected, dtype=array.dtype[name].base),
                               err_msg=f"{label}.{name}")


def write_log(path: Path, events: list[tuple[str, bytes]]) -> Path:
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for i, (channel, data) in enumerate(events):
        log.write_event(10_000 + i, channel, data)
    log.close()
    return path


# ---------------------------------------------------------------- the real lcm-logger


def logger_binary() -> Path:
    """The lcm-logger executable of the lcm wheel. ``.venv/bin/lcm-logger`` is a Python
    wrapper that runs it with subprocess.call, which SIGKILLs the logger when the wrapper
    gets SIGINT; run the executable itself so that SIGINT reaches it and it closes its file."""
    path = Path(lcm.LCM_BIN_DIR).resolve() / "lcm-logger"
    if not path.exists():  # pragma: no cover - depends on the wheel's layout
        pytest.fail(f"no lcm-logger at {path}")
    return path


class RealLogger:
    """lcm-logger on a private udpm URL, and an LCM instance publishing to it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.url = free_udpm_url()
        # The runner's large receive buffer: with the default one a burst was lost now and then (4 of 120).
        self.proc = subprocess.Popen([str(logger_binary()), f"--lcm-url={self.url}&recv_buf_size={16 * 1024 * 1024}",
                                      "--flush-interval=10",
                                      "--quiet", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     start_new_session=True)
        self.lc = lcm.LCM(self.url)
        try:
            self._wait_for(PROBE)
        except BaseException:
            self.proc.kill()  # never leave a logger behind
            self.proc.wait()
            raise

    def _wait_for(self, channel: str, timeout_s: float = 10.0) -> None:
        """Publish a marker until the logger has written it: from then on it hears everything before."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.lc.publish(channel, b"marker")
            time.sleep(0.02)
            if self.path.exists() and self.path.stat().st_size > 0:
                log = lcm.EventLog(str(self.path), "r")
                try:
                    if any(event.channel == channel for event in log):
                        return
                finally:
                    log.close()
            if self.proc.poll() is not None:
                raise RuntimeError(f"lcm-logger exited with {self.proc.returncode}: {self.proc.stderr.read()!r}")
        raise TimeoutError(f"lcm-logger did not log {channel} within {timeout_s} s")

    def publish(self, channel: str, data: bytes, k: int) -> None:
        self.lc.publish(channel, data)
        if k % 3 == 2:
            # Let the logger dispatch: LCM drops what a subscriber has not dispatched once
            # 30 messages wait, and lcm-logger keeps that default (seen with 200 x 100 bytes
            # unpaced: ~30 arrived; with 10 per ms, 8 of 360 lost on a busy machine).
            time.sleep(0.001)

    def stop(self) -> None:
        """The end marker (everything before it is written), then SIGINT and a clean exit."""
        try:
            self._wait_for(END)
        finally:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGINT)
                try:
                    self.proc.wait(5.0)
                except subprocess.TimeoutExpired:  # pragma: no cover - only if the logger hangs
                    self.proc.kill()
                    self.proc.wait()


@pytest.fixture
def real_logger(tmp_path):
    logger = RealLogger(tmp_path / "run.lcmlog")
    yield logger
    if logger.proc.poll() is None:
        logger.proc.send_signal(signal.SIGINT)
        logger.proc.wait(5.0)


def test_messages_logged_by_the_real_logger_read_back_field_by_field(real_logger):
    sensors = [sensor(k) for k in range(1, 121)]
    commands = [command(k) for k in range(1, 121)]
    statuses = [status(k) for k in range(1, 121)]
    k = 0
    for s, c, st in zip(sensors, commands, statuses):
        for channel, msg in ((CH.sensor, s), (CH.command, c), (CH.status, st)):
            real_logger.publish(channel, msg.encode(), k)
            k += 1
    real_logger.publish(CH.trajectory, trajectory(1).encode(), k)
    real_logger.publish(CH.request, request(1).encode(), k + 1)
    real_logger.stop()
    assert real_logger.proc.returncode == 0

    contents = read_log(real_logger.path)
    assert_rows_equal(contents.channels[CH.sensor], sensors, "sensor")
    assert_rows_equal(contents.channels[CH.command], commands, "command")
    assert_rows_equal(contents.channels[CH.status], statuses, "status")
    assert_rows_equal(contents.channels[CH.trajectory], [trajectory(1)], "trajectory")
    assert_rows_equal(contents.channels[CH.request], [request(1)], "request")
    assert contents.decode_failures == {c: 0 for c in (CH.sensor, CH.command, CH.status, CH.trajectory,
                                                        CH.request)}
    assert contents.other_channels[END] >= 1 and contents.other_channels[PROBE] >= 1
    # The logger's timestamps: its wall clock, in order.
    assert np.all(np.diff(contents.channels[CH.sensor]["log_utime"]) >= 0)
    assert abs(contents.channels[CH.sensor]["log_utime"][0] / 1e6 - time.time()) < 600
    assert check_complete(contents).complete


def test_a_real_log_with_skipped_seqs_reports_exactly_those(real_logger):
    skipped_sensor = {5, 17, 18, 19, 60}
    skipped_command = {30}
    k = 0
    for seq in range(1, 81):
        if seq not in skipped_sensor:
            real_logger.publish(CH.sensor, sensor(seq).encode(), k)
        if seq not in skipped_command:
            real_logger.publish(CH.command, command(seq).encode(), k + 1)
        real_logger.publish(CH.status, status(seq).encode(), k + 2)
        k += 3
    real_logger.stop()
    report = check_complete(read_log(real_logger.path))
    assert report.sensor.missing == ((5, 5), (17, 19), (60, 60))
    assert report.sensor.missing_seqs == sorted(skipped_sensor)
    assert report.command.missing == ((30, 30),)
    assert report.status.complete
    # The commands for the unlogged samples answer nothing in the log; sample 30 has no command.
    assert report.orphan_commands == (5, 17, 18, 19, 60)
    assert report.unanswered_samples == ((30, 30),)
    assert not report.complete
    assert "5 missing: 5, 17..19, 60" in report.describe()


def test_garbage_on_a_channel_is_counted_not_raised(real_logger):
    rng = np.random.default_rng(7)
    good = [sensor(k) for k in range(1, 11)]
    truncated_status = status(3).encode()[:40]  # right fingerprint, body cut short
    k = 0
    for s in good:
        real_logger.publish(CH.sensor, s.encode(), k)
        k += 1
    for _ in range(3):
        real_logger.publish(CH.sensor, rng.bytes(37), k)
        k += 1
    real_logger.publish(CH.status, truncated_status, k)
    real_logger.publish(CH.status, b"", k + 1)
    real_logger.publish(CH.command, sensor(1).encode(), k + 2)  # a sensor_t on the command channel
    real_logger.stop()
    contents = read_log(real_logger.path)
    assert contents.decode_failures == {CH.sensor: 3, CH.status: 2, CH.command: 1}
    assert_rows_equal(contents.channels[CH.sensor], good, "sensor")
    assert contents.channels[CH.status].shape == (0,)


# ---------------------------------------------------------------- logs written directly


def test_a_log_written_directly_reads_back_with_its_event_times(tmp_path):
    events = [(CH.sensor, sensor(k).encode()) for k in (1, 2, 3)] + [("ELSEWHERE", b"x")]
    contents = read_log(write_log(tmp_path / "a.lcmlog", events))
    assert_rows_equal(contents.channels[CH.sensor], [sensor(k) for k in (1, 2, 3)], "sensor")
    assert_array_equal(contents.channels[CH.sensor]["log_utime"], [10_000, 10_001, 10_002])
    assert contents.other_channels == {"ELSEWHERE": 1}


def test_array_fields_are_sub_arrays_and_strings_objects(tmp_path):
    contents = read_log(write_log(tmp_path / "a.lcmlog", [(CH.status, status(k).encode()) for k in (1, 2)]))
    st = contents.of_kind("status")
    assert st["reference"].shape == (2, 5) and st["c_hat"].shape == (2, 3) and st["theta_hat"].shape == (2, 2)
    assert st.dtype["law"] == object and list(st["reason"]) == ["reason 1: ä", "reason 2: ä"]
    assert message_dtype("trajectory")["t_s"].shape == (256,)


@pytest.mark.parametrize(
    "channel, kind",
    [("AMSMC_SENSOR", "sensor"), ("T_AMSMC_COMMAND", "command"), ("a/b/AMSMC_STATUS", "status"),
     ("AMSMC_TRAJECTORY", "trajectory"), ("XAMSMC_REQUEST", "request"), ("AMSMC_SENSOR_RAW", None),
     ("STATUS", None)],
)
def test_channels_are_recognised_by_suffix(channel, kind):
    assert channel_kind(channel) == kind


def test_two_prefixes_in_one_log_are_kept_apart(tmp_path):
    events = [("A_AMSMC_SENSOR", sensor(1).encode()), ("B_AMSMC_SENSOR", sensor(2).encode()),
              ("B_AMSMC_SENSOR", sensor(3).encode())]
    contents = read_log(write_log(tmp_path / "a.lcmlog", events))
    assert contents.channels_of("sensor") == ["A_AMSMC_SENSOR", "B_AMSMC_SENSOR"]
    with pytest.raises(ValueError, match="several channels"):
        contents.of_kind("sensor")
    assert_array_equal(contents.of_kind("sensor", prefix="B_")["seq"], [2, 3])
    only_a = read_log(tmp_path / "a.lcmlog", channels=["A_AMSMC_SENSOR"])
    assert list(only_a.channels) == ["A_AMSMC_SENSOR"] and only_a.other_channels == {}
    assert list(read_log(tmp_path / "a.lcmlog", channels=Channels("B_")).channels) == ["B_AMSMC_SENSOR"]


def test_an_empty_log_is_not_complete_and_says_so(tmp_path):
    contents = read_log(write_log(tmp_path / "empty.lcmlog", []))
    assert contents.of_kind("status").shape == (0,)
    assert contents.of_kind("status").dtype == message_dtype("status")
    report = check_complete(contents)
    assert not report.complete and report.sensor.count == 0 and report.sensor.first_seq is None
    assert "sensor: no message logged" in report.describe()


def test_a_missing_log_is_a_file_not_found_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no log at"):
        read_log(tmp_path / "nope.lcmlog")


@pytest.mark.parametrize(
    "seqs, ranges",
    [([], ()), ([4], ((4, 4),)), ([1, 2, 3, 7, 9, 10], ((1, 3), (7, 7), (9, 10))), ([3, 1, 2, 2], ((1, 3),)),
     ([-2, -1, 5], ((-2, -1), (5, 5)))],
)
def test_seq_ranges(seqs, ranges):
    assert seq_ranges(seqs) == ranges


@pytest.mark.parametrize(
    "sensor_seqs, command_pairs, status_seqs, expected",
    [
        # complete lockstep run
        (range(1, 11), [(k, k) for k in range(1, 11)], range(1, 11),
         dict(complete=True, sensor_missing=(), orphans=(), duplicates=0)),
        # a gap of a billion seq numbers stays two numbers (ranges, not a list)
        ([1, 2, 10**9], [(1, 1), (2, 2), (3, 10**9)], [1, 2, 3],
         dict(complete=False, sensor_missing=((3, 10**9 - 1),), orphans=(), duplicates=0)),
        # a repeated sample and a command answering a sample that is not in the log
        ([1, 2, 2, 3], [(1, 1), (2, 2), (3, 4)], [1, 2, 3],
         dict(complete=False, sensor_missing=(), orphans=(4,), duplicates=1)),
        # out-of-order arrival in the log is not a loss
        ([3, 1, 2], [(1, 1), (2, 2), (3, 3)], [2, 1, 3],
         dict(complete=True, sensor_missing=(), orphans=(), duplicates=0)),
    ],
)
def test_check_complete_reports_gaps_duplicates_and_orphans(tmp_path, sensor_seqs, command_pairs, status_seqs,
                                                            expected):
    events = [(CH.sensor, sensor(s).encode()) for s in sensor_seqs]
    events += [(CH.command, command(c, s).encode()) for c, s in command_pairs]
    events += [(CH.status, status(s).encode()) for s in status_seqs]
    report = check_complete(read_log(write_log(tmp_path / "a.lcmlog", events)), prefix=PREFIX)
    assert report.complete == expected["complete"]
    assert report.sensor.missing == expected["sensor_missing"]
    assert report.orphan_commands == expected["orphans"]
    assert report.sensor.duplicates == expected["duplicates"]
    assert report.sensor.count == len(list(sensor_seqs))


def test_samples_a_dropout_never_sent_are_not_a_loss_but_other_gaps_are(tmp_path):
    """A scenario's sensor dropout leaves a seq gap by design (sent == False);
    only the seqs the plant did not send are excused."""
    sent = [s for s in range(1, 21) if not 8 <= s <= 10]
    events = [(CH.sensor, sensor(s).encode()) for s in sent]
    events += [(CH.command, command(c, s).encode()) for c, s in enumerate(sent, start=1)]
    events += [(CH.status, status(c).encode()) for c in range(1, len(sent) + 1)]
    contents = read_log(write_log(tmp_path / "a.lcmlog", events))
    assert check_complete(contents, prefix=PREFIX).sensor.missing == ((8, 10),)
    assert check_complete(contents, prefix=PREFIX, unsent_sensor_seqs=[8, 9, 10]).complete
    partly = check_complete(contents, prefix=PREFIX, unsent_sensor_seqs=[8, 9])
    assert not partly.complete and partly.sensor.missing == ((10, 10),)


def test_log_contents_can_be_built_by_hand_for_other_tools():
    empty = np.zeros(0, dtype=message_dtype("sensor"))
    contents = LogContents(None, {"AMSMC_SENSOR": empty})
    assert contents.of_kind("sensor") is empty and contents.decode_failures == {}
    with pytest.raises(ValueError, match="kind must be one of"):
        contents.of_kind("sensors")


def test_sigint_ends_the_real_logger_cleanly(real_logger):
    real_logger.stop()
    assert real_logger.proc.returncode == 0
    assert os.path.getsize(real_logger.path) > 0


# ---------------------------------------------------------------- amsmc-logger, the runner's logger


def _amsmc_logger(build_dir, url: str, path: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([str(build_dir / "cpp" / "amsmc-logger"), "--lcm-url", url, "--flush-interval", "10",
                             *extra, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _wait_until_logged(lc, path: Path, channel: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        lc.publish(channel, b"marker")
        time.sleep(0.02)
        if path.exists() and path.stat().st_size > 0:
            log = lcm.EventLog(str(path), "r")
            try:
                if any(event.channel == channel for event in log):
                    return
            finally:
                log.close()
    raise TimeoutError(f"amsmc-logger did not log {channel} within {timeout_s} s")


def test_amsmc_logger_keeps_an_unpaced_burst_that_lcm_queues_would_drop(build_dir, tmp_path):
    """3000 messages published back to back, 100 times LCM's default subscription
    queue of 30: the deep queue keeps every one, in order, field by field, in
    lcm-logger's format; SIGINT ends it cleanly with a summary."""
    url = f"{free_udpm_url()}&recv_buf_size={16 * 1024 * 1024}"
    path = tmp_path / "burst.lcmlog"
    proc = _amsmc_logger(build_dir, url, path, "--channel", ".*")
    lc = lcm.LCM(url)
    try:
        _wait_until_logged(lc, path, PROBE)
        sensors = [sensor(k) for k in range(1, 3001)]
        for msg in sensors:
            lc.publish(CH.sensor, msg.encode())
        _wait_until_logged(lc, path, END)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "events written to" in err and "0 write failures" in err
    contents = read_log(path)
    assert_rows_equal(contents.channels[CH.sensor], sensors, "sensor")
    events = list(lcm.EventLog(str(path), "r"))
    assert [e.eventnum for e in events] == list(range(len(events))), "lcm-logger's event numbering"
    # Timestamps are LCM's receive times on the wall clock, as lcm-logger's: not
    # guaranteed monotonic (1 run in about 20 here had one step back), so only their epoch is checked.
    assert all(abs(e.timestamp / 1e6 - time.time()) < 600 for e in events)


def test_amsmc_logger_refuses_to_overwrite_and_bad_options(build_dir, tmp_path):
    path = tmp_path / "kept.lcmlog"
    path.write_bytes(b"already here")
    proc = _amsmc_logger(build_dir, free_udpm_url(), path)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 2 and "exists; refusing to overwrite" in err
    assert path.read_bytes() == b"already here"
    proc = _amsmc_logger(build_dir, free_udpm_url(), path, "--queue", "0")
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 2 and "--queue must be >= 1, got 0" in err
