"""The in-process engine: the controller's own ControlLoop, bound into Python,
stepped against the simulated rig without any transport.

Same loop, same law, same plant, same events as a lockstep run through the
real processes (:mod:`pybench.hil.plant_node` and ``amsmc-controller`` over LCM),
and the same commands, bit for bit (``tests/test_inproc.py`` holds it to that):

* the loop is ``amsmc_loop.ControlLoop`` (``cpp/python/loop_module.cpp``),
  built by the project's CMake from the same libraries as the process, and
  configured from the same controller file with the same checks;
* the plant is :class:`pybench.rig.simulator.RigSimulator`'s compiled step;
* the events are :class:`pybench.hil.schedule.EventSchedule`'s, delivered before
  the same samples.

Speed. A Python call per sample would cost more than the plant step, so the
samples between two events run in one compiled numba loop
(:func:`_closed_loop_kernel`) that steps the plant and calls the loop through
the bindings' C entry point (``amsmc_loop.on_sensor_address``, through
ctypes). Only events (ENABLE, the trajectory, e-stops) and the noise refills of
the simulator come back to Python. The loop records each step's command and
status in C++; at the end they become the same message arrays that
:func:`pybench.hil.logs.read_log` makes of a log (:class:`pybench.hil.logs.LogContents`),
so metrics and figures come from the one code path both engines share.

Where it differs from HIL: there is no transport, so no message is ever lost
or late and nothing measures latency (``latency_us`` and ``compute_time_us``
are NaN, their metrics None), and no other controller can be heard. Each loop
draws its own instance id, as each process does, so ``instance_id`` is the one
field of the messages that differs from the lcm engine's run. The controller's watchdog takes its time from
the caller; here that is the sample's utime, i.e. simulated time.
"""

from __future__ import annotations

import ctypes
import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from pybench.build_tree import import_build_module
from pybench.hil.lcm_link import Channels, import_lcmtypes
from pybench.hil.logs import KIND_SUFFIXES, LogContents, channel_kind, message_dtype, message_from_row, message_row
from pybench.hil.plant_node import PlantRun, request_message, trajectory_message
from pybench.scenario import Scenario
from pybench.hil.schedule import EventSchedule, RunError
from pybench.rig.simulator import W_STATE, X_PN, X_PP, X_READINGS, X_V, X_Y, RigSimulator, step_workspace

__all__ = ["InprocRun", "config_message", "load_bindings", "run_inproc", "write_event_log"]

# double fast_on_sensor(uint64 handle, int64 utime, int64 seq, double position_m, double velocity_m_s,
#                       double pressure_p_pa, double pressure_n_pa, int64 now_us)
_ON_SENSOR = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_uint64, ctypes.c_int64, ctypes.c_int64, ctypes.c_double,
                              ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_int64)
_bindings = None
_on_sensor = None


def load_bindings():
    """The ``amsmc_loop`` module, from the build tree (``build/python``), as the lcmtypes are.

    Raises
    ------
    ImportError
        With the command to run when the build has not made it.
    """
    global _bindings, _on_sensor
    if _bindings is None:
        amsmc_loop = import_build_module("amsmc_loop")
        _on_sensor = _ON_SENSOR(amsmc_loop.on_sensor_address)
        _bindings = amsmc_loop
    return _bindings


@njit(cache=True, error_model="numpy")
def _closed_loop_kernel(w, on_sensor, handle, k0, k1, dropped, nan_position, u, t0_us, period_us, period_s,
                        truth, readings):  # pragma: no cover - compiled
    """Samples k0..k1-1: what the plant node does per sample, the controller called in place.

    Returns (k, u): k = k1 when every sample ran, else the sample whose command
    was not finite (the plant refuses it, as RigSimulator.advance does).
    """
    r = W_STATE + X_READINGS
    for k in range(k0, k1):
        truth[k, 0] = k * period_s
        truth[k, 1] = w[W_STATE + X_Y]
        truth[k, 2] = w[W_STATE + X_V]
        truth[k, 3] = w[W_STATE + X_PP]
        truth[k, 4] = w[W_STATE + X_PN]
        if not dropped[k]:
            utime = t0_us + k * period_us
            position = math.nan if nan_position[k] else w[r]
            readings[k, 0] = position
            readings[k, 1] = w[r + 1]
            readings[k, 2] = w[r + 2]
            readings[k, 3] = w[r + 3]
            u = on_sensor(handle, utime, k + 1, position, w[r + 1], w[r + 2], w[r + 3], utime)
            if not math.isfinite(u):
                return k, u
        truth[k, 5] = u
        step_workspace(w, u)
    return k1, u


@dataclass(frozen=True)
class InprocRun:
    """What an in-process run produced.

    Attributes
    ----------
    plant : PlantRun
        The rig's true state and the applied command per sample (as the LCM engine's).
    contents : LogContents
        Every message of the run, as :func:`pybench.hil.logs.read_log` would decode
        them from its log (``path`` None); ``log_utime`` is sensor time.
    law : str
        The law the loop ran (status_t.law).
    controller_summary : str
        The counters, as the process prints them when it stops.
    """

    plant: PlantRun
    contents: LogContents
    law: str
    controller_summary: str


@functools.lru_cache(maxsize=None)
def _shared_fields(kind: str, records: np.dtype) -> list[str]:
    """The fields of a message kind that a step record holds under the same name, in the message's order."""
    return [name for name in message_dtype(kind).names if name in records.names]


@functools.lru_cache(maxsize=1)
def _record_dtype(bindings) -> np.dtype:
    names, formats, offsets = [], [], []
    for name, kind, count, offset in bindings.RECORD_FIELDS:
        names.append(name)
        base = "<i8" if kind == "i" else "<f8"
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": bindings.RECORD_SIZE})


def _message_array(kind: str, rows: int, values: dict, log_utime) -> np.ndarray:
    # np.zeros, not np.empty: with the object fields (strings) of status_t, numpy
    # fills an empty array item by item (12 ms for 10 000 rows here), a zeroed one
    # in one pass (2 ms).
    out = np.zeros(rows, dtype=message_dtype(kind))
    for name, value in values.items():
        out[name] = value
    out["log_utime"] = log_utime
    return out


def run_inproc(scenario: Scenario, controller_text: str, controller_source: str, progress=None,
               channels: Channels = Channels()) -> InprocRun:
    """Run ``scenario`` in process with the controller of ``controller_text``.

    Parameters
    ----------
    scenario : Scenario
        Lockstep only: a real-time run needs the processes and a clock.
    controller_text : str
        The controller TOML (e.g. :func:`pybench.scenario.scaled_controller_text`);
        the scenario's law and watchdog override it, as the runner's command line does.
    controller_source : str
        Names the text in configuration errors (its file, when it has one).
    progress : callable(k, n) or None
        Called between compiled segments (every event and noise block, at most
        1024 samples apart).
    channels : Channels
        Channel names of the messages in ``contents``.

    Raises
    ------
    amsmc_loop.ConfigError
        A bad controller file: the file, the key and the value.
    RunError
        Naming the scenario, the engine and the sample.
    """
    if scenario.mode != "lockstep":
        raise ValueError(f"{scenario.name}: the inproc engine runs lockstep scenarios only, got mode = "
                         f"{scenario.mode!r} (a real-time run needs the processes: --engine lcm)")
    bindings = load_bindings()
    loop = bindings.ControlLoop.from_toml(controller_text, controller_source, law=scenario.law,
                                          watchdog_timeout_s=scenario.watchdog_s)
    types = import_lcmtypes()
    schedule = EventSchedule(scenario)
    n = schedule.samples
    sim = RigSimulator(scenario.rig, seed=scenario.seed)
    truth = np.zeros((n, 6))
    readings = np.full((n, 4), np.nan)
    work = sim.workspace
    u = 0.0
    k = 0
    events_logged: list[tuple[int, str, object]] = []
    loop.start_recording(n)
    start = time.perf_counter()
    try:
        for boundary in sorted(set(schedule.event_samples) | {n}):
            while k < boundary:
                steps = sim.reserve_steps(schedule.period_s, boundary - k)
                k_end, u = _closed_loop_kernel(work, _on_sensor, loop.handle, k, k + steps, schedule.dropped,
                                               schedule.nan_position, u, schedule.utime(0), schedule.period_us,
                                               schedule.period_s, truth, readings)
                sim.commit_steps(k_end - k)
                if k_end < k + steps:
                    raise ValueError(f"the controller answered with a non-finite command u_v = {u!r}")
                k = k_end
                if progress is not None:
                    progress(k, n)
            if boundary == n:
                break
            for event in schedule.events_at(boundary):
                if event.kind == "trajectory":
                    segment, mode, start_utime = schedule.segment(event)
                    knots = segment.knots
                    loop.on_trajectory(knots[:, 0], knots[:, 1], knots[:, 2], knots[:, 3], knots[:, 4],
                                       seq=event.seq, start_utime=start_utime, utime=schedule.utime(boundary),
                                       mode=mode)
                    msg = trajectory_message(types, schedule, event, boundary)
                else:
                    loop.on_request(event.action, event.seq, schedule.utime(boundary))
                    msg = request_message(types, schedule, event, boundary)
                events_logged.append((boundary, event.kind, msg))
    except KeyboardInterrupt:
        raise
    except Exception as error:
        raise RunError(scenario.name, "inproc", k, error) from error
    wall = time.perf_counter() - start
    loop.stop_recording()
    data, reasons, hashes = loop.take_recording()
    records = np.frombuffer(data, dtype=_record_dtype(bindings))
    status = loop.status
    law = status.law

    sent = ~schedule.dropped
    plant = PlantRun(truth[:, 0].copy(), truth[:, 1].copy(), truth[:, 2].copy(), truth[:, 3].copy(),
                     truth[:, 4].copy(), truth[:, 5].copy(), sent.copy(), wall, 0)
    contents = _contents(types, schedule, channels, records, reasons, hashes, law, readings, sent, events_logged,
                         loop.last_command, loop.safe_command, config_message(types, loop, controller_source))
    summary = (f"amsmc_loop: stopped in {('IDLE', 'RUNNING', 'FAULT')[loop.state]} after {len(records)} steps: "
               f"missed_deadlines={status.missed_deadlines} stale_samples={status.stale_samples} "
               f"rejected_samples={status.rejected_samples} decode_failures={status.decode_failures} "
               f"sequence_gaps={status.sequence_gaps} watchdog_trips={status.watchdog_trips} "
               f"rejected_trajectories={status.rejected_trajectories}")
    return InprocRun(plant, contents, law, summary)


def config_message(types, loop, source: str):
    """The config_t the controller publishes at start: the bound loop's effective configuration."""
    msg = types.config_t()
    msg.utime, msg.seq, msg.instance_id, msg.changes = 0, 1, loop.status.instance_id, 0
    msg.source, msg.text, msg.sha256, msg.change = source, loop.config_text, loop.config_sha256, ""
    return msg


def _contents(types, schedule: EventSchedule, channels: Channels, records: np.ndarray, reasons, hashes, law: str,
              readings: np.ndarray, sent: np.ndarray, events, last_command, safe_command: float,
              config) -> LogContents:
    """The run's messages as :func:`pybench.hil.logs.read_log` returns them (sensor time as log time)."""
    k_sent = np.flatnonzero(sent)
    utimes = schedule.utime(0) + k_sent.astype(np.int64) * schedule.period_us
    sensors = _message_array("sensor", k_sent.size, {
        "utime": utimes, "seq": k_sent + 1, "position_m": readings[k_sent, 0], "velocity_m_s": readings[k_sent, 1],
        "pressure_p_pa": readings[k_sent, 2], "pressure_n_pa": readings[k_sent, 3]}, utimes)

    # The process publishes its safe command once more when it stops (seq + 1).
    commands = _message_array("command", records.size + 1, {}, 0)
    for name in ("utime", "seq", "instance_id", "sensor_seq", "sensor_utime", "u_v", "state"):
        commands[name][:-1] = records["command_" + name]
    last = commands[-1:]
    last["utime"], last["seq"], last["sensor_seq"] = last_command.utime, last_command.seq + 1, last_command.sensor_seq
    last["instance_id"] = last_command.instance_id
    last["sensor_utime"], last["u_v"], last["state"] = last_command.sensor_utime, safe_command, last_command.state
    commands["log_utime"] = commands["utime"]

    # The fields a record shares with status_t in one assignment: one pass over the rows
    # rather than one per field (a status row is some 500 bytes, and 57 strided passes
    # over 20 000 of them cost three times as much).
    statuses = np.zeros(records.size, dtype=message_dtype("status"))
    shared = _shared_fields("status", records.dtype)
    statuses[shared] = records[shared]
    statuses["law"] = law
    statuses["reason"] = np.asarray(reasons, dtype=object)[records["reason_index"]]
    statuses["config_sha256"] = np.asarray(hashes, dtype=object)[records["config_index"]]
    statuses["log_utime"] = records["utime"]

    arrays = {channels.sensor: sensors, channels.command: commands, channels.status: statuses}
    # Published before the first sample, as the process publishes it before it reports ready.
    arrays[channels.config] = np.array([message_row(config, tuple(type(config).__slots__), schedule.utime(0))],
                                       dtype=message_dtype("config"))
    by_kind: dict[str, list] = {"request": [], "trajectory": []}
    for k, kind, msg in events:
        by_kind[kind].append((msg, schedule.utime(k)))
    for kind, rows in by_kind.items():
        if rows:
            cls = type(rows[0][0])
            arrays[getattr(channels, kind)] = np.array([message_row(m, tuple(cls.__slots__), t) for m, t in rows],
                                                       dtype=message_dtype(kind))
    return LogContents(None, arrays, {name: 0 for name in arrays}, {})


def write_event_log(contents: LogContents, path: str | Path) -> Path:
    """Write ``contents`` as an lcm-logger-format log (``lcm.EventLog``), each message encoded with its type.

    Messages go in sensor-time order and, at one sample, as the bench sends
    them and the controller answers: requests and trajectories, the sample, the
    command, the status. :func:`pybench.hil.logs.read_log`, lcm-logplayer and
    lcm-spy read it as any log.
    """
    import lcm

    types = import_lcmtypes()
    rank = {"config": -1, "request": 0, "trajectory": 0, "sensor": 1, "command": 2, "status": 3}
    entries = []
    for channel, rows in contents.channels.items():
        kind = channel_kind(channel)
        cls = getattr(types, KIND_SUFFIXES[kind][1])
        for i, row in enumerate(rows):
            msg = message_from_row(cls, row)
            entries.append((int(row["log_utime"]), rank[kind], i, channel, msg.encode()))
    entries.sort(key=lambda e: e[:3])
    path = Path(path)
    path.unlink(missing_ok=True)
    log = lcm.EventLog(str(path), "w", overwrite=True)
    try:
        for utime, _, _, channel, data in entries:
            log.write_event(utime, channel, data)
    finally:
        log.close()
    return path
