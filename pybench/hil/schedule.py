"""The event schedule of a scenario run, written once for both engines.

A run is ``n`` samples; sample k is taken at run time ``t = k T`` and stamped
``utime = T0 + k T`` (microseconds, T0 = 1 s so that no utime is 0), with
``seq = k + 1``. Before sample k the bench delivers that sample's events, in
this order: ENABLE, the trajectory (one sample after ENABLE), e-stops. Then
sample k goes to the controller, unless it is dropped (a sensor dropout: a seq
gap), and with its position NaN on a ``sensor_nan`` fault.

The LCM engine (:mod:`pybench.hil.plant_node`) publishes each event on its channel
just before the sample it belongs to; the in-process engine
(:mod:`pybench.campaign.inproc`) calls the loop with it at the same point. Loads and
sensor delays are the rig's (``[load]``, ``sensors.*.delay_samples``), played
by the one simulator both engines step, at the same sample indices.

:class:`RunError` is how either engine reports a run that raised: it names the
scenario, the engine and the sample index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pybench.scenario import Scenario

__all__ = ["T0_US", "Event", "EventSchedule", "RunError"]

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
        The message's seq: requests count 1, 2, ... in delivery order; the trajectory is 1.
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
        self.events: dict[int, list[Event]] = {}
        request_seq = 0
        by_sample = sorted([(self.enable_k, 0, "request", ENABLE), (self.trajectory_k, 1, "trajectory", 0)]
                           + [(e, 2, "request", ESTOP) for e in sorted(estops)])
        for sample, _, kind, action in by_sample:
            if kind == "request":
                request_seq += 1
            self.events.setdefault(sample, []).append(Event(kind, action, request_seq if kind == "request" else 1))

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
