"""The simulated rig driven in sensor-paced lockstep against a controller, for
tests and the hostile-input suite: publish a sample, wait for the command
that answers it, integrate the rig over one period with that command.

Every sample field can be overridden for one step (a NaN, a clock jump, a
repeated seq), so a test states exactly what the controller receives.
"""

from __future__ import annotations

from pybench.hil.lcm_link import LockstepLink
from pybench.rig.rig_config import RigConfig
from pybench.rig.simulator import RigSimulator

__all__ = ["LockstepPlant", "T0_US"]

T0_US = 1_000_000  # utime of sample seq 0 (no sample has utime 0)


class LockstepPlant:
    """The simulated rig behind a :class:`LockstepLink`.

    Sample ``seq`` is stamped ``utime = T0_US + period_us * seq + offset_us``;
    ``offset_us`` moves the whole clock from one sample on (a clock step), and
    ``seq`` is the last seq sent (set it back to replay or to restart).

    Attributes
    ----------
    commands : list
        Every command_t that answered a sample, in order.
    """

    def __init__(self, rig: RigConfig, link: LockstepLink, seed: int = 1, period_us: int = 1000) -> None:
        self.sim = RigSimulator(rig, seed=seed)
        self.link = link
        self.period_us = int(period_us)
        self.seq = 0
        self.offset_us = 0
        self.sample = self.sim.sample
        self.commands: list = []

    def utime(self, seq: int) -> int:
        return T0_US + self.period_us * seq + self.offset_us

    def values(self) -> dict:
        """The current sample's fields, as :meth:`step` sends them."""
        s = self.sample
        return dict(position_m=s.position_m, pressure_p_pa=s.pressure_p_pa, pressure_n_pa=s.pressure_n_pa,
                    velocity_m_s=s.velocity_m_s)

    def step(self, seq: int | None = None, utime_us: int | None = None, **override):
        """Send the current sample (``seq``, ``utime_us`` and any field may be
        overridden), wait for its answer, and apply it for one period."""
        self.seq = self.seq + 1 if seq is None else int(seq)
        values = self.values()
        values.update(override)
        cmd = self.link.exchange(self.utime(self.seq) if utime_us is None else utime_us, self.seq, **values)
        self.commands.append(cmd)
        _, self.sample = self.sim.advance(cmd.u_v, 1e-6 * self.period_us)
        return cmd

    def send(self) -> None:
        """Publish the next sample and return at once (a controller on its own clock answers when it ticks)."""
        self.seq += 1
        msg = self.link.types.sensor_t()
        msg.utime, msg.seq = self.utime(self.seq), self.seq
        for name, value in self.values().items():
            setattr(msg, name, value)
        self.link.publish(self.link.channels.sensor, msg)

    def tick_step(self, timeout_s: float = 5.0) -> None:
        """Internal clock: send the next sample, wait for the first status that stepped on it,
        and apply that step's command for one period."""
        self.send()
        link = self.link
        link.pump_until(lambda: link.statuses and link.statuses[-1].sensor_seq == self.seq, timeout_s,
                        f"a step on sample {self.seq}")
        _, self.sample = self.sim.advance(link.statuses[-1].u_v, 1e-6 * self.period_us)

    def run(self, n: int) -> None:
        for _ in range(n):
            self.step()

    def run_enabled(self, before: int = 10, after: int = 10) -> "LockstepPlant":
        """``before`` samples, ENABLE, ``after`` samples: the controller is RUNNING unless it refused."""
        self.run(before)
        self.link.request(self.link.types.request_t.ENABLE)
        self.run(after)
        return self

    def last_status(self):
        """The status_t of the step that answered the last sample (status seq == command seq)."""
        return self.link.status_for(self.commands[-1])
