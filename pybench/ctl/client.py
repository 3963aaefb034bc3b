"""A client of a running amsmc-controller over LCM (its channels, any prefix).

:func:`assignments_text` turns ``KEY=VALUE`` words into the TOML a live change
carries; :class:`ControllerClient` sends it and waits for the answer. The
controller checks a change exactly as it checks its file at load, and only
keys the schema marks live may change (docs/reference/configuration.md).
"""

from __future__ import annotations

import re
import time
import tomllib
from dataclasses import dataclass

import lcm

from pybench.hil.auth import Signer
from pybench.hil.lcm_link import Channels, import_lcmtypes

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
            raise CtlError(f"a key is a dotted name such as amsmc.dead_zone, got {key!r}")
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

    def _on_answer(self, _channel: str, data: bytes) -> None:
        msg = self.types.config_answer_t.decode(data)
        self._answers[msg.seq] = msg

    def close(self) -> None:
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
