"""The virtual rig: the register map, Modbus/TCP serving of the running rig, stop/restart (pybench.hil.virtual_rig).

Every test that serves uses real loopback sockets on a free port. Nothing here
times anything: the rig's progress is read from its own period counter, and
the waits only guard against a hang.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from argparse import Namespace
from pathlib import Path

import pytest
from numpy.testing import assert_allclose
from pymodbus.client import ModbusTcpClient

from pybench.rig.rig_config import load_rig_config
from pybench.rig.simulator import RigSimulator
from pybench.hil.virtual_rig import (CHANNELS, INPUT_CHANNELS, RegisterMap, VirtualRig, load_register_map,
                                 modbus_transaction_bench, register_map_from_dict, virtual_rig_main,
                                 add_virtual_rig_arguments)

REPO = Path(__file__).resolve().parents[1]
RIG_FILE = REPO / "config" / "reference_rig.toml"
IO_FILE = REPO / "config" / "hwio_virtual_rig.toml"
RIG = load_rig_config(RIG_FILE)
MAP = load_register_map(IO_FILE)
with open(IO_FILE, "rb") as _f:
    IO_DOC = tomllib.load(_f)
SEED = 1
UNIT = MAP.unit_id
GUARD_S = 30.0  # s: a hang guard only (the rig not progressing at all); never a timing assertion


def free_port() -> int:
    """A TCP port that was free a moment ago (bind to port 0 and let the kernel choose)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def socket_fds() -> int:
    """Open socket file descriptors of this process."""
    n = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            n += os.readlink(f"/proc/self/fd/{fd}").startswith("socket:")
        except OSError:  # the fd of the listdir itself, gone already
            pass
    return n


def client_for(vr: VirtualRig) -> ModbusTcpClient:
    client = ModbusTcpClient("127.0.0.1", port=vr.port, timeout=2.0, retries=0)
    assert client.connect(), f"no connection to the virtual rig on port {vr.port}"
    return client


def read_inputs(client: ModbusTcpClient) -> list[int]:
    first, count = MAP.input_span
    reply = client.read_input_registers(first, count=count, device_id=UNIT)
    assert not reply.isError(), reply
    return [reply.registers[MAP.channel(name).register - first] for name in INPUT_CHANNELS]


def wait_for_period(vr: VirtualRig, k: int) -> None:
    """Block until the rig has integrated k periods (simulated time, not wall time)."""
    end = time.monotonic() + GUARD_S
    while vr.stats().periods < k:
        assert time.monotonic() < end, f"the rig stalled at period {vr.stats().periods} (waiting for {k})"
        time.sleep(0.005)


# ---------------------------------------------------------------------------
# Register map
# ---------------------------------------------------------------------------
def test_reference_map_is_the_drivers_contract():
    assert (MAP.position.register, MAP.pressure_p.register, MAP.pressure_n.register, MAP.valve.register) == (0, 1, 2, 0)
    assert (MAP.position.scale, MAP.position.offset) == (0.5 / 65536, -0.25)
    assert (MAP.pressure_p.scale, MAP.pressure_p.offset) == (7e5 / 65536, 0.0)
    assert (MAP.pressure_n.scale, MAP.pressure_n.offset) == (7e5 / 65536, 0.0)
    assert (MAP.valve.scale, MAP.valve.offset) == (20.0 / 65536, -10.0)
    assert (MAP.unit_id, MAP.first_register, MAP.input_span) == (1, 0, (0, 3))


@pytest.mark.parametrize("channel", CHANNELS)
@pytest.mark.parametrize("fraction", [0.0, 1e-6, 0.123456789, 0.5, 0.7071, 0.999])
def test_value_round_trips_within_half_a_count(channel, fraction):
    ch = MAP.channel(channel)
    value = ch.offset + fraction * 65535 * ch.scale
    back = MAP.from_count(MAP.to_count(value, channel), channel)
    # Round to nearest: at most half a count off; 1e-9 of a count covers the
    # rounding of (value - offset) / scale in floating point.
    assert abs(back - value) <= ch.scale * (0.5 + 1e-9)


@pytest.mark.parametrize(
    "channel, value, count",
    [
        ("position", -0.3, 0),        # below the 500 mm range
        ("position", 0.3, 65535),     # above it (the top count reads +0.25 m - 1 LSB)
        ("pressure_p", -1e5, 0),
        ("pressure_n", 8e5, 65535),
        ("valve", -12.0, 0),
        ("valve", 12.0, 65535),
        ("valve", math.inf, 65535),
        ("valve", -math.inf, 0),
        ("valve", 10.0, 65535),       # +10 V is one count beyond the top
    ],
)
def test_out_of_range_values_clamp_to_the_16_bit_range(channel, value, count):
    assert MAP.to_count(value, channel) == count


@pytest.mark.parametrize(
    "counts_above_offset, count",
    [(2.49, 2), (2.5, 3), (2.51, 3), (0.49, 0), (65534.6, 65535)],  # nearest; halves round up (as lround)
)
def test_to_count_rounds_to_the_nearest_count(counts_above_offset, count):
    ch = MAP.valve
    assert ch.to_count(ch.offset + counts_above_offset * ch.scale) == count


def test_count_32768_is_exactly_zero_volts():
    assert MAP.from_count(32768, "valve") == 0.0  # exactly: -10 + 32768 * 20/65536 is exact in binary
    assert MAP.to_count(0.0, "valve") == 32768


@pytest.mark.parametrize("count", [-1, 65536, 1.5, True])
def test_from_count_refuses_what_no_register_holds(count):
    with pytest.raises(ValueError, match=re.escape("output.valve: count must be an integer in 0..65535")):
        MAP.from_count(count, "valve")


def test_to_count_refuses_nan_and_unknown_channels():
    with pytest.raises(ValueError, match="inputs.position: cannot convert nan"):
        MAP.to_count(math.nan, "position")
    with pytest.raises(ValueError, match="channel must be one of"):
        MAP.to_count(0.0, "velocity")


def _set(doc: dict, path: str, value) -> None:
    *tables, key = path.split(".")
    for t in tables:
        doc = doc[t]
    if value is _DELETE:
        del doc[key]
    else:
        doc[key] = value


_DELETE = object()


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("inputs.position.scale", -1.0, "inputs.position.scale must be finite and > 0, got -1.0"),
        ("inputs.pressure_p.scale", 0.0, "inputs.pressure_p.scale must be finite and > 0, got 0.0"),
        ("inputs.pressure_n.scale", math.nan, "inputs.pressure_n.scale must be finite and > 0, got nan"),
        ("output.valve.scale", math.inf, "output.valve.scale must be finite and > 0, got inf"),
        ("output.valve.scale", "0.1", "output.valve.scale must be finite and > 0, got '0.1'"),
        ("inputs.position.offset", math.nan, "inputs.position.offset must be finite, got nan"),
        ("inputs.position.register", -1, "inputs.position.register must be an integer in 0..65535, got -1"),
        ("output.valve.register", 65536, "output.valve.register must be an integer in 0..65535, got 65536"),
        ("inputs.pressure_p.register", 1.0, "inputs.pressure_p.register must be an integer in 0..65535, got 1.0"),
        ("inputs.pressure_n.register", 0,
         "inputs.pressure_n.register must differ from inputs.position.register, both are 0"),
        ("inputs.pressure_p.register", 2,
         "inputs.pressure_n.register must differ from inputs.pressure_p.register, both are 2"),
        ("inputs.pressure_p.scale", _DELETE, "inputs.pressure_p.scale is missing"),
        ("inputs.position.scal", 1.0, "inputs.position.scal is not a known key"),
        ("inputs.first_register", 1, "inputs.first_register must be the lowest input register (0), got 1"),
        ("modbus.unit_id", 256, "modbus.unit_id must be an integer in 0..255, got 256"),
        ("output.valve", _DELETE, "output.valve must be a table"),
        ("inputs", _DELETE, "[inputs] table is missing"),
    ],
)
def test_bad_map_values_are_refused_naming_the_key(path, value, message):
    doc = copy.deepcopy(IO_DOC)
    _set(doc, path, value)
    with pytest.raises(ValueError, match=re.escape(message)):
        register_map_from_dict(doc)


def test_a_bad_map_file_is_refused_naming_the_key(tmp_path):
    text = IO_FILE.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("valve = { register = 0, scale = 3.0517578125e-04",
                                "valve = { register = 0, scale = -3.0517578125e-04"))
    assert bad.read_text() != text  # the edit took
    with pytest.raises(ValueError, match=re.escape("output.valve.scale must be finite and > 0, got -0.00030517578125")):
        load_register_map(bad)


@pytest.mark.parametrize("latency", [-0.001, 1.5, math.nan, "1ms"])
def test_a_bad_read_latency_is_refused_naming_the_value(latency):
    with pytest.raises(ValueError, match=re.escape(f"read_latency_s must be in [0, 1] s, got {latency!r}")):
        VirtualRig(RIG, MAP, port=0, read_latency_s=latency)


def test_a_well_formed_map_with_other_registers_is_accepted():
    doc = copy.deepcopy(IO_DOC)
    for name, reg in zip(INPUT_CHANNELS, (10, 12, 11)):
        doc["inputs"][name]["register"] = reg
    doc["inputs"]["first_register"] = 10
    assert register_map_from_dict(doc).input_span == (10, 3)
    assert isinstance(register_map_from_dict(doc), RegisterMap)


# ---------------------------------------------------------------------------
# Serving the running rig
# ---------------------------------------------------------------------------
def test_input_registers_decode_to_the_simulators_readings_as_one_triple():
    # An independent simulator with the same rig and seed, held at u = 0 V (the
    # count 32768 the valve register holds with no write), gives the readings
    # after k periods bit for bit; the rig reports which k each read served.
    reference = RigSimulator(RIG, seed=SEED)
    k_ref = 0
    served = []
    with VirtualRig(RIG, MAP, port=free_port(), seed=SEED) as vr, client_for(vr) as client:
        for i in range(40):
            if i % 10 == 0:  # now and then let the rig run on, so that the reads span many periods
                wait_for_period(vr, vr.stats().periods + 20)
            counts = read_inputs(client)
            k = vr.stats().last_read_period
            assert k >= k_ref, "periods go forward"
            while k_ref < k:
                reference.advance(0.0, RIG.sampling.period_s)
                k_ref += 1
            s = reference.sample
            decoded = [MAP.from_count(c, n) for c, n in zip(counts, INPUT_CHANNELS)]
            # The rig's ADC and the map share one grid, so the decode is exact; the
            # contract allows one count. The pressure noise (300 Pa ~ 28 counts per
            # sample) makes a triple mixed from two samples fail this check.
            assert_allclose(decoded, [s.position_m, s.pressure_p_pa, s.pressure_n_pa], rtol=0,
                            atol=MAP.pressure_p.scale)
            assert abs(decoded[0] - s.position_m) <= MAP.position.scale
            served.append(k)
        assert vr.stats().reads_served == 40
    assert served[-1] > served[0] + 20, "the reads followed the running rig"


def test_in_lockstep_each_read_is_the_next_period_with_the_voltage_written_before_it():
    # An independent simulator stepped once per read with the voltage written just
    # before that read gives the served readings to one count; the rig integrates
    # nothing between reads, however long the client waits.
    reference = RigSimulator(RIG, seed=SEED)
    voltages = [0.0, 2.0, 2.0, -1.5, 4.0, 0.0, -3.0]
    with VirtualRig(RIG, MAP, port=free_port(), seed=SEED, lockstep=True) as vr, client_for(vr) as client:
        assert vr.threads() == (vr._server_thread,), "no loop thread in lockstep"
        for k, u in enumerate(voltages * 5, start=1):
            reply = client.write_register(MAP.valve.register, MAP.to_count(u, "valve"), device_id=UNIT)
            assert not reply.isError(), reply
            if k % 7 == 0:
                time.sleep(0.02)  # 20 periods of wall time: no period may pass
            counts = read_inputs(client)
            reference.advance(MAP.from_count(MAP.to_count(u, "valve"), "valve"), RIG.sampling.period_s)
            s = reference.sample
            decoded = [MAP.from_count(c, n) for c, n in zip(counts, INPUT_CHANNELS)]
            assert_allclose(decoded, [s.position_m, s.pressure_p_pa, s.pressure_n_pa], rtol=0,
                            atol=MAP.pressure_p.scale)
            stats = vr.stats()
            assert (stats.periods, stats.last_read_period, stats.late_periods) == (k, k, 0)
        assert abs(decoded[0] - RigSimulator(RIG, seed=SEED).sample.position_m) > 10 * MAP.position.scale, \
            "the voltages moved the carriage"


def test_valve_register_holds_zero_volts_before_any_write():
    with VirtualRig(RIG, MAP, port=free_port(), seed=SEED) as vr, client_for(vr) as client:
        wait_for_period(vr, 5)
        reply = client.read_holding_registers(MAP.valve.register, count=1, device_id=UNIT)
        assert not reply.isError(), reply
        assert reply.registers == [32768]
        stats = vr.stats()
        assert (stats.writes_received, stats.last_u_v) == (0, 0.0)


def _position_after(u_v: float, periods: int) -> tuple[float, float]:
    """(y before, y after) from Modbus reads, with u written over Modbus for ``periods`` periods."""
    with VirtualRig(RIG, MAP, port=free_port(), seed=SEED) as vr, client_for(vr) as client:
        y0 = MAP.from_count(read_inputs(client)[0], "position")
        reply = client.write_register(MAP.valve.register, MAP.to_count(u_v, "valve"), device_id=UNIT)
        assert not reply.isError(), reply
        wait_for_period(vr, vr.stats().periods + periods)
        y1 = MAP.from_count(read_inputs(client)[0], "position")
        stats = vr.stats()
        assert stats.writes_received == 1
        assert abs(stats.last_u_v - u_v) <= MAP.valve.scale / 2  # the count's quantization
    return y0, y1


def test_valve_voltage_moves_the_carriage_its_way():
    # At u = 0 V the leakage pressures push the carriage towards +, so a move
    # towards + alone proves nothing: -3 V must move it the other way. Offline,
    # 0.3 s from mid-stroke moves it by +62 mm at +3 V and -37 mm at -3 V (+9 mm at 0 V), far
    # beyond the 5 um position noise; the direction is what is checked.
    periods = round(0.3 / RIG.sampling.period_s)
    y0_plus, y_plus = _position_after(+3.0, periods)
    y0_minus, y_minus = _position_after(-3.0, periods)
    assert y_plus - y0_plus > 0 > y_minus - y0_minus


# ---------------------------------------------------------------------------
# Stop, restart, nothing left behind
# ---------------------------------------------------------------------------
def test_stop_then_start_on_the_same_port_with_a_client_that_was_connected():
    port = free_port()
    fds_before = socket_fds()
    vr = VirtualRig(RIG, MAP, port=port, seed=SEED)
    vr.start()
    try:
        threads = vr.threads()
        assert len(threads) == 2 and all(t.is_alive() for t in threads)
        with client_for(vr) as client:
            read_inputs(client)
            client.write_register(MAP.valve.register, MAP.to_count(2.0, "valve"), device_id=UNIT)
            raw = socket.create_connection(("127.0.0.1", port), timeout=GUARD_S)  # a client that stays connected
            vr.stop()  # "kill": the server side closes every connection and the listener
            assert not any(t.is_alive() for t in threads)
            assert vr.threads() == ()
            assert not [t for t in threading.enumerate() if t.name.startswith("virtual-rig")]
            assert raw.recv(16) == b"", "the connected client sees the connection closed"
            raw.close()
            with pytest.raises(ConnectionRefusedError):
                socket.create_connection(("127.0.0.1", port), timeout=GUARD_S).close()
        assert socket_fds() == fds_before, "no socket left open"

        vr.start()  # same port, although the closed connections sit in TIME_WAIT (SO_REUSEADDR)
        assert vr.port == port
        with client_for(vr) as client:
            read_inputs(client)
            reply = client.read_holding_registers(MAP.valve.register, count=1, device_id=UNIT)
            assert reply.registers == [32768], "a restarted module comes up at 0 V"
        assert vr.stats().last_u_v == 0.0
    finally:
        vr.stop()
    vr.stop()  # idempotent
    assert socket_fds() == fds_before


def test_clients_that_connect_just_before_stop_see_the_connection_close():
    # The race between asyncio's accept and the listener closing: a socket accepted
    # one loop turn before stop() used to stay open, served by no one, until the
    # garbage collector reached it (Python 3.11 swallows the transport's failure on
    # the closed server). It hit about 1 stop in 4 on a loaded 2-core machine and
    # rarely on a quiet one, so the connect-then-stop cycle is repeated; each cycle
    # must end with the client reading end-of-stream (or a reset), never waiting.
    fds_before = socket_fds()
    vr = VirtualRig(RIG, MAP, port=free_port(), seed=SEED)
    hung = 0
    for _ in range(40):
        vr.start()
        raw = socket.create_connection(("127.0.0.1", vr.port), timeout=GUARD_S)
        raw.settimeout(5.0)  # s: far beyond a loop turn; a live-but-unserved socket never answers
        vr.stop()
        try:
            hung += raw.recv(16) != b""
        except ConnectionResetError:
            pass
        except TimeoutError:
            hung += 1
        raw.close()
    assert hung == 0, f"{hung} of 40 clients were left on an open, unserved connection"
    assert socket_fds() == fds_before, "no socket left open"


def test_start_on_a_busy_port_raises_and_leaves_nothing_behind():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        vr = VirtualRig(RIG, MAP, port=busy.getsockname()[1], seed=SEED)
        with pytest.raises(OSError, match="cannot listen on 127.0.0.1"):
            vr.start()
        assert vr.threads() == () and not vr.running
        assert not [t for t in threading.enumerate() if t.name.startswith("virtual-rig")]


# ---------------------------------------------------------------------------
# Command line and benchmark
# ---------------------------------------------------------------------------
def cli_args(*argv: str) -> Namespace:
    """The options as the command line parses them (every default included)."""
    parser = argparse.ArgumentParser()
    add_virtual_rig_arguments(parser)
    return parser.parse_args(list(argv))


def test_cli_function_serves_for_a_duration_and_reports(capsys):
    port = free_port()
    args = cli_args("--rig", str(RIG_FILE), "--io", str(IO_FILE), "--port", str(port), "--seed", str(SEED),
                    "--duration", "0.2")
    assert virtual_rig_main(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"virtual-rig: listening on 127.0.0.1:{port}"
    assert re.fullmatch(r"virtual-rig: stopped after \d+ periods .*, 0 reads served, 0 writes received, "
                        r"last u \+0\.0000 V", out[-1])


def test_cli_function_refuses_a_bad_map(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(IO_FILE.read_text().replace("unit_id = 1", "unit_id = 999"))
    args = cli_args("--rig", str(RIG_FILE), "--io", str(bad), "--port", "0", "--seed", str(SEED), "--duration", "0.2")
    assert virtual_rig_main(args) == 2
    assert "modbus.unit_id must be an integer in 0..255, got 999" in capsys.readouterr().err


def test_cli_function_refuses_a_bad_read_latency(capsys):
    args = cli_args("--rig", str(RIG_FILE), "--io", str(IO_FILE), "--port", "0", "--read-latency", "2")
    assert virtual_rig_main(args) == 2
    assert "read_latency_s must be in [0, 1] s, got 2.0" in capsys.readouterr().err


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_cli_process_stops_on_a_signal_with_exit_status_0(signum):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "pybench.hil.virtual_rig", "--rig", str(RIG_FILE), "--io", str(IO_FILE),
                             "--port", str(port), "--seed", str(SEED)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # the process flushes it once it accepts connections
        assert line == f"virtual-rig: listening on 127.0.0.1:{port}\n", proc.stderr.read() if not line else line
        with ModbusTcpClient("127.0.0.1", port=port, timeout=2.0, retries=0) as client:
            reply = client.read_input_registers(0, count=3, device_id=UNIT)
            assert not reply.isError(), reply
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert re.search(r"^virtual-rig: stopped after \d+ periods .*, 1 reads served, 0 writes received", out, re.M), out


def test_transaction_bench_prints_its_bench_line(capsys):
    result = modbus_transaction_bench(n=100, warmup=5)
    out = capsys.readouterr().out
    assert re.search(r"^bench: python_client_modbus_transaction_median \d+\.\d us$", out, re.M), out
    assert re.search(r"^bench: python_client_modbus_transaction_p99 \d+\.\d us$", out, re.M), out
    assert result.n == 100
    assert result.median_us <= result.p99_us <= result.max_us  # order statistics, not a speed claim
    with pytest.raises(ValueError, match="n must be an integer >= 100, got 10"):
        modbus_transaction_bench(n=10)
