"""Commissioning in process: the chain's programme against the simulated rig directly, bit for bit.

The commissioning campaign runs hundreds of rigs; the real chain (bench -> LCM
-> ``amsmc-hwio`` -> Modbus/TCP -> the virtual rig) runs one at a time, at
the machine's pace. This module is the chain without its transport: the same
:class:`~pybench.commissioning.programme.StepRunner` against the same
:class:`~pybench.rig.simulator.RigSimulator`, with every conversion the
chain makes on the way (:class:`ChainIO`):

* the virtual rig's ADC: each reading to its register count (round half up,
  clamped), as :meth:`pybench.hil.virtual_rig.RegisterChannel.to_count`;
* the driver's scaling back, ``offset + scale * count`` in doubles;
* the driver's lockstep sample clock, utime = 1 s + (seq - 1) period, and the
  bench's ``utime * 1e-6``;
* the valve command to its DAC count as the driver rounds it (to nearest, ties
  to even: C's ``nearbyint``, clamped) and the virtual rig's value of it;
* the lockstep timing: the command answering sample k is held over the period
  that ends at sample k + 1, and a read integrates one period first;
* the valve at the safe voltage before a step's first sample and between
  steps (answered by the bench, or by the driver's watchdog: the same count).

Where each step starts depends on the chain's pace (how long the bench's
logger takes to start, in samples); given the chain's start samples
(``starts``, read off its logs by :func:`step_starts`), the chain in lockstep
and :func:`commission_in_process` give the same samples, commands and
segments, to the bit (``tests/test_commissioning_campaign.py`` holds them to
it on drawn rigs). Without them, the steps start at
:data:`DEFAULT_SCHEDULE`: the first at a fixed sample, each next one a fixed
gap after the last one's end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pybench.commissioning.config import CommissioningConfig
from pybench.commissioning.fit import StepData, step_data_from_arrays
from pybench.commissioning.programme import STEPS, AbortRun, Sample, StepRunner
from pybench.hil.virtual_rig import INPUT_CHANNELS, RegisterChannel, RegisterMap
from pybench.rig.rig_config import RigConfig
from pybench.rig.simulator import RigSimulator

__all__ = ["DEFAULT_SCHEDULE", "LOCKSTEP_EPOCH_US", "ChainIO", "InProcessRun", "commission_in_process",
           "hwio_config_text", "register_map_for", "step_starts", "write_step_logs"]

LOCKSTEP_EPOCH_US = 1_000_000  # us: the driver's lockstep sample clock at seq 1 (kLockstepEpochUs)
DEFAULT_SCHEDULE = (1000, 500)  # (the first step's first sample, samples between two steps)
COUNT_MAX = 65535


def _driver_count(channel: RegisterChannel, value: float) -> int:
    """The driver's DAC count of ``value``: nearest, ties to even (C nearbyint), NaN and below 0 to 0."""
    x = (value - channel.offset) / channel.scale
    if not x > 0.0:
        return 0
    return int(min(round(x), COUNT_MAX))


def register_map_for(rig: RigConfig) -> RegisterMap:
    """The register map a rig's sensors call for: each input over its sensor's range in 65536 counts
    (the sensor's own 16-bit grid, so a count is one LSB), the valve over +-its input limit."""
    pos, pre = rig.sensors.position, rig.sensors.pressure
    lim = rig.valve.input_limit_v

    def channel(key, register, lo, hi):
        return RegisterChannel(key, register, (hi - lo) / 65536.0, lo)

    return RegisterMap(channel("inputs.position", 0, *pos.range_m), channel("inputs.pressure_p", 1, *pre.range_pa),
                       channel("inputs.pressure_n", 2, *pre.range_pa), channel("output.valve", 0, -lim, lim),
                       unit_id=1, first_register=0)


def hwio_config_text(register_map: RegisterMap, template: str) -> str:
    """``template`` (a driver file) with its register map's lines for ``register_map``."""
    import re

    out = template
    for name in (*INPUT_CHANNELS, "valve"):
        ch = register_map.channel(name)
        line = f"{name} = {{ register = {ch.register}, scale = {ch.scale!r}, offset = {ch.offset!r} }}"
        out, count = re.subn(rf"(?m)^{name}\s*=\s*\{{[^}}]*\}}", line, out)
        if count != 1:
            raise ValueError(f"the driver template has {count} lines for {name}, expected one")
    return out


@dataclass(frozen=True)
class ChainIO:
    """The chain's conversions of a reading and of a command (see the module docstring)."""

    register_map: RegisterMap
    period_s: float

    def sample(self, reading, seq: int) -> Sample:
        values = []
        for name, value in zip(INPUT_CHANNELS, (reading.position_m, reading.pressure_p_pa, reading.pressure_n_pa)):
            ch = self.register_map.channel(name)
            values.append(ch.offset + ch.scale * ch.to_count(value))
        utime = LOCKSTEP_EPOCH_US + _llround(1e6 * self.period_s * float(seq - 1))
        return Sample(utime * 1e-6, seq, values[0], values[1], values[2])

    def valve(self, u_v: float) -> float:
        ch = self.register_map.valve
        return ch.offset + ch.scale * _driver_count(ch, u_v)


def _llround(x: float) -> int:
    """C's llround: to nearest, ties away from zero."""
    return int(math.floor(x + 0.5)) if x >= 0 else -int(math.floor(-x + 0.5))


@dataclass(frozen=True)
class InProcessRun:
    """Each step's data as its log would hold it, and how the run ended."""

    steps: dict[str, StepData]
    aborted: bool
    abort_reason: str = ""
    aborted_step: str = ""


def commission_in_process(rig: RigConfig, config: CommissioningConfig, seed: int = 1,
                          steps: tuple[str, ...] = STEPS, register_map: RegisterMap | None = None,
                          starts: dict[str, int] | None = None, caution: float = 1.0,
                          max_step_s: float = 1800.0, safe_voltage_v: float = 0.0) -> InProcessRun:
    """The programme's steps against the simulated rig, as the lockstep chain runs them (module docstring).

    ``starts``: each step's first sample (the chain's, from :func:`step_starts`); default
    :data:`DEFAULT_SCHEDULE`. A step that aborts ends the run, as it ends the chain's; its
    data up to the abort is kept.
    """
    io = ChainIO(register_map or register_map_for(rig), rig.sampling.period_s)
    sim = RigSimulator(rig, seed=seed)
    dt = rig.sampling.period_s
    seq, u_hold = 0, io.valve(safe_voltage_v)
    start, gap = DEFAULT_SCHEDULE
    out: dict[str, StepData] = {}
    for step in steps:
        if starts is not None:
            start = starts[step]
        while seq < start - 1:  # the safe voltage until the step's first sample
            _, reading = sim.advance(u_hold, dt)
            seq += 1
        runner = StepRunner(config, step, safe_voltage_v=safe_voltage_v, caution=caution)
        rows, cmds, reason = [], [], ""
        while True:
            _, reading = sim.advance(u_hold, dt)
            seq += 1
            sample = io.sample(reading, seq)
            rows.append((sample.t_s, seq, sample.y_m, sample.p_p_pa, sample.p_n_pa))
            try:
                u = runner.on_sample(sample)
            except AbortRun as error:
                reason, u = str(error), runner.safe_voltage_v
            cmds.append((seq, u))
            u_hold = io.valve(u)
            if runner.done or (seq - (start - 1)) * dt > max_step_s:
                break
        if not runner.done:
            runner.abort(f"step {step!r} did not finish within {max_step_s:.0f} s")
            reason = reason or f"step {step!r} did not finish within {max_step_s:.0f} s"
        out[step] = step_data_from_arrays(step, config, np.array(rows), np.array(cmds), runner.prog.segments,
                                          source=f"in process ({step})")
        if reason:
            return InProcessRun(out, True, reason, step)
        start = seq + gap
    return InProcessRun(out, False)


def step_starts(steps: dict[str, StepData]) -> dict[str, int]:
    """Each step's first sample: its first segment's (the probe starts on the programme's first sample)."""
    return {name: min(seg.first_seq for seg in data.segments) for name, data in steps.items() if data.segments}



def write_step_logs(steps: dict[str, StepData], out_dir, channel_prefix: str = "") -> list[Path]:
    """Each step's data as the chain's log of it: ``DIR/<step>.lcmlog`` with its setup, samples,
    commands and segments on the chain's channels, which ``identify --from-log`` reads.

    The events are stamped on the sample clock (a command 0.1 ms after its sample, before the next
    one, as a logger on the rig's host sees a lockstep chain). Returns the paths, in the steps' order.
    """
    import lcm

    from pybench.commissioning.chain import SEGMENT_CHANNEL, SETUP_CHANNEL
    from pybench.hil.lcm_link import import_lcmtypes

    types = import_lcmtypes()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for index, (name, data) in enumerate(steps.items(), start=1):
        path = out / f"{name}.lcmlog"
        path.unlink(missing_ok=True)
        log = lcm.EventLog(str(path), "w")
        setup = types.commission_setup_t()
        t0 = int(round(data.t_s[0] * 1e6)) if data.t_s.size else 0
        setup.utime, setup.seq, setup.step = t0, index, name
        setup.commissioning_toml, setup.source_path = data.config.text, data.config.source
        log.write_event(t0, channel_prefix + SETUP_CHANNEL, setup.encode())
        ends = {}
        for k, seg in enumerate(data.segments, start=1):
            ends.setdefault(seg.last_seq, []).append((k, seg))
        for i in range(data.seq.size):
            utime = int(round(data.t_s[i] * 1e6))
            s = types.sensor_t()
            s.utime, s.seq = utime, int(data.seq[i])
            s.position_m, s.velocity_m_s = float(data.y_m[i]), math.nan
            s.pressure_p_pa, s.pressure_n_pa = float(data.p_p_pa[i]), float(data.p_n_pa[i])
            log.write_event(utime, channel_prefix + "AMSMC_SENSOR", s.encode())
            if math.isfinite(data.u_v[i]):
                c = types.command_t()
                c.utime, c.seq, c.instance_id = utime, int(data.seq[i]), 1
                c.sensor_seq, c.sensor_utime, c.u_v, c.state = int(data.seq[i]), utime, float(data.u_v[i]), 1
                log.write_event(utime + 100, channel_prefix + "AMSMC_COMMAND", c.encode())
            for k, seg in ends.get(int(data.seq[i]), ()):
                m = types.commission_segment_t()
                m.utime, m.seq, m.step, m.kind = utime + 200, k, seg.step, seg.kind
                m.first_sensor_seq, m.last_sensor_seq = seg.first_seq, seg.last_seq
                m.first_sensor_utime = int(round(seg.first_t_s * 1e6))
                m.last_sensor_utime = int(round(seg.last_t_s * 1e6))
                m.u_v, m.end_stop, m.velocity_m_s = seg.u_v, seg.end_stop, seg.velocity_m_per_s
                m.ended_by, m.detail = seg.ended_by, seg.detail
                log.write_event(utime + 200, channel_prefix + SEGMENT_CHANNEL, m.encode())
        log.close()
        paths.append(path)
    return paths
