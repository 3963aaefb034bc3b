"""Fault injection through the real processes: each fault the reaction tables
(docs/user-guide/troubleshooting.md) name, injected into a running chain, and its documented reaction,
with the check that nothing but the safe command reaches the valve from the
moment it should not.

* SIGSTOP / SIGCONT of the controller, in both clocks;
* a plant restart (seq and utime back to the start), after a silence and at once;
* the sample clock stepped forward and back mid-move;
* a flood of ordinary requests with the internal clock (the stops' floods are
  tests/test_stop_latch.py's);
* the driver's Modbus link lost mid-move (the virtual rig killed, and back).

Everything advances on sample counts and simulation time. The wall clock only
paces the faults themselves (a stop must last longer than the watchdog to be
one) and bounds the waits for answers that must come; nothing is timed. The
watchdog is 0.5 s, as in tests/test_controller_process.py: a lockstep plant is
Python, and a loaded machine may pause it between two samples.
"""

from __future__ import annotations

import os
import signal
import time

from pybench.hil.hwio_chain import HwioProcess, VirtualRigProcess, free_tcp_port, valve_count
from pybench.hil.lcm_link import LockstepLink, free_udpm_url, import_lcmtypes
from pybench.hil.lockstep_plant import LockstepPlant
from pybench.hil.processes import ControllerProcess

WATCHDOG, CLOCK_JUMP = 1, 8
SAFE_COUNT = 32768  # the valve register's count for 0 V


def moving(plant: LockstepPlant, distance_m: float = 0.01, duration_s: float = 0.5) -> float:
    """Start a move from where the carriage is; returns its target."""
    y = plant.last_status().reference[0]
    plant.link.send_trajectory([(0.0, y, 0, 0, 0), (duration_s, y + distance_m, 0, 0, 0)])
    return y + distance_m


class Commands:
    """Every command_t of one controller in arrival order (LockstepLink keeps one per sensor seq)."""

    def __init__(self, link: LockstepLink) -> None:
        self.items: list = []
        types = link.types
        link.lc.subscribe(link.channels.command,
                          lambda _c, data: self.items.append(types.command_t.decode(data))).set_queue_capacity(10**6)


def test_a_controller_stopped_longer_than_its_watchdog_faults_when_it_resumes_sensor_clock(controller_file,
                                                                                       build_dir, rig):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.5"]) as proc, LockstepLink(url) as link:
        plant = LockstepPlant(rig, link).run_enabled(20, 20)
        moving(plant)
        plant.run(100)  # mid-move
        assert plant.last_status().state == link.types.status_t.RUNNING
        moving_u = [c.u_v for c in plant.commands[-100:]]
        assert any(abs(u) > 0.05 for u in moving_u), "the valve was driven"
        # A short stop, well inside the watchdog: it goes on as if nothing happened.
        os.kill(proc.proc.pid, signal.SIGSTOP)
        time.sleep(0.02)
        os.kill(proc.proc.pid, signal.SIGCONT)
        plant.run(5)
        status = plant.last_status()
        assert status.state == link.types.status_t.RUNNING and status.watchdog_trips == 0, status.reason
        # A stop beyond it, with the next sample waiting in the socket.
        os.kill(proc.proc.pid, signal.SIGSTOP)
        try:
            plant.send()
            time.sleep(1.0)
        finally:
            os.kill(proc.proc.pid, signal.SIGCONT)
        cmd = link.wait_for_command(plant.seq)
        plant.commands.append(cmd)
        _, plant.sample = plant.sim.advance(cmd.u_v, 1e-3)
        status = plant.last_status()
        # The answer to the sample that waited: its pair, the safe command, the watchdog's fault.
        assert cmd.sensor_seq == plant.seq and cmd.u_v == 0.0 and cmd.state == link.types.status_t.FAULT
        assert status.fault_code == WATCHDOG and status.watchdog_trips == 1, status.reason
        assert status.time_gaps == 1, "the silence ended the stream: the next sample starts a new one"
        plant.run(20)
        assert all(c.u_v == 0.0 for c in plant.commands[-21:]), "nothing but the safe command after it"
        assert proc.proc.poll() is None


def test_a_controller_stopped_longer_than_its_watchdog_faults_when_it_resumes_internal_clock(controller_file,
                                                                                         build_dir, rig):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--clock", "internal", "--watchdog-timeout", "0.5"]) as proc, \
            LockstepLink(url) as link:
        commands = Commands(link)
        plant = LockstepPlant(rig, link)
        for _ in range(20):
            plant.tick_step()
        link.request(link.types.request_t.ENABLE)
        for _ in range(50):
            plant.tick_step()
        assert link.statuses[-1].state == link.types.status_t.RUNNING, link.statuses[-1].reason
        os.kill(proc.proc.pid, signal.SIGSTOP)
        try:
            link.pump(1.0)  # whatever was in flight arrives; then the silence
            before = len(commands.items)
        finally:
            os.kill(proc.proc.pid, signal.SIGCONT)
        link.pump_until(lambda: len(commands.items) > before + 50, 5, "ticks after the stop")
        after = commands.items[before:]
        # The first tick after the stop has found its watchdog expired: every command from it on is safe.
        assert all(c.u_v == 0.0 and c.state == link.types.status_t.FAULT for c in after), \
            [(c.seq, c.u_v, c.state) for c in after[:5]]
        status = link.statuses[-1]
        assert status.fault_code == WATCHDOG and status.watchdog_trips == 1, status.reason
        assert status.missed_deadlines >= 100, "the stop's deadlines were counted as missed"


def test_a_plant_restart_after_a_silence_is_the_watchdogs_fault_and_the_new_stream_is_taken(controller_file,
                                                                                        build_dir, rig):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.5"]), LockstepLink(url) as link:
        plant = LockstepPlant(rig, link).run_enabled(20, 20)
        moving(plant)
        plant.run(100)
        link.pump(0.8)  # the plant restarts: a silence longer than the watchdog
        assert link.statuses[-1].fault_code == WATCHDOG, link.statuses[-1].reason
        restarted = LockstepPlant(rig, link, seed=2)  # seq and utime from the start again
        restarted.run(10)
        status = restarted.last_status()
        assert status.rejected_samples == 0, "the new stream is taken, not refused as out of order"
        assert status.time_gaps == 1 and status.state == link.types.status_t.FAULT
        assert all(c.u_v == 0.0 for c in restarted.commands)
        link.request(link.types.request_t.RESET)
        restarted.run_enabled(5, 200)
        status = restarted.last_status()
        assert status.state == link.types.status_t.RUNNING and status.rejected_samples == 0, status.reason


def test_a_plant_restart_without_a_silence_is_refused_until_the_watchdog_then_taken(controller_file, build_dir,
                                                                                    rig):
    """Seq and utime back to the start at once: each sample is refused (out of order) and
    answered with the command already applied, no step, until no sample in order came for
    the watchdog's time: then the watchdog's fault, the safe command, and the new stream.
    The first stream's counter starts at 10^6, so that the restarted one cannot overtake
    it within the watchdog's time (it would then be taken as its continuation)."""
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.5"]), LockstepLink(url) as link:
        plant = LockstepPlant(rig, link)
        plant.seq = 1_000_000
        plant.run_enabled(20, 100)
        last_u = plant.commands[-1].u_v
        restarted = LockstepPlant(rig, link, seed=2)
        refused = 0
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            cmd = restarted.step()
            status = restarted.last_status()
            if status.state == link.types.status_t.FAULT:
                break
            assert cmd.u_v == last_u and status.rejected_samples == refused + 1, (cmd.u_v, status.reason)
            assert "out of order or repeated" in status.reason
            refused += 1
            time.sleep(0.002)  # a plant at about real time, so that the watchdog's time passes
        assert refused > 0 and status.fault_code == WATCHDOG, status.reason
        assert cmd.u_v == 0.0
        restarted.run(20)
        assert restarted.last_status().rejected_samples == refused, "the new stream is taken from then on"
        assert all(c.u_v == 0.0 for c in restarted.commands[-20:])


def test_the_sample_clock_stepped_forward_and_back_mid_move(controller_file, build_dir, rig):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.5"]), LockstepLink(url) as link:
        plant = LockstepPlant(rig, link).run_enabled(20, 20)
        target = moving(plant, 0.01, 0.5)
        plant.run(200)
        # Forward by 20 ms, a gap: one nominal period integrated, the move goes on.
        plant.offset_us += 20000
        plant.run(1)
        assert plant.last_status().time_gaps == 1 and plant.last_status().state == link.types.status_t.RUNNING
        # Back by 5 ms: the 5 samples at or before the last utime are refused with the
        # command already applied; the sixth is taken (their 5 seqs are a gap).
        applied = plant.commands[-1].u_v
        plant.offset_us -= 5000
        for _ in range(5):
            cmd = plant.step()
            assert cmd.u_v == applied and "does not increase" in plant.last_status().reason
        plant.step()
        status = plant.last_status()
        assert status.rejected_samples == 5 and status.sequence_gaps == 5, status.reason
        plant.run(600)
        status = plant.last_status()
        assert status.state == link.types.status_t.RUNNING, status.reason
        # The move made it: the clock steps cost it nothing (1 mm: "it tracked").
        assert abs(plant.sim.state.y_m - target) < 1e-3
        # Forward beyond the watchdog, mid-hold: its own fault, and the safe command from that sample on.
        plant.offset_us += 2_000_000
        cmd = plant.step()
        assert cmd.u_v == 0.0 and plant.last_status().fault_code == CLOCK_JUMP
        plant.run(20)
        assert all(c.u_v == 0.0 for c in plant.commands[-21:])


def test_a_flood_of_ordinary_requests_drops_the_oldest_and_keeps_the_newest_internal_clock(controller_file,
                                                                                        build_dir, rig):
    """IDLE, 1000 requests of unknown actions and then one ENABLE, unpaced, no sample
    meanwhile: the queue of 16 drops the oldest, counted, and the ENABLE (the newest) is
    applied. A queue that refused the newest (as it did) left the controller IDLE."""
    url = f"{free_udpm_url()}&recv_buf_size={16 * 1024 * 1024}"
    with ControllerProcess(controller_file, url, ["--clock", "internal", "--watchdog-timeout", "2"]), \
            LockstepLink(url) as link:
        types = link.types
        plant = LockstepPlant(rig, link)
        for _ in range(10):
            plant.tick_step()
        base = link.statuses[-1].requests_received
        request = types.request_t()
        for i in range(1000):
            request.seq, request.action = i + 1, 42
            link.lc.publish(link.channels.request, request.encode())
        request.seq, request.action = 1001, types.request_t.ENABLE
        link.lc.publish(link.channels.request, request.encode())
        link.pump_until(lambda: link.statuses[-1].requests_received == base + 1001, 10, "every request")
        link.pump_until(lambda: link.statuses[-1].state == types.status_t.RUNNING, 5, "the ENABLE, the newest")
        # How many the queue dropped depends on how fast the flood came; never more than it.
        assert 0 <= link.statuses[-1].dropped_requests <= 1000


def test_the_drivers_modbus_link_lost_mid_move_holds_the_safe_voltage_until_reset(controller_file, build_dir,
                                                                                   repo_dir, tmp_path):
    """Controller, driver and virtual rig in lockstep; mid-move the virtual rig is killed.
    The driver says the link is down and publishes no sample; the controller faults on
    its watchdog and commands 0 V; the rig comes back on the same port: the driver
    writes the safe voltage first, and the register holds 0 V, read after read, for as
    long as the controller is in FAULT. The driver's Modbus time-out is 1 s here: the
    killed server resets the connection (the read fails at once), and a loaded machine
    slowing the virtual rig (Python) must not drop the link before the kill."""
    port, url = free_tcp_port(), free_udpm_url()
    types = import_lcmtypes()
    hwio_config = tmp_path / "hwio.toml"
    text = (repo_dir / "config" / "hwio_virtual_rig.toml").read_text()
    assert "response_timeout_s = 0.02" in text
    hwio_config.write_text(text.replace("response_timeout_s = 0.02", "response_timeout_s = 1.0"))
    rig_proc = VirtualRigProcess(port, lockstep=True).start()
    try:
        with ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.5", "--no-mlock"], realtime=True), \
                HwioProcess(port, url, rt_priority=70, lockstep=True, config=hwio_config), LockstepLink(url) as link:
            hwio = {}
            link.lc.subscribe("AMSMC_HWIO_STATUS", lambda c, d: hwio.__setitem__("last", types.hwio_status_t.decode(d)))
            commands = Commands(link)
            samples = []
            link.lc.subscribe(link.channels.sensor, lambda c, d: samples.append(d)).set_queue_capacity(10**6)
            link.pump_until(lambda: len(link.statuses) > 50, 10, "samples from the driver")
            link.request(types.request_t.ENABLE)
            link.pump_until(lambda: link.statuses[-1].state == types.status_t.RUNNING, 5, "RUNNING")
            y0 = link.statuses[-1].reference[0]
            link.send_trajectory([(0.0, y0, 0, 0, 0), (1.0, y0 + 0.05, 0, 0, 0)])
            link.pump_until(lambda: link.statuses[-1].trajectory_seq == 1, 5, "the move")
            start_us = link.statuses[-1].utime
            link.pump_until(lambda: link.statuses[-1].utime > start_us + 400_000, 20, "mid-move (simulation time)")
            assert link.statuses[-1].state == types.status_t.RUNNING, link.statuses[-1].reason
            assert any(abs(c.u_v) > 0.05 for c in commands.items[-100:]), "the valve was driven"
            rig_proc.proc.kill()
            link.pump_until(lambda: "last" in hwio and hwio["last"].connected == 0, 5, "the link down")
            link.pump_until(lambda: link.statuses[-1].state == types.status_t.FAULT, 5, "the controller's fault")
            fault = link.statuses[-1]
            assert fault.fault_code == WATCHDOG, fault.reason
            faulted_at = len(commands.items)
            published = len(samples)
            link.pump(0.1)
            assert len(samples) == published, "no sample while the link is down"
            seq_down = fault.sensor_seq
            rig_proc.stop()
            rig_proc = VirtualRigProcess(port, seed=2, lockstep=True).start()
            link.pump_until(lambda: hwio["last"].connected == 1, 10, "the driver to reconnect")
            link.pump_until(lambda: link.statuses[-1].sensor_seq > seq_down + 20, 10, "samples again")
            assert hwio["last"].reconnects == 1 and hwio["last"].last_u_v == 0.0
            counts = [valve_count(port) for _ in range(20)]
            link.pump(0.05)
            assert counts == [SAFE_COUNT] * 20, counts
            after = commands.items[faulted_at:]
            assert after and all(c.u_v == 0.0 for c in after), "the controller in FAULT commands 0 V"
            assert link.statuses[-1].state == types.status_t.FAULT
    finally:
        rig_proc.stop()
