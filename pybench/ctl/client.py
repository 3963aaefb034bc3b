"""A client of a running amsmc-controller over LCM (its channels, any prefix).

:func:`assignments_text` turns ``KEY=VALUE`` words into the TOML a live change
carries; :class:`ControllerClient` sends it and waits for the answer. The
controller checks a change exactly as it checks its file at load, and only
keys the schema marks live may change (docs/reference/configuration.md).

After :meth:`ControllerClient.follow` the client also keeps the controller's
newest ``status_t``, the newest ``sensor_t`` and the driver's newest
``hwio_status_t``, and sends requests and trajectories
(:mod:`pybench.ctl.operator` builds the operator's commands on it).
"""

from __future__ import annotations

import re
import time
import tomllib
from dataclasses import dataclass

import lcm

from pybench.hil.auth import Signer
from pybench.hil.lcm_link import Channels, encode_request, encode_trajectory, import_lcmtypes

__all__ = ["Answer", "ControllerClient", "CtlError", "assignments_text"]

_KEY = re.compile(r"^[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)+$")


class CtlError(ValueError):
    """A request that cannot be sent (bad KEY=VALUE), or no answer in time."""


def _value_literal(value: str) -> str:
    """``value`` as a TOML value: as written when it is one (a number, an array, a quoted
    string, true/false), else a bare word taken as a string (``leak`` -> ``"leak"``)."""
    try:
        tomllib.loads(f"v = {value}")
        return value
    except tomllib.TOMLDecodeError:
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


def assignments_text(words: list[str] | dict) -> str:
    """TOML lines ``table.key = value`` from ``KEY=VALUE`` words (or a {key: TOML literal} dict).

    Raises
    ------
    CtlError
        A word without ``=``, a key that is not a dotted name, or no word at all.
    """
    pairs = list(words.items()) if isinstance(words, dict) else []
    if not isinstance(words, dict):
        for word in words:
            key, sep, value = word.partition("=")
            if not sep or not value.strip():
                raise CtlError(f"expected KEY=VALUE, got {word!r}")
            pairs.append((key.strip(), value.strip()))
    if not pairs:
        raise CtlError("nothing to set: give KEY=VALUE ...")
    lines = []
    for key, value in pairs:
        if not _KEY.match(key):
            raise CtlError(f"a key is a dotted name such as amsmc.leakage_c, got {key!r}")
        lines.append(f"{key} = {value if isinstance(words, dict) else _value_literal(value)}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Answer:
    """A controller's answer to a change (``config_answer_t``)."""

    accepted: bool
    reason: str
    sha256: str
    instance_id: int
    accepted_changes: int
    refused_changes: int


class ControllerClient:
    """Requests to the controller on ``url`` (its channels behind ``prefix``).

    ``lc`` shares an existing ``lcm.LCM`` (a lockstep test's, whose other
    subscriptions keep being dispatched while this waits); by default the
    client opens its own on ``url``. ``signer`` signs each change (a controller
    with a key drops an unsigned one); unsigned by default.
    """

    def __init__(self, url: str | None = None, prefix: str = "", lc: lcm.LCM | None = None,
                 signer: Signer | None = None) -> None:
        if (url is None) == (lc is None):
            raise ValueError("give either url or lc")
        self.signer = signer if signer is not None else Signer(None)
        self.types = import_lcmtypes()
        self.lc = lc if lc is not None else lcm.LCM(url)
        self.channels = Channels(prefix)
        self._answers: dict[int, object] = {}
        self._subscription = self.lc.subscribe(self.channels.config_answer, self._on_answer)
        self._seq = int(time.time() * 1e6)
        self._follows: list = []
        self.status = None  # newest status_t, after follow()
        self.statuses_seen = 0
        self.sensor = None  # newest sensor_t
        self.hwio = None  # newest hwio_status_t

    def follow(self) -> "ControllerClient":
        """Keep the newest status_t, sensor_t and hwio_status_t from now on (see :meth:`pump`)."""
        if not self._follows:
            def on(kind, attr):
                def handler(_channel: str, data: bytes) -> None:
                    setattr(self, attr, getattr(self.types, kind).decode(data))
                    if attr == "status":
                        self.statuses_seen += 1
                return handler
            self._follows = [self.lc.subscribe(self.channels.status, on("status_t", "status")),
                             self.lc.subscribe(self.channels.sensor, on("sensor_t", "sensor")),
                             self.lc.subscribe(self.channels.hwio_status, on("hwio_status_t", "hwio"))]
        return self

    def pump(self, timeout_ms: int = 20) -> None:
        """Handle what arrives within ``timeout_ms`` (at least one message waited for).

        A signal (Ctrl-C, whose handler only counts it) interrupts LCM's wait, which
        then reports -1: that wait is over, nothing is lost; the caller's deadline
        bounds any other failure."""
        try:
            self.lc.handle_timeout(max(1, int(timeout_ms)))
        except OSError:
            pass

    def drain(self, limit: int = 100_000) -> None:
        """Handle what is already queued (LCM keeps up to 30 messages a channel), waiting for nothing."""
        for _ in range(limit):
            if self.lc.handle_timeout(0) <= 0:
                return

    def wait_status(self, condition=lambda status: True, timeout_s: float = 2.0, after: int = 0):
        """The first status_t (the ``after``-th seen or later) for which ``condition`` holds;
        CtlError after ``timeout_s`` of wall time."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.status is not None and self.statuses_seen > after and condition(self.status):
                return self.status
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise CtlError(f"no controller status on {self.channels.status} within {timeout_s} s"
                               if self.status is None else
                               f"the controller's status did not show the answer within {timeout_s} s")
            self.pump(min(20, max(1, int(remaining * 1000))))

    def send_request(self, action: int) -> int:
        """Publish a request_t (``types.request_t.ENABLE`` and so on); returns its seq."""
        self._seq += 1
        self.lc.publish(self.channels.request,
                        self.signer.sign(self.channels.request, encode_request(self.types, self._seq, action)))
        return self._seq

    def send_trajectory(self, knots, start_utime_us: int = 0, mode: int = 0) -> int:
        """Publish knots ``[(t, y, v, a, j), ...]`` (at most 256) as a trajectory_t; returns its seq.
        ``mode`` 0 replaces the controller's queue, 1 appends the segment to it."""
        self._seq += 1
        self.lc.publish(self.channels.trajectory, self.signer.sign(
            self.channels.trajectory, encode_trajectory(self.types, self._seq, knots, start_utime_us, mode=mode)))
        return self._seq

    def _on_answer(self, _channel: str, data: bytes) -> None:
        msg = self.types.config_answer_t.decode(data)
        self._answers[msg.seq] = msg

    def close(self) -> None:
        for sub in self._follows:
            self.lc.unsubscribe(sub)
        self._follows = []
        if self._subscription is not None:
            self.lc.unsubscribe(self._subscription)
            self._subscription = None

    def __enter__(self) -> "ControllerClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def send_set(self, assignments: str) -> int:
        """Publish a config_set_t of ``assignments`` (TOML); returns its seq."""
        msg = self.types.config_set_t()
        self._seq += 1
        msg.utime, msg.seq, msg.assignments = int(time.time() * 1e6), self._seq, assignments
        self.lc.publish(self.channels.config_set, self.signer.sign(self.channels.config_set, msg.encode()))
        return msg.seq

    def wait_answer(self, seq: int, timeout_s: float = 2.0) -> Answer:
        """The answer to the change ``seq``; CtlError after ``timeout_s`` of wall time."""
        deadline = time.monotonic() + timeout_s
        while seq not in self._answers:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise CtlError(f"no controller answered on {self.channels.config_answer} within {timeout_s} s")
            self.lc.handle_timeout(max(1, int(remaining * 1000)))
        m = self._answers.pop(seq)
        return Answer(bool(m.accepted), m.reason, m.sha256, m.instance_id, m.accepted_changes, m.refused_changes)

    def set(self, words: list[str] | dict, timeout_s: float = 2.0) -> Answer:
        """Change the keys of ``words`` (``KEY=VALUE``) and wait for the answer."""
        return self.wait_answer(self.send_set(assignments_text(words)), timeout_s)
