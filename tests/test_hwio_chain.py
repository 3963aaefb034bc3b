"""The whole chain as it runs on hardware: amsmc-controller <-> LCM <-> amsmc-hwio
<-> Modbus/TCP <-> the virtual rig, every part a real process (the virtual rig
serves the simulated rig with pymodbus), logged by the real lcm-logger.

They run in lockstep, on simulation time: the virtual rig integrates one period
per input read (``--lockstep``) and the driver (``--clock lockstep``) waits for
each sample's command before the next read and stamps samples on the sample
clock. Every transaction still crosses Modbus/TCP and every message LCM, but a
loaded machine only slows the chain down; it cannot move the rig on while the
loop is stalled, which on the wall clock made these tests fail on a shared VM
(7-88 mm on runs that do 1.7-1.9 mm alone). The same chain on the wall clock is
measured by ``make bench`` (``pybench bench``: its error and its stalls), not
asserted. The loops still get SCHED_FIFO where the machine allows it
(controller 80, driver 70, virtual rig 60, logger 10).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from pybench.hil.hwio_chain import HwioProcess, VirtualRigProcess, free_tcp_port, valve_count as _valve_count
from pybench.hil.lcm_link import LockstepLink, free_udpm_url, import_lcmtypes
from pybench.hil.logs import read_log
from pybench.analysis.metrics import metrics_from_log, run_arrays_from_log
from pybench.hil.processes import ControllerProcess, ManagedProcess
from pybench.hil.runner import lcm_logger_binary
from pybench.trajectories import paper_like


class HwioStatus:
    def __init__(self, link: LockstepLink) -> None:
        self.last = None
        types = import_lcmtypes()
        link.lc.subscribe("AMSMC_HWIO_STATUS", lambda c, d: setattr(self, "last", types.hwio_status_t.decode(d)))


@pytest.fixture
def chain(repo_dir, build_dir, tmp_path):
    """Virtual rig, driver, controller and logger on fresh ports; stopped afterwards."""
    port, url = free_tcp_port(), free_udpm_url()
    log_path = tmp_path / "chain.lcmlog"
    procs = {}
    try:
        procs["logger"] = ManagedProcess([str(lcm_logger_binary()), f"--lcm-url={url}&recv_buf_size=16777216",
                                          "--quiet", str(log_path)], fifo_priority=10).start()
        procs["rig"] = VirtualRigProcess(port, lockstep=True).start()
        procs["controller"] = ControllerProcess(repo_dir / "config" / "reference_controller.toml", url,
                                                ["--watchdog-timeout", "0.2", "--no-mlock"], realtime=True).start()
        procs["hwio"] = HwioProcess(port, url, rt_priority=70, lockstep=True).start()
        link = LockstepLink(url)
        yield procs, link, port, log_path
        link.close()
    finally:
        for name in ("hwio", "controller", "rig", "logger"):
            if name in procs:
                procs[name].stop()


def test_the_paper_like_scenario_through_the_whole_hardware_chain(chain):
    procs, link, port, log_path = chain
    types = link.types
    link.pump_until(lambda: len(link.statuses) > 50, 10, "the controller to see samples from the driver")
    link.request(types.request_t.ENABLE)
    link.pump_until(lambda: link.statuses[-1].state == types.status_t.RUNNING, 5, "RUNNING")
    y0 = link.statuses[-1].reference[0]
    trajectory = paper_like(start_m=y0)
    link.send_trajectory(trajectory.as_tuples())
    link.pump_until(lambda: link.statuses[-1].trajectory_seq == 1, 5, "the trajectory to be accepted")
    t_accept_us = link.statuses[-1].utime
    # Simulation time, not wall time: the chain runs at most in real time, slower under load.
    end_us = t_accept_us + int(1e6 * (trajectory.duration_s + 0.5))
    link.pump_until(lambda: link.statuses[-1].utime >= end_us, 20 * trajectory.duration_s, "the trajectory's end")
    last = link.statuses[-1]
    assert last.state == types.status_t.RUNNING, last.reason
    procs["hwio"].stop()
    procs["controller"].stop()
    time.sleep(0.2)
    procs["logger"].stop()
    contents = read_log(log_path)
    metrics = metrics_from_log(contents, trajectory).to_dict()
    print(metrics)
    assert metrics["faults"] == 0
    run = run_arrays_from_log(contents, trajectory)
    run = run.select(run.tracking_mask)
    # On the sample clock: every logged sample is stamped first utime + (seq - 1) periods
    # (lcm-logger itself may drop a message under load; the stamps must not care).
    sensor = contents.of_kind("sensor")
    seq, utime = np.asarray(sensor["seq"]), np.asarray(sensor["utime"])
    np.testing.assert_array_equal(utime - utime[0], 1000 * (seq - seq[0]))
    # The lockstep LCM HIL's figures on this scenario are Table 1 in docs/results.md
    # (results/demo_comparison.json); here Modbus quantisation (16 bits: 7.6 um, 10.7 Pa), a
    # command that may land one period late when the machine is loaded (the read
    # waits for it, the rig integrates with the voltage held then, as a module
    # would) and an enable that can come while the carriage still moves from the
    # virtual rig's start come on top. 3 mm and 1 mm are well above what the chain
    # does with the shipped gains (0.65-0.73 mm dynamic) and far below a loop that
    # does not close (the moves are 250 mm).
    assert metrics["mean_static_error_mm"] < 1.0, metrics
    dynamic = ~run.static_mask
    max_dynamic_mm = 1e3 * np.max(np.abs(run.y_m[dynamic] - run.y_ref_m[dynamic]))
    assert max_dynamic_mm < 3.0, (max_dynamic_mm, metrics)


def test_killing_the_controller_makes_the_driver_write_the_safe_voltage(chain):
    procs, link, port, _ = chain
    types = link.types
    hwio = HwioStatus(link)
    link.pump_until(lambda: len(link.statuses) > 50, 10, "samples")
    link.request(types.request_t.ENABLE)
    link.send_trajectory([(0.0, link.statuses[-1].reference[0] or 0.0, 0, 0, 0)])
    link.pump_until(lambda: hwio.last is not None and hwio.last.commands_written > 100, 5, "commands reaching the valve")
    assert hwio.last.watchdog_active == 0
    procs["controller"].proc.kill()  # SIGKILL: no safe command from the controller itself
    link.pump_until(lambda: hwio.last.watchdog_active == 1, 5, "the driver's command watchdog")
    assert hwio.last.watchdog_trips == 1 and hwio.last.last_u_v == 0.0
    assert _valve_count(port) == 32768, "the register holds 0 V"


def test_killing_the_modbus_server_faults_the_controller_and_the_driver_reconnects(chain, repo_dir):
    procs, link, port, _ = chain
    types = link.types
    hwio = HwioStatus(link)
    link.pump_until(lambda: len(link.statuses) > 50, 10, "samples")
    link.request(types.request_t.ENABLE)
    link.pump_until(lambda: link.statuses[-1].state == types.status_t.RUNNING, 5, "RUNNING")
    procs["rig"].proc.kill()
    link.pump_until(lambda: hwio.last is not None and hwio.last.connected == 0, 5, "the driver to report the link down")
    # The first transaction to fail may be a read or a command's write.
    assert hwio.last.read_errors + hwio.last.write_errors >= 1 and hwio.last.last_error
    link.pump_until(lambda: link.statuses[-1].state == types.status_t.FAULT, 5, "the controller's sensor timeout")
    assert link.statuses[-1].fault_code == 1, link.statuses[-1].reason
    seq_before = link.statuses[-1].sensor_seq
    procs["rig"] = VirtualRigProcess(port, seed=2, lockstep=True).start()  # the server returns on the same port
    link.pump_until(lambda: hwio.last.connected == 1, 10, "the driver to reconnect")
    assert hwio.last.reconnects == 1
    link.pump_until(lambda: link.statuses[-1].sensor_seq > seq_before + 10, 5, "samples to flow again")
    link.request(types.request_t.RESET)
    link.pump_until(lambda: link.statuses[-1].state == types.status_t.IDLE, 5, "the controller to reset")


def test_a_module_slower_than_the_period_still_gets_every_command_and_no_spurious_trip(repo_dir):
    """On the wall clock, a module that answers each read in 1.5 ms (asyncio makes it
    2-3 ms) against a 1 ms period: every read is late. The driver must still take the
    commands waiting on LCM before each read. It once went straight to the next read,
    so it wrote no command at all and its watchdog tripped on a live controller."""
    port, url = free_tcp_port(), free_udpm_url()
    controller_toml = repo_dir / "config" / "reference_controller.toml"
    with VirtualRigProcess(port, read_latency_s=0.0015), \
            ControllerProcess(controller_toml, url, ["--watchdog-timeout", "0.5", "--no-mlock"], realtime=True), \
            HwioProcess(port, url, rt_priority=70), LockstepLink(url) as link:
        hwio = HwioStatus(link)
        link.pump_until(lambda: hwio.last is not None and hwio.last.samples > 500, 20, "500 samples")
        s = hwio.last
    # The condition under test held: each read takes at least 1.5 periods, so the driver
    # misses at least about half a period per sample (0.4: the first reads, and rounding).
    assert s.missed_periods > 0.4 * s.samples, (s.missed_periods, s.samples)
    assert s.watchdog_trips == 0 and s.watchdog_active == 0
    # The status goes out right after a sample, before its answer; one more may be in
    # flight when a read was due.
    assert s.commands_written >= s.samples - 2, (s.commands_written, s.samples)
