"""The virtual rig: the simulated rig behind a Modbus/TCP remote I/O module.

``amsmc-hwio`` (the C++ hardware I/O driver) talks Modbus/TCP to a remote I/O
module wired to the real rig. The virtual rig is that module with the
simulated rig (:class:`pybench.rig.simulator.RigSimulator`) behind it, running in
real time, so that the driver, and the controller behind it, can be tested
end to end without hardware (``python -m pybench virtual-rig``).

Register map (the contract; ``config/hwio_virtual_rig.toml``, the file the
driver reads too). Every channel converts as::

    engineering value = offset + scale * count           (count: unsigned 16 bits)
    count = clamp(round_half_up((value - offset) / scale), 0, 65535)

* Input registers (function 0x04): position (m), pressure P and pressure N
  (Pa abs), registers 0, 1, 2 on the reference map. The driver reads the
  three in one transaction; the virtual rig always serves a consistent triple
  (the readings of one sample instant).
* Holding register (functions 0x03 / 0x06 / 0x10): the valve voltage (V),
  register 0; count 32768 is 0 V exactly. It holds the count of 0 V after
  every :meth:`VirtualRig.start`, as a remote I/O module's analog output does
  at power-up.

Timing assumptions of the loop (:class:`VirtualRig`):

1. A loop thread wakes on absolute deadlines ``t0 + k T`` (``time.perf_counter``
   and ``time.sleep``; T is the rig's ``[sampling] period_s``, 1 ms).
2. At deadline k it integrates the period that has just ended with the valve
   voltage held at that instant (zero-order hold: the newest write wins) and
   publishes the readings taken at its end (simulated time k T), like a
   sample-and-hold ADC that converts once per period.
3. A period is *late* when its readings are published after the next
   deadline. The loop then catches up without sleeping, so that simulated
   time keeps up with wall time; when it is more than ``MAX_CATCH_UP_PERIODS``
   behind (a stall: the process was stopped, the machine swapped), it drops
   the missed deadlines instead, counts them as *skipped*, and simulated time
   falls behind wall time by that much.
4. With ``lockstep=True`` (``--lockstep``) there is no loop thread and no wall
   clock: each input read integrates one period with the valve voltage held
   then and serves the readings at its end, like a module that samples on
   request. The driver's ``sampling.clock = "lockstep"`` pairs with it, so that
   the whole chain runs on simulation time whatever the machine's load (no
   period is ever late or skipped).
5. With ``read_latency_s`` > 0 (``--read-latency``) every input read is answered
   that long after it arrives (at least; asyncio's sleep), with the readings
   current when the answer leaves: a slow module, or a busy network, as some
   users' rigs have. The valve write is not delayed.
6. Simulated time pauses while the virtual rig is stopped; :meth:`~VirtualRig.start`
   continues from the state it stopped in (an I/O module restart, not a new
   rig). Counters are cumulative over the object's life.

Concurrency. The Modbus server (pymodbus, asyncio) runs in a thread of its
own, the loop in another. pymodbus 3.16 keeps the registers inside its
datastore and gives no lock or ``setValues`` to another thread; instead it
calls an access hook (``SimDevice(action=...)``) inside its event loop just
before it serves each request, and serves the registers right after the hook
returns, with no ``await`` in between. The hook copies the latest published
triple into the input registers under the loop's lock, and takes the valve
count from a write, so a read can never mix readings of two samples and the
loop thread never touches pymodbus's data. The old ``ModbusServerContext`` /
``ModbusDeviceContext`` / ``ModbusSequentialDataBlock`` datastore still exists
in 3.16 but is deprecated (removed in v4) and offers no such hook.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import statistics
import sys
import threading
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pybench.rig.rig_config import RigConfig, load_rig_config
from pybench.rig.simulator import RigSimulator

__all__ = [
    "CHANNELS",
    "INPUT_CHANNELS",
    "MAX_CATCH_UP_PERIODS",
    "RegisterChannel",
    "RegisterMap",
    "TransactionBenchResult",
    "VirtualRig",
    "VirtualRigStats",
    "add_virtual_rig_arguments",
    "load_register_map",
    "main",
    "modbus_transaction_bench",
    "register_map_from_dict",
    "virtual_rig_main",
]

INPUT_CHANNELS = ("position", "pressure_p", "pressure_n")
"""Input-register channels, in the order the driver reads them."""
CHANNELS = (*INPUT_CHANNELS, "valve")
"""Every channel of the map: the three inputs and the valve output."""
COUNT_MAX = 65535
"""Largest unsigned 16-bit register value."""
MAX_CATCH_UP_PERIODS = 100
"""Periods the loop catches up without sleeping before it skips instead (0.1 s at 1 ms)."""

_REPO = Path(__file__).resolve().parents[2]
_STOP_TIMEOUT_S = 5.0  # s: how long stop() waits for each thread before it reports a hang
_SETTLE_ITERATIONS = 1000  # loop turns stop() waits at most for accepted connections to be set up
_START_TIMEOUT_S = 10.0  # s: how long start() waits for the server to listen
_FC_READ_INPUT = 4
_FC_WRITES = (6, 16, 22, 23)  # functions whose request carries holding-register values


def _sets_up_a_connection(task: asyncio.Task) -> bool:
    """Whether an asyncio task is the one that builds the transport of an accepted socket."""
    return getattr(task.get_coro(), "__qualname__", "").endswith("_accept_connection2")


# ---------------------------------------------------------------------------
# Register map
# ---------------------------------------------------------------------------
def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class RegisterChannel:
    """One analog channel of the remote I/O: a register and its linear scaling.

    ``value = offset + scale * count``, count an unsigned 16-bit integer.

    Parameters
    ----------
    key : str
        Where the channel lives in the TOML file (``"inputs.position"``), used in
        error messages.
    register : int
        Register address, 0..65535.
    scale : float
        Engineering units per count (m, Pa or V per count), finite and > 0.
    offset : float
        Engineering value of count 0 (m, Pa or V), finite.

    Raises
    ------
    ValueError
        On a bad register, scale or offset, naming the key and the value.
    """

    key: str
    register: int
    scale: float
    offset: float

    def __post_init__(self) -> None:
        if not (_is_int(self.register) and 0 <= self.register <= COUNT_MAX):
            raise ValueError(f"{self.key}.register must be an integer in 0..{COUNT_MAX}, got {self.register!r}")
        if not (_is_real(self.scale) and math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"{self.key}.scale must be finite and > 0, got {self.scale!r}")
        if not (_is_real(self.offset) and math.isfinite(self.offset)):
            raise ValueError(f"{self.key}.offset must be finite, got {self.offset!r}")
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "offset", float(self.offset))

    def to_count(self, value: float) -> int:
        """The register count of an engineering value: nearest count, clamped to 0..65535.

        Halves round up (``floor(x + 1/2)``), as C's ``lround`` does on the
        non-negative counts that survive the clamp. +-inf clamp to the ends.

        Raises
        ------
        ValueError
            On NaN, which has no nearest count.
        """
        x = (value - self.offset) / self.scale
        if x != x:
            raise ValueError(f"{self.key}: cannot convert {value!r} to a count")
        if x <= 0.0:
            return 0
        if x >= COUNT_MAX:
            return COUNT_MAX
        return int(math.floor(x + 0.5))

    def from_count(self, count: int) -> float:
        """The engineering value of a register count (0..65535).

        Raises
        ------
        ValueError
            On a count that is not an integer in 0..65535.
        """
        if not (_is_int(count) and 0 <= count <= COUNT_MAX):
            raise ValueError(f"{self.key}: count must be an integer in 0..{COUNT_MAX}, got {count!r}")
        return self.offset + self.scale * count


@dataclass(frozen=True)
class RegisterMap:
    """The remote I/O's register map: three input channels, the valve output, the unit id.

    Attributes
    ----------
    position, pressure_p, pressure_n : RegisterChannel
        Input registers (function 0x04): position (m), chamber pressures (Pa abs).
    valve : RegisterChannel
        Holding register (functions 0x03/0x06/0x10): valve voltage (V).
    unit_id : int
        Modbus unit (slave) id the module answers, 0..255 (``[modbus] unit_id``).
    first_register : int or None
        ``[inputs] first_register`` if the file gives it: where the driver's one
        read of the inputs starts; it must be the lowest input register.

    Raises
    ------
    ValueError
        When two inputs share a register, on a bad unit id or first register,
        naming the key.
    """

    position: RegisterChannel
    pressure_p: RegisterChannel
    pressure_n: RegisterChannel
    valve: RegisterChannel
    unit_id: int = 1
    first_register: int | None = None

    def __post_init__(self) -> None:
        seen: dict[int, str] = {}
        for name in INPUT_CHANNELS:
            ch = self.channel(name)
            if ch.register in seen:
                raise ValueError(f"{ch.key}.register must differ from {seen[ch.register]}.register, "
                                 f"both are {ch.register}")
            seen[ch.register] = ch.key
        if not (_is_int(self.unit_id) and 0 <= self.unit_id <= 255):
            raise ValueError(f"modbus.unit_id must be an integer in 0..255, got {self.unit_id!r}")
        if self.first_register is not None and self.first_register != min(seen):
            raise ValueError(f"inputs.first_register must be the lowest input register ({min(seen)}), "
                             f"got {self.first_register!r}")

    def channel(self, name: str) -> RegisterChannel:
        """The channel called ``name`` (one of :data:`CHANNELS`)."""
        if name not in CHANNELS:
            raise ValueError(f"channel must be one of {CHANNELS}, got {name!r}")
        return getattr(self, name)

    def to_count(self, value: float, channel: str) -> int:
        """Engineering value -> register count of ``channel`` (see :meth:`RegisterChannel.to_count`)."""
        return self.channel(channel).to_count(value)

    def from_count(self, count: int, channel: str) -> float:
        """Register count -> engineering value of ``channel`` (see :meth:`RegisterChannel.from_count`)."""
        return self.channel(channel).from_count(count)

    @property
    def input_span(self) -> tuple[int, int]:
        """(first, count): the input registers as one read covering all three."""
        regs = [self.channel(n).register for n in INPUT_CHANNELS]
        return min(regs), max(regs) - min(regs) + 1


def _channel_from_table(key: str, table: Any) -> RegisterChannel:
    if not isinstance(table, Mapping):
        raise ValueError(f"{key} must be a table {{ register, scale, offset }}, got {table!r}")
    unknown = sorted(set(table) - {"register", "scale", "offset"})
    if unknown:
        raise ValueError(f"{key}.{unknown[0]} is not a known key (register, scale, offset)")
    for field in ("register", "scale", "offset"):
        if field not in table:
            raise ValueError(f"{key}.{field} is missing")
    return RegisterChannel(key, table["register"], table["scale"], table["offset"])


def _table(document: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    table = document.get(key)
    if not isinstance(table, Mapping):
        raise ValueError(f"[{key}] table is missing")
    return table


def register_map_from_dict(document: Mapping[str, Any]) -> RegisterMap:
    """Build a :class:`RegisterMap` from a parsed driver configuration (see :func:`load_register_map`)."""
    inputs, output = _table(document, "inputs"), _table(document, "output")
    modbus = document.get("modbus", {})
    channels = {name: _channel_from_table(f"inputs.{name}", inputs.get(name)) for name in INPUT_CHANNELS}
    channels["valve"] = _channel_from_table("output.valve", output.get("valve"))
    first = inputs.get("first_register")
    if first is not None and not _is_int(first):
        raise ValueError(f"inputs.first_register must be an integer, got {first!r}")
    return RegisterMap(**channels, unit_id=modbus.get("unit_id", 1), first_register=first)


def load_register_map(path: str | Path) -> RegisterMap:
    """Load the register map from the driver's TOML file (``config/hwio_virtual_rig.toml``).

    Reads ``[inputs]`` (position, pressure_p, pressure_n, first_register),
    ``[output]`` (valve) and ``[modbus] unit_id``; the driver's other tables are
    not the map's business.

    Raises
    ------
    ValueError
        On a missing table or key, an unknown key in a channel table, or a bad
        value, naming the key (``"inputs.position.scale must be finite and > 0,
        got -1.0"``).
    """
    with open(path, "rb") as f:
        return register_map_from_dict(tomllib.load(f))


def _endpoint_from_file(path: str | Path) -> tuple[str, int]:
    """``[modbus] host, port`` of the driver file (defaults 127.0.0.1, 1502)."""
    with open(path, "rb") as f:
        modbus = tomllib.load(f).get("modbus", {})
    return str(modbus.get("host", "127.0.0.1")), int(modbus.get("port", 1502))


# ---------------------------------------------------------------------------
# The virtual rig
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class VirtualRigStats:
    """A snapshot of the virtual rig's counters (cumulative since construction).

    Attributes
    ----------
    periods : int
        Periods integrated (simulated time is ``periods * period_s``).
    late_periods : int
        Periods whose readings were published after the next deadline.
    skipped_periods : int
        Deadlines dropped after a stall of more than ``MAX_CATCH_UP_PERIODS``.
    reads_served : int
        Input-register reads (function 0x04) served.
    writes_received : int
        Writes of the valve register received.
    last_u_v : float
        Valve voltage held now, V (0 before the first write after a start).
    last_read_period : int
        Period index of the readings the latest input read served (-1: none
        yet); index k holds the readings after k periods.
    sim_time_s : float
        Simulated time of the published readings, s.
    """

    periods: int
    late_periods: int
    skipped_periods: int
    reads_served: int
    writes_received: int
    last_u_v: float
    last_read_period: int
    sim_time_s: float


class VirtualRig:
    """The simulated rig served as a Modbus/TCP remote I/O module, in real time.

    See the module docstring for the register map and the timing assumptions.

    Parameters
    ----------
    rig : RigConfig
        The simulated rig; its ``[sampling] period_s`` is the loop period.
    register_map : RegisterMap
        The register map (:func:`load_register_map`).
    host : str
        Address to listen on (default ``"127.0.0.1"``).
    port : int
        TCP port; 0 picks a free one (read :attr:`port` after :meth:`start`;
        later starts reuse it).
    seed : int, optional
        Sensor noise seed; default the rig's ``[simulator] noise_seed``.
    lockstep : bool
        Integrate one period per input read instead of on the wall clock
        (timing assumption 4 of the module docstring).

    Raises
    ------
    ValueError
        On a port outside 0..65535.

    Notes
    -----
    Usage: ``with VirtualRig(rig, regmap, port=0) as vr: ...`` or
    :meth:`start` / :meth:`stop`; :meth:`serve_forever` blocks until
    :meth:`request_stop` (safe in a signal handler) or a duration. Not
    re-entrant: start and stop from one thread.
    """

    def __init__(self, rig: RigConfig, register_map: RegisterMap, host: str = "127.0.0.1", port: int = 0,
                 seed: int | None = None, lockstep: bool = False, read_latency_s: float = 0.0) -> None:
        if not (_is_int(port) and 0 <= port <= COUNT_MAX):
            raise ValueError(f"port must be an integer in 0..65535, got {port!r}")
        if not (_is_real(read_latency_s) and 0.0 <= read_latency_s <= 1.0):
            raise ValueError(f"read_latency_s must be in [0, 1] s, got {read_latency_s!r}")
        self.read_latency_s = float(read_latency_s)
        self.rig = rig
        self.register_map = register_map
        self.host = host
        self.port = port
        self.period_s = rig.sampling.period_s
        self.lockstep = bool(lockstep)
        self._sim = RigSimulator(rig, seed=seed)
        # Compile the plant step now, on a throwaway copy: on a cold kernel cache the
        # first advance() takes tens of seconds, which inside the real-time loop would
        # starve the driver's reads (it reports its link down) right after "listening".
        RigSimulator(rig, seed=seed).advance(0.0, self.period_s)
        self._lock = threading.Lock()
        m = register_map
        self._input_channels = tuple(m.channel(n) for n in INPUT_CHANNELS)
        self._safe_count = m.valve.to_count(0.0)
        self._u_v = m.valve.from_count(self._safe_count)
        self._input_counts = self._encode(self._sim.sample)
        self._published_t_s = self._sim.sample.t_s
        self._periods = 0
        self._late = 0
        self._skipped = 0
        self._reads = 0
        self._writes = 0
        self._last_read_period = -1
        self._stop_requested = False
        self._loop_stop = threading.Event()
        self._loop_thread: threading.Thread | None = None
        self._server_thread: threading.Thread | None = None
        self._aio_loop: asyncio.AbstractEventLoop | None = None
        self._aio_stop: asyncio.Event | None = None
        self._server_error: BaseException | None = None
        self.loop_error: BaseException | None = None
        """The exception that ended the loop thread, if one did (``serve_forever`` re-raises it)."""

    # -- counters ---------------------------------------------------------------
    def stats(self) -> VirtualRigStats:
        """A consistent snapshot of the counters (thread-safe)."""
        with self._lock:
            return VirtualRigStats(self._periods, self._late, self._skipped, self._reads, self._writes,
                                   self._u_v, self._last_read_period, self._published_t_s)

    @property
    def running(self) -> bool:
        """Whether the server and the loop are running."""
        return self._server_thread is not None

    def threads(self) -> tuple[threading.Thread, ...]:
        """The threads this rig started and has not joined yet (empty when stopped)."""
        return tuple(t for t in (self._server_thread, self._loop_thread) if t is not None)

    # -- start / stop -------------------------------------------------------------
    def start(self) -> None:
        """Listen on ``host:port`` and start the real-time loop; returns once connections are accepted.

        The valve register holds the count of 0 V again and the valve input is
        0 V (an I/O module restart); the simulated rig continues where it was.

        Raises
        ------
        RuntimeError
            If already running.
        OSError
            If the server cannot listen (port in use, bad address).
        """
        if self.running:
            raise RuntimeError("virtual rig is already running")
        with self._lock:
            self._u_v = self.register_map.valve.from_count(self._safe_count)
        self._server_error = None
        ready = threading.Event()
        self._server_thread = threading.Thread(target=self._server_main, args=(ready,),
                                               name="virtual-rig-modbus", daemon=True)
        self._server_thread.start()
        if not ready.wait(_START_TIMEOUT_S):
            self._server_error = TimeoutError(f"virtual rig: no listener after {_START_TIMEOUT_S} s")
        if self._server_error is not None:
            error = self._server_error
            self._stop_server()
            raise error
        self.loop_error = None
        if self.lockstep:
            return
        self._loop_stop.clear()
        self._loop_thread = threading.Thread(target=self._loop_main, name="virtual-rig-loop", daemon=True)
        self._loop_thread.start()

    def stop(self) -> None:
        """Stop the loop and the server, close every socket, join both threads (idempotent).

        Raises
        ------
        RuntimeError
            If a thread does not end within 5 s.
        """
        if self._loop_thread is not None:
            self._loop_stop.set()
            self._loop_thread.join(_STOP_TIMEOUT_S)
            if self._loop_thread.is_alive():
                raise RuntimeError("virtual rig: the loop thread did not stop")
            self._loop_thread = None
        self._stop_server()

    def request_stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler: sets a flag only)."""
        self._stop_requested = True

    def serve_forever(self, duration_s: float | None = None) -> VirtualRigStats:
        """Run (starting if needed) until :meth:`request_stop`, ``duration_s`` of wall time or a loop failure.

        Parameters
        ----------
        duration_s : float, optional
            Wall time to serve, s (> 0); default: until :meth:`request_stop`.

        Returns
        -------
        VirtualRigStats
            The counters after the stop.

        Raises
        ------
        ValueError
            On a bad duration.
        Exception
            Whatever ended the loop thread (:attr:`loop_error`).
        """
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be finite and > 0, got {duration_s!r}")
        if not self.running:
            self.start()
        end = math.inf if duration_s is None else time.monotonic() + duration_s
        try:
            # Poll a plain flag: a signal handler may set it at any bytecode, where
            # taking a lock (Event.set) could deadlock against this thread.
            while not self._stop_requested and self.loop_error is None:
                left = end - time.monotonic()
                if left <= 0:
                    break
                time.sleep(min(0.05, left))
        finally:
            self._stop_requested = False
            self.stop()
        if self.loop_error is not None:
            raise self.loop_error
        return self.stats()

    def __enter__(self) -> VirtualRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the real-time loop -------------------------------------------------------
    def _encode(self, sample) -> tuple[int, int, int]:
        pos, pp, pn = self._input_channels
        return pos.to_count(sample.position_m), pp.to_count(sample.pressure_p_pa), pn.to_count(sample.pressure_n_pa)

    def _loop_main(self) -> None:
        period, stop = self.period_s, self._loop_stop
        perf, sleep = time.perf_counter, time.sleep
        deadline = perf() + period
        try:
            while not stop.is_set():
                left = deadline - perf()
                if left > 0:
                    sleep(left)
                deadline += period
                deadline += self._advance_one_period(deadline) * period
        except BaseException as error:  # noqa: BLE001 - reported through loop_error / serve_forever
            self.loop_error = error

    def _advance_one_period(self, deadline: float | None = None) -> int:
        """Integrate one period with the held voltage and publish its readings.

        The real-time loop passes the next ``deadline`` (``time.perf_counter``):
        the period counts as late when its readings come after it, and when more
        than ``MAX_CATCH_UP_PERIODS`` behind the missed deadlines are skipped.
        Returns the periods skipped (0 in lockstep, which passes no deadline).
        """
        with self._lock:
            u = self._u_v
        _, sample = self._sim.advance(u, self.period_s)
        counts = self._encode(sample)
        late, skipped = False, 0
        if deadline is not None:
            now = time.perf_counter()
            late = now > deadline
            behind = int((now - deadline) / self.period_s) if late else 0
            skipped = behind if behind > MAX_CATCH_UP_PERIODS else 0
        with self._lock:
            self._input_counts = counts
            self._published_t_s = sample.t_s
            self._periods += 1
            self._late += late
            self._skipped += skipped
        return skipped

    # -- the Modbus server (its own thread and asyncio loop) ------------------------
    async def _on_access(self, function_code: int, start_address: int, address: int, count: int,
                         registers: list[int], set_values: list[int] | list[bool] | None) -> None:
        """pymodbus's access hook, called in the server's loop right before a request is served."""
        if function_code == _FC_READ_INPUT:
            if self.read_latency_s > 0.0:
                await asyncio.sleep(self.read_latency_s)
            if self.lockstep:
                self._advance_one_period()
            with self._lock:
                counts = self._input_counts
                self._reads += 1
                self._last_read_period = self._periods
            for channel, value in zip(self._input_channels, counts):
                registers[channel.register - start_address] = value
        elif set_values is not None and function_code in _FC_WRITES:
            valve = self.register_map.valve
            if address <= valve.register < address + len(set_values):
                u = valve.from_count(int(set_values[valve.register - address]))
                with self._lock:
                    self._u_v = u
                    self._writes += 1
        return None

    def _device(self):
        from pymodbus.simulator import DataType, SimData, SimDevice

        m = self.register_map
        first, n = m.input_span
        # An analog module has no coils and no discrete inputs, but pymodbus needs a
        # bit block of each: 16 that always read False.
        coils = [SimData(0, values=[False] * 16, datatype=DataType.BITS)]
        discrete = [SimData(0, values=[False] * 16, datatype=DataType.BITS)]
        holding = [SimData(m.valve.register, values=self._safe_count, datatype=DataType.REGISTERS)]
        inputs = [SimData(first, count=n, values=0, datatype=DataType.REGISTERS, readonly=True)]
        return SimDevice(m.unit_id, simdata=(coils, discrete, holding, inputs), action=self._on_access)

    def _server_main(self, ready: threading.Event) -> None:
        try:
            asyncio.run(self._serve(ready))
        except BaseException as error:  # noqa: BLE001 - handed to start()
            if not ready.is_set():
                self._server_error = error
        finally:
            ready.set()

    async def _serve(self, ready: threading.Event) -> None:
        from pymodbus.server import ModbusTcpServer

        self._aio_loop = asyncio.get_running_loop()
        self._aio_stop = asyncio.Event()
        server = ModbusTcpServer(self._device(), address=(self.host, self.port))
        try:
            try:
                await server.serve_forever(background=True)
            except RuntimeError as error:  # pymodbus logs the OSError and raises this
                raise OSError(f"virtual rig: cannot listen on {self.host}:{self.port}") from error
            self.port = server.transport.sockets[0].getsockname()[1]
            ready.set()
            await self._aio_stop.wait()
        finally:
            await self._settle_accepts()
            await server.shutdown()  # closes the listener and every client connection
            for _ in range(3):  # let the transports run their connection_lost (which closes the sockets)
                await asyncio.sleep(0)
            if type(server).active_server is server:  # pymodbus's global handle to "the" server
                type(server).active_server = None

    @staticmethod
    async def _settle_accepts() -> None:
        """Let the connections asyncio has accepted but not yet set up finish setting up.

        asyncio accepts a socket in a reader callback and builds its transport in a
        task a loop iteration later. If the listener closes in between (pymodbus's
        ``shutdown()``), Python 3.11's transport constructor fails on the closed
        server (``Server._attach`` asserts it is open), the error is swallowed,
        and the accepted socket stays open, served by no one, until the garbage
        collector happens to reach it: the client hangs instead of seeing the
        connection close. So stop waits until no such task is pending and then
        closes the listener within the same loop iteration; closing removes the
        listener's reader and cancels an accept already queued, so nothing can be
        accepted after the check. The bound only matters if clients connect
        faster than the loop turns.
        """
        this = asyncio.current_task()
        for _ in range(_SETTLE_ITERATIONS):
            if not any(_sets_up_a_connection(t) for t in asyncio.all_tasks() if t is not this):
                return
            await asyncio.sleep(0)

    def _stop_server(self) -> None:
        thread = self._server_thread
        if thread is None:
            return
        loop, stop = self._aio_loop, self._aio_stop
        if loop is not None and stop is not None:
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:  # the loop has already closed (the server failed to start)
                pass
        thread.join(_STOP_TIMEOUT_S)
        if thread.is_alive():
            raise RuntimeError("virtual rig: the Modbus server thread did not stop")
        self._server_thread = None
        self._aio_loop = self._aio_stop = None


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------
def add_virtual_rig_arguments(p: argparse.ArgumentParser) -> None:
    """The ``virtual-rig`` options (the same lines as in :mod:`pybench.cli`)."""
    p.add_argument("--rig", required=True, help="rig TOML file, e.g. config/reference_rig.toml")
    p.add_argument("--io", required=True,
                   help="driver TOML file with the register map, e.g. config/hwio_virtual_rig.toml")
    p.add_argument("--host", default=None, help="address to listen on (default: [modbus] host of --io)")
    p.add_argument("--port", type=int, default=None,
                   help="TCP port (default: [modbus] port of --io; 0: any free port, printed)")
    p.add_argument("--seed", type=int, default=None,
                   help="sensor noise seed (default: the rig's [simulator] noise_seed)")
    p.add_argument("--lockstep", action="store_true",
                   help="integrate one period per input read instead of on the wall clock (pair it with the "
                        "driver's sampling.clock = \"lockstep\")")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S s of wall time (default: until SIGINT/SIGTERM)")
    p.add_argument("--read-latency", type=float, default=0.0, metavar="S",
                   help="answer every input read S s after it arrives, like a slow module (default: 0)")


def virtual_rig_main(args: argparse.Namespace) -> int:
    """``python -m pybench virtual-rig``: serve the simulated rig until SIGINT/SIGTERM or ``--duration``.

    Prints ``virtual-rig: listening on HOST:PORT`` (flushed) once connections
    are accepted, and a summary line on exit.

    Returns
    -------
    int
        0 after a stop by signal or duration, 1 if the loop failed, 2 on bad
        arguments or when the port cannot be opened.
    """
    try:
        rig = load_rig_config(args.rig)
        register_map = load_register_map(args.io)
        default_host, default_port = _endpoint_from_file(args.io)
        host = default_host if args.host is None else args.host
        port = default_port if args.port is None else args.port
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration must be > 0, got {args.duration!r}")
        vr = VirtualRig(rig, register_map, host=host, port=port, seed=args.seed, lockstep=args.lockstep,
                        read_latency_s=args.read_latency)
    except (OSError, ValueError) as error:
        print(f"virtual-rig: {error}", file=sys.stderr, flush=True)
        return 2

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, lambda *_: vr.request_stop())
    status = 0
    try:
        try:
            vr.start()
        except OSError as error:
            print(f"virtual-rig: {error}", file=sys.stderr, flush=True)
            return 2
        mode = " (lockstep: one period per input read)" if vr.lockstep else ""
        print(f"virtual-rig: listening on {vr.host}:{vr.port}{mode}", flush=True)
        try:
            vr.serve_forever(args.duration)
        except Exception as error:  # noqa: BLE001 - the loop's failure, reported as the exit status
            print(f"virtual-rig: loop failed: {error!r}", file=sys.stderr, flush=True)
            status = 1
    finally:
        vr.stop()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    s = vr.stats()
    print(f"virtual-rig: stopped after {s.periods} periods ({s.sim_time_s:.3f} s simulated), "
          f"{s.late_periods} late, {s.skipped_periods} skipped, {s.reads_served} reads served, "
          f"{s.writes_received} writes received, last u {s.last_u_v:+.4f} V", flush=True)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pybench.hil.virtual_rig``: the same as ``python -m pybench virtual-rig``."""
    parser = argparse.ArgumentParser(prog="python -m pybench.hil.virtual_rig",
                                     description="Serve the simulated rig as a Modbus/TCP remote I/O module.")
    add_virtual_rig_arguments(parser)
    return virtual_rig_main(parser.parse_args(argv))


# ---------------------------------------------------------------------------
# Benchmark
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class TransactionBenchResult:
    """Latency of one ``read_input_registers(first, 3)`` transaction over loopback.

    Attributes
    ----------
    n : int
        Timed transactions.
    median_us, p99_us, max_us : float
        Median, 99th percentile and worst latency, us.
    late_periods : int
        Late periods of the virtual rig's loop during the benchmark.
    """

    n: int
    median_us: float
    p99_us: float
    max_us: float
    late_periods: int


def modbus_transaction_bench(n: int = 2000, warmup: int = 200, rig: RigConfig | None = None,
                             register_map: RegisterMap | None = None) -> TransactionBenchResult:
    """Time the driver's input transaction with pymodbus's synchronous client against a running virtual rig.

    Starts a :class:`VirtualRig` on a free loopback port (in this process: its
    server and loop threads share the GIL with the client, so this is an upper
    bound of what a C++ client sees), connects a ``ModbusTcpClient``, runs
    ``warmup`` untimed transactions, then times ``n`` with ``perf_counter_ns``.
    Prints ``bench: python_client_modbus_transaction_median <v> us`` and the p99.

    Parameters
    ----------
    n : int
        Timed transactions (>= 100, so that the p99 means something).
    warmup : int
        Untimed transactions first (>= 0).
    rig, register_map : optional
        Default: ``config/reference_rig.toml`` and ``config/hwio_virtual_rig.toml``
        of this checkout.

    Raises
    ------
    ValueError
        On a bad n or warmup.
    RuntimeError
        If a transaction fails.
    """
    if not (_is_int(n) and n >= 100):
        raise ValueError(f"n must be an integer >= 100, got {n!r}")
    if not (_is_int(warmup) and warmup >= 0):
        raise ValueError(f"warmup must be an integer >= 0, got {warmup!r}")
    from pymodbus.client import ModbusTcpClient

    rig = load_rig_config(_REPO / "config" / "reference_rig.toml") if rig is None else rig
    register_map = load_register_map(_REPO / "config" / "hwio_virtual_rig.toml") if register_map is None \
        else register_map
    first, count = register_map.input_span
    latencies_ns = []
    with VirtualRig(rig, register_map, host="127.0.0.1", port=0) as vr:
        client = ModbusTcpClient("127.0.0.1", port=vr.port, timeout=1.0, retries=0)
        try:
            if not client.connect():
                raise RuntimeError(f"cannot connect to the virtual rig on port {vr.port}")
            late0 = vr.stats().late_periods
            perf_ns = time.perf_counter_ns
            for i in range(warmup + n):
                t0 = perf_ns()
                reply = client.read_input_registers(first, count=count, device_id=register_map.unit_id)
                t1 = perf_ns()
                if reply.isError() or len(reply.registers) != count:
                    raise RuntimeError(f"transaction {i} failed: {reply}")
                if i >= warmup:
                    latencies_ns.append(t1 - t0)
            late = vr.stats().late_periods - late0
        finally:
            client.close()
    latencies_us = sorted(x / 1e3 for x in latencies_ns)
    result = TransactionBenchResult(n=n, median_us=statistics.median(latencies_us),
                                    p99_us=latencies_us[min(n - 1, math.ceil(0.99 * n) - 1)],
                                    max_us=latencies_us[-1], late_periods=late)
    print(f"modbus: {n} read_input_registers({first}, {count}) transactions, pymodbus {_pymodbus_version()} "
          f"sync client, in-process server; max {result.max_us:.0f} us, {late} late rig periods meanwhile")
    print(f"bench: python_client_modbus_transaction_median {result.median_us:.1f} us")
    print(f"bench: python_client_modbus_transaction_p99 {result.p99_us:.1f} us", flush=True)
    return result


def _pymodbus_version() -> str:
    import pymodbus

    return pymodbus.__version__


if __name__ == "__main__":
    sys.exit(main())
