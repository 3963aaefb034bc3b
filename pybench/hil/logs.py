"""Reading ``.lcmlog`` files of a run into numpy, and saying what is missing.

:func:`read_log` decodes every event whose channel ends in one of the
project's channel names (``AMSMC_SENSOR``, ``AMSMC_COMMAND``,
``AMSMC_STATUS``, ``AMSMC_TRAJECTORY``, ``AMSMC_REQUEST``, ``AMSMC_CONFIG``; any prefix, as
``--channel-prefix`` gives) with the matching generated type, and returns a
:class:`LogContents`: one numpy structured array per channel, one field per
message field with the message's own name (fixed-size array fields as
sub-arrays, e.g. ``status["reference"]`` has shape (n, 5); strings as object
fields), plus ``log_utime``, the event's timestamp in the log (logger clock,
microseconds). Rows are in log order. A packet that does not decode (wrong
fingerprint, truncated, garbage) is counted in
``LogContents.decode_failures[channel]`` and skipped, never raised; events on
channels that are none of these are counted in ``other_channels``.

:func:`check_complete` checks the sequence numbers of sensor, command and
status messages: per kind the first and last seq, the count, the missing seq
numbers between them (as inclusive ranges) and duplicates; and the commands
whose ``sensor_seq`` answers no logged sample. Messages lost before the first
or after the last logged one of a kind cannot be seen from the log alone.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import lcm
import numpy as np

from pybench.hil.lcm_link import Channels, import_lcmtypes

__all__ = [
    "KIND_SUFFIXES",
    "Completeness",
    "LogCompleteness",
    "LogContents",
    "channel_kind",
    "check_complete",
    "message_dtype",
    "message_from_row",
    "message_row",
    "read_log",
    "seq_ranges",
]

#: Channel-name suffix and LCM type of each kind of message.
KIND_SUFFIXES: dict[str, tuple[str, str]] = {
    "sensor": ("AMSMC_SENSOR", "sensor_t"),
    "command": ("AMSMC_COMMAND", "command_t"),
    "status": ("AMSMC_STATUS", "status_t"),
    "trajectory": ("AMSMC_TRAJECTORY", "trajectory_t"),
    "request": ("AMSMC_REQUEST", "request_t"),
    "config": ("AMSMC_CONFIG", "config_t"),
    "config_set": ("AMSMC_CONFIG_SET", "config_set_t"),
    "config_answer": ("AMSMC_CONFIG_ANSWER", "config_answer_t"),
}

_NUMPY_TYPES = {"int8_t": "i1", "int16_t": "i2", "int32_t": "i4", "int64_t": "i8", "float": "f4",
                "double": "f8", "byte": "u1", "boolean": "?", "string": "O"}


def channel_kind(channel: str) -> str | None:
    """``"sensor"``, ``"command"``, ... for a channel name (any prefix), None for others."""
    for kind, (suffix, _) in KIND_SUFFIXES.items():
        if channel.endswith(suffix):
            return kind
    return None


def _lcm_type(kind: str):
    return getattr(import_lcmtypes(), KIND_SUFFIXES[kind][1])


@functools.lru_cache(maxsize=None)
def message_dtype(kind: str) -> np.dtype:
    """The structured dtype :func:`read_log` uses for one kind of message.

    One field per message field, in message order (``int64_t`` -> ``i8``,
    ``double`` -> ``f8``, ``string`` -> object, fixed-size arrays as
    sub-arrays; a nested type's fields as ``<field>_<its field>``: the
    signature ``auth`` as ``auth_sender``, ``auth_counter``, ``auth_mac``),
    then ``log_utime`` (``i8``, microseconds).
    """
    fields = _columns(_lcm_type(kind))
    fields.append(("log_utime", "i8"))
    return np.dtype(fields)


def _nested_class(typename: str):
    """The class of a nested amsmc type (``amsmc.auth_t``), or None for a primitive."""
    if not typename.startswith("amsmc."):
        return None
    return getattr(import_lcmtypes(), typename.split(".", 1)[1])


def _columns(cls, prefix: str = "") -> list[tuple]:
    fields: list[tuple] = []
    for name, typename, dims in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__):
        nested = _nested_class(typename)
        if nested is not None and dims is None:
            fields.extend(_columns(nested, f"{prefix}{name}_"))
            continue
        base = _NUMPY_TYPES.get(typename, "O")
        if dims is None:
            fields.append((prefix + name, base))
        elif all(isinstance(d, int) for d in dims):
            fields.append((prefix + name, base, tuple(dims)))
        else:  # variable-length array: kept as a Python object
            fields.append((prefix + name, "O"))
    return fields


def message_from_row(cls, row, prefix: str = ""):
    """A message of type ``cls`` from a row of :func:`message_dtype` (the inverse of :func:`message_row`)."""
    msg = cls()
    for name, typename in zip(cls.__slots__, cls.__typenames__):
        nested = _nested_class(typename)
        if nested is not None:
            setattr(msg, name, message_from_row(nested, row, f"{prefix}{name}_"))
            continue
        value = row[prefix + name]
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        setattr(msg, name, value)
    return msg


@dataclass(frozen=True)
class LogContents:
    """What :func:`read_log` found in a log.

    Attributes
    ----------
    path : pathlib.Path or None
        The log file.
    channels : dict of str to numpy structured array
        Decoded messages per channel name, in log order (see :func:`message_dtype`).
    decode_failures : dict of str to int
        Per known channel, the events that did not decode (0 when all did).
    other_channels : dict of str to int
        Events on channels of no known kind (not decoded).
    """

    path: Path | None
    channels: dict[str, np.ndarray]
    decode_failures: dict[str, int] = field(default_factory=dict)
    other_channels: dict[str, int] = field(default_factory=dict)

    def channels_of(self, kind: str) -> list[str]:
        """Names of the decoded channels of a kind, sorted."""
        if kind not in KIND_SUFFIXES:
            raise ValueError(f"kind must be one of {sorted(KIND_SUFFIXES)}, got {kind!r}")
        return sorted(c for c in set(self.channels) | set(self.decode_failures) if channel_kind(c) == kind)

    def of_kind(self, kind: str, prefix: str | None = None) -> np.ndarray:
        """The messages of one kind: the channel ``prefix + AMSMC_<KIND>``.

        Parameters
        ----------
        kind : str
            ``"sensor"``, ``"command"``, ``"status"``, ``"trajectory"``, ``"request"`` or ``"config"``.
        prefix : str, optional
            Channel prefix; None means "the only channel of that kind in the log".

        Returns
        -------
        numpy structured array
            Empty (with the kind's dtype) when the log has no such message.

        Raises
        ------
        ValueError
            ``prefix`` is None and the log has that kind on several prefixes.
        """
        if prefix is None:
            names = self.channels_of(kind)
            if len(names) > 1:
                raise ValueError(f"the log has {kind} messages on several channels {names}: pass a prefix")
            name = names[0] if names else None
        else:
            name = prefix + KIND_SUFFIXES[kind][0]
        if name is None or name not in self.channels:
            return np.zeros(0, dtype=message_dtype(kind))
        return self.channels[name]


def message_row(msg, names: tuple[str, ...], log_utime: int) -> tuple:
    """One decoded message as a row of :func:`message_dtype` (its fields ``names``, then ``log_utime``)."""
    values = _row_values(msg, names)
    values.append(log_utime)
    return tuple(values)


def _row_values(msg, names) -> list:
    values = []
    for name in names:
        v = getattr(msg, name)
        if hasattr(v, "__slots__"):  # a nested type: its fields in turn
            values.extend(_row_values(v, v.__slots__))
        else:
            values.append(list(v) if isinstance(v, (list, tuple)) else v)
    return values


def read_log(path: str | Path, channels: Iterable[str] | Channels | None = None) -> LogContents:
    """Decode an ``.lcmlog`` into one structured array per channel.

    Parameters
    ----------
    path : str or pathlib.Path
        The log (``lcm-logger`` output or ``lcm.EventLog(path, "w")``).
    channels : iterable of str or Channels, optional
        Only these channel names (a :class:`pybench.hil.lcm_link.Channels` means
        its own); None decodes every channel of a known kind.

    Returns
    -------
    LogContents

    Raises
    ------
    FileNotFoundError
        No such file.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no log at {path}")
    if isinstance(channels, Channels):
        channels = [channels.sensor, channels.command, channels.status, channels.trajectory, channels.request,
                    channels.config, channels.config_set, channels.config_answer]
    wanted = None if channels is None else set(channels)
    rows: dict[str, list[tuple]] = {}
    failures: dict[str, int] = {}
    others: dict[str, int] = {}
    decoders: dict[str, tuple] = {}
    log = lcm.EventLog(str(path), "r")
    try:
        for event in log:
            channel = event.channel
            if wanted is not None and channel not in wanted:
                continue
            kind = channel_kind(channel)
            if kind is None:
                others[channel] = others.get(channel, 0) + 1
                continue
            if kind not in decoders:
                cls = _lcm_type(kind)
                decoders[kind] = (cls, tuple(cls.__slots__))
            cls, names = decoders[kind]
            rows.setdefault(channel, [])
            failures.setdefault(channel, 0)
            try:
                msg = cls.decode(event.data)
            except Exception:  # noqa: BLE001 - generated decoders raise ValueError, struct.error, ...: count all
                failures[channel] += 1
                continue
            rows[channel].append(message_row(msg, names, int(event.timestamp)))
    finally:
        log.close()
    arrays = {ch: np.array(r, dtype=message_dtype(channel_kind(ch))) for ch, r in rows.items()}
    return LogContents(path, arrays, failures, others)


def seq_ranges(seqs: Iterable[int]) -> tuple[tuple[int, int], ...]:
    """Sorted distinct integers as inclusive ranges: ``[1, 2, 3, 7, 9, 10]`` -> ``((1, 3), (7, 7), (9, 10))``."""
    values = np.unique(np.asarray(list(seqs), dtype=np.int64))
    if values.size == 0:
        return ()
    breaks = np.flatnonzero(np.diff(values) != 1)
    starts = np.concatenate([[values[0]], values[breaks + 1]])
    ends = np.concatenate([values[breaks], [values[-1]]])
    return tuple((int(a), int(b)) for a, b in zip(starts, ends))


def _describe_ranges(ranges: tuple[tuple[int, int], ...], limit: int = 8) -> str:
    text = ", ".join(str(a) if a == b else f"{a}..{b}" for a, b in ranges[:limit])
    return text + (f", ... ({len(ranges) - limit} more ranges)" if len(ranges) > limit else "")


@dataclass(frozen=True)
class Completeness:
    """Sequence numbers of one kind of message in a log.

    Attributes
    ----------
    kind : str
        ``"sensor"``, ``"command"`` or ``"status"``.
    channel : str or None
        The channel checked (None when the log has none).
    count : int
        Messages logged (duplicates included).
    first_seq, last_seq : int or None
        Smallest and largest seq logged; None when ``count`` is 0.
    missing : tuple of (int, int)
        Seq numbers between ``first_seq`` and ``last_seq`` that are not in the
        log, as inclusive ranges.
    duplicates : int
        Messages whose seq was already logged.
    """

    kind: str
    channel: str | None
    count: int
    first_seq: int | None
    last_seq: int | None
    missing: tuple[tuple[int, int], ...]
    duplicates: int

    @property
    def missing_count(self) -> int:
        """How many seq numbers are missing."""
        return sum(b - a + 1 for a, b in self.missing)

    @property
    def missing_seqs(self) -> list[int]:
        """The missing seq numbers one by one (mind ``missing_count`` before asking)."""
        return [s for a, b in self.missing for s in range(a, b + 1)]

    @property
    def complete(self) -> bool:
        """At least one message, none missing between the first and the last, no duplicate."""
        return self.count > 0 and not self.missing and self.duplicates == 0

    def describe(self) -> str:
        """One line: ``sensor: 9000 messages, seq 1..9000, complete`` or what is missing."""
        if self.count == 0:
            return f"{self.kind}: no message logged"
        text = f"{self.kind}: {self.count} messages, seq {self.first_seq}..{self.last_seq}"
        if self.missing:
            text += f", {self.missing_count} missing: {_describe_ranges(self.missing)}"
        if self.duplicates:
            text += f", {self.duplicates} duplicates"
        return text + (", complete" if self.complete else "")


def _completeness(kind: str, channel: str | None, seqs: np.ndarray, never_sent=()) -> Completeness:
    if seqs.size == 0:
        return Completeness(kind, channel, 0, None, None, (), 0)
    unique = np.unique(seqs)
    gaps = np.flatnonzero(np.diff(unique) > 1)
    missing = tuple((int(unique[i]) + 1, int(unique[i + 1]) - 1) for i in gaps)
    if missing and len(never_sent):
        lacking = np.concatenate([np.arange(a, b + 1) for a, b in missing])
        missing = seq_ranges(lacking[~np.isin(lacking, np.asarray(never_sent, dtype=np.int64))])
    return Completeness(kind, channel, int(seqs.size), int(unique[0]), int(unique[-1]), missing,
                        int(seqs.size - unique.size))


@dataclass(frozen=True)
class LogCompleteness:
    """:func:`check_complete`'s answer.

    Attributes
    ----------
    sensor, command, status : Completeness
        Per kind.
    orphan_commands : tuple of int
        ``sensor_seq`` of logged commands that answer no logged sample.
    unanswered_samples : tuple of (int, int)
        Logged sample seqs that no logged command answers, as ranges. Normal
        in internal-clock mode (the controller uses only the newest sample),
        so not part of :attr:`complete`.
    """

    sensor: Completeness
    command: Completeness
    status: Completeness
    orphan_commands: tuple[int, ...]
    unanswered_samples: tuple[tuple[int, int], ...]

    @property
    def complete(self) -> bool:
        """Every kind complete and every command answers a logged sample."""
        return self.sensor.complete and self.command.complete and self.status.complete and not self.orphan_commands

    def describe(self) -> str:
        """A few lines saying what is there and what is missing."""
        lines = [self.sensor.describe(), self.command.describe(), self.status.describe()]
        if self.orphan_commands:
            lines.append(f"commands answering unlogged samples: {len(self.orphan_commands)} (sensor_seq "
                         f"{_describe_ranges(seq_ranges(self.orphan_commands))})")
        if self.unanswered_samples:
            lines.append(f"samples no logged command answers: {_describe_ranges(self.unanswered_samples)}")
        return "\n".join(lines)


def check_complete(contents: LogContents, prefix: str | None = None,
                   unsent_sensor_seqs: Iterable[int] = ()) -> LogCompleteness:
    """Which sensor, command and status messages a log lacks.

    Parameters
    ----------
    contents : LogContents
        From :func:`read_log`.
    prefix : str, optional
        Channel prefix (see :meth:`LogContents.of_kind`).
    unsent_sensor_seqs : iterable of int
        Sample seqs the plant never sent (a scenario's sensor dropout): their
        absence is not a loss.
    """
    unsent = np.asarray(list(unsent_sensor_seqs), dtype=np.int64)
    per_kind = {}
    for kind in ("sensor", "command", "status"):
        messages = contents.of_kind(kind, prefix)
        names = [prefix + KIND_SUFFIXES[kind][0]] if prefix is not None else contents.channels_of(kind)
        per_kind[kind] = _completeness(kind, names[0] if names else None, messages["seq"].astype(np.int64),
                                       unsent if kind == "sensor" else ())
    sensor_seqs = contents.of_kind("sensor", prefix)["seq"]
    answered = contents.of_kind("command", prefix)["sensor_seq"]
    # A sample the log cannot hold (unsent, or sent before a live run's log began) is no orphan's.
    orphans = answered[~np.isin(answered, sensor_seqs) & ~np.isin(answered, unsent)]
    unanswered = sensor_seqs[~np.isin(sensor_seqs, answered)]
    return LogCompleteness(per_kind["sensor"], per_kind["command"], per_kind["status"],
                           tuple(int(s) for s in orphans), seq_ranges(unanswered))
