"""Sensor models of the simulated rig: noise, 16-bit quantization and delay.

Each of the four channels (position, velocity, pressure P, pressure N) turns a
true value x into a reading in the same unit, in this order:

1. analog noise: ``x + sigma n`` with n standard normal, drawn from a seeded
   ``numpy.random.Generator`` (same seed, same readings);
2. ADC: ``code = floor((x - lo) / lsb + 1/2)`` clipped to ``[0, 2^bits - 1]``,
   reading ``lo + code lsb`` with ``lsb = (hi - lo) / 2^bits`` (round to the
   nearest LSB, clip to the range; the top code reads ``hi - lsb``, as on a
   real ADC);
3. delay: the reading returned with sample k is the one taken at sample
   k - d (d whole samples, per channel); before the first d samples the first
   reading is repeated.

The velocity channel is optional: the simulator feeds it with the output of an
analog differentiator of the true position, ``s / (tau s + 1)``, integrated with
the plant; when disabled its reading is NaN (its noise draws are still made,
so enabling it does not change the other channels' noise).

The per-sample work runs inside the simulator's compiled step
(:func:`measure_channels`); :class:`SensorChannel` also offers the same
quantization on arrays for tests and offline use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from pybench.rig.rig_config import RigConfig

__all__ = [
    "CHANNEL_NAMES",
    "NoiseStream",
    "SensorChannel",
    "measure_channels",
    "sensor_channels",
    "sensor_parameter_array",
]

#: Channel order in every per-sample vector of the simulator.
CHANNEL_NAMES = ("position_m", "velocity_m_s", "pressure_p_pa", "pressure_n_pa")
N_CHANNELS = 4
# Columns of the sensor parameter array, one row per channel.
S_LO, S_LSB, S_TOP_CODE, S_SIGMA, S_DELAY, S_ENABLED = range(6)
N_SENSOR_PARAMETERS = 6


@dataclass(frozen=True)
class SensorChannel:
    """One sensor channel: range, ADC resolution, noise and delay.

    Attributes
    ----------
    name : str
        One of ``CHANNEL_NAMES``.
    range_lo, range_hi : float
        ADC input range, in the channel's unit (m, m/s or Pa).
    bits : int
        ADC resolution.
    noise_sigma : float
        Standard deviation of the Gaussian noise, in the channel's unit.
    delay_samples : int
        Delay in whole samples.
    enabled : bool
        False: the reading is NaN.
    """

    name: str
    range_lo: float
    range_hi: float
    bits: int
    noise_sigma: float
    delay_samples: int
    enabled: bool = True

    @property
    def lsb(self) -> float:
        """Quantization step ``(hi - lo) / 2^bits``, in the channel's unit."""
        return (self.range_hi - self.range_lo) / 2.0**self.bits

    def quantize(self, value) -> np.ndarray:
        """Round ``value`` (array_like) to the nearest code and clip to the ADC range."""
        code = np.clip(np.floor((np.asarray(value, dtype=float) - self.range_lo) / self.lsb + 0.5),
                       0, 2.0**self.bits - 1)
        return self.range_lo + code * self.lsb


def sensor_channels(rig: RigConfig) -> tuple[SensorChannel, ...]:
    """The four channels of ``rig``, in ``CHANNEL_NAMES`` order."""
    s = rig.sensors
    pressure = dict(range_lo=s.pressure.range_pa[0], range_hi=s.pressure.range_pa[1], bits=s.pressure.bits,
                    noise_sigma=s.pressure.noise_sigma_pa, delay_samples=s.pressure.delay_samples)
    return (
        SensorChannel("position_m", *s.position.range_m, s.position.bits, s.position.noise_sigma_m,
                      s.position.delay_samples),
        SensorChannel("velocity_m_s", *s.velocity.range_m_per_s, s.velocity.bits,
                      s.velocity.noise_sigma_m_per_s, s.velocity.delay_samples, s.velocity.enabled),
        SensorChannel("pressure_p_pa", **pressure),
        SensorChannel("pressure_n_pa", **pressure),
    )


def sensor_parameter_array(channels: tuple[SensorChannel, ...]) -> np.ndarray:
    """The channels packed for :func:`measure_channels`: shape (4, N_SENSOR_PARAMETERS)."""
    out = np.zeros((N_CHANNELS, N_SENSOR_PARAMETERS))
    for i, c in enumerate(channels):
        out[i, S_LO] = c.range_lo
        out[i, S_LSB] = c.lsb
        out[i, S_TOP_CODE] = 2.0**c.bits - 1
        out[i, S_SIGMA] = c.noise_sigma
        out[i, S_DELAY] = c.delay_samples
        out[i, S_ENABLED] = 1.0 if c.enabled else 0.0
    return out


class NoiseStream:
    """Standard normal draws for the sensors, served in rows of 4 from blocks.

    The generator fills whole blocks, in order, so the sequence of rows depends
    only on the seed, not on how the rows are taken (one per ``advance`` or many
    per ``simulate``). The block and its cursor live in arrays owned by the
    caller (the simulator's workspace), so that compiled code can read rows
    and move the cursor itself.

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``.
    block : ndarray, shape (rows, 4)
        Buffer of the current block (filled here).
    cursor : ndarray, shape (1,)
        Number of rows of ``block`` already used (float, set to 0 here).
    """

    def __init__(self, seed: int, block: np.ndarray, cursor: np.ndarray) -> None:
        self._rng = np.random.default_rng(seed)
        self.block = block
        self.cursor = cursor
        self.refill()

    @property
    def rows_left(self) -> int:
        """Rows of the current block not used yet."""
        return self.block.shape[0] - int(self.cursor[0])

    def refill(self) -> None:
        """Draw the next block (call once the current one is used up)."""
        self.block[:] = self._rng.standard_normal(self.block.shape)
        self.cursor[0] = 0.0

    def take(self, rows: int) -> np.ndarray:
        """Copy out the next ``rows`` rows, shape (rows, 4), refilling as needed."""
        out = np.empty((rows, N_CHANNELS))
        done = 0
        while done < rows:
            if self.rows_left == 0:
                self.refill()
            start = int(self.cursor[0])
            n = min(rows - done, self.rows_left)
            out[done : done + n] = self.block[start : start + n]
            self.cursor[0] = start + n
            done += n
        return out


@njit(cache=True, error_model="numpy")
def measure_channels(true_values, noise_row, sensor_par, ring, count, out, offset):  # pragma: no cover - compiled
    """Take reading number ``count`` of the 4 channels and write the delayed readings.

    Parameters
    ----------
    true_values : tuple of 4 float
        True values in ``CHANNEL_NAMES`` order.
    noise_row : ndarray, shape (4,)
        Standard normal draws for this reading.
    sensor_par : ndarray, shape (4, N_SENSOR_PARAMETERS)
        From :func:`sensor_parameter_array`.
    ring : ndarray, shape (L + 1, 4)
        Rows 0..L-1: the last L readings (L = max delay + 1); row L: the first reading.
    count : int
        Index of this reading (0 for the first).
    out : ndarray
        ``out[offset + c]`` receives the delayed reading of channel c.
    """
    length = ring.shape[0] - 1
    slot = count % length
    for c in range(4):
        lsb = sensor_par[c, S_LSB]
        noisy = true_values[c] + sensor_par[c, S_SIGMA] * noise_row[c]
        code = math.floor((noisy - sensor_par[c, S_LO]) / lsb + 0.5)
        if code < 0.0:
            code = 0.0
        elif code > sensor_par[c, S_TOP_CODE]:
            code = sensor_par[c, S_TOP_CODE]
        reading = sensor_par[c, S_LO] + code * lsb
        ring[slot, c] = reading
        if count == 0:
            ring[length, c] = reading
    for c in range(4):
        if sensor_par[c, S_ENABLED] == 0.0:
            out[offset + c] = np.nan
            continue
        j = count - int(sensor_par[c, S_DELAY])
        out[offset + c] = ring[length, c] if j < 0 else ring[j % length, c]
