"""The operator's commands on a running controller: status, enable, disable,
e-stop, reset, hold, move and play (``python -m pybench ctl ...``).

Each command returns an :class:`Outcome`: what the controller answered
(accepted, refused and why, or no answer), the state it ended in and its
status at that moment. The answer is read from the controller's own
``status_t``: a request is answered by the first status that counts it
(``requests_received``), a trajectory by the first that makes it active
(``trajectory_seq``) or counts it refused (``rejected_trajectories``, with the
controller's reason).

A move or a play is checked against the controller's trajectory limits
(:class:`pybench.trajectories.TrajectoryLimits`, read from the controller's
file) and the measured position before anything is sent, with the checks the
controller applies (:func:`pybench.trajectories.validate`), and then followed
until the time the controller reports on it (``status_t.trajectory_time_s``)
reaches its last knot. A programme of more than 256 knots is streamed: its
segments (:func:`pybench.trajectories.segments`) go one after another into the
controller's queue, the first replacing whatever played and each next one
appended once the last is acknowledged (``status_t.trajectory_tail_seq``) while
fewer than :data:`STREAM_LEAD` are queued (``trajectory_queue_depth``); a
refused segment stops the programme (a stop that holds) and says why, and a
queue that ran dry (``trajectory_underruns``) ends it early. A first interrupt
(:meth:`Operator.interrupt`, Ctrl-C on the command line) sends a stop: a
trajectory from the reference the controller was following, with its
velocity, acceleration and jerk, to rest, that then holds; a second one sends
an e-stop.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pybench.ctl.client import ControllerClient, CtlError
from pybench.trajectories import (MAX_KNOTS, Trajectory, TrajectoryError, TrajectoryLimits, from_knots,
                                  load_trajectory_file, point_to_point, segments, validate)

__all__ = ["EXIT_CODES", "STREAM_LEAD", "Operator", "Outcome", "load_programme", "move_knots", "snapshot",
           "ProgressBar", "stop_knots", "stream"]

STATES = {0: "IDLE", 1: "RUNNING", 2: "FAULT"}
#: status_t.fault_code, as the controller names them (docs/user-guide/troubleshooting.md, "Fault codes").
FAULTS = {0: "none", 1: "sensor timeout", 2: "invalid sensor sample", 3: "beyond the soft stroke",
          4: "invalid control", 5: "overrun streak", 6: "e-stop", 7: "another controller",
          8: "sample clock jump"}
FAULT_ESTOP = 6

EXIT_OK, EXIT_REFUSED, EXIT_NOT_SENT, EXIT_NO_ANSWER, EXIT_ENDED_EARLY, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 5
#: The command line's exit codes (also in every command's --help).
EXIT_CODES = {
    EXIT_OK: "accepted (a move or play: done, its last knot played)",
    EXIT_REFUSED: "refused by the controller (the reason is its own)",
    EXIT_NOT_SENT: "nothing sent: bad arguments, or a move or file the controller's limits would refuse",
    EXIT_NO_ANSWER: "no status from the controller in time",
    EXIT_ENDED_EARLY: "a move or play ended before its end: the controller faulted, went IDLE, took "
                      "another trajectory or ran out of streamed segments",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C): stopped and holding, or e-stopped after a second Ctrl-C",
}

#: Segments of a streamed programme kept in the controller's queue, the playing one included
#: (it queues trajectory_t.MAX_SEGMENTS = 8): each next one goes a whole segment ahead.
STREAM_LEAD = 3

#: Durations tried for a stop, longest first (s): the gentlest that the limits allow.
STOP_DURATIONS_S = (0.5, 0.25, 0.1)


def _plain(value):
    """A JSON-safe value: NaN and infinities as None, arrays as lists, a nested lcmtype as a dict."""
    if hasattr(value, "__slots__") and hasattr(value, "encode"):
        return _fields(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    return value


def _fields(msg) -> dict:
    return {name: _plain(getattr(msg, name)) for name in msg.__slots__}


def measured_position(client: ControllerClient) -> float:
    """The carriage's position (m): the newest sample, else the controller's y = y_d + e."""
    if client.sensor is not None and math.isfinite(client.sensor.position_m):
        return float(client.sensor.position_m)
    s = client.status
    return float(s.reference[0] + s.error[0]) if s is not None else math.nan


def snapshot(client: ControllerClient) -> dict:
    """The newest status as a dict: the names first, then every status_t field, the driver's."""
    s = client.status
    out = {"state": STATES.get(s.state, str(s.state)), "fault": FAULTS.get(s.fault_code, str(s.fault_code)),
           "position_m": _plain(measured_position(client)),
           "instance_id": f"{s.instance_id & 0xFFFFFFFFFFFFFFFF:016x}", "status": _fields(s)}
    out["status"]["instance_id"] = out["instance_id"]
    out["status"]["foreign_instance_id"] = f"{s.foreign_instance_id & 0xFFFFFFFFFFFFFFFF:016x}"
    out["driver"] = _fields(client.hwio) if client.hwio is not None else None
    return out


def status_text(snap: dict) -> str:
    """A one-screen readout of :func:`snapshot`."""
    s = snap["status"]

    def mm(x):
        return "   n/a" if x is None else f"{1e3 * x:9.3f} mm"

    def num(x, fmt=".4g"):
        return "n/a" if x is None else format(x, fmt)

    order = max(1, int(s["order"]))
    lines = [
        f"controller {snap['instance_id']}  law {s['law']}  config {s['config_sha256'][:12]}",
        f"state      {snap['state']}  fault {snap['fault']} ({s['fault_code']})  trajectory {s['trajectory_seq']}"
        + ("" if s["trajectory_time_s"] is None else f" at t = {s['trajectory_time_s']:.3f} s"),
        f"reason     {s['reason'] or '-'}",
        f"position   {mm(snap['position_m'])}   reference {mm(s['reference'][0])}  "
        f"v {num(s['reference'][1])} m/s  a {num(s['reference'][2])} m/s^2",
        f"error      {mm(s['error'][0])}   S {num(s['sliding_surface'])}   "
        f"u {num(s['u_v'], '.4f')} V (unsaturated {num(s['u_unsaturated_v'], '.4f')} V)",
        f"estimates  c_hat {[num(c) for c in s['c_hat'][:order - 1]]}  theta_hat {[num(t) for t in s['theta_hat']]}  "
        f"inertia x{num(s['inertia_ratio'])}  dead time {num(1e3 * s['dead_time_s'] if s['dead_time_s'] is not None else None)} ms  "
        f"disturbance {num(s['disturbance_m_s2'])} m/s^2",
        f"timing     compute {num(s['compute_time_us'], '.1f')} us  period {num(s['period_us'], '.1f')} us  "
        f"latency {num(s['latency_us'], '.1f')} us   real time: mlock {'yes' if s['rt_memory_locked'] else 'no'}  "
        f"SCHED_FIFO {s['rt_priority']}  CPU {s['rt_cpu']}",
        "counters   " + "  ".join(f"{k} {s[k]}" for k in (
            "requests_received", "dropped_requests", "rejected_trajectories", "rejected_samples",
            "sequence_gaps", "time_gaps", "watchdog_trips", "missed_deadlines", "stale_samples",
            "decode_failures", "foreign_messages", "status_drops", "config_changes", "refused_config_changes")),
    ]
    d = snap["driver"]
    lines.append("driver     " + ("not heard" if d is None else
                                  f"link {'up' if d['connected'] else 'DOWN'}  watchdog "
                                  f"{'ACTIVE' if d['watchdog_active'] else 'off'}  valve {num(d['last_u_v'], '.4f')} V  "
                                  f"samples {d['samples']}  trips {d['watchdog_trips']}  "
                                  f"errors {d['read_errors']}r/{d['write_errors']}w  {d['last_error'] or ''}"))
    return "\n".join(lines)


@dataclass
class Outcome:
    """What a command got from the controller."""

    command: str
    outcome: str  # accepted, refused, done, not sent, no answer, faulted, idle, replaced, stopped, e-stopped
    exit_code: int
    reason: str = ""
    state: str | None = None
    snapshot: dict | None = None
    detail: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        snap = {k: v for k, v in (self.snapshot or {}).items() if k != "state"}
        return {"command": self.command, "outcome": self.outcome, "exit_code": self.exit_code,
                "reason": self.reason, "state": self.state, **self.detail, **snap}

    def text(self) -> str:
        head = f"{self.command}: {self.outcome}"
        if self.state is not None:
            head += f"; the controller is {self.state}"
        if self.reason:
            head += f": {self.reason}" if self.outcome in ("refused", "not sent", "no answer") else f" ({self.reason})"
        extra = "  ".join(f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}" for k, v in self.detail.items())
        return head + (f"\n  {extra}" if extra else "")


def stop_knots(status, limits: TrajectoryLimits, y_measured: float) -> tuple[list, int]:
    """A stop from the reference of ``status`` and the sample time to start it at (µs).

    From ``(y_d, v_d, a_d, j_d)`` of that step to rest at ``y_d + v_d T / 2``
    over the longest T of :data:`STOP_DURATIONS_S` the limits accept, started
    at that step's utime so that the reference goes on from where it was. When
    none passes (a stop that would leave the stroke), one knot at the measured
    position, started on receipt.
    """
    y, v, a, j = (float(x) for x in status.reference[:4])
    if all(math.isfinite(x) for x in (y, v, a, j)):
        for duration in STOP_DURATIONS_S:
            knots = [(0.0, y, v, a, j), (duration, y + v * duration / 2.0, 0.0, 0.0, 0.0)]
            try:
                validate(from_knots(knots), limits, y_measured)
                return knots, int(status.utime)
            except TrajectoryError:
                continue
    return [(0.0, y_measured, 0.0, 0.0, 0.0)], 0


def move_knots(y0: float, to: float, limits: TrajectoryLimits, in_s: float | None = None,
               speed: float | None = None, source: str = "the controller's limits") -> Trajectory:
    """A smooth move (the septic smoothstep, at rest at both ends) from ``y0`` to ``to``.

    Its duration is ``in_s``, or the one whose peak speed (35/16 D / T) is ``speed``.

    Raises
    ------
    CtlError
        A target beyond the soft stroke, a bad duration or speed, or a move the
        controller's limits refuse (its speed or acceleration), naming the value.
    """
    if not math.isfinite(to):
        raise CtlError(f"--to must be a finite position in m, got {to!r}")
    if not limits.position_min_m <= to <= limits.position_max_m:
        raise CtlError(f"--to {to:.6g} m is beyond the soft stroke [{limits.position_min_m:.6g}, "
                       f"{limits.position_max_m:.6g}] m (limits.soft_stroke_m, {source})")
    if not math.isfinite(y0):
        raise CtlError("no measured position yet (no sample and no status with one)")
    distance = abs(to - y0)
    if in_s is not None:
        if not (math.isfinite(in_s) and in_s > 0):
            raise CtlError(f"--in must be a duration > 0 s, got {in_s!r}")
        duration = in_s
    else:
        if not (math.isfinite(speed) and 0 < speed <= limits.velocity_max_m_s):
            raise CtlError(f"--speed must be in (0, {limits.velocity_max_m_s:.6g}] m/s "
                           f"(limits.velocity_max_m_s, {source}), got {speed!r}")
        duration = max(35.0 / 16.0 * distance / speed, 0.01)
    trajectory = point_to_point([y0, to], duration, 0.0, name="move")
    try:
        validate(trajectory, limits, y0)
    except TrajectoryError as error:
        hint = "; give a longer --in or a lower --speed" if error.check in ("velocity", "acceleration") else ""
        raise CtlError(f"a move from {y0:.6g} m to {to:.6g} m in {duration:.6g} s would be refused: "
                       f"{error} ({source}){hint}") from None
    return trajectory


def load_programme(path: str | Path) -> Trajectory:
    """A trajectory file: TOML (``knots = [[t, y, v, a, j], ...]``, as config/trajectories/)
    or CSV of ``t, y`` (or ``t, y, v, a, j``) rows, a header line allowed.

    For ``t, y`` rows the velocity, acceleration and jerk at the knots are the
    second-order finite differences of the rows (``numpy.gradient``), zero at
    the first and last knot (the programme starts and ends at rest). Times are
    shifted so that the first knot plays on receipt.

    Raises
    ------
    CtlError
        An unreadable file or a malformed row, naming the file and the row. A
        file of any length is played: beyond 256 knots it is streamed.
    """
    path = Path(path)
    if not path.is_file():
        raise CtlError(f"{path}: no such file")
    try:
        if path.suffix.lower() == ".toml":
            trajectory = load_trajectory_file(path)
        elif path.suffix.lower() == ".csv":
            trajectory = _load_csv(path)
        else:
            raise CtlError(f"{path}: expected a .toml trajectory file or a .csv of t, y; got {path.suffix!r}")
    except TrajectoryError as error:
        raise CtlError(str(error)) from None
    except ValueError as error:
        raise CtlError(str(error)) from None
    knots = np.array(trajectory.knots)
    knots[:, 0] -= knots[0, 0]
    return Trajectory(knots, trajectory.name)


def _load_csv(path: Path) -> Trajectory:
    rows = []
    with path.open(newline="") as f:
        for line_no, row in enumerate(csv.reader(f), start=1):
            cells = [c.strip() for c in row if c.strip()]
            if not cells or cells[0].startswith("#"):
                continue
            try:
                values = [float(c) for c in cells]
            except ValueError:
                if not rows and line_no == 1:
                    continue  # a header
                raise CtlError(f"{path}:{line_no}: expected numbers t, y (or t, y, v, a, j), got {row!r}") from None
            if len(values) not in (2, 5):
                raise CtlError(f"{path}:{line_no}: expected 2 columns (t, y) or 5 (t, y, v, a, j), "
                               f"got {len(values)}: {row!r}")
            if rows and len(values) != len(rows[0]):
                raise CtlError(f"{path}:{line_no}: {len(values)} columns where the first row has {len(rows[0])}")
            rows.append(values)
    if not rows:
        raise CtlError(f"{path}: no rows")
    array = np.array(rows, dtype=float)
    if array.shape[1] == 2:
        t, y = array[:, 0], array[:, 1]
        if array.shape[0] >= 2 and np.all(np.diff(t) > 0) and np.all(np.isfinite(array)):
            v = np.gradient(y, t, edge_order=2) if len(t) >= 3 else np.gradient(y, t)
            a = np.gradient(v, t)
            j = np.gradient(a, t)
            for d in (v, a, j):
                d[0] = d[-1] = 0.0
        else:  # one knot, or knots validate() refuses with the row named
            v = a = j = np.zeros_like(t)
        array = np.column_stack([t, y, v, a, j])
    return Trajectory(array, path.stem)  # finite values and time order: validate() names the knot


class Operator:
    """The commands on ``client`` (followed), with the controller's ``limits``.

    Parameters
    ----------
    client : ControllerClient
        Connected to the controller's URL and prefix.
    limits : TrajectoryLimits
        The controller's trajectory limits (its file's ``[limits]``).
    limits_source : str
        Where they came from, for messages.
    timeout_s : float
        How long to wait for a status that answers (wall seconds).
    """

    def __init__(self, client: ControllerClient, limits: TrajectoryLimits, limits_source: str = "",
                 timeout_s: float = 2.0) -> None:
        self.client = client.follow()
        self.types = client.types
        self.limits = limits
        self.limits_source = limits_source or "the controller's limits"
        self.timeout_s = timeout_s
        self.interrupts = 0
        self.on_event = lambda text: None  # progress lines (the command line prints them)
        self.on_progress = lambda t, end: None  # a streamed programme's time and its end (s)
        self._rejected = 0

    def interrupt(self) -> None:
        """Ctrl-C: the first stops a move or play, the second e-stops."""
        self.interrupts += 1

    # ------------------------------------------------------------------ helpers

    def _outcome(self, command: str, outcome: str, exit_code: int, reason: str = "", **detail) -> Outcome:
        s = self.client.status
        return Outcome(command, outcome, exit_code, reason, STATES.get(s.state) if s is not None else None,
                       snapshot(self.client) if s is not None else None, detail)

    def _first_status(self):
        return self.client.wait_status(timeout_s=self.timeout_s)

    def _position(self) -> float:
        """The measured position, waiting up to 0.5 s for a sample (in IDLE the status has none)."""
        deadline = time.monotonic() + min(0.5, self.timeout_s)
        while self.client.sensor is None and time.monotonic() < deadline:
            self.client.pump(20)
        return measured_position(self.client)

    def _answer_to_request(self, action: int):
        """Send ``action``; the status after the first one that counts it."""
        before = self._first_status()
        count = before.requests_received
        seq = self.client.send_request(action)
        self.client.wait_status(lambda s: s.requests_received > count, self.timeout_s)
        # One step more: with the internal clock an ordinary request is applied at the tick.
        return seq, self.client.wait_status(timeout_s=self.timeout_s, after=self.client.statuses_seen)

    # ------------------------------------------------------------------ commands

    def status(self) -> Outcome:
        self._first_status()
        deadline = time.monotonic() + 0.25  # the driver publishes ten times a second
        while self.client.hwio is None and time.monotonic() < deadline:
            self.client.pump(20)
        return self._outcome("status", "read", EXIT_OK)

    def request(self, name: str) -> Outcome:
        """enable, disable, estop or reset; the outcome is the state it leaves."""
        rt = self.types.request_t
        action = {"enable": rt.ENABLE, "disable": rt.DISABLE, "estop": rt.ESTOP, "reset": rt.RESET}[name]
        try:
            seq, s = self._answer_to_request(action)
        except CtlError as error:
            return self._outcome(name, "no answer", EXIT_NO_ANSWER, str(error))
        state = STATES.get(s.state)
        wanted = {"enable": ("RUNNING",), "disable": ("IDLE", "FAULT"), "estop": ("FAULT",),
                  "reset": ("IDLE", "RUNNING")}[name]
        if state in wanted:
            note = ""
            if name == "estop" and s.fault_code != FAULT_ESTOP:
                note = (f"the controller was already in FAULT ({FAULTS.get(s.fault_code, s.fault_code)}), "
                        "which it keeps; the e-stop is latched all the same")
            if name == "disable" and state == "FAULT":
                note = "the controller was in FAULT, where it stays: reset to go IDLE"
            if name == "reset" and state == "RUNNING":
                note = "nothing to reset: the controller is RUNNING"
            return self._outcome(name, "accepted", EXIT_OK, note, request_seq=seq)
        reason = s.reason if s.reason.startswith(f"{name} refused") else \
            f"the controller is {state}" + (f" (its last reason: {s.reason})" if s.reason else "")
        return self._outcome(name, "refused", EXIT_REFUSED, reason, request_seq=seq)

    def _where(self):
        """(the controller's newest status, the measured position); CtlError when no status comes."""
        s = self._first_status()
        return s, self._position()

    def hold(self) -> Outcome:
        """Stop where the reference is going (at rest), then hold there."""
        try:
            s, y = self._where()
        except CtlError as error:
            return self._outcome("hold", "no answer", EXIT_NO_ANSWER, str(error))
        knots, start = stop_knots(s, self.limits, y)
        return self._follow("hold", knots, start)

    def move(self, to: float, in_s: float | None = None, speed: float | None = None) -> Outcome:
        try:
            _, y0 = self._where()
            trajectory = move_knots(y0, to, self.limits, in_s, speed, self.limits_source)
        except CtlError as error:
            if self.client.status is None:
                return self._outcome("move", "no answer", EXIT_NO_ANSWER, str(error))
            return self._outcome("move", "not sent", EXIT_NOT_SENT, str(error))
        return self._follow("move", trajectory.as_tuples(), 0, from_m=y0, to_m=float(to),
                            duration_s=trajectory.duration_s)

    def play(self, path: str | Path) -> Outcome:
        try:
            trajectory = load_programme(path)
        except CtlError as error:
            return self._outcome("play", "not sent", EXIT_NOT_SENT, str(error))
        return self.stream(trajectory, command="play", source=str(path), file=str(path))

    def stream(self, trajectory: Trajectory, command: str = "stream", source: str = "", **detail) -> Outcome:
        """Play ``trajectory`` (any length, its first knot on receipt) from the measured
        position: checked as the controller checks it, then sent, streamed in segments
        beyond 256 knots, and followed to its last knot (see the module docstring).
        ``source`` (a file) heads the reason of a refusal before sending."""
        knots = np.array(trajectory.knots)
        knots[:, 0] -= knots[0, 0]
        trajectory = Trajectory(knots, trajectory.name)
        try:
            _, y0 = self._where()
        except CtlError as error:
            return self._outcome(command, "no answer", EXIT_NO_ANSWER, str(error), **detail)
        try:
            validate(trajectory, self.limits, y0, segmented=True)
        except TrajectoryError as error:
            hint = (f"; move there first: pybench ctl move --to {trajectory.knots[0, 1]:.6g}"
                    if error.check == "start" else "")
            return self._outcome(command, "not sent", EXIT_NOT_SENT,
                                 f"{source + ': ' if source else ''}{error} ({self.limits_source}){hint}", **detail)
        return self._follow(command, trajectory.as_tuples(), 0, knot_count=len(trajectory),
                            duration_s=trajectory.duration_s, **detail)

    # ------------------------------------------------------------------ following a trajectory

    def _send_and_answer(self, knots, start_utime_us: int):
        """Send a trajectory that replaces; (seq, status that answers it, refusal reason or '')."""
        before = self._first_status()
        rejected = before.rejected_trajectories
        seq = self.client.send_trajectory(knots, start_utime_us)
        s = self.client.wait_status(lambda s: s.trajectory_seq == seq or s.rejected_trajectories > rejected,
                                    self.timeout_s)
        if s.trajectory_seq == seq:
            return seq, s, ""
        return seq, s, s.reason

    def _send_more(self, s, pieces, sent: list[int]) -> tuple[bool, str]:
        """Streaming: append the next piece when the controller has taken the last one sent
        (its tail) and holds fewer than STREAM_LEAD. (whether one went, refusal reason or '')."""
        if len(sent) >= len(pieces):
            return False, ""
        if s.trajectory_tail_seq != sent[-1]:
            if s.rejected_trajectories > self._rejected:
                return False, s.reason
            return False, ""
        if s.trajectory_queue_depth >= STREAM_LEAD:
            return False, ""
        self._rejected = s.rejected_trajectories
        sent.append(self.client.send_trajectory(pieces[len(sent)], 0, mode=self.types.trajectory_t.MODE_APPEND))
        return True, ""

    def _follow(self, command: str, knots, start_utime_us: int, **detail) -> Outcome:
        t_command = time.monotonic()
        duration_s = float(knots[-1][0])
        pieces = [p.as_tuples() for p in segments(from_knots(knots))] if len(knots) > MAX_KNOTS else [knots]
        if self.interrupts:
            return self._outcome(command, "not sent", EXIT_INTERRUPTED, "interrupted before it was sent", **detail)
        try:
            seq, s, refused = self._send_and_answer(pieces[0], start_utime_us)
        except CtlError as error:
            return self._outcome(command, "no answer", EXIT_NO_ANSWER, str(error), **detail)
        if refused:
            return self._outcome(command, "refused", EXIT_REFUSED, refused, trajectory_seq=seq, **detail)
        end_s = duration_s  # the last knot's time, on the trajectory's clock the controller reports
        sent = [seq]
        self._rejected = s.rejected_trajectories
        underruns = s.trajectory_underruns
        if len(pieces) > 1:
            detail["segments"] = len(pieces)
        self.on_event(f"{command}: accepted as trajectory {seq}; {duration_s:.3g} s"
                      + (f", streamed in {len(pieces)} segments" if len(pieces) > 1 else ""))
        handled = 0
        stopping = False
        while True:
            if self.interrupts > handled:
                handled = self.interrupts
                if handled == 1:
                    self.on_event(f"{command}: interrupted: stopping and holding (Ctrl-C again for an e-stop)")
                    knots_stop, start_stop = stop_knots(self.client.status, self.limits,
                                                        measured_position(self.client))
                    try:
                        seq, s, refused = self._send_and_answer(knots_stop, start_stop)
                    except CtlError as error:
                        refused = str(error)
                    if refused:
                        self.on_event(f"{command}: the stop was refused ({refused}): e-stop")
                        return self._estop(command, f"the stop was refused: {refused}", **detail)
                    stopping = True
                    end_s = float(knots_stop[-1][0])
                else:
                    return self._estop(command, "a second interrupt", **detail)
            try:
                s = self.client.wait_status(timeout_s=self.timeout_s, after=self.client.statuses_seen)
            except CtlError as error:
                return self._outcome(command, "no answer", EXIT_NO_ANSWER, str(error), **detail)
            if s.state != self.types.status_t.RUNNING:
                state = STATES.get(s.state)
                return self._outcome(command, "faulted" if state == "FAULT" else "idle", EXIT_ENDED_EARLY,
                                     s.reason, **detail)
            if stopping and s.trajectory_seq != seq or not stopping and s.trajectory_seq not in sent:
                return self._outcome(command, "replaced", EXIT_ENDED_EARLY,
                                     f"the controller took trajectory {s.trajectory_seq} instead", **detail)
            if not stopping:
                went, refused = self._send_more(s, pieces, sent)
                if refused:
                    self.on_event(f"{command}: segment {len(sent) + 1} of {len(pieces)} was refused ({refused}): "
                                  "stopping and holding")
                    self._stop_after(s)
                    return self._outcome(command, "refused", EXIT_REFUSED, refused, trajectory_seq=sent[-1],
                                         **detail)
                if s.trajectory_underruns > underruns:
                    return self._outcome(command, "ran dry", EXIT_ENDED_EARLY, s.reason, **detail)
                if len(pieces) > 1 and math.isfinite(s.trajectory_time_s):
                    self.on_progress(min(s.trajectory_time_s, end_s), end_s)
            if s.trajectory_time_s >= end_s and s.trajectory_seq == (seq if stopping else sent[-1]):
                # played to its last knot (a gap in sample time pauses it)
                wall = time.monotonic() - t_command
                if stopping:
                    return self._outcome(command, "stopped", EXIT_INTERRUPTED, "interrupted: holding",
                                         trajectory_seq=seq, **detail)
                return self._outcome(command, "done", EXIT_OK, trajectory_seq=seq, wall_s=wall,
                                     final_error_m=float(s.error[0]), **detail)

    def _stop_after(self, status) -> None:
        """A stop that holds (as the first Ctrl-C sends), after a refused segment: the
        programme cannot go on, and the segments queued would end it mid-move."""
        knots, start = stop_knots(status, self.limits, measured_position(self.client))
        try:
            self._send_and_answer(knots, start)
        except CtlError:
            pass  # no answer: the queue's own stop at its end still brings the reference to rest

    def _estop(self, command: str, why: str, **detail) -> Outcome:
        try:
            seq, s = self._answer_to_request(self.types.request_t.ESTOP)
        except CtlError as error:
            return self._outcome(command, "no answer", EXIT_NO_ANSWER, f"e-stop sent ({why}): {error}", **detail)
        outcome = "e-stopped" if s.state == self.types.status_t.FAULT else "interrupted"
        return self._outcome(command, outcome, EXIT_INTERRUPTED, f"{why}: {s.reason}", request_seq=seq, **detail)


class ProgressBar:
    """A streamed programme's progress on stderr (tqdm), in seconds of the programme played."""

    def __init__(self, what: str) -> None:
        self.what, self.bar, self.shown = what, None, 0.0

    def update(self, t: float, end: float) -> None:
        if self.bar is None:
            self.bar = tqdm(total=round(end, 1), desc=self.what, unit="s", file=sys.stderr,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")
        if t - self.shown >= 0.1 or t >= end:
            self.bar.update(round(t - self.shown, 1))
            self.shown = round(t, 1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def stream(trajectory: Trajectory, url: str, prefix: str = "",
           controller_config: str | Path = "config/reference_controller.toml", key_file: str | Path | None = None,
           timeout_s: float = 2.0, progress: bool = True) -> Outcome:
    """Play a trajectory of any length on a running controller, from Python.

    The library side of ``pybench ctl play``: ``trajectory`` (e.g. from
    :func:`pybench.trajectories.from_function`, :func:`~pybench.trajectories.sinusoid`
    or :func:`load_programme`) plays from its first knot on receipt, which must be
    within the start tolerance of the measured position. It is checked against
    ``controller_config``'s limits, streamed in segments beyond 256 knots, and
    followed to its last knot; Ctrl-C stops it (holding), a second e-stops (when called
    from the main thread, where Python delivers signals).

    Parameters
    ----------
    url, prefix : str
        The controller's LCM URL and channel prefix.
    controller_config : path
        The controller's file, for its trajectory limits.
    key_file : path, optional
        The shared key when the controller verifies signatures (required on a URL
        that leaves the host).
    timeout_s : float
        Wall seconds to wait for each answer.
    progress : bool
        A progress bar on stderr while a streamed programme plays.

    Returns
    -------
    Outcome
        ``outcome`` "done" (``exit_code`` 0), or why not: refused (the controller's
        reason), not sent, no answer, ended early (a fault, underrun or another
        trajectory), interrupted.
    """
    import signal
    import threading

    from pybench.hil.auth import signer_for

    limits = TrajectoryLimits.from_controller_config(Path(controller_config))
    signer = signer_for(url, key_file, "trajectories")
    with ControllerClient(url, prefix, signer=signer) as client:
        operator = Operator(client, limits, f"limits of {controller_config}", timeout_s)
        bar = ProgressBar("stream")
        if progress:
            operator.on_progress = bar.update
        # Ctrl-C stops the programme, where a handler can be set (the main thread only).
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, lambda *_: operator.interrupt()) if main else None
        try:
            return operator.stream(trajectory)
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
            bar.close()
