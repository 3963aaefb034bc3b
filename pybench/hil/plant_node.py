"""The plant node: the simulated rig as an LCM process (``python -m pybench plant``).

It publishes ``sensor_t`` every sample and applies the ``command_t`` that comes
back, and it plays the scenario's events at exact sample indices: ENABLE, the
trajectory, e-stops and sensor faults. Events go out on the same LCM socket
just before the sample they belong to, so the controller sees them in that
order.

Modes:

* ``lockstep``: after publishing sample k the node waits for the command that
  answers it, then integrates the rig over one period with that command. The
  run is deterministic: the same scenario gives the same command log, bit for
  bit, however fast the machine is.
* ``realtime``: the node keeps its own 1 kHz clock (absolute deadlines), and
  applies the newest command it has received; late or missing commands are
  counted.

Sample k is taken at run time ``t = k T`` and stamped ``utime = T0 + k T``
(microseconds, T0 = 1 s so that no utime is 0); the events and where they fall
are :class:`pybench.hil.schedule.EventSchedule`'s, which the in-process engine
plays too. The true state at every sample and the command applied after it
are saved as ``truth.npz`` for the report.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pybench.hil.auth import Signer
from pybench.hil.lcm_link import Channels, import_lcmtypes
from pybench.scenario import Scenario, load_scenario
from pybench.hil.schedule import T0_US, Event, EventSchedule, RunError
from pybench.rig.simulator import RigSimulator

__all__ = ["PlantRun", "T0_US", "plant_main", "request_message", "run_plant", "trajectory_message"]


@dataclass(frozen=True)
class PlantRun:
    """What the plant did, one row per sample (index k = 0..n-1, run time k T).

    Attributes
    ----------
    t_s, y_m, v_m_s, p_p_pa, p_n_pa : ndarray, shape (n,)
        True rig state at each sample (s, m, m/s, Pa abs).
    u_v : ndarray, shape (n,)
        Valve command applied over the period after each sample (V).
    sent : ndarray of bool, shape (n,)
        Whether the sample was published (False during a sensor dropout).
    wall_s : float
        Wall time of the run loop.
    late_commands : int
        Realtime mode: periods that ended without a new command.
    foreign_commands : int
        Commands from another controller instance than the first one heard
        (never applied: the valve is held at 0 V from the first on).
    foreign_sources : tuple of int
        Their instance ids.
    refused_commands : int
        Signed runs: commands not validly signed with the run's key (unsigned,
        a wrong tag, or a replay), never applied, as amsmc-hwio refuses them.
    """

    t_s: np.ndarray
    y_m: np.ndarray
    v_m_s: np.ndarray
    p_p_pa: np.ndarray
    p_n_pa: np.ndarray
    u_v: np.ndarray
    sent: np.ndarray
    wall_s: float
    late_commands: int = 0
    foreign_commands: int = 0
    foreign_sources: tuple = ()
    refused_commands: int = 0

    def save(self, path: Path) -> None:
        np.savez(path, t_s=self.t_s, y_m=self.y_m, v_m_s=self.v_m_s, p_p_pa=self.p_p_pa, p_n_pa=self.p_n_pa,
                 u_v=self.u_v, sent=self.sent, wall_s=self.wall_s, late_commands=self.late_commands,
                 foreign_commands=self.foreign_commands, refused_commands=self.refused_commands,
                 foreign_sources=np.asarray(self.foreign_sources, dtype=np.int64))


def request_message(types, schedule: EventSchedule, event, k: int):
    """The request_t of a scheduled request event before sample k."""
    msg = types.request_t()
    msg.utime, msg.seq, msg.action = schedule.utime(k), event.seq, event.action
    return msg


def trajectory_message(types, schedule: EventSchedule, event: Event, k: int):
    """The trajectory_t of a trajectory event (the scenario's trajectory, or one of its
    segments: :meth:`EventSchedule.segment`), sent before sample k."""
    msg = types.trajectory_t()
    segment, mode, start_utime = schedule.segment(event)
    knots = segment.knots
    msg.utime, msg.seq, msg.start_utime, msg.mode = schedule.utime(k), event.seq, start_utime, mode
    msg.num_knots = len(knots)
    for i, (t, y, v, a, j) in enumerate(knots):
        msg.t_s[i], msg.y_m[i], msg.v_m_s[i], msg.a_m_s2[i], msg.j_m_s3[i] = t, y, v, a, j
    return msg


def run_plant(scenario: Scenario, url: str, channels: Channels = Channels(), progress=None,
              answer_timeout_s: float = 5.0, pace_realtime_factor: float | None = None,
              signer: Signer | None = None) -> PlantRun:
    """Run the scenario's plant side against a controller listening on ``url``.

    Parameters
    ----------
    progress : callable(k, n) or None
        Called every 100 samples.
    answer_timeout_s : float
        Lockstep: wall seconds to wait for a command before giving up.
    pace_realtime_factor : float or None
        Lockstep: run no faster than this many times real time (None: as fast
        as the controller answers). The commands do not depend on it.
    signer : pybench.hil.auth.Signer, optional
        With a key: every sample, request and trajectory is signed, and a
        command is applied only when validly signed (the others are counted in
        ``refused_commands``), as amsmc-hwio does. None: unsigned.

    Raises
    ------
    RunError
        Naming the scenario, the engine and the sample (a lockstep command that
        did not come within ``answer_timeout_s`` among the causes).
    """
    import lcm

    types = import_lcmtypes()
    rig = scenario.rig
    period = rig.sampling.period_s
    n = scenario.samples
    schedule = EventSchedule(scenario)
    sim = RigSimulator(rig, seed=scenario.seed)
    # The first step of a fresh process compiles the plant (numba, seconds): done on a twin
    # before the first sample goes out, so that no run waits on it between two samples (a
    # silence beyond the controller's watchdog would make its next sample a new stream).
    RigSimulator(rig, seed=scenario.seed).advance(0.0, period)
    lc = lcm.LCM(url)

    answer = {"seq": -1, "u": 0.0}
    command_t = types.command_t
    signer = signer if signer is not None else Signer(None)
    refused = {"commands": 0}
    # One controller per valve, as amsmc-hwio: latch to the first source; a command
    # from any other is never applied, it is counted, and the valve is held at
    # 0 V for the rest of the run (a run has no watchdog to unlatch on).
    sources = {"latched": None, "foreign": 0, "ids": set()}

    def on_command(channel: str, data: bytes) -> None:
        if signer.enabled and signer.verify(channel, data) != "valid":
            refused["commands"] += 1
            return
        msg = command_t.decode(data)
        if sources["latched"] is None:
            sources["latched"] = msg.instance_id
        if msg.instance_id != sources["latched"]:
            sources["foreign"] += 1
            sources["ids"].add(msg.instance_id)
            return
        answer["seq"], answer["u"] = msg.sensor_seq, msg.u_v

    sub = lc.subscribe(channels.command, on_command)
    sensor = types.sensor_t()

    rows = np.empty((n, 6))
    sent = np.ones(n, dtype=bool)
    u = 0.0
    late = 0
    lockstep = scenario.mode == "lockstep"
    state = sim.state
    sample = sim.sample
    start = time.perf_counter()
    next_deadline = start
    k = None
    try:
        for k in range(n):
            for event in schedule.events_at(k):
                msg = (trajectory_message(types, schedule, event, k) if event.kind == "trajectory"
                       else request_message(types, schedule, event, k))
                channel = channels.trajectory if event.kind == "trajectory" else channels.request
                lc.publish(channel, signer.sign(channel, msg.encode()))
            rows[k] = (k * period, state.y_m, state.v_m_per_s, state.p_p_pa, state.p_n_pa, 0.0)
            if schedule.dropped[k]:
                sent[k] = False
            else:
                sensor.utime, sensor.seq = schedule.utime(k), k + 1
                sensor.position_m = math.nan if schedule.nan_position[k] else sample.position_m
                sensor.velocity_m_s = sample.velocity_m_s
                sensor.pressure_p_pa, sensor.pressure_n_pa = sample.pressure_p_pa, sample.pressure_n_pa
                lc.publish(channels.sensor, signer.sign(channels.sensor, sensor.encode()))
                if lockstep:
                    deadline = time.monotonic() + answer_timeout_s
                    while answer["seq"] != k + 1:
                        remaining = deadline - time.monotonic()
                        if remaining <= 0:
                            unsigned = (f" ({refused['commands']} commands refused as not signed with the run's "
                                        "key: does the controller have it?)" if refused["commands"] else "")
                            raise TimeoutError(f"no command answered sensor seq {k + 1} (t = {k * period:.3f} s) "
                                               f"within {answer_timeout_s} s: is the controller running on {url}?"
                                               + unsigned)
                        lc.handle_timeout(max(1, int(remaining * 1000)))
                    u = answer["u"]
            if sources["foreign"]:
                u = 0.0
            if not lockstep:
                next_deadline += period
                got = answer["seq"]
                while (remaining := next_deadline - time.perf_counter()) > 0:
                    lc.handle_timeout(max(0, int(remaining * 1000)))
                if answer["seq"] == got and sent[k]:
                    late += 1
                u = 0.0 if sources["foreign"] else answer["u"]
            rows[k, 5] = u
            state, sample = sim.advance(u, period)
            if pace_realtime_factor is not None and k % 10 == 9:
                ahead = (k + 1) * period / pace_realtime_factor - (time.perf_counter() - start)
                if ahead > 0:
                    time.sleep(ahead)
            if progress is not None and k % 100 == 0:
                progress(k, n)
    except (KeyboardInterrupt, RunError):
        raise
    except Exception as error:
        raise RunError(scenario.name, "lcm", k, error) from error
    finally:
        lc.unsubscribe(sub)
    wall = time.perf_counter() - start
    if progress is not None:
        progress(n, n)
    return PlantRun(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4], rows[:, 5], sent, wall, late,
                    sources["foreign"], tuple(sorted(sources["ids"])), refused["commands"])


def plant_main(args: argparse.Namespace) -> int:
    """``python -m pybench plant``: run one scenario's plant side; prints progress lines."""
    scenario = load_scenario(args.scenario)
    if args.law:
        scenario = scenario.for_law(args.law)
    out = Path(args.out) if args.out else None

    def progress(k: int, n: int) -> None:
        print(f"progress {k} {n}", flush=True)

    print(f"plant: {scenario.name}, {scenario.mode}, {scenario.samples} samples, seed {scenario.seed}", flush=True)
    try:
        run = run_plant(scenario, args.lcm_url, Channels(args.channel_prefix), progress if args.progress else None)
    except RunError as error:
        print(f"plant: {error}", file=sys.stderr, flush=True)
        return 3
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        run.save(out / "truth.npz")
    print(f"plant: done, {len(run.t_s)} samples in {run.wall_s:.2f} s wall "
          f"({len(run.t_s) * scenario.rig.sampling.period_s / run.wall_s:.1f}x real time), "
          f"late commands {run.late_commands}, foreign commands {run.foreign_commands}", flush=True)
    return 0
