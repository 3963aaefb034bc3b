"""Shared fixtures: where the C++ build and the generated LCM types are.

`make test` builds first and exports AMSMC_BUILD_DIR and PYTHONPATH; running
pytest by hand works too once `make build` has run.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BUILD = Path(os.environ.get("AMSMC_BUILD_DIR", REPO / "build"))

# The generated Python types live in the build tree, never in the repository.
_types = BUILD / "lcmtypes"
if str(_types) not in sys.path:
    sys.path.insert(0, str(_types))


@pytest.fixture(scope="session")
def build_dir() -> Path:
    """The CMake build tree; fails with the command to run when it is missing."""
    if not (BUILD / "CMakeCache.txt").exists():
        pytest.fail(f"no C++ build at {BUILD}: run `make build` (or `make test`) first")
    return BUILD


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO


@pytest.fixture(scope="session")
def controller_file() -> Path:
    """config/reference_controller.toml (the shipped controller)."""
    return REPO / "config" / "reference_controller.toml"


@pytest.fixture(scope="session")
def rig():
    """config/reference_rig.toml, loaded."""
    from pybench.rig.rig_config import load_rig_config

    return load_rig_config(REPO / "config" / "reference_rig.toml")


@pytest.fixture(scope="session")
def robustness_campaign():
    """campaigns/robustness.toml, loaded: its draws are what the estimator tests run."""
    from pybench.campaign.campaigns import load_campaign

    return load_campaign(REPO / "campaigns" / "robustness.toml")


@pytest.fixture(scope="session")
def shipped_controller() -> str:
    """The text of config/reference_controller.toml."""
    return (REPO / "config" / "reference_controller.toml").read_text()


@pytest.fixture(scope="session")
def earlier_gains_controller(shipped_controller) -> str:
    """The shipped controller with AMSMC's earlier gains
    (tests/data/amsmc_earlier_gains.toml says why the estimator tests use them)."""
    import tomllib

    from pybench.campaign.tuning import set_values

    gains = tomllib.loads((REPO / "tests" / "data" / "amsmc_earlier_gains.toml").read_text())["amsmc"]
    return set_values(shipped_controller, "amsmc", gains)


def scenario_status(scenario, text: str, phi_scale: float = 1.0, psi_scale: float = 1.0):
    """status_t of ``scenario``, in process, with the controller ``text`` (its valve
    model scaled by ``phi_scale`` and ``psi_scale``)."""
    from pybench.campaign.inproc import run_inproc
    from pybench.scenario import scaled_controller_text

    text = scaled_controller_text(scenario.controller_path, scenario.law, phi_scale, psi_scale, text=text)
    return run_inproc(scenario, text, str(scenario.controller_path)).contents.of_kind("status")


def amsmc_status(campaign, draw: int, text: str):
    """status_t of AMSMC on one campaign draw, in process, with the controller ``text``
    (scaled as the campaign scales it)."""
    scenario = campaign.scenario(draw, "amsmc")
    return scenario_status(scenario, text, scenario.phi_scale, scenario.psi_scale)


def paper_status(repo_dir, text: str, law: str | None = None):
    """status_t of the paper-like scenario, in process, with the controller ``text``;
    its own law, or ``law``."""
    from pybench.scenario import load_scenario

    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml")
    return scenario_status(scenario if law is None else scenario.for_law(law), text)


def assert_lost_without_and_held_with(campaign, draw: int, without: str, with_: str, law: str = "amsmc") -> None:
    """``law`` (AMSMC unless named) loses the loop on ``draw`` with the controller text ``without``
    and holds it with ``with_``."""
    from pybench.campaign.campaigns import run_one

    off = run_one(campaign, draw, law, without)
    on = run_one(campaign, draw, law, with_)
    print({k: (off.get(k), on.get(k)) for k in ("outcome", "max_dynamic_error_mm", "saturated_fraction")})
    assert off["error"] == "" and on["error"] == ""
    assert off["outcome"] == "loss_of_loop", off["reasons"]
    assert on["outcome"] == "ok", on["reasons"]


def switched_off(text: str, key: str) -> str:
    """``text`` with its one ``key = true`` line set to false (an estimator of the shipped controller)."""
    import re

    edited, n = re.subn(rf"(?m)^{re.escape(key)} = true", f"{key} = false", text)
    assert n == 1, f"the shipped controller enables {key} in one line"
    return edited


# A short valid scenario (2 s, a 20 mm move) for tests of the scenario file and the runner.
SHORT_SCENARIO = """
name = "t"
duration_s = 2.0
[rig]
file = "{repo}/config/reference_rig.toml"
[controller]
file = "{repo}/config/reference_controller.toml"
[trajectory]
kind = "points"
positions = [0.0, 0.02]
move_s = 0.5
rest_s = 0.5
start_s = 0.2
"""


@pytest.fixture
def write_scenario(tmp_path):
    """A function writing SHORT_SCENARIO (plus ``extra``, with one ``replace``ment) to a file; returns its path."""

    def write(extra: str = "", replace: tuple[str, str] | None = None, name: str = "s.toml") -> Path:
        text = SHORT_SCENARIO.format(repo=REPO) + extra
        if replace:
            assert replace[0] in text, replace[0]
            text = text.replace(*replace)
        path = tmp_path / name
        path.write_text(text)
        return path

    return write


@pytest.fixture
def chain(repo_dir, build_dir):
    """The real chain on fresh ports: the virtual rig (Modbus/TCP, lockstep), amsmc-hwio and
    amsmc-controller, each its own process; yields (URL, a client watching the controller,
    the repository)."""
    from pybench.ctl.client import ControllerClient
    from pybench.hil.hwio_chain import HwioProcess, VirtualRigProcess, free_tcp_port
    from pybench.hil.lcm_link import free_udpm_url
    from pybench.hil.processes import ControllerProcess

    port, url = free_tcp_port(), free_udpm_url()
    procs = {}
    try:
        procs["rig"] = VirtualRigProcess(port, lockstep=True).start()
        # The watchdog counts wall time, and each ctl command is a Python process starting
        # beside the chain on a shared machine's two cores: stalls of a few hundred ms are
        # seen, so it is 2 s here (the chain itself runs on the rig's simulation time).
        procs["controller"] = ControllerProcess(repo_dir / "config" / "reference_controller.toml", url,
                                                ["--watchdog-timeout", "2.0"]).start()
        procs["hwio"] = HwioProcess(port, url, lockstep=True).start()
        client = ControllerClient(url).follow()
        client.wait_status(lambda s: s.sensor_seq > 50, 20)  # samples flow through the driver
        yield url, client, repo_dir
        client.close()
    finally:
        for name in ("hwio", "controller", "rig"):
            if name in procs:
                procs[name].stop()
