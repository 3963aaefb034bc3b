"""``python -m pybench run SCENARIO --target URL``: a scenario against a live rig.

The controller and the driver (``amsmc-controller``, ``amsmc-hwio``) already run
on ``URL`` (and a channel prefix); nothing is simulated. The run:

1. refuses, before anything is sent, a scenario part only a simulator can play,
   naming each: a load (``[disturbance]``), rig overrides (sensor delay among
   them), sensor dropouts and NaN samples, model-error scales; and a law other
   than the one the controller runs;
2. refuses unless the controller answers IDLE without a fault, the driver
   reports its Modbus link up (``hwio_status_t.connected``) with no foreign
   source latched, and the trajectory's first knot is within the start tolerance
   of the measured position (it says where to ``pybench ctl move`` first);
3. starts ``amsmc-logger`` on the URL into ``DIR/run.lcmlog``;
4. plays the scenario's events on the rig's own clock, the sensor time of the
   samples the driver publishes: sample k of the schedule
   (:class:`pybench.hil.schedule.EventSchedule`) is the k-th sample period after
   the first sample seen, and each event goes as soon as the sample before its
   own has arrived: ENABLE, the trajectory (its segments, the first replacing with
   the scenario's start time on that clock, the others appended as the schedule
   sends them), e-stops;
5. after the scenario's duration sends DISABLE (the controller goes IDLE and
   writes its safe command), stops the logger, and computes the metrics from the
   log, the measured position against the reference, with the code every engine
   uses (:func:`pybench.hil.runner.report_run`).

The requests and trajectories are signed with ``--key-file`` when the
controller verifies signatures (a URL that leaves the host requires it).
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

from pybench.ctl.client import ControllerClient, CtlError
from pybench.ctl.operator import STATES
from pybench.hil.auth import signer_for
from pybench.hil.logs import check_complete, read_log
from pybench.hil.processes import ManagedProcess
from pybench.hil.runner import (LOGGER_FIFO_PRIORITY, RunProgress, RunResult, logger_binary, report_run,
                                wait_for_logger)
from pybench.hil.schedule import T0_US, EventSchedule
from pybench.scenario import Scenario
from pybench.trajectories import TrajectoryLimits

__all__ = ["TargetError", "run_on_target", "simulator_only_parts"]

class TargetError(RuntimeError):
    """A run against a live rig refused before anything was sent, saying why."""


def simulator_only_parts(scenario: Scenario) -> list[str]:
    """The parts of ``scenario`` that only a simulator can play, each named (empty: none)."""
    parts = []
    overrides = dict(scenario.rig_overrides)
    if "load" in overrides:
        parts.append(f"a load ([disturbance] kind = {overrides.pop('load').get('kind')!r}): the rig's load is the rig's")
    sensors = overrides.pop("sensors", None)
    if sensors:
        parts.append(f"sensor overrides (rig.overrides.sensors = {sensors!r}, a sensor delay among them)")
    if overrides:
        parts.append(f"rig overrides ({', '.join(sorted(overrides))}): the rig is the one the driver drives")
    for fault in scenario.faults:
        if fault.kind in ("sensor_dropout", "sensor_nan"):
            parts.append(f"a {fault.kind} fault at {fault.at_s:g} s: the samples are the driver's")
    if scenario.phi_scale != 1.0 or scenario.psi_scale != 1.0:
        parts.append(f"model-error scales (controller.phi_scale = {scenario.phi_scale:g}, psi_scale = "
                     f"{scenario.psi_scale:g}): the controller runs its own file")
    return parts


def run_on_target(scenario: Scenario, url: str, out_dir: str | Path, prefix: str = "",
                  key_file: str | Path | None = None, progress: bool = True, figures: bool = True,
                  verbose: bool = True, timeout_s: float = 5.0) -> RunResult:
    """Run ``scenario`` against the controller and driver on ``url`` (see the module docstring).

    Raises
    ------
    TargetError
        A simulator-only part, the controller not IDLE and healthy or running another
        law, no controller or driver status within ``timeout_s``, the driver's link
        down: before anything is sent or started.
    KeyFileError
        No key on a URL that leaves the host, or a key file that cannot be used.
    """
    parts = simulator_only_parts(scenario)
    if parts:
        raise TargetError(f"{scenario.name} cannot run on a live rig: it has " + "; ".join(parts))
    signer = signer_for(url, key_file, "the scenario's requests and trajectories")
    schedule = EventSchedule(scenario)
    out = Path(out_dir)
    with ControllerClient(url, prefix, signer=signer) as client:
        client.follow()
        deadline = time.monotonic() + timeout_s
        while None in (client.status, client.hwio, client.sensor) and time.monotonic() < deadline:
            client.pump(20)
        # The driver first: without its samples the controller has no step, so no status.
        if client.hwio is None:
            raise TargetError(f"no driver status on {client.channels.hwio_status} within {timeout_s:g} s: a run on a "
                              "live rig needs amsmc-hwio, its link up")
        if not client.hwio.connected:
            raise TargetError(f"the driver reports its link down ({client.hwio.last_error!r})")
        if client.hwio.foreign_fault:
            raise TargetError(f"the driver has latched a foreign controller "
                              f"({client.hwio.foreign_source_id & 0xFFFFFFFFFFFFFFFF:016x}): restart it")
        if client.status is None:
            raise TargetError(f"no controller status on {client.channels.status} within {timeout_s:g} s (it publishes "
                              f"one per sample the driver sends): is amsmc-controller running on {url}?")
        status = client.status
        state = STATES.get(status.state, str(status.state))
        if status.state != client.types.status_t.IDLE or status.fault_code != 0:
            raise TargetError(f"the controller is {state} (fault code {status.fault_code}: {status.reason!r}); a run "
                              "starts from IDLE and healthy: pybench ctl disable, or reset")
        if status.law != scenario.law:
            raise TargetError(f"the controller runs {status.law!r} and the scenario asks for {scenario.law!r}: "
                              f"run it with --law {status.law}, or start the controller with --law {scenario.law}")
        if client.sensor is None:
            raise TargetError(f"no sample on {client.channels.sensor} within {timeout_s:g} s")
        limits = TrajectoryLimits.from_controller_config(scenario.controller_path)
        y = float(client.sensor.position_m)
        first = float(scenario.trajectory.knots[0, 1])
        if abs(first - y) > limits.start_tolerance_m:
            raise TargetError(f"the trajectory's first knot, {first:.6g} m, is {abs(first - y):.6g} m from the "
                              f"measured position {y:.6g} m, more than the start tolerance {limits.start_tolerance_m:g} "
                              f"m ({scenario.controller_path}): move there first: pybench ctl move --to {first:.6g}, "
                              "then pybench ctl disable")

        out.mkdir(parents=True, exist_ok=True)
        log_path = out / "run.lcmlog"
        log_path.unlink(missing_ok=True)
        logger = ManagedProcess([str(logger_binary()), "--lcm-url", url, "--channel", f"{re.escape(prefix)}AMSMC_.*",
                                 "--quiet", "--flush-interval", "50", str(log_path)],
                                fifo_priority=LOGGER_FIFO_PRIORITY)
        bar = RunProgress(f"{scenario.name} ({scenario.law}) on {url}", progress)
        start = time.perf_counter()
        try:
            logger.start()
            wait_for_logger(logger, url, log_path)
            client.drain()
            t0 = int(client.sensor.utime)  # sample 0 of the schedule, on the rig's clock
            start_utime = t0 + (schedule.trajectory_start_utime - T0_US)
            sent = _play(client, schedule, scenario, t0, start_utime, bar, timeout_s)
        finally:
            bar.close()
            try:
                client.send_request(client.types.request_t.DISABLE)  # the rig is left IDLE, at its safe command
                client.wait_status(lambda s: s.state != client.types.status_t.RUNNING, timeout_s)
                time.sleep(0.2)  # the last statuses reach the logger
            except CtlError:
                pass
            if logger.proc is not None and logger.proc.poll() is None:
                os.killpg(logger.proc.pid, signal.SIGINT)  # its clean stop: drains, flushes, closes
            logger.stop()
        wall = time.perf_counter() - start
    contents = read_log(log_path)
    # The log begins while the rig runs: a command can answer a sample from before it.
    sensors, commands = contents.of_kind("sensor", prefix or None), contents.of_kind("command", prefix or None)
    before = commands["sensor_seq"][commands["sensor_seq"] < sensors["seq"].min()] if sensors.size else []
    completeness = check_complete(contents, prefix or None, unsent_sensor_seqs=before)
    return report_run(scenario, out, "target", contents, completeness, start_utime, {"target": url}, [],
                      signer.enabled, logger.realtime, log_path, [], "", wall, figures, verbose, prefix or None,
                      trajectory_seq=sent)


def _play(client: ControllerClient, schedule: EventSchedule, scenario: Scenario, t0: int, start_utime: int, bar,
          timeout_s: float) -> list[int]:
    """The schedule's events on the rig's clock, each once the sample before its own has
    arrived; the seqs of the trajectory segments sent."""
    period_us = schedule.period_us
    n = schedule.samples
    events = [(k, e) for k in schedule.event_samples for e in schedule.events_at(k)]
    i = 0
    sent: list[int] = []
    last_seen = time.monotonic()
    while True:
        k_now = (int(client.sensor.utime) - t0) // period_us
        while i < len(events) and events[i][0] - 1 <= k_now:
            event = events[i][1]
            if event.kind == "request":
                client.send_request(event.action)  # the schedule's actions are request_t's
            else:
                segment, mode, _ = schedule.segment(event)
                sent.append(client.send_trajectory(segment.as_tuples(), start_utime if mode == 0 else 0, mode=mode))
            i += 1
        bar(min(max(k_now, 0), n), n)
        if k_now >= n:
            return sent
        seen = client.statuses_seen
        client.pump(20)
        if client.statuses_seen > seen:
            last_seen = time.monotonic()
        elif time.monotonic() - last_seen > timeout_s:
            raise CtlError(f"{scenario.name}: no controller status for {timeout_s:g} s, at sample {k_now} of {n}")
