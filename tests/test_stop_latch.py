"""Nothing crowds out a stop: 1000 requests of every kind around one ESTOP, in
both clocks, end in FAULT with the e-stop's code within one period of the
ESTOP's arrival. The real controller over real LCM (udpm, ttl=0, a port of its
own, a 16 MB socket buffer as the bench's runs have), the simulated rig as the
plant.

"Within one period" is counted in the controller's own steps, never in wall
time: with the sensor clock the answer to the first sample after the flood;
with the internal clock every status whose ``requests_received`` includes the
ESTOP (the loop reads the count before it honours the latch, and the receive
thread latches before it counts, so the tick that first sees the count is the
first tick after the ESTOP's arrival).
"""

from __future__ import annotations

import random
import time

from pybench.hil.lcm_link import LockstepLink, free_udpm_url
from pybench.hil.lockstep_plant import LockstepPlant
from pybench.hil.processes import ControllerProcess

ESTOP_CODE = 6
RECV_BUF = 16 * 1024 * 1024


def flood(link: LockstepLink, seed: int, n_before: int = 500, n_after: int = 500, first_seq: int = 1000) -> int:
    """Publish n_before requests, one ESTOP, n_after requests, unpaced, every kind
    but ESTOP among them (ENABLE, DISABLE, RESET and unknown actions), the last one
    a RESET; returns the ESTOP's seq."""
    types = link.types
    actions = [types.request_t.ENABLE, types.request_t.DISABLE, types.request_t.RESET, 0, 5, 42, 127, -128]
    rng = random.Random(seed)
    msg = types.request_t()
    estop_seq = first_seq + n_before
    for i in range(n_before + 1 + n_after):
        msg.seq = first_seq + i
        msg.utime = int(time.time() * 1e6)
        msg.action = types.request_t.ESTOP if msg.seq == estop_seq else rng.choice(actions)
        if i == n_before + n_after:
            msg.action = types.request_t.RESET
        link.lc.publish(link.channels.request, msg.encode())
    return estop_seq


def test_a_flood_around_an_estop_ends_in_fault_at_the_next_sample_with_the_sensor_clock(repo_dir, build_dir, rig):
    url = f"{free_udpm_url()}&recv_buf_size={RECV_BUF}"
    with ControllerProcess(repo_dir / "config" / "reference_controller.toml", url, ["--watchdog-timeout", "2"]), \
            LockstepLink(url, timeout_s=10.0) as link:
        plant = LockstepPlant(rig, link).run_enabled(20, 20)
        before = plant.last_status()
        assert before.state == link.types.status_t.RUNNING, before.reason
        estop_seq = flood(link, seed=1)
        # The next sample: one period after the ESTOP's arrival.
        cmd = plant.step()
        status = plant.last_status()
        assert status.requests_received == before.requests_received + 1001, "every request arrived"
        assert status.state == link.types.status_t.FAULT and cmd.state == link.types.status_t.FAULT
        assert status.fault_code == ESTOP_CODE, status.reason
        assert cmd.u_v == 0.0 and cmd.sensor_seq == plant.seq
        # The resets and enables that came with it, before and after, did not undo it;
        # the last one, a reset, was refused naming the e-stop.
        assert f"reset refused: an e-stop (request seq {estop_seq}) came after the last answered sample" \
            in status.reason, status.reason
        assert status.dropped_requests == 0, "the sensor clock queues nothing"
        plant.run(10)
        assert all(c.u_v == 0.0 and c.state == link.types.status_t.FAULT for c in plant.commands[-11:])
        assert plant.last_status().fault_code == ESTOP_CODE


def test_a_flood_around_an_estop_ends_in_fault_at_the_next_tick_with_the_internal_clock(repo_dir, build_dir, rig):
    """No sample comes during the flood: the latch does not wait for one."""
    url = f"{free_udpm_url()}&recv_buf_size={RECV_BUF}"
    with ControllerProcess(repo_dir / "config" / "reference_controller.toml", url,
                           ["--clock", "internal", "--watchdog-timeout", "2"]), LockstepLink(url) as link:
        types = link.types
        plant = LockstepPlant(rig, link)
        every_command = []  # LockstepLink keeps one per sensor seq; ticks repeat them
        link.lc.subscribe(link.channels.command, lambda _c, data: every_command.append(
            types.command_t.decode(data))).set_queue_capacity(1_000_000)
        for _ in range(20):
            plant.tick_step()
        link.request(types.request_t.ENABLE)
        for _ in range(20):
            plant.tick_step()
        base = link.statuses[-1].requests_received
        assert link.statuses[-1].state == types.status_t.RUNNING, link.statuses[-1].reason
        first = len(link.statuses)
        estop_seq = flood(link, seed=2)
        total = base + 1001
        link.pump_until(lambda: link.statuses[-1].requests_received == total, 10, "every request to arrive")
        link.pump(0.05)  # a few more ticks
        after = link.statuses[first:]
        estop_index = base + 501  # the count that includes the ESTOP
        with_estop = [s for s in after if s.requests_received >= estop_index]
        assert with_estop, "ticks after the ESTOP's arrival"
        # The first tick that counted the ESTOP has honoured it, and every tick after.
        for s in with_estop:
            assert s.state == types.status_t.FAULT and s.fault_code == ESTOP_CODE, (s.requests_received, s.reason)
        first_fault = with_estop[0]
        last = link.statuses[-1]
        assert f"reset refused: an e-stop (request seq {estop_seq}) came after the last answered sample" \
            in last.reason, last.reason
        assert last.stale_samples > 0, "ticks without a new sample"
        # The queue keeps 16 ordinary requests between ticks: a flood overflows it, and
        # what it dropped is counted (how many depends on how fast the flood came).
        assert 0 <= last.dropped_requests <= 1000
        after_fault = [c for c in every_command if c.seq >= first_fault.seq]
        assert after_fault and all(c.u_v == 0.0 for c in after_fault), "nothing but the safe command after the stop"
        # The stop held until a sample was answered; now a reset works again.
        plant.tick_step()
        link.request(types.request_t.RESET)
        link.pump_until(lambda: link.statuses[-1].state == types.status_t.IDLE, 5, "the reset")
