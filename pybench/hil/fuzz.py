"""The hostile-input suite (``python -m pybench fuzz``): the real controller, and
the real hardware I/O driver, against every kind of hostile packet on every
channel they read, each checked against a model of the reaction tables
(docs/user-guide/troubleshooting.md).

**The controller** (:func:`fuzz_controller`): ``amsmc-controller`` in sensor-paced
lockstep with the simulated rig. Each round sends one hostile packet (or one
flood of them) on one of the five channels the controller reads (sensor,
request, trajectory, and the command and status channels it watches for
another controller), then exchanges one valid sample. :class:`ReactionModel`
(:mod:`pybench.hil.fuzz_models`), an independent Python statement of the
reaction table, predicts every answer:
the command's pairing (``seq`` + 1 per command, ``sensor_seq``, ``utime``, state,
instance id) and value (exactly the safe command, exactly the previous command,
or a law's: finite and within ``u_max``), and the status of the same step
(state, fault code, trajectory, foreign id, every counter, and the reason where
the table says what it names). A mismatch is a deviation; the model then takes
the controller's observable state and goes on.

**The driver** (:func:`fuzz_hwio`): ``amsmc-hwio`` in lockstep against the virtual
rig over Modbus/TCP, with the suite as its one controller. Hostile commands on
its one input channel (``AMSMC_COMMAND``) are checked against its own table
(:class:`HwioModel`): what the valve register holds (read from the virtual rig
over Modbus), and every counter of ``hwio_status_t``.

Both run on sample counts, never on wall time; a fixed seed gives the same
packets. The summary (:class:`FuzzSummary`, JSON) counts the packets by kind,
the rules of the table each exercised, the deviations (with the first ones in
full), crashes, and commands that were non-finite or beyond ``u_max``.
"""

from __future__ import annotations

import json
import math
import random
import re
import struct
import sys
import time
import tomllib
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pybench.hil.fuzz_models import (COUNTERS, DISABLE, ENABLE, ESTOP, FAULT, IDLE, RESET, RUNNING,
                                     ControllerLimits, Expected, HwioModel, ReactionModel, ValveScaling,
                                     trajectory_verdict)
from pybench.hil.lcm_link import Channels, free_udpm_url, import_lcmtypes
from pybench.hil.processes import ControllerProcess
from pybench.rig.rig_config import load_rig_config
from pybench.rig.simulator import RigSimulator

__all__ = ["ControllerLimits", "FuzzSummary", "HwioModel", "ReactionModel", "fuzz_controller", "fuzz_hwio",
           "fuzz_main", "trajectory_verdict"]

REPO = Path(__file__).resolve().parents[2]
RECV_BUF = 16 * 1024 * 1024
T0_US = 1_000_000
INT64_MAX = (1 << 63) - 1
INT64_MIN = -(1 << 63)


@dataclass
class FuzzSummary:
    """What a fuzz run did and found (its JSON is the committed record of a run)."""

    target: str
    seed: int
    command: str
    packets: int = 0
    rounds: int = 0
    valid_exchanges: int = 0
    operator_requests: int = 0
    by_kind: dict = field(default_factory=dict)
    rules_exercised: dict = field(default_factory=dict)
    deviations: int = 0
    deviation_examples: list = field(default_factory=list)
    crashes: int = 0
    missing_answers: int = 0
    non_finite_commands: int = 0
    beyond_u_max_commands: int = 0
    commands_checked: int = 0
    statuses_checked: int = 0
    states_at_valid_exchanges: dict = field(default_factory=dict)
    wall_s: float = 0.0
    process_summary: str = ""

    def count(self, kind: str, packets: int = 1) -> None:
        self.by_kind[kind] = self.by_kind.get(kind, 0) + packets
        self.packets += packets

    def deviation(self, round_: int, kind: str, what: list[str]) -> None:
        self.deviations += 1
        if len(self.deviation_examples) < 20:
            self.deviation_examples.append({"round": round_, "kind": kind, "mismatches": what})

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=False)


class _Collector:
    """Raw subscriptions that keep every message of one sender in arrival order (LCM's
    queue deepened). What the suite itself published on the channel comes back too
    (multicast loops back to the sender): those bytes are told apart and left out."""

    def __init__(self, lc, channel: str, decode, own_sent: Counter) -> None:
        self.items: list = []
        self.next = 0
        self._decode = decode
        self._own_sent = own_sent
        self.sub = lc.subscribe(channel, self._on)
        self.sub.set_queue_capacity(1_000_000)

    def _on(self, _channel: str, data: bytes) -> None:
        if self._own_sent[data] > 0:
            self._own_sent[data] -= 1
            return
        self.items.append(self._decode(data))


def _wait_until(lc, condition, timeout_s: float, process) -> bool:
    """Handle messages until ``condition()``; False after ``timeout_s`` or once ``process`` exited."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline or process.proc.poll() is not None:
            return False
        lc.handle_timeout(50)
    return True


def _random_id(rng: random.Random, avoid: int) -> int:
    while True:
        value = rng.randrange(INT64_MIN, INT64_MAX)
        if value not in (0, avoid):
            return value


def _peeked_id(data: bytes, fingerprint: bytes) -> int:
    """What the controller reads in place from a command_t or status_t: its instance id, or 0."""
    if len(data) < 32 or data[:8] != fingerprint:
        return 0
    return struct.unpack(">q", data[24:32])[0]


class _ControllerFuzzer:
    """One run: the process, the link, the plant, the model and the packet maker."""

    # weight, kind: the hostile packets of one round
    KINDS = (
        (3, "sensor_random_bytes"), (3, "request_random_bytes"), (3, "trajectory_random_bytes"),
        (1, "command_random_bytes"), (1, "status_random_bytes"),
        (3, "sensor_truncated"), (3, "request_truncated"), (2, "trajectory_truncated"),
        (1, "command_truncated_foreign"), (1, "status_truncated_foreign"), (2, "command_truncated_own_id"),
        (2, "sensor_trailing_bytes"), (2, "request_trailing_bytes"),
        (4, "sensor_nan"), (4, "sensor_inf"), (4, "sensor_huge"), (2, "sensor_velocity_channel"),
        (2, "sensor_beyond_soft_stroke"),
        (3, "sensor_seq_repeated"), (3, "sensor_seq_older"), (2, "sensor_seq_negative"), (2, "sensor_seq_huge_ahead"),
        (3, "clock_jump_within_bound"), (3, "clock_gap"), (3, "clock_jump_beyond_watchdog"),
        (3, "utime_repeated"), (3, "utime_back_once"), (2, "clock_step_back"),
        (3, "trajectory_valid"), (2, "trajectory_nan"), (2, "trajectory_inf"), (2, "trajectory_huge_position"),
        (2, "trajectory_huge_velocity"), (2, "trajectory_huge_acceleration"), (2, "trajectory_huge_jerk"),
        (2, "trajectory_times_not_increasing"), (2, "trajectory_far_start"), (2, "trajectory_bad_num_knots"),
        (2, "trajectory_hostile_start_utime"),
        (4, "request_unknown_action"), (2, "request_enable"), (2, "request_disable"), (2, "request_reset"),
        (1, "request_estop"),
        (1, "foreign_command"), (1, "foreign_status"), (2, "own_id_command"),
        # Floods are rarer rounds: each is 5-200 packets, so they still are about a third of them.
        (0.25, "flood_requests"), (0.25, "flood_foreign"), (0.25, "flood_junk"), (0.25, "flood_trajectories"),
    )

    def __init__(self, seed: int, controller_file: Path, rig_file: Path, watchdog_s: float,
                 summary: FuzzSummary, answer_timeout_s: float = 5.0, extra_args: list[str] | None = None) -> None:
        import lcm

        self.rng = random.Random(seed)
        self.summary = summary
        self.types = import_lcmtypes()
        self.lim = ControllerLimits.from_toml(controller_file, watchdog_s)
        rig = load_rig_config(rig_file)
        self.sim = RigSimulator(rig, seed=seed)
        # Compiled before the controller starts: a first compile between two samples
        # would be a silence the controller may take for a restarted stream.
        RigSimulator(rig, seed=seed).advance(0.0, 1e-6 * self.lim.period_us)
        self.channels = Channels("FUZZ_")
        self.url = f"{free_udpm_url()}&recv_buf_size={RECV_BUF}"
        self.proc = ControllerProcess(controller_file, self.url, ["--channel-prefix", self.channels.prefix,
                                                                  "--watchdog-timeout", repr(watchdog_s)]
                                      + list(extra_args or [])).start()
        self.instance_id = self._instance_id()
        self.lc = lcm.LCM(self.url)
        t = self.types
        self.own_sent: Counter = Counter()
        self.commands = _Collector(self.lc, self.channels.command, t.command_t.decode, self.own_sent)
        self.statuses = _Collector(self.lc, self.channels.status, t.status_t.decode, self.own_sent)
        self.command_fingerprint = t.command_t().encode()[:8]
        self.status_fingerprint = t.status_t().encode()[:8]
        self.model = ReactionModel(self.lim, self.instance_id)
        self.plant_sample = self.sim.sample
        self.seq = 0          # the plant's sample counter (every sample it sends takes the next)
        self.k = 0            # periods simulated
        self.offset_us = 0    # the plant clock's step so far
        self.request_seq = 0
        self.trajectory_seq = 0
        self.answer_timeout_s = answer_timeout_s
        self.round = 0
        self.kind = ""
        weights = [w for w, _ in self.KINDS]
        self._kinds = [k for _, k in self.KINDS]
        self._weights = weights

    def _instance_id(self) -> int:
        for line in self.proc.stdout_lines:
            match = re.search(r"instance ([0-9a-f]{16})", line)
            if match:
                value = int(match.group(1), 16)
                return value - (1 << 64) if value >= 1 << 63 else value
        raise RuntimeError(f"no instance id in {self.proc.stdout_lines}")

    def finish(self) -> None:
        """Nothing more to check once the rounds are done (the summary line is read at close)."""

    def close(self) -> None:
        self.summary.process_summary = ""
        if self.proc.proc.poll() is None:
            self.proc.stop()
        else:
            self.summary.crashes += 1
        for line in self.proc.stdout_lines:
            if "stopped in" in line:
                self.summary.process_summary = line

    # -- the plant's clock -------------------------------------------------
    def slot(self, k: int | None = None) -> int:
        return T0_US + self.lim.period_us * (self.k if k is None else k) + self.offset_us

    def between(self) -> int:
        """A utime between the last valid sample's and the next one's: injected samples go there."""
        return self.slot() - self.lim.period_us // 2

    # -- publishing ----------------------------------------------------------
    def publish(self, channel: str, data: bytes) -> None:
        if channel in (self.channels.command, self.channels.status):
            self.own_sent[data] += 1
        self.lc.publish(channel, data)

    def sensor_msg(self, seq: int, utime: int, **override):
        s = self.plant_sample
        msg = self.types.sensor_t()
        msg.utime, msg.seq = int(utime), int(seq)
        msg.position_m, msg.velocity_m_s = s.position_m, s.velocity_m_s
        msg.pressure_p_pa, msg.pressure_n_pa = s.pressure_p_pa, s.pressure_n_pa
        for name, value in override.items():
            setattr(msg, name, value)
        return msg

    def request_msg(self, action: int, seq: int | None = None):
        msg = self.types.request_t()
        if seq is None:
            self.request_seq += 1
            seq = self.request_seq
        msg.utime, msg.seq, msg.action = int(time.time() * 1e6), int(seq), int(action)
        return msg

    def trajectory_msg(self, knots, num_knots: int | None = None, start_utime: int = 0, seq: int | None = None):
        msg = self.types.trajectory_t()
        if seq is None:
            self.trajectory_seq += 1
            seq = self.trajectory_seq
        msg.utime, msg.seq, msg.start_utime = int(time.time() * 1e6), int(seq), int(start_utime)
        msg.num_knots = len(knots) if num_knots is None else int(num_knots)
        for i, (t, y, v, a, j) in enumerate(knots[:256]):
            msg.t_s[i], msg.y_m[i], msg.v_m_s[i], msg.a_m_s2[i], msg.j_m_s3[i] = t, y, v, a, j
        return msg, list(knots)

    def send_request(self, action: int, seq: int | None = None) -> None:
        msg = self.request_msg(action, seq)
        self.publish(self.channels.request, msg.encode())
        self.model.request(action, msg.seq)

    def send_trajectory(self, knots, num_knots: int | None = None, start_utime: int = 0) -> None:
        msg, knots = self.trajectory_msg(knots, num_knots, start_utime)
        self.publish(self.channels.trajectory, msg.encode())
        self.model.trajectory(msg.seq, knots, msg.num_knots)

    def send_sample(self, msg, data: bytes | None = None) -> None:
        """Publish a sample the controller will decode, and check its answer."""
        self.publish(self.channels.sensor, msg.encode() if data is None else data)
        expected = self.model.sample(msg.seq, msg.utime, msg.position_m, msg.velocity_m_s, msg.pressure_p_pa,
                                     msg.pressure_n_pa)
        return self.check_answer(expected)

    # -- checking --------------------------------------------------------------
    def _wait(self, condition) -> bool:
        return _wait_until(self.lc, condition, self.answer_timeout_s, self.proc)

    def check_answer(self, e: Expected):
        s = self.summary
        if not self._wait(lambda: len(self.commands.items) > self.commands.next):
            s.missing_answers += 1
            s.deviation(self.round, self.kind, [f"no command answered sensor seq {e.sensor_seq}"])
            if self.proc.proc.poll() is not None:
                raise _Crashed()
            return None
        cmd = self.commands.items[self.commands.next]
        self.commands.next += 1
        s.commands_checked += 1
        mismatches = []
        if not math.isfinite(cmd.u_v):
            s.non_finite_commands += 1
            mismatches.append(f"u_v = {cmd.u_v} is not finite")
        elif abs(cmd.u_v) > self.lim.u_max_v:
            s.beyond_u_max_commands += 1
            mismatches.append(f"|u_v| = {abs(cmd.u_v)} beyond u_max {self.lim.u_max_v}")
        for name, want in (("seq", e.seq), ("sensor_seq", e.sensor_seq), ("utime", e.utime),
                           ("sensor_utime", e.utime), ("state", e.state), ("instance_id", self.instance_id)):
            if getattr(cmd, name) != want:
                mismatches.append(f"command.{name} = {getattr(cmd, name)}, expected {want}")
        if e.value == "safe" and cmd.u_v != self.lim.safe_command_v:
            mismatches.append(f"command.u_v = {cmd.u_v}, expected the safe command {self.lim.safe_command_v}")
        elif e.value == "previous" and cmd.u_v != e.previous_u:
            mismatches.append(f"command.u_v = {cmd.u_v}, expected the previous command {e.previous_u}")
        if e.value == "law":
            self.model.take_value(cmd.u_v)
        status = self._status_for(cmd.seq)
        if status is None:
            s.missing_answers += 1
            mismatches.append(f"no status with seq {cmd.seq}")
        else:
            s.statuses_checked += 1
            m = self.model
            for name, want in (("state", m.state), ("fault_code", m.fault_code), ("sensor_seq", e.sensor_seq),
                               ("utime", e.utime), ("trajectory_seq", m.trajectory_seq),
                               ("instance_id", self.instance_id), ("foreign_instance_id", m.foreign_instance_id)):
                if getattr(status, name) != want:
                    mismatches.append(f"status.{name} = {getattr(status, name)}, expected {want}")
            if status.u_v != cmd.u_v:
                mismatches.append(f"status.u_v = {status.u_v} differs from its command's {cmd.u_v}")
            for name in COUNTERS:
                if getattr(status, name) != m.counters[name]:
                    mismatches.append(f"status.{name} = {getattr(status, name)}, expected {m.counters[name]}")
            if m.reason is not None and m.reason not in status.reason and "saturating oscillation" not in status.reason:
                mismatches.append(f"status.reason = {status.reason!r} does not say {m.reason!r}")
        if mismatches:
            s.deviation(self.round, self.kind, mismatches)
            if status is not None:
                self.model.adopt(status, cmd)
        return cmd

    def _status_for(self, seq: int):
        st = self.statuses

        def found() -> bool:
            while st.next < len(st.items) and st.items[st.next].seq < seq:
                extra = st.items[st.next]  # a status published at once (a foreign source): FAULT
                if extra.state != FAULT:
                    self.summary.deviation(self.round, self.kind, [f"an extra status (seq {extra.seq}) not in FAULT"])
                st.next += 1
            return st.next < len(st.items) and st.items[st.next].seq == seq

        if not self._wait(found):
            return None
        status = st.items[st.next]
        st.next += 1
        return status

    # -- the valid side ---------------------------------------------------------
    def valid_exchange(self) -> None:
        self.seq += 1
        msg = self.sensor_msg(self.seq, self.slot())
        cmd = self.send_sample(msg)
        self.summary.valid_exchanges += 1
        state = {IDLE: "IDLE", RUNNING: "RUNNING", FAULT: "FAULT"}[self.model.state]
        self.summary.states_at_valid_exchanges[state] = self.summary.states_at_valid_exchanges.get(state, 0) + 1
        _, self.plant_sample = self.sim.advance(cmd.u_v if cmd is not None else 0.0, 1e-6 * self.lim.period_us)
        self.k += 1

    def operator(self) -> None:
        """Keeps the controller busy: resets a fault, enables when idle, sends a move now and then."""
        m = self.model
        if self.rng.random() < 0.5:
            return
        if m.state == FAULT:
            self.send_request(RESET)
            self.summary.operator_requests += 1
        elif m.state == IDLE and m.have_sample:
            self.send_request(ENABLE)
            self.summary.operator_requests += 1
        elif m.state == RUNNING and self.rng.random() < 0.05:
            self.send_trajectory(self.gentle_knots())
            self.summary.operator_requests += 1

    def gentle_knots(self, n: int | None = None):
        y = self.model.last_position
        n = n or self.rng.randint(1, 4)
        knots, t = [(0.0, y, 0.0, 0.0, 0.0)], 0.0
        for _ in range(n - 1):
            t += self.rng.uniform(0.3, 1.0)
            y = max(-0.2, min(0.2, y + self.rng.uniform(-0.003, 0.003)))
            knots.append((t, y, 0.0, 0.0, 0.0))
        return knots

    # -- the hostile side ------------------------------------------------------
    def hostile(self, kind: str) -> None:
        rng, ch, t, m = self.rng, self.channels, self.types, self.model
        count = self.summary.count
        if kind.endswith("_random_bytes"):
            channel = getattr(ch, kind.split("_")[0])
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400)))
            self.publish(channel, data)
            if kind.startswith(("command", "status")):
                m.foreign(_peeked_id(data, self.command_fingerprint if kind.startswith("command")
                                     else self.status_fingerprint))
            else:
                m.decode_failure()
            count(kind)
        elif kind in ("sensor_truncated", "request_truncated", "trajectory_truncated"):
            data = {"sensor": lambda: self.sensor_msg(self.seq + 1, self.between()),
                    "request": lambda: self.request_msg(rng.randint(0, 5)),
                    "trajectory": lambda: self.trajectory_msg(self.gentle_knots())[0]}[kind.split("_")[0]]().encode()
            self.publish(getattr(ch, kind.split("_")[0]), data[:rng.randrange(1, len(data))])
            m.decode_failure()
            count(kind)
        elif kind in ("command_truncated_foreign", "status_truncated_foreign", "command_truncated_own_id"):
            own = kind.endswith("own_id")
            msg = (t.command_t() if kind.startswith("command") else t.status_t())
            msg.instance_id = self.instance_id if own else _random_id(rng, self.instance_id)
            data = msg.encode()
            data = data[:rng.randrange(32 if own else 1, len(data))]
            self.publish(ch.command if kind.startswith("command") else ch.status, data)
            fingerprint = self.command_fingerprint if kind.startswith("command") else self.status_fingerprint
            peeked = _peeked_id(data, fingerprint)
            if len(data) >= 32 and peeked == self.instance_id:
                m.own_message()
            else:
                m.foreign(peeked)
            count(kind)
        elif kind == "sensor_trailing_bytes":
            self.seq += 1
            msg = self.sensor_msg(self.seq, self.between())
            count(kind)
            self.send_sample(msg, msg.encode() + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64))))
        elif kind == "request_trailing_bytes":
            action = rng.choice([0, 5, 99, ENABLE, RESET])
            msg = self.request_msg(action)
            self.publish(ch.request, msg.encode() + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64))))
            m.request(action, msg.seq)
            count(kind)
        elif kind in ("sensor_nan", "sensor_inf", "sensor_huge"):
            name = rng.choice(["position_m", "pressure_p_pa", "pressure_n_pa"]
                              + ([] if kind == "sensor_nan" else ["velocity_m_s"]))
            value = {"sensor_nan": math.nan, "sensor_inf": rng.choice([math.inf, -math.inf]),
                     "sensor_huge": rng.choice([1e308, -1e308])}[kind]
            self.seq += 1
            count(kind)
            self.send_sample(self.sensor_msg(self.seq, self.between(), **{name: value}))
        elif kind == "sensor_velocity_channel":
            self.seq += 1
            count(kind)
            self.send_sample(self.sensor_msg(self.seq, self.between(), velocity_m_s=self.sim.state.v_m_per_s))
        elif kind == "sensor_beyond_soft_stroke":
            self.seq += 1
            y = rng.choice([-1, 1]) * rng.uniform(self.lim.soft_stroke_m[1] + 1e-4, self.lim.position_range_m[1])
            count(kind)
            self.send_sample(self.sensor_msg(self.seq, self.between(), position_m=y))
        elif kind in ("sensor_seq_repeated", "sensor_seq_older", "sensor_seq_negative"):
            seq = {"sensor_seq_repeated": self.seq, "sensor_seq_older": self.seq - rng.randint(1, 1000),
                   "sensor_seq_negative": rng.choice([INT64_MIN, -1, -rng.randrange(1, 1 << 62)])}[kind]
            count(kind)
            self.send_sample(self.sensor_msg(seq, self.between()))
        elif kind == "sensor_seq_huge_ahead":
            self.seq += 1 << rng.randint(8, 48)  # the plant's counter jumps: its stream goes on from there
            count(kind)
            self.send_sample(self.sensor_msg(self.seq, self.between()))
        elif kind in ("clock_jump_within_bound", "clock_gap", "clock_jump_beyond_watchdog", "clock_step_back"):
            period = self.lim.period_us
            watchdog_us = int(1e6 * self.lim.watchdog_s)
            self.offset_us += {
                "clock_jump_within_bound": rng.randint(0, int(self.lim.max_dt_periods) - 2) * period,
                "clock_gap": rng.randint(int(self.lim.max_dt_periods) + 1, watchdog_us // period - 2) * period,
                "clock_jump_beyond_watchdog": rng.choice([watchdog_us + period, rng.randrange(watchdog_us, 1 << 44)]),
                "clock_step_back": -rng.randint(1, 20) * period,
            }[kind]
            self.seq += 1
            count(kind)
            self.send_sample(self.sensor_msg(self.seq, self.between()))
        elif kind in ("utime_repeated", "utime_back_once"):
            last = m.last_utime
            utime = last if kind == "utime_repeated" else last - rng.choice([1, 500, 10 ** 6, 1 << 40])
            self.seq += 1
            count(kind)
            self.send_sample(self.sensor_msg(self.seq, utime))
        elif kind.startswith("trajectory_"):
            self.hostile_trajectory(kind)
            count(kind)
        elif kind.startswith("request_"):
            action = {"request_unknown_action": rng.choice([0, 5, 42, 127, -1, -128]), "request_enable": ENABLE,
                      "request_disable": DISABLE, "request_reset": RESET, "request_estop": ESTOP}[kind]
            self.send_request(action, rng.choice([None, rng.randrange(INT64_MIN, INT64_MAX)]))
            count(kind)
        elif kind in ("foreign_command", "foreign_status", "own_id_command"):
            msg = t.status_t() if kind == "foreign_status" else t.command_t()
            own = kind == "own_id_command"
            msg.instance_id = self.instance_id if own else _random_id(rng, self.instance_id)
            self.publish(ch.status if kind == "foreign_status" else ch.command, msg.encode())
            m.own_message() if own else m.foreign(msg.instance_id)
            count(kind)
        elif kind == "flood_requests":
            n = rng.randint(10, 200)
            for _ in range(n):
                self.send_request(rng.choices([0, 5, 99, ENABLE, RESET, DISABLE, ESTOP], [3, 1, 1, 2, 2, 1, 0.3])[0])
            count(kind, n)
        elif kind == "flood_foreign":
            n = rng.randint(10, 100)
            for _ in range(n):
                status = rng.random() < 0.5
                msg = t.status_t() if status else t.command_t()
                msg.instance_id = _random_id(rng, self.instance_id)
                self.publish(ch.status if status else ch.command, msg.encode())
                m.foreign(msg.instance_id)
            count(kind, n)
        elif kind == "flood_junk":
            n = rng.randint(10, 100)
            for _ in range(n):
                self.publish(rng.choice([ch.request, ch.trajectory]),
                             bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))))
                m.decode_failure()
            count(kind, n)
        elif kind == "flood_trajectories":
            n = rng.randint(5, 40)
            for _ in range(n):
                self.hostile_trajectory(rng.choice(["trajectory_valid", "trajectory_nan", "trajectory_far_start",
                                                    "trajectory_huge_jerk", "trajectory_bad_num_knots"]))
            count(kind, n)
        else:  # pragma: no cover - the table above is the list
            raise ValueError(kind)

    def hostile_trajectory(self, kind: str) -> None:
        rng = self.rng
        knots = self.gentle_knots(rng.randint(2, 4))
        num_knots, start = None, 0
        i = rng.randrange(len(knots))
        t, y, v, a, j = knots[i]
        if kind == "trajectory_nan":
            field_ = rng.randrange(5)
            knots[i] = tuple(math.nan if n == field_ else x for n, x in enumerate(knots[i]))
        elif kind == "trajectory_inf":
            field_ = rng.randrange(5)
            knots[i] = tuple(rng.choice([math.inf, -math.inf]) if n == field_ else x for n, x in enumerate(knots[i]))
        elif kind == "trajectory_huge_position":
            knots[i] = (t, rng.choice([1e308, -1e308, 0.245, -0.245]), v, a, j)
        elif kind == "trajectory_huge_velocity":
            knots[i] = (t, y, rng.choice([1e308, -1e308, 2.0 * self.lim.velocity_max_m_s]), a, j)
        elif kind == "trajectory_huge_acceleration":
            knots[i] = (t, y, v, rng.choice([1e308, -1e308, 2.0 * self.lim.acceleration_max_m_s2]), j)
        elif kind == "trajectory_huge_jerk":
            knots[i] = (t, y, v, a, rng.choice([1e308, -1e308]))
        elif kind == "trajectory_times_not_increasing":
            i = rng.randrange(1, len(knots))
            knots[i] = (knots[i - 1][0] - rng.choice([0.0, 0.1]),) + tuple(knots[i][1:])
        elif kind == "trajectory_far_start":
            knots = [(tk, yk + rng.choice([-1, 1]) * 0.02, 0.0, 0.0, 0.0) for tk, yk, *_ in knots]
        elif kind == "trajectory_bad_num_knots":
            num_knots = rng.choice([0, -1, 257, INT64_MAX >> 32, -(1 << 31)])
        elif kind == "trajectory_hostile_start_utime":
            start = rng.choice([INT64_MIN, INT64_MAX, -1, 1, self.slot() + 10 ** 6])
        self.send_trajectory(knots, num_knots, start)

    def run(self, packets: int) -> None:
        # A start: samples until the controller has a valid one, enabled.
        for _ in range(5):
            self.valid_exchange()
        self.send_request(ENABLE)
        self.summary.operator_requests += 1
        self.valid_exchange()
        while self.summary.packets < packets:
            self.round += 1
            self.summary.rounds += 1
            self.operator()
            self.kind = _pick(self.rng, self.round, self._kinds, self._weights)
            self.hostile(self.kind)
            self.valid_exchange()
        self.summary.rules_exercised = dict(sorted(self.model.rules.items()))


class _Crashed(RuntimeError):
    pass


def _pick(rng: random.Random, round_: int, kinds: list[str], weights: list[float]) -> str:
    """Every kind once in the first rounds (a short run covers them all), then by weight."""
    return kinds[round_ - 1] if round_ <= len(kinds) else rng.choices(kinds, weights)[0]


def fuzz_controller(packets: int = 500, seed: int = 2028, watchdog_s: float = 5.0,
                    controller_file: Path = REPO / "config" / "reference_controller.toml",
                    rig_file: Path = REPO / "config" / "reference_rig.toml", command: str = "",
                    extra_args: list[str] | None = None) -> FuzzSummary:
    """Run the controller's suite: at least ``packets`` hostile packets, each round
    followed by one valid sample; returns the summary (``deviations`` 0 is a pass).

    ``watchdog_s`` is long so that a loaded machine pausing the suite (Python) is never a
    watchdog trip; the clock-jump rows take it as their threshold. ``extra_args`` go to
    the controller's command line only, not to the model (a test of the suite itself).
    """
    summary = FuzzSummary("amsmc-controller", seed, command)
    return _drive(lambda: _ControllerFuzzer(seed, Path(controller_file), Path(rig_file), watchdog_s, summary,
                                            extra_args=extra_args), packets, summary)


def _drive(make, packets: int, summary: FuzzSummary) -> FuzzSummary:
    """Build a fuzzer (its processes start), run it, and stop everything whatever happens."""
    start = time.monotonic()
    fuzzer = make()
    try:
        fuzzer.run(packets)
        fuzzer.finish()
    except _Crashed:
        pass
    finally:
        fuzzer.close()
        summary.wall_s = round(time.monotonic() - start, 2)
    return summary


# -- amsmc-hwio ---------------------------------------------------------------------------

class _HwioFuzzer:
    KINDS = (
        (4, "random_bytes"), (4, "truncated"), (2, "trailing_bytes"),
        (3, "nan_answer"), (3, "inf_answer"), (3, "huge_answer"), (2, "nan_stale"), (2, "huge_stale"),
        (3, "sensor_seq_huge"), (2, "sensor_seq_negative"), (2, "sensor_seq_old"), (2, "utime_hostile"),
        (1, "foreign_source"), (1, "zero_source"), (0.5, "flood_commands"), (0.5, "flood_junk"),
    )

    def __init__(self, seed: int, summary: FuzzSummary, workdir: Path, answer_timeout_s: float = 5.0,
                 watchdog_periods: int = 500, extra_args: list[str] | None = None) -> None:
        import lcm
        from pymodbus.client import ModbusTcpClient

        from pybench.hil.hwio_chain import HWIO_CONFIG, HwioProcess, VirtualRigProcess, free_tcp_port

        self.rng = random.Random(seed)
        self.summary = summary
        self.types = import_lcmtypes()
        doc = tomllib.loads(HWIO_CONFIG.read_text())
        valve = doc["output"]["valve"]
        self.valve = ValveScaling(float(valve["scale"]), float(valve["offset"]))
        self.safe_v = float(doc["watchdog"]["safe_voltage_v"])
        # A long command watchdog: in lockstep it is also how long the driver waits for
        # an answer, and a loaded machine may pause this suite (Python) for a while.
        # And a long Modbus time-out: a loaded machine slows the virtual rig (Python) down, and
        # a lost link is the fault-injection tests' (tests/test_fault_injection.py), not this table's.
        config = workdir / "hwio_fuzz.toml"
        text = re.sub(r"(?m)^command_timeout_periods = \d+", f"command_timeout_periods = {watchdog_periods}",
                      HWIO_CONFIG.read_text())
        config.write_text(re.sub(r"(?m)^response_timeout_s = [0-9.]+", "response_timeout_s = 1.0", text))
        self.port = free_tcp_port()
        self.url = f"{free_udpm_url()}&recv_buf_size={RECV_BUF}"
        self.channels = Channels("HWFUZZ_")
        self.rig = VirtualRigProcess(self.port, seed=seed, lockstep=True).start()
        self.hwio = HwioProcess(self.port, self.url, ["--channel-prefix", self.channels.prefix]
                                + list(extra_args or []), config=config, lockstep=True).start()
        self.lc = lcm.LCM(self.url)
        self.samples = _Collector(self.lc, self.channels.sensor, self.types.sensor_t.decode, Counter())
        self.statuses = _Collector(self.lc, self.channels.prefix + "AMSMC_HWIO_STATUS",
                                   self.types.hwio_status_t.decode, Counter())
        self.modbus = ModbusTcpClient("127.0.0.1", port=self.port)
        if not self.modbus.connect():
            raise ConnectionError(f"no Modbus server on port {self.port}")
        self.model = HwioModel(self.valve, self.safe_v)
        # The valid answers' values from their own generator: how many answers a
        # resynchronisation takes depends on the driver's wall clock, and the hostile
        # packets stay the same for a seed whatever it took.
        self.values = random.Random(seed + 1)
        self.stopped = False
        self.own_id = _random_id(self.rng, 0)
        self.command_seq = 0
        self.snapshots: dict[int, dict] = {}
        self.answer_timeout_s = answer_timeout_s
        self.round = 0
        self.kind = "start"
        self._kinds = [k for _, k in self.KINDS]
        self._weights = [w for w, _ in self.KINDS]

    def stop_driver(self) -> None:
        """SIGTERM, as an operator stops it; a driver that had exited on its own crashed."""
        if self.hwio.proc.poll() is not None and not self.stopped:
            self.summary.crashes += 1
        self.stopped = True
        self.hwio.stop()

    def finish(self) -> None:
        """SIGTERM: the driver leaves the safe voltage in the register."""
        self.stop_driver()
        self.summary.commands_checked += 1
        if self.register() != self.valve.to_count(self.safe_v):
            self.summary.deviation(self.round, "stop", ["the register does not hold the safe voltage after SIGTERM"])

    def close(self) -> None:
        try:
            self.modbus.close()
        finally:
            self.stop_driver()
            self.summary.process_summary = next((line for line in self.hwio.stdout_lines if "stopped" in line), "")
            self.rig.stop()

    # -- I/O -----------------------------------------------------------------------
    def register(self) -> int:
        return self.modbus.read_holding_registers(0, count=1).registers[0]

    def publish_command(self, u: float, sensor_seq: int, source: int | None = None, utime: int = 0,
                        data: bytes | None = None) -> bytes:
        msg = self.types.command_t()
        self.command_seq += 1
        msg.utime, msg.seq, msg.instance_id = int(utime), self.command_seq, self.own_id if source is None else source
        msg.sensor_seq, msg.sensor_utime, msg.u_v, msg.state = int(sensor_seq), int(utime), float(u), RUNNING
        encoded = msg.encode()
        self.lc.publish(self.channels.command, encoded if data is None else data(encoded))
        return encoded

    def _wait(self, condition) -> bool:
        return _wait_until(self.lc, condition, self.answer_timeout_s, self.hwio)

    def next_sample(self):
        """The next sample the driver published, or None (a deviation) after the time-out."""
        if not self._wait(lambda: len(self.samples.items) > self.samples.next):
            self.summary.missing_answers += 1
            self.summary.deviation(self.round, self.kind, [f"no sample after {self.model.published}"])
            if self.hwio.proc.poll() is not None:
                raise _Crashed()
            return None
        sample = self.samples.items[self.samples.next]
        self.samples.next += 1
        if sample.seq != self.model.published + 1:
            self.summary.deviation(self.round, self.kind, [f"sample seq {sample.seq} after {self.model.published}"])
        self.model.published = sample.seq
        return sample

    def answer(self, sensor_seq: int) -> None:
        """The suite's own, valid answer to a sample."""
        u = self.values.uniform(-9.5, 9.5)
        self.publish_command(u, sensor_seq)
        self.model.command(u, self.own_id, sensor_seq)
        self.summary.valid_exchanges += 1

    # -- checks ---------------------------------------------------------------------
    def check_register(self, mismatches: list[str]) -> None:
        got = self.register()
        self.summary.commands_checked += 1
        if got != self.model.count:
            mismatches.append(f"the valve register holds {got}, expected {self.model.count} "
                              f"({self.valve.to_value(self.model.count):.4f} V)")

    def check_statuses(self, mismatches: list[str]) -> None:
        self.lc.handle_timeout(0)
        st = self.statuses
        while st.next < len(st.items):
            status = st.items[st.next]
            st.next += 1
            want = self.snapshots.get(status.samples)
            if want is None:
                continue  # published while the driver was not in lockstep with the suite
            self.summary.statuses_checked += 1
            for name, value in want.items():
                if getattr(status, name) != value:
                    mismatches.append(f"hwio_status_t.{name} = {getattr(status, name)} at sample {status.samples}, "
                                      f"expected {value}")

    def lockstep_round(self, answered: bool) -> None:
        """After the round's hostile packet: the valid exchange and every check."""
        mismatches: list[str] = []
        s = self.model.published
        if not answered:
            self.lc.handle_timeout(0)
            if len(self.samples.items) > self.samples.next:
                mismatches.append(f"sample {self.samples.items[self.samples.next].seq} was read before the answer "
                                  f"to sample {s}: the driver did not wait")
            self.answer(s)
        self.snapshots[s + 1] = self.model.snapshot()
        if self.next_sample() is None:
            return
        self.check_register(mismatches)
        if answered:  # the hostile packet was the answer: one valid exchange on top
            self.answer(self.model.published)
            self.snapshots[self.model.published + 1] = self.model.snapshot()
            if self.next_sample() is None:
                return
            self.check_register(mismatches)
        self.check_statuses(mismatches)
        if mismatches:
            self.summary.deviation(self.round, self.kind, mismatches)
            self.adopt()

    def adopt(self) -> None:
        """After a deviation: take the register and the last status as they are."""
        self.model.count = self.register()
        if self.statuses.items:
            last = self.statuses.items[-1]
            for name in HwioModel.COUNTERS:
                self.model.counters[name] = getattr(last, name)

    def resync(self) -> None:
        """From a driver that does not wait (at start, after a trip): answer the newest
        sample, then each as it comes, until the status of the latch; from its sample on
        every read waits for its answer. Leaves the newest sample unanswered (a round's start)."""
        answered_up_to = 0
        deadline = time.monotonic() + 10 * self.answer_timeout_s
        latch = None
        while latch is None:
            if time.monotonic() > deadline:
                raise RuntimeError("resync: the driver never latched to the suite")
            self.lc.handle_timeout(20)
            if self.samples.next < len(self.samples.items):
                self.samples.next = len(self.samples.items)  # the newest first, then each as it comes
                self.model.published = self.samples.items[-1].seq
                if self.model.published > answered_up_to:
                    self.answer(self.model.published)
                    answered_up_to = self.model.published
                    self.snapshots[answered_up_to + 1] = self.model.snapshot()
            st = self.statuses
            while latch is None and st.next < len(st.items):
                status = st.items[st.next]
                st.next += 1
                if (status.latched_source_id == self.own_id and status.watchdog_active == 0
                        and status.foreign_fault == 0):
                    latch = status
        mismatches: list[str] = []
        want = self.snapshots.get(latch.samples)
        for name, value in (want or {}).items():
            if name != "last_u_v" and getattr(latch, name) != value:
                mismatches.append(f"hwio_status_t.{name} = {getattr(latch, name)} after the latch, expected {value}")
        if mismatches:
            self.summary.deviation(self.round, self.kind, mismatches)
        # The latch's sample and any after it came in lockstep: answer up to the newest.
        self.lc.handle_timeout(0)
        while self.samples.next < len(self.samples.items):
            self.model.published = self.samples.items[self.samples.next].seq
            self.samples.next += 1
        while self.model.published <= answered_up_to:
            if self.next_sample() is None:
                return

    def hold_then_trip(self) -> None:
        """A second source holds the safe voltage: check it, then stay silent until the
        watchdog trips (which unlatches), and take the driver up again."""
        mismatches: list[str] = []
        if self.next_sample() is None:
            return
        self.check_register(mismatches)
        trips = self.model.counters["watchdog_trips"]
        if not self._wait(lambda: any(st.watchdog_trips > trips for st in self.statuses.items[self.statuses.next:])):
            mismatches.append("the driver's watchdog never tripped while the second source was held off")
        else:
            self.model.trip()
            for status in self.statuses.items[self.statuses.next:]:
                self.statuses.next += 1
                if status.watchdog_trips > trips:
                    want = self.model.snapshot()
                    for name in HwioModel.COUNTERS + ("latched_source_id", "foreign_fault", "watchdog_active",
                                                      "last_u_v", "foreign_source_id"):
                        if getattr(status, name) != want[name]:
                            mismatches.append(f"hwio_status_t.{name} = {getattr(status, name)} at the trip, "
                                              f"expected {want[name]}")
                    break
            self.check_register(mismatches)
        if mismatches:
            self.summary.deviation(self.round, self.kind, mismatches)
            self.adopt()
        self.resync()

    # -- the hostile side -----------------------------------------------------------------
    def hostile(self, kind: str) -> None:
        rng, m, s = self.rng, self.model, self.model.published
        count = self.summary.count
        junk = lambda: bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))  # noqa: E731
        if kind == "random_bytes":
            self.lc.publish(self.channels.command, junk())
            m.undecodable()
        elif kind == "truncated":
            self.publish_command(rng.uniform(-9, 9), s, data=lambda d: d[:rng.randrange(1, len(d))])
            m.undecodable()
        elif kind == "trailing_bytes":
            u = rng.uniform(-9, 9)
            self.publish_command(u, s - 1, data=lambda d: d + junk())
            m.command(u, self.own_id, s - 1)
        elif kind in ("nan_answer", "inf_answer", "huge_answer", "nan_stale", "huge_stale"):
            u = {"nan": math.nan, "inf": rng.choice([math.inf, -math.inf]),
                 "huge": rng.choice([1e308, -1e308, 12.0, -11.0])}[kind.split("_")[0]]
            seq = s if kind.endswith("answer") else s - 1
            self.publish_command(u, seq)
            count(kind)
            return self.lockstep_round(m.command(u, self.own_id, seq))
        elif kind in ("sensor_seq_huge", "sensor_seq_negative", "sensor_seq_old"):
            seq = {"sensor_seq_huge": s + (1 << rng.randint(1, 62)), "sensor_seq_negative": rng.choice([-1, INT64_MIN]),
                   "sensor_seq_old": s - rng.randint(1, 50)}[kind]
            seq = min(seq, INT64_MAX)
            u = rng.uniform(-9, 9)
            self.publish_command(u, seq)
            m.command(u, self.own_id, seq)
        elif kind == "utime_hostile":
            u = rng.uniform(-9, 9)
            self.publish_command(u, s, utime=rng.choice([INT64_MIN, INT64_MAX, -1, 1 << 62]))
            count(kind)
            return self.lockstep_round(m.command(u, self.own_id, s))
        elif kind in ("foreign_source", "zero_source"):
            source = 0 if kind == "zero_source" else _random_id(rng, self.own_id)
            u = rng.uniform(-9, 9)
            self.publish_command(u, s, source=source)
            m.command(u, source, s)
            count(kind)
            return self.hold_then_trip()
        elif kind == "flood_commands":
            n = rng.randint(10, 100)
            for _ in range(n):
                u = math.nan if rng.random() < 0.1 else rng.uniform(-9, 9)
                self.publish_command(u, s - 1)
                m.command(u, self.own_id, s - 1)
            count(kind, n)
            return self.lockstep_round(False)
        elif kind == "flood_junk":
            n = rng.randint(10, 100)
            for _ in range(n):
                self.lc.publish(self.channels.command, junk())
                m.undecodable()
            count(kind, n)
            return self.lockstep_round(False)
        else:  # pragma: no cover - the table above is the list
            raise ValueError(kind)
        count(kind)
        self.lockstep_round(False)

    def run(self, packets: int) -> None:
        self.resync()
        while self.summary.packets < packets:
            self.round += 1
            self.summary.rounds += 1
            self.kind = _pick(self.rng, self.round, self._kinds, self._weights)
            self.hostile(self.kind)
        self.summary.rules_exercised = dict(sorted(self.model.rules.items()))


def fuzz_hwio(packets: int = 300, seed: int = 2028, command: str = "", watchdog_periods: int = 500,
              extra_args: list[str] | None = None) -> FuzzSummary:
    """Run the driver's suite against the virtual rig in lockstep: at least ``packets``
    hostile command_t on its command channel; returns the summary. ``extra_args`` go to
    the driver's command line only, not to the model (a test of the suite itself)."""
    import tempfile

    summary = FuzzSummary("amsmc-hwio", seed, command)
    with tempfile.TemporaryDirectory() as workdir:
        return _drive(lambda: _HwioFuzzer(seed, summary, Path(workdir), watchdog_periods=watchdog_periods,
                                          extra_args=extra_args), packets, summary)


def _passed(summary: FuzzSummary) -> bool:
    return (summary.deviations == 0 and summary.crashes == 0 and summary.non_finite_commands == 0
            and summary.beyond_u_max_commands == 0 and summary.missing_answers == 0)


def _print_summary(summary: FuzzSummary) -> None:
    print(f"fuzz {summary.target}: {summary.packets} hostile packets in {summary.rounds} rounds, "
          f"{summary.valid_exchanges} valid exchanges, {summary.wall_s:.1f} s: {summary.deviations} deviations, "
          f"{summary.crashes} crashes, {summary.missing_answers} missing answers, "
          f"{summary.non_finite_commands} non-finite and {summary.beyond_u_max_commands} beyond-u_max commands "
          f"({summary.commands_checked} commands, {summary.statuses_checked} statuses checked)")
    for kind, n in sorted(summary.by_kind.items()):
        print(f"  {kind:34s} {n:7d}")
    for example in summary.deviation_examples[:5]:
        print(f"  deviation in round {example['round']} ({example['kind']}): {'; '.join(example['mismatches'])}")


def fuzz_main(args) -> int:
    """``python -m pybench fuzz``: run the suite, print its summary, write it as JSON with --out.
    Exit 0 when nothing deviated from the reaction table, 1 otherwise."""
    command = "python -m pybench fuzz " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else [])
    results = {"command": command.strip(), "seed": args.seed}
    summaries = []
    if args.target in ("controller", "both"):
        summaries.append(fuzz_controller(args.packets, args.seed, args.watchdog, command=command.strip()))
        results["controller"] = asdict(summaries[-1])
    if args.target in ("hwio", "both"):
        summaries.append(fuzz_hwio(args.hwio_packets, args.seed, command=command.strip()))
        results["hwio"] = asdict(summaries[-1])
    for summary in summaries:
        _print_summary(summary)
    results["passed"] = all(_passed(s) for s in summaries)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
        print(f"fuzz: summary written to {args.out}")
    return 0 if results["passed"] else 1
