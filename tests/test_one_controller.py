"""One controller per valve, with real processes on one LCM URL.

Every command_t and status_t carries its controller's instance id. A second
controller that hears a first one refuses to start; one started with no
listening window makes the running one fault; amsmc-hwio on the virtual rig
holds the safe voltage once a second source commands; the plant node refuses
foreign commands and the run fails saying so; and a lone controller never
faults on its own messages, which multicast loops back to it.
"""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest

from pybench.hil.hwio_chain import HwioProcess, VirtualRigProcess, free_tcp_port
from pybench.hil.lcm_link import Channels, LockstepLink, free_udpm_url, import_lcmtypes
from pybench.hil.processes import ControllerProcess, ManagedProcess, controller_binary
from pybench.scenario import load_scenario

FOREIGN = 7  # status_t.fault_code: another controller on the channels


@pytest.fixture
def controller_file(repo_dir):
    return repo_dir / "config" / "reference_controller.toml"


def instance_of(proc: ManagedProcess) -> int:
    """The instance id a controller printed in its start line, as a signed int64 (as LCM decodes it)."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        for line in proc.stdout_lines:
            match = re.search(r"instance ([0-9a-f]{16})", line)
            if match:
                value = int(match.group(1), 16)
                return value - (1 << 64) if value >= 1 << 63 else value
        time.sleep(0.01)
    raise AssertionError(f"no instance id in {proc.stdout_lines}")


class SampleStream:
    """Plausible sensor_t at about 1 kHz on a URL, from a thread, as a driver publishes them."""

    def __init__(self, url: str, channels: Channels = Channels()) -> None:
        import lcm

        self.lc, self.channels, self.types = lcm.LCM(url), channels, import_lcmtypes()
        self.stop_flag = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        msg = self.types.sensor_t()
        seq = 0
        while not self.stop_flag.is_set():
            seq += 1
            msg.utime, msg.seq = 1_000_000 + 1000 * seq, seq
            msg.position_m, msg.velocity_m_s, msg.pressure_p_pa, msg.pressure_n_pa = 0.0, float("nan"), 3e5, 3.2e5
            self.lc.publish(self.channels.sensor, msg.encode())
            time.sleep(0.001)

    def __enter__(self) -> "SampleStream":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop_flag.set()
        self.thread.join(2.0)


def statuses_of(link: LockstepLink, instance_id: int):
    return [s for s in link.statuses if s.instance_id == instance_id]


def test_a_second_controller_refuses_to_start_and_names_the_first(controller_file, build_dir):
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1"]) as first:
        first.wait_for_line("ready")
        first_id = instance_of(first)
        with SampleStream(url):  # the first answers every sample: it is heard within the window
            second = ManagedProcess([str(controller_binary()), "--config", str(controller_file), "--lcm-url", url,
                                     "--no-mlock", "--rt-priority", "0"]).start()
            code = second.proc.wait(10)
            second.stop()
        assert code == 5, second.stderr_lines
        message = " ".join(second.stderr_lines)
        assert f"another controller (instance {first_id & 0xFFFFFFFFFFFFFFFF:016x})" in message, message
        assert "refusing to start" in message and not any("ready" in line for line in second.stdout_lines)
        assert first.proc.poll() is None, "the first one keeps running"


@pytest.mark.parametrize("clock", ["sensor", "internal"])
def test_a_second_controller_started_without_the_window_makes_the_running_one_fault(controller_file, build_dir,
                                                                                    clock):
    """In both timing modes of the running one (internal clock: the receive thread
    hands the foreign ids to the loop thread)."""
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1", "--clock", clock]) as first, \
            LockstepLink(url) as link:
        first.wait_for_line("ready")
        first_id = instance_of(first)
        with SampleStream(url):
            link.pump_until(lambda: len(statuses_of(link, first_id)) > 20, 5, "the first controller's statuses")
            assert statuses_of(link, first_id)[-1].fault_code == 0
            with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1", "--startup-listen", "0"]) as second:
                second_id = instance_of(second)
                link.pump_until(lambda: statuses_of(link, first_id)[-1].fault_code == FOREIGN, 5,
                           "the first controller to fault")
                status = statuses_of(link, first_id)[-1]
                assert status.state == link.types.status_t.FAULT
                assert status.foreign_instance_id == second_id
                assert f"instance {second_id & 0xFFFFFFFFFFFFFFFF:016x}" in status.reason
                count = status.foreign_messages
                link.pump_until(lambda: statuses_of(link, first_id)[-1].foreign_messages > count + 10, 5,
                           "the foreign messages to be counted on")
                # The newcomer hears the first one too, and faults as well.
                link.pump_until(lambda: statuses_of(link, second_id) and
                           statuses_of(link, second_id)[-1].fault_code == FOREIGN, 5, "the second to fault")
                commands = [c for c in link.commands.values() if c.instance_id == first_id]
                assert all(c.u_v == 0.0 for c in commands[-5:]), "the faulted controller commands the safe voltage"


def test_a_foreign_status_faults_a_controller_that_no_sample_wakes_and_it_says_so(controller_file, build_dir):
    """Sensor clock, and no sample ever sent: the loop steps only on samples, so the one
    status that says FAULT can only come from the watch waking the loop thread on its own
    (the watch runs on an LCM instance and a thread of its own). The forged status_t is of
    this build, with another instance id, which the fault names."""
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1", "--clock", "sensor"]) as proc, \
            LockstepLink(url) as link:
        proc.wait_for_line("ready")
        own = instance_of(proc)
        link.pump(0.2)
        assert statuses_of(link, own) == [], "a controller in sensor clock publishes no status before a sample"
        forged = link.types.status_t()
        forged.instance_id = 0x1234
        link.lc.publish(link.channels.status, forged.encode())
        link.pump_until(lambda: statuses_of(link, own), 5, "a status from the controller, with no sample sent")
        status = statuses_of(link, own)[0]
        assert status.fault_code == FOREIGN and status.foreign_instance_id == 0x1234
        assert status.state == link.types.status_t.FAULT and status.foreign_messages == 1
        assert link.commands == {}, "no sample, no command"


def test_a_lone_controller_never_faults_on_its_own_messages(controller_file, build_dir, repo_dir):
    """Multicast loops every command and status back to its sender: 2 s of
    lockstep, RUNNING, with its own messages all heard and none counted."""
    from pybench.hil.plant_node import run_plant

    url = free_udpm_url()
    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml", duration_s=2.0)
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1"]) as proc, LockstepLink(url) as link:
        proc.wait_for_line("ready")
        own = instance_of(proc)
        run = run_plant(scenario, url)
        link.pump(0.3)
    assert run.foreign_commands == 0
    mine = statuses_of(link, own)
    assert len(mine) > 1000 and len(mine) == len(link.statuses)
    assert mine[-1].state == link.types.status_t.RUNNING and mine[-1].foreign_messages == 0


def test_the_plant_node_refuses_a_second_source_and_the_run_fails_saying_so(controller_file, build_dir, repo_dir,
                                                                           tmp_path, monkeypatch):
    import pybench.hil.runner as runner

    real_run_plant = runner.run_plant
    seen = {}

    def with_a_second_controller(scenario, url, *args, **kwargs):
        with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1", "--startup-listen", "0"]) as second:
            seen["id"] = instance_of(second)
            return real_run_plant(scenario, url, *args, **kwargs)

    monkeypatch.setattr(runner, "run_plant", with_a_second_controller)
    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml", duration_s=1.0)
    result = runner.run_scenario(scenario, tmp_path, progress=False, figures=False, verbose=False)
    assert not result.passed
    assert result.metrics["foreign_commands"] > 0
    failure = next(f for f in result.failures if "another controller" in f)
    truth = np.load(tmp_path / "truth.npz")
    ids = set(truth["foreign_sources"].tolist())
    assert len(ids) == 1 and f"instance {ids.pop() & 0xFFFFFFFFFFFFFFFF:016x}" in failure
    # Whichever answered first was latched; from the first foreign command on, 0 V.
    assert truth["foreign_commands"] == result.metrics["foreign_commands"]
    assert (truth["u_v"][-200:] == 0.0).all()


@pytest.mark.parametrize("read_latency_s", [0.0, 0.0015], ids=["module-on-time", "module-slower-than-the-period"])
def test_the_driver_holds_the_safe_voltage_when_a_second_source_commands(controller_file, build_dir, repo_dir,
                                                                         read_latency_s):
    """The virtual rig, amsmc-hwio and a running controller commanding the valve;
    a second controller joins (no window): the driver writes 0 V, holds it, and
    says so in hwio_status_t, with both ids. Also with a module that answers each
    read in more than a period: the driver before 8d95ce0 never wrote a command
    there ("timed out waiting for commands at the valve")."""
    port, url = free_tcp_port(), free_udpm_url()
    types = import_lcmtypes()
    with VirtualRigProcess(port, read_latency_s=read_latency_s), \
            ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.2", "--no-mlock"], realtime=True) as first, \
            HwioProcess(port, url, rt_priority=70), LockstepLink(url) as link:
        first_id = instance_of(first)
        hwio = {}
        link.lc.subscribe("AMSMC_HWIO_STATUS", lambda c, d: hwio.__setitem__("last", types.hwio_status_t.decode(d)))
        link.pump_until(lambda: "last" in hwio and hwio["last"].commands_written > 100, 10, "commands at the valve")
        assert hwio["last"].latched_source_id == first_id and hwio["last"].foreign_fault == 0
        with ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.2", "--startup-listen", "0",
                                                      "--no-mlock"], realtime=True) as second:
            second_id = instance_of(second)
            link.pump_until(lambda: hwio["last"].foreign_fault == 1, 5, "the driver's foreign-source fault")
            status = hwio["last"]
            assert status.latched_source_id == first_id and status.foreign_source_id == second_id
            # Nothing is written while both command, for as long as the latched source is
            # alive. On a loaded machine the first controller's commands can pause for the
            # driver's 20 periods: its watchdog then trips (counted), clears the latch, and
            # the next command latches again, which is one write by design. Such a window
            # is observed again (at most 3 times); a write without a trip fails at once.
            for _ in range(3):
                link.pump_until(lambda: hwio["last"].foreign_fault == 1, 5, "the driver's foreign-source fault")
                before = hwio["last"]
                link.pump_until(lambda: hwio["last"].foreign_commands > before.foreign_commands + 50, 5,
                                "more foreign commands")
                after = hwio["last"]
                if after.watchdog_trips == before.watchdog_trips:
                    assert after.commands_written == before.commands_written, "nothing written while both command"
                    break
            else:
                pytest.fail("the first controller's commands paused for the watchdog in 3 windows of 50 commands")
            assert hwio["last"].last_u_v == 0.0
            from pymodbus.client import ModbusTcpClient

            client = ModbusTcpClient("127.0.0.1", port=port)
            assert client.connect()
            try:
                assert client.read_holding_registers(0, count=1).registers[0] == 32768, "the register holds 0 V"
            finally:
                client.close()


def test_a_foreign_message_faults_the_loop_at_the_very_sample_that_follows_it(controller_file, build_dir):
    """Lockstep, sensor clock, RUNNING: a foreign command_t or status_t is published and the
    next sample right after it, 20 times over. The command that answers that very sample is
    already the safe one, and its step's status names the foreign instance and counts it:
    the fault is taken before the sample (the two come in order through one socket), not a
    sample later. A RESET and an ENABLE start each next round."""
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1"]) as proc, LockstepLink(url) as link:
        proc.wait_for_line("ready")
        own = instance_of(proc)
        t = link.types
        seq = 0

        def sample():
            nonlocal seq
            seq += 1
            command = link.exchange(1_000_000 + 1000 * seq, seq, 0.0, 3e5, 3.2e5)
            return command, link.status_for(command)

        sample()
        for round_ in range(20):
            link.request(t.request_t.ENABLE)
            for _ in range(3):
                command, status = sample()
                assert command.state == t.status_t.RUNNING and status.fault_code == 0, (round_, status.reason)
            foreign = t.status_t() if round_ % 2 else t.command_t()
            foreign.instance_id = 0x5000 + round_
            link.lc.publish(link.channels.status if round_ % 2 else link.channels.command, foreign.encode())
            command, status = sample()
            assert command.instance_id == own and command.state == t.status_t.FAULT
            assert command.u_v == 0.0, "the safe command (safe_command_v of the reference file)"
            assert status.fault_code == FOREIGN and status.foreign_instance_id == 0x5000 + round_
            assert status.foreign_messages == round_ + 1
            link.request(t.request_t.RESET)
            command, _ = sample()
            assert command.state == t.status_t.IDLE


def test_each_sample_wakes_the_loop_thread_once(controller_file, build_dir):
    """Sensor clock, 500 samples in lockstep and one ENABLE: the loop thread handles 501 LCM
    messages (the summary's loop_thread_messages). Our own command and status, which
    multicast loops back for every sample, never reach it: they are dropped in the kernel."""
    url = free_udpm_url()
    with ControllerProcess(controller_file, url, ["--watchdog-timeout", "1"]) as proc, LockstepLink(url) as link:
        proc.wait_for_line("ready")
        link.exchange(1_001_000, 1, 0.0, 3e5, 3.2e5)
        link.request(link.types.request_t.ENABLE)
        for seq in range(2, 501):
            command = link.exchange(1_000_000 + 1000 * seq, seq, 0.0, 3e5, 3.2e5)
        assert command.state == link.types.status_t.RUNNING
        assert proc.stop() == 0
    summary = next(line for line in proc.stdout_lines if "stopped in" in line)
    assert "foreign_messages=0 " in summary and summary.endswith("loop_thread_messages=501"), summary
