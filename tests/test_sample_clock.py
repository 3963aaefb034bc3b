"""Sample times that cannot fool the loop, each branch of the policy through the
real amsmc-controller in lockstep (real LCM, udpm, ttl=0, a port of its own):

* within loop.max_dt_periods periods: an ordinary step;
* beyond it, a gap: the laws integrate one nominal period, the filters are
  re-seeded, the trajectory's clock advances one period, counted (time_gaps);
* beyond the watchdog's time while RUNNING: FAULT 8, the reason names the jump;
* back, or the same utime with a new seq: refused, answered with the previous
  command, no step.

Everything advances on sample counts; the only wall-clock waits are time-outs
for answers that must come.
"""

from __future__ import annotations

import math

import pytest

from pybench.hil.lcm_link import Channels, LockstepLink, free_udpm_url
from pybench.hil.lockstep_plant import LockstepPlant, T0_US
from pybench.hil.processes import ControllerProcess

CLOCK_JUMP = 8


def scripted(k: int) -> dict:
    """Sample k of a slow 2 mm sway with its velocity channel and constant pressures:
    a re-seeded filter and a running one agree on it, so only the law's dt and the
    trajectory's clock could tell a gap from a nominal step."""
    return dict(position_m=0.002 * math.sin(0.01 * k), velocity_m_s=0.02 * math.cos(0.01 * k),
                pressure_p_pa=4.0e5, pressure_n_pa=(5.027e-3 * 4.0e5 - (5.027e-3 - 4.536e-3) * 1e5) / 4.536e-3)


def run_script(link: LockstepLink, jump_us: int, at: int = 100, n: int = 300) -> tuple[list, object]:
    """The script through one controller: ENABLE at 20, a 10 mm trajectory at 30, and
    from sample ``at`` on every utime ``jump_us`` later. Returns the commands and the last status."""
    commands = []
    for k in range(1, n + 1):
        if k == 20:
            link.request(link.types.request_t.ENABLE)
        if k == 30:
            y = scripted(k)["position_m"]
            link.send_trajectory([(0.0, y, 0, 0, 0), (1.0, y + 0.01, 0, 0, 0)])
        utime = T0_US + 1000 * k + (jump_us if k >= at else 0)
        commands.append(link.exchange(utime, k, **scripted(k)))
    return commands, link.status_for(commands[-1])


def test_a_one_second_gap_gives_the_nominal_command_and_is_counted(controller_file, build_dir):
    """Three controllers on one script, a watchdog of 2 s so that +1 s is a gap and not a
    fault: with the jump (bound 10 periods), without it, and with the jump but the bound
    at 2000 periods (the loop as it was: it integrated the whole second)."""
    url = free_udpm_url()
    runs = {}
    for name, jump_us, bound in (("jumped", 1_000_000, "10"), ("nominal", 0, "10"), ("unbounded", 1_000_000, "2000")):
        channels = Channels(f"{name.upper()}_")
        with ControllerProcess(controller_file, url, ["--channel-prefix", channels.prefix, "--watchdog-timeout", "2",
                                                      "--max-dt-periods", bound]), \
                LockstepLink(url, channels) as link:
            runs[name] = run_script(link, jump_us)
    jumped, jumped_status = runs["jumped"]
    nominal, nominal_status = runs["nominal"]
    assert jumped_status.time_gaps == 1 and nominal_status.time_gaps == 0
    assert jumped_status.state == nominal_status.state == 1, (jumped_status.reason, nominal_status.reason)
    assert jumped_status.trajectory_seq == 1
    # Sample for sample, the gap's answer included: no command beyond the nominal one.
    assert [c.u_v for c in jumped] == [c.u_v for c in nominal]
    moving = [c.u_v for c in nominal[20:] if 1e-3 < abs(c.u_v) < 10.0]
    assert len(moving) > 200, "the law was at work, inside the rails"
    unbounded, unbounded_status = runs["unbounded"]
    assert unbounded_status.time_gaps == 0
    assert unbounded[99].u_v != nominal[99].u_v, "integrating the second changes the command: the test can fail"


@pytest.mark.parametrize("jump_us", [1_000_000, 3600 * 1_000_000, 1 << 62], ids=["1s", "1h", "2^62us"])
def test_a_jump_beyond_the_watchdog_faults_with_its_own_code(controller_file, build_dir, rig, jump_us):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1.0"]), LockstepLink(url) as link:
        plant = LockstepPlant(rig, link).run_enabled(10, 10)
        plant.offset_us = jump_us
        cmd = plant.step()
        status = plant.last_status()
        assert cmd.u_v == 0.0 and cmd.sensor_seq == plant.seq
        assert status.state == link.types.status_t.FAULT and status.fault_code == CLOCK_JUMP, status.reason
        assert f"utime jumped {jump_us + 1000} us" in status.reason, status.reason  # the jump and the period
        assert "beyond the watchdog's 1000.0 ms" in status.reason, status.reason
        assert status.time_gaps == 1 and status.rejected_samples == 0
        plant.run(5)  # latched; the clock goes on from there, in order
        assert all(c.u_v == 0.0 for c in plant.commands[-5:])
        assert plant.last_status().time_gaps == 1


def test_a_gap_within_the_watchdog_keeps_running_and_a_small_late_sample_is_no_gap(controller_file, build_dir, rig):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1.0"]), LockstepLink(url) as link:
        plant = LockstepPlant(rig, link).run_enabled(10, 10)
        plant.offset_us += 9000  # 10 periods: the bound itself, no gap
        plant.step()
        assert plant.last_status().time_gaps == 0
        plant.offset_us += 30000  # 31 periods: a gap
        cmd = plant.step()
        status = plant.last_status()
        assert status.time_gaps == 1 and status.state == link.types.status_t.RUNNING, status.reason
        assert abs(cmd.u_v) <= 10.0 and status.period_us == 31000.0
        plant.run(20)
        assert plant.last_status().state == link.types.status_t.RUNNING


def test_a_utime_that_goes_back_or_repeats_is_refused_and_answered_with_the_previous_command(
        controller_file, build_dir, rig):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1.0"]), LockstepLink(url) as link:
        plant = LockstepPlant(rig, link).run_enabled(10, 0)
        previous = plant.step()
        last_utime = plant.utime(plant.seq)
        for utime in (last_utime, last_utime - 3000, -(1 << 63)):  # repeated with a new seq, back, the far past
            cmd = plant.step(utime_us=utime)
            status = plant.last_status()
            assert cmd.u_v == previous.u_v and cmd.sensor_seq == plant.seq
            assert "does not increase" in status.reason and status.state == link.types.status_t.RUNNING
        assert status.rejected_samples == 3 and status.time_gaps == 0
        plant.step()  # in order again
        assert plant.last_status().rejected_samples == 3
