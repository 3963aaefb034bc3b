"""The models of the reaction tables the hostile-input suite (:mod:`pybench.hil.fuzz`)
checks the real processes against: the tables of docs/user-guide/troubleshooting.md,
stated again in Python, independently of the C++ that implements them.

:class:`ReactionModel` is the controller's table ("The controller's reaction table")
for the sensor clock; :class:`HwioModel` the driver's ("The driver's reaction table")
on its command channel; :func:`trajectory_verdict` the rules a trajectory
is refused by, with the septic smoothstep's closed-form peaks for the interpolant.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

__all__ = ["COUNTERS", "ControllerLimits", "Expected", "HwioModel", "ReactionModel", "ValveScaling",
           "trajectory_verdict"]

INT64_MAX = (1 << 63) - 1
IDLE, RUNNING, FAULT = 0, 1, 2
ENABLE, DISABLE, ESTOP, RESET = 1, 2, 3, 4
# fault codes (docs/user-guide/troubleshooting.md, "Fault codes")
SENSOR_INVALID, BEYOND_SOFT_STROKE, FAULT_ESTOP, FOREIGN, CLOCK_JUMP = 2, 3, 6, 7, 8
COUNTERS = ("missed_deadlines", "stale_samples", "rejected_samples", "decode_failures", "sequence_gaps",
            "watchdog_trips", "rejected_trajectories", "foreign_messages", "requests_received", "dropped_requests",
            "time_gaps", "status_drops")
# Septic smoothstep between two knots at rest: max |v| = 35/16 dy/dt, max |a| = 7.5132 dy/dt^2.
SMOOTHSTEP_V, SMOOTHSTEP_A = 35.0 / 16.0, 7.513188404399293


@dataclass(frozen=True)
class ControllerLimits:
    """What the reaction table depends on, from the controller's TOML and command line."""

    safe_command_v: float
    u_max_v: float
    period_us: int
    watchdog_s: float
    max_dt_periods: float
    soft_stroke_m: tuple[float, float]
    position_range_m: tuple[float, float]
    pressure_range_pa: tuple[float, float]
    velocity_range_m_s: float
    velocity_max_m_s: float
    acceleration_max_m_s2: float
    start_tolerance_m: float

    @staticmethod
    def from_toml(path: Path, watchdog_s: float) -> "ControllerLimits":
        doc = tomllib.loads(Path(path).read_text())
        c, loop, lim = doc["controller"], doc.get("loop", {}), doc.get("limits", {})
        return ControllerLimits(
            safe_command_v=float(c.get("safe_command_v", 0.0)), u_max_v=float(c["u_max_v"]),
            period_us=int(round(1e6 * float(loop.get("period_s", 1e-3)))), watchdog_s=float(watchdog_s),
            max_dt_periods=float(loop.get("max_dt_periods", 10.0)),
            soft_stroke_m=tuple(lim.get("soft_stroke_m", (-0.24, 0.24))),
            position_range_m=tuple(lim.get("position_range_m", (-0.26, 0.26))),
            pressure_range_pa=tuple(lim.get("pressure_range_pa", (0.0, 1.0e6))),
            velocity_range_m_s=float(lim.get("velocity_range_m_s", 5.0)),
            velocity_max_m_s=float(lim.get("velocity_max_m_s", 1.0)),
            acceleration_max_m_s2=float(lim.get("acceleration_max_m_s2", 20.0)),
            start_tolerance_m=float(lim.get("start_tolerance_m", 0.005)))


def trajectory_verdict(knots, num_knots: int, position_m: float, lim: ControllerLimits) -> bool | None:
    """The table's verdict on a trajectory while RUNNING: True accepted, False refused,
    None when these rules cannot tell (the suite never sends such a one).

    Refused: num_knots outside [1, 256]; a non-finite value; times not increasing;
    the first knot beyond the start tolerance from ``position_m``; a knot beyond the
    soft stroke or with |v| or |a| above its limit (the interpolant meets every knot);
    a knot's |jerk| so large that the acceleration passes its limit within the first
    64th of the interval (where the interpolant is checked first). Accepted: knots at
    rest (v = a = j = 0) whose septic smoothsteps stay inside every limit with a
    margin of 2 % (the limits are checked on samples of the interpolant).
    """
    if not 1 <= num_knots <= 256:
        return False
    knots = knots[:num_knots]
    for i, k in enumerate(knots):
        if not all(math.isfinite(x) for x in k):
            return False
        if i > 0 and not k[0] > knots[i - 1][0]:
            return False
    lo, hi = lim.soft_stroke_m
    if abs(knots[0][1] - position_m) > lim.start_tolerance_m:
        return False
    for i, (t, y, v, a, j) in enumerate(knots):
        if not lo <= y <= hi or abs(v) > lim.velocity_max_m_s or abs(a) > lim.acceleration_max_m_s2:
            return False
        intervals = [knots[n][0] - knots[n - 1][0] for n in (i, i + 1) if 0 < n < len(knots)]
        if intervals and abs(j) * min(intervals) / 64.0 > 4.0 * lim.acceleration_max_m_s2:
            return False
    if any(v != 0.0 or a != 0.0 or j != 0.0 for _, _, v, a, j in knots):
        return None
    for (t0, y0, *_), (t1, y1, *_) in zip(knots, knots[1:]):
        dy, dt = abs(y1 - y0), t1 - t0
        if (SMOOTHSTEP_V * dy / dt > 0.98 * lim.velocity_max_m_s
                or SMOOTHSTEP_A * dy / dt ** 2 > 0.98 * lim.acceleration_max_m_s2):
            return None
    return True


@dataclass
class Expected:
    """What the model says the command answering a sample is."""

    seq: int
    sensor_seq: int
    utime: int
    state: int
    value: str  # "safe", "previous" or "law"
    previous_u: float


class ReactionModel:
    """The controller's reaction table (docs/user-guide/troubleshooting.md) for a controller
    with the sensor clock, as a state machine.

    Events: :meth:`request`, :meth:`trajectory`, :meth:`foreign`, :meth:`decode_failure`,
    :meth:`sample` (which returns the :class:`Expected` answer). ``reason`` is a text the
    status's reason must contain, None when the table does not say. ``rules`` counts
    how often each row fired.
    """

    def __init__(self, lim: ControllerLimits, instance_id: int) -> None:
        self.lim, self.instance_id = lim, instance_id
        self.state, self.fault_code = IDLE, 0
        self.counters = {name: 0 for name in COUNTERS}
        self.foreign_instance_id = 0
        self.have_seq, self.last_seq = False, 0
        self.have_sample, self.last_utime, self.last_position = False, 0, 0.0
        self.trajectory_seq = -1
        self.stop_unanswered, self.stop_is_estop, self.stop_seq = False, False, 0
        self.u = lim.safe_command_v
        self.command_seq = 0
        self.reason: str | None = None
        self.rules: dict[str, int] = {}

    def _rule(self, name: str) -> None:
        self.rules[name] = self.rules.get(name, 0) + 1

    def _fault(self, code: int) -> None:
        if self.state != FAULT:
            self.state, self.fault_code = FAULT, code

    def _settle(self) -> None:
        if self.state != RUNNING:
            self.u = self.lim.safe_command_v

    def request(self, action: int, seq: int) -> None:
        self.counters["requests_received"] += 1
        if action == ESTOP:
            self._rule("ESTOP: FAULT 6 at once, holds until a sample is answered")
            self.stop_unanswered, self.stop_is_estop, self.stop_seq = True, True, seq
            self._fault(FAULT_ESTOP)
            self.reason = f"e-stop requested (request seq {seq})"
        elif action == DISABLE:
            self._rule("DISABLE: IDLE at once, holds until a sample is answered")
            estop_unanswered = self.stop_unanswered and self.stop_is_estop
            self.stop_unanswered = True
            if not estop_unanswered:
                self.stop_is_estop, self.stop_seq = False, seq
            if self.state == RUNNING:
                self.state = IDLE
        elif action == ENABLE:
            if self.state == FAULT:
                self._rule("ENABLE in FAULT: refused")
                self.reason = "enable refused: in FAULT"
            elif self.stop_unanswered:
                self._rule("ENABLE after a stop, before an answered sample: refused")
                self.reason = f"enable refused: {self._stop_name()} (request seq {self.stop_seq}) came after"
            elif not self.have_sample:
                self._rule("ENABLE before any valid sample: refused")
                self.reason = "enable refused: no valid sensor sample yet"
            elif self.state == IDLE:
                self._rule("ENABLE in IDLE: RUNNING, holding the position")
                self.state, self.trajectory_seq = RUNNING, -1
        elif action == RESET:
            if self.state == FAULT:
                if self.stop_unanswered:
                    self._rule("RESET after a stop, before an answered sample: refused")
                    self.reason = f"reset refused: {self._stop_name()} (request seq {self.stop_seq}) came after"
                else:
                    self._rule("RESET in FAULT: IDLE")
                    self.state, self.fault_code = IDLE, 0
        else:
            self._rule("unknown action: refused")
            self.reason = f"request seq {seq} refused: unknown action {action}"
        self._settle()

    def _stop_name(self) -> str:
        return "an e-stop" if self.stop_is_estop else "a disable"

    def trajectory(self, seq: int, knots, num_knots: int) -> None:
        if self.state != RUNNING:
            self._rule("trajectory while not RUNNING: refused")
            verdict = False
        else:
            verdict = trajectory_verdict(knots, num_knots, self.last_position, self.lim)
            if verdict is None:
                raise ValueError("the suite sent a trajectory its model cannot judge")
            self._rule("trajectory within the limits: accepted" if verdict else "trajectory beyond a rule: refused")
        if verdict:
            self.trajectory_seq = seq
        else:
            self.counters["rejected_trajectories"] += 1
            self.reason = f"trajectory {seq} refused"

    def foreign(self, instance_id: int) -> None:
        self._rule("a command_t or status_t of another instance (or undecodable): FAULT 7, counted on")
        self.counters["foreign_messages"] += 1
        self.foreign_instance_id = instance_id
        if self.state == FAULT:
            return
        self._fault(FOREIGN)
        self.reason = (f"instance {instance_id & 0xFFFFFFFFFFFFFFFF:016x}" if instance_id != 0
                       else "does not decode")
        self.u = self.lim.safe_command_v

    def own_message(self) -> None:
        self._rule("its own command_t or status_t: ignored")

    def decode_failure(self) -> None:
        self._rule("a packet that does not decode: counted, ignored")
        self.counters["decode_failures"] += 1

    def _invalid_field(self, p: float, v: float, pp: float, pn: float) -> str | None:
        lim = self.lim
        if not (math.isfinite(p) and lim.position_range_m[0] <= p <= lim.position_range_m[1]):
            return "position_m"
        for name, value in (("pressure_p_pa", pp), ("pressure_n_pa", pn)):
            if not (math.isfinite(value) and lim.pressure_range_pa[0] <= value <= lim.pressure_range_pa[1]):
                return name
        if math.isinf(v) or abs(v) > lim.velocity_range_m_s:
            return "velocity_m_s"
        return None

    def sample(self, seq: int, utime: int, p: float, v: float, pp: float, pn: float) -> Expected:
        lim = self.lim
        previous = self.u
        if self.have_seq and seq <= self.last_seq:
            self._rule("seq repeated or out of order: refused, the previous command")
            self.counters["rejected_samples"] += 1
            self.reason = f"sample seq {seq} refused: out of order or repeated"
            return self._answer(seq, utime, "previous", previous)
        if self.have_sample and utime <= self.last_utime:
            self._rule("utime back or repeated: refused, the previous command")
            self.counters["rejected_samples"] += 1
            self.reason = f"sample seq {seq} refused: utime {utime} us does not increase"
            return self._answer(seq, utime, "previous", previous)
        if self.have_seq and seq > self.last_seq + 1:
            self._rule("a gap in seq: counted, the sample used")
            self.counters["sequence_gaps"] = min(INT64_MAX, self.counters["sequence_gaps"] + seq - self.last_seq - 1)
        self.have_seq, self.last_seq = True, seq
        bad = self._invalid_field(p, v, pp, pn)
        if bad is not None:
            self._rule("a non-finite or out-of-range field: refused, the safe command, FAULT 2 if RUNNING")
            self.counters["rejected_samples"] += 1
            self.reason = f"sample seq {seq} refused: {bad} ="
            if self.state == RUNNING:
                self._fault(SENSOR_INVALID)
            return self._answer(seq, utime, "safe", previous)
        first = not self.have_sample
        advance = 0 if first else utime - self.last_utime
        if not first and advance > lim.max_dt_periods * lim.period_us:
            self.counters["time_gaps"] += 1
            if self.state == RUNNING and advance > 1e6 * lim.watchdog_s:
                self._rule("utime beyond the watchdog ahead while RUNNING: FAULT 8")
                self._fault(CLOCK_JUMP)
                self.reason = f"sample seq {seq}: utime jumped {advance} us"
            else:
                self._rule("utime beyond max_dt_periods ahead: a gap, one nominal period")
        self.have_sample, self.last_utime, self.last_position = True, utime, p
        if self.state == RUNNING and not lim.soft_stroke_m[0] <= p <= lim.soft_stroke_m[1]:
            self._rule("position beyond the soft stroke while RUNNING: FAULT 3")
            self._fault(BEYOND_SOFT_STROKE)
            self.reason = f"position {p:.6f} m beyond the soft stroke"
        return self._answer(seq, utime, "law" if self.state == RUNNING else "safe", previous)

    def _answer(self, seq: int, utime: int, value: str, previous: float) -> Expected:
        self.stop_unanswered = False
        self.command_seq += 1
        if value == "safe":
            self.u = self.lim.safe_command_v
        elif value == "previous":
            self.u = previous
        return Expected(self.command_seq, seq, utime, self.state, value, previous)

    def take_value(self, u: float) -> None:
        """The law's command, as the controller computed it (the model cannot)."""
        self.u = u

    def adopt(self, status, command) -> None:
        """After a deviation: take the controller's observable state and go on."""
        self.state, self.fault_code = status.state, status.fault_code
        self.counters = {name: getattr(status, name) for name in COUNTERS}
        self.foreign_instance_id, self.trajectory_seq = status.foreign_instance_id, status.trajectory_seq
        self.command_seq, self.u = command.seq, command.u_v
        self.reason = None


@dataclass(frozen=True)
class ValveScaling:
    """The valve's holding register: value = offset + scale * count (count 0..65535)."""

    scale: float
    offset: float

    def to_count(self, u: float) -> int:
        """The nearest count, clamped to 0..65535, NaN to 0 (as ChannelScaling::to_count)."""
        q = (u - self.offset) / self.scale
        if not q > 0.0:
            return 0
        return 65535 if q >= 65535.0 else int(round(q))

    def to_value(self, count: int) -> float:
        return self.offset + self.scale * count


class HwioModel:
    """The driver's table (docs/user-guide/troubleshooting.md, "The driver's reaction table"), for its
    one input channel.

    A command_t from the latched source is written on receipt (a non-finite voltage as
    the safe one, counted; a finite one beyond the output's span as its nearest end);
    the first command after start or after a watchdog trip latches its source; one
    from another source is never written, is counted, and holds the safe voltage
    until the latched source's watchdog trips; a packet that does not decode is
    counted and ignored; in lockstep a command answers the last published sample
    when its sensor_seq is that sample's.
    """

    COUNTERS = ("commands_written", "foreign_commands", "watchdog_trips", "undecodable_commands", "invalid_commands",
                "read_errors", "write_errors", "reconnects", "missed_periods")

    def __init__(self, valve: ValveScaling, safe_v: float) -> None:
        self.valve, self.safe_v = valve, safe_v
        self.latched, self.latched_id = False, 0
        self.foreign_fault, self.foreign_id = False, 0
        self.watchdog_active = False
        self.counters = {name: 0 for name in self.COUNTERS}
        self.count = valve.to_count(safe_v)
        self.published = 0
        self.rules: dict[str, int] = {}

    def _rule(self, name: str) -> None:
        self.rules[name] = self.rules.get(name, 0) + 1

    def command(self, u: float, source: int, sensor_seq: int) -> bool:
        """A decoded command_t; True when it answers the last published sample."""
        if not self.latched:
            self._rule("the first command's source is latched")
            self.latched, self.latched_id = True, source
        if source != self.latched_id:
            self._rule("another source: never written, counted, the safe voltage held")
            self.counters["foreign_commands"] += 1
            self.foreign_id = source
            if not self.foreign_fault:
                self.foreign_fault = True
                self.count = self.valve.to_count(self.safe_v)
            return False
        if self.foreign_fault:
            self._rule("the latched source while held: not written")
            return False
        if not math.isfinite(u):
            self._rule("a non-finite voltage: the safe voltage written, counted")
            u = self.safe_v
            self.counters["invalid_commands"] += 1
        elif self.valve.to_value(0) <= u <= self.valve.to_value(65535):
            self._rule("a voltage in the span: written")
        else:
            self._rule("a finite voltage beyond the span: its nearest end written")
        self.watchdog_active = False
        self.count = self.valve.to_count(u)
        self.counters["commands_written"] += 1
        answers = sensor_seq == self.published
        if not answers and sensor_seq > self.published:
            self._rule("a sensor_seq beyond the last sample: answers nothing")
        return answers

    def undecodable(self) -> None:
        self._rule("a packet that does not decode: counted, ignored")
        self.counters["undecodable_commands"] += 1

    def trip(self) -> None:
        self._rule("no command for the watchdog's periods: the safe voltage, unlatched")
        self.counters["watchdog_trips"] += 1
        self.watchdog_active, self.latched, self.latched_id, self.foreign_fault = True, False, 0, False
        self.count = self.valve.to_count(self.safe_v)

    def snapshot(self) -> dict:
        return dict(self.counters, watchdog_active=int(self.watchdog_active), foreign_fault=int(self.foreign_fault),
                    latched_source_id=self.latched_id, foreign_source_id=self.foreign_id,
                    last_u_v=self.valve.to_value(self.count), connected=1)
