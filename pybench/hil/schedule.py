"""The event schedule of a scenario run, written once for both engines.

A run is ``n`` samples; sample k is taken at run time ``t = k T`` and stamped
``utime = T0 + k T`` (microseconds, T0 = 1 s so that no utime is 0), with
``seq = k + 1``. Before sample k the bench delivers that sample's events, in
this order: ENABLE, the trajectory (one sample after ENABLE), e-stops. Then
sample k goes to the controller, unless it is dropped (a sensor dropout: a seq
gap), and with its position NaN on a ``sensor_nan`` fault.

A trajectory of more than 256 knots goes as the segments of
:func:`pybench.trajectories.segments`, seq 1, 2, ...: the first replaces (with
the scenario's start time), the others are appended to the controller's queue.
The first :data:`LEAD_SEGMENTS` go with the trajectory event; segment i after
them goes before the first sample at which segment i - LEAD_SEGMENTS has
played to its end and been dropped from the queue (its end on the programme's
clock, plus one sample). So the queue never holds more than LEAD_SEGMENTS
segments on schedule, and a pause of the programme's clock (a counted gap in
sample time) only holds back the dropping: the queue can hold up to
``MAX_SEGMENTS`` (8), so it overflows only after pauses of several segments'
length, and it never runs dry while the next segment is sent a whole segment
ahead.

The LCM engine (:mod:`pybench.hil.plant_node`) publishes each event on its channel
just before the sample it belongs to; the in-process engine
(:mod:`pybench.campaign.inproc`) calls the loop with it at the same point. Loads and
sensor delays are the rig's (``[load]``, ``sensors.*.delay_samples``), played
by the one simulator both engines step, at the same sample indices.

:class:`RunError` is how either engine reports a run that raised: it names the
scenario, the engine and the sample index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pybench.scenario import Scenario
from pybench.trajectories import Trajectory, segments

__all__ = ["LEAD_SEGMENTS", "T0_US", "Event", "EventSchedule", "RunError"]

#: Segments of a long trajectory queued ahead on schedule, the playing one included.
LEAD_SEGMENTS = 3

T0_US = 1_000_000

# request_t actions (lcmtypes/request_t.lcm), kept here so that the schedule needs no generated code.
ENABLE, DISABLE, ESTOP, RESET = 1, 2, 3, 4


class RunError(RuntimeError):
    """A run that raised, with its context: the scenario, the engine and the sample index.

    Attributes
    ----------
    scenario : str
    engine : str
        ``"lcm"`` or ``"inproc"``.
    sample : int or None
        Index k of the sample being processed (None: before the first one).
    """

    def __init__(self, scenario: str, engine: str, sample: int | None, error: BaseException | str) -> None:
        self.scenario, self.engine, self.sample = scenario, engine, sample
        where = "before the first sample" if sample is None else f"at sample {sample}"
        super().__init__(f"{scenario} [{engine} engine] {where}: {error}")


@dataclass(frozen=True)
class Event:
    """One event delivered before a sample.

    Attributes
    ----------
    kind : str
        ``"request"`` or ``"trajectory"``.
    action : int
        request_t action (ENABLE 1, ESTOP 3); 0 for a trajectory.
    seq : int
        The message's seq: requests count 1, 2, ... in delivery order; the
        trajectory's segments 1, 2, ... (a trajectory of at most 256 knots is 1).
    """

    kind: str
    action: int
    seq: int


class EventSchedule:
    """A scenario's events by sample index (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    """

    def __init__(self, scenario: Scenario) -> None:
        period = scenario.rig.sampling.period_s
        self.period_s = period
        self.period_us = int(round(period * 1e6))
        self.samples = scenario.samples

        def k(t: float) -> int:
            return int(round(t / period))

        self.enable_k = k(scenario.enable_at_s)
        self.trajectory_k = self.enable_k + 1
        self.trajectory_start_utime = T0_US + k(scenario.trajectory_start_s) * self.period_us
        self.dropped = np.zeros(self.samples, dtype=bool)
        self.nan_position = np.zeros(self.samples, dtype=bool)
        estops: set[int] = set()  # two e-stops at one sample are one message
        for f in scenario.faults:
            if f.kind == "sensor_dropout":
                self.dropped[k(f.at_s):k(f.at_s) + max(1, k(f.duration_s))] = True
            elif f.kind == "sensor_nan":
                if k(f.at_s) < self.samples:
                    self.nan_position[k(f.at_s)] = True
            elif f.kind == "estop":
                estops.add(k(f.at_s))
        self.segments: list[Trajectory] = segments(scenario.trajectory)
        start_k = k(scenario.trajectory_start_s)
        sends = []
        for i in range(len(self.segments)):
            if i < LEAD_SEGMENTS:
                sends.append(self.trajectory_k)
            else:
                # The end of segment i - LEAD on the programme's clock, as a sample index, plus one.
                end_k = start_k + math.ceil(self.segments[i - LEAD_SEGMENTS].end_time_s / period - 1e-9) + 1
                sends.append(max(self.trajectory_k, end_k))
        self.events: dict[int, list[Event]] = {}
        request_seq = 0
        by_sample = sorted([(self.enable_k, 0, 0, "request", ENABLE)]
                           + [(sample, 1, i, "trajectory", 0) for i, sample in enumerate(sends)]
                           + [(e, 2, 0, "request", ESTOP) for e in sorted(estops)])
        for sample, _, index, kind, action in by_sample:
            if kind == "request":
                request_seq += 1
            self.events.setdefault(sample, []).append(
                Event(kind, action, request_seq if kind == "request" else index + 1))

    def segment(self, event: Event) -> tuple[Trajectory, int, int]:
        """A trajectory event's segment, its mode (0 replace, 1 append: trajectory_t.MODE_*)
        and its start_utime (the scenario's for the first, 0 for the appended)."""
        first = event.seq == 1
        return self.segments[event.seq - 1], 0 if first else 1, self.trajectory_start_utime if first else 0

    def utime(self, k: int) -> int:
        """The sensor time of sample k, µs."""
        return T0_US + k * self.period_us

    def events_at(self, k: int) -> list[Event]:
        """The events delivered just before sample k, in delivery order."""
        return self.events.get(k, [])

    @property
    def event_samples(self) -> list[int]:
        """The sample indices that have events, ascending."""
        return sorted(self.events)

    @property
    def unsent_sensor_seqs(self) -> np.ndarray:
        """The seqs of the samples a dropout keeps from the controller (k + 1 for each dropped k)."""
        return np.flatnonzero(self.dropped) + 1
