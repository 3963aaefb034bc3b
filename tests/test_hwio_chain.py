"""The whole chain as it runs on hardware: amsmc-controller <-> LCM <-> amsmc-hwio
<-> Modbus/TCP <-> the virtual rig, every part a real process (the virtual rig
serves the simulated rig in real time with pymodbus), logged by the real
lcm-logger. These run on the wall clock, as a rig does; nothing asserts a
timing: the checks are on what was logged and on the registers. As on a rig,
the loops get SCHED_FIFO where the machine allows it (controller 80, driver
70, virtual rig 60, logger 10), so that other work on the machine cannot
starve them.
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
        procs["rig"] = VirtualRigProcess(port).start()
        procs["controller"] = ControllerProcess(repo_dir / "config" / "reference_controller.toml", url,
                                                ["--watchdog-timeout", "0.2", "--no-mlock"], realtime=True).start()
        procs["hwio"] = HwioProcess(port, url, rt_priority=70).start()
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
    link.pump(trajectory.duration_s + 0.5)  # it runs on the wall clock, as on a rig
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
    # In real time over Modbus/TCP: ~0.5 ms more delay than lockstep, and the
    # Python rig's own jitter; 3 mm is well above what it does (see the README)
    # and far below a loop that does not close (the moves are 250 mm).
    assert metrics["mean_static_error_mm"] < 1.0, metrics
    # A shared VM without a real-time kernel stalls the chain now and then (here
    # up to 27 ms): no sample reaches the controller while the rig moves on. The
    # dynamic bound is for the loop, so it is judged outside the 50 ms after a
    # stall of 5 periods or more; the stalls are printed, and the loop must have
    # closed again everywhere else, the static error included (above).
    run = run_arrays_from_log(contents, trajectory)
    run = run.select(run.tracking_mask)
    gaps = np.diff(run.t_s)
    stalls = np.flatnonzero(gaps > 0.005)
    judged = np.ones(len(run), dtype=bool)
    for i in stalls:
        judged &= ~((run.t_s > run.t_s[i]) & (run.t_s <= run.t_s[i + 1] + 0.05))
    if stalls.size:
        print(f"chain stalls: {[(round(float(run.t_s[i]), 3), round(1e3 * float(gaps[i]), 1)) for i in stalls]} (t s, ms)")
    dynamic = judged & ~run.static_mask
    assert judged.mean() > 0.9, "the chain stalled for most of the run"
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
    procs["rig"] = VirtualRigProcess(port, seed=2).start()  # the server returns on the same port
    link.pump_until(lambda: hwio.last.connected == 1, 10, "the driver to reconnect")
    assert hwio.last.reconnects == 1
    link.pump_until(lambda: link.statuses[-1].sensor_seq > seq_before + 10, 5, "samples to flow again")
    link.request(types.request_t.RESET)
    link.pump_until(lambda: link.statuses[-1].state == types.status_t.IDLE, 5, "the controller to reset")
