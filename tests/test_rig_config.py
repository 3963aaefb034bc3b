"""Loading and validating the rig configuration (pybench.rig.rig_config)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pybench.rig.rig_config import LoadProfile, MechanicsParameters, RigConfig, load_rig_config

RIG_FILE = Path(__file__).resolve().parent.parent / "config" / "reference_rig.toml"
RIG = load_rig_config(RIG_FILE)


def test_reference_rig_holds_the_papers_and_the_assumed_values():
    m, g, v, s = RIG.mechanics, RIG.gas, RIG.valve, RIG.sensors
    assert (m.mass_kg, m.stroke_m) == (17.0, 0.5)  # paper
    assert (m.piston_area_p_m2, m.piston_area_n_m2) == (5.027e-3, 4.536e-3)
    assert (g.supply_pressure_pa, g.exhaust_pressure_pa, g.polytropic_k) == (7.0e5, 1.0e5, 1.2)
    assert (v.sonic_conductance_max_m3_per_s_pa, v.critical_ratio, v.leak_fraction) == (2.75e-8, 0.3, 0.02)
    assert v.spool_lag_enabled is False
    assert (s.position.range_m, s.position.bits) == ((-0.25, 0.25), 16)
    assert (s.pressure.range_pa, s.pressure.bits) == ((0.0, 7.0e5), 16)
    assert s.velocity.enabled is False
    assert RIG.sampling.period_s == 1e-3
    assert (RIG.initial.pressure_p_pa, RIG.initial.pressure_n_pa) == (None, None)  # leakage equilibrium
    assert RIG.load.kind == "none"


@pytest.mark.parametrize(
    "overrides, path, value",
    [
        ({"mechanics": {"mass_kg": 47.0}}, "mechanics.mass_kg", 47.0),
        ({"mechanics": {"mass_kg": 47}}, "mechanics.mass_kg", 47.0),  # TOML integers become floats
        ({"valve": {"spool_lag_enabled": True}}, "valve.spool_lag_enabled", True),
        ({"sensors": {"pressure": {"noise_sigma_pa": 700.0}}}, "sensors.pressure.noise_sigma_pa", 700.0),
        ({"sensors": {"position": {"delay_samples": 2}}}, "sensors.position.delay_samples", 2),
        ({"sensors": {"velocity": {"enabled": True}}}, "sensors.velocity.enabled", True),
        ({"initial": {"pressure_p_pa": 3.0e5}}, "initial.pressure_p_pa", 3.0e5),
        ({"load": {"kind": "step", "amplitude_n": 100.0}}, "load.kind", "step"),
        ({"simulator": {"max_substep_s": 1e-4}}, "simulator.max_substep_s", 1e-4),
    ],
)
def test_override_replaces_one_value_and_leaves_the_rest(overrides, path, value):
    changed = RIG.with_overrides(overrides)
    obj = changed
    for part in path.split("."):
        obj = getattr(obj, part)
    assert obj == value and type(obj) is type(value)
    assert changed.gas == RIG.gas
    assert load_rig_config(RIG_FILE, overrides) == changed
    assert RIG == load_rig_config(RIG_FILE)  # frozen: the base is untouched


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"mechanics": {"mas_kg": 47.0}}, "mechanics.mas_kg"),
        ({"mechanic": {"mass_kg": 47.0}}, "mechanic"),
        ({"sensors": {"position": {"bitz": 12}}}, "sensors.position.bitz"),
        ({"sensors": {"temperature": {}}}, "sensors.temperature"),
        ({"TABLE": "x"}, "TABLE"),
    ],
)
def test_unknown_override_key_is_refused_naming_it(overrides, key):
    with pytest.raises(ValueError, match=f"unknown override key '{re.escape(key)}'"):
        RIG.with_overrides(overrides)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"mechanics": {"mass_kg": -1.0}}, "mechanics.mass_kg must be > 0, got -1.0"),
        ({"mechanics": {"mass_kg": 0}}, "mechanics.mass_kg must be > 0, got 0.0"),
        ({"mechanics": {"mass_kg": float("nan")}}, "mechanics.mass_kg must be finite, got nan"),
        ({"mechanics": {"mass_kg": "17"}}, "mechanics.mass_kg must be a number, got '17'"),
        ({"mechanics": {"mass_kg": True}}, "mechanics.mass_kg must be a number, got True"),
        ({"mechanics": {"dead_volume_n_m3": 0.0}}, "mechanics.dead_volume_n_m3 must be > 0, got 0.0"),
        ({"mechanics": {"coulomb_friction_n": -5.0}}, "mechanics.coulomb_friction_n must be >= 0, got -5.0"),
        ({"mechanics": {"end_stop_damping_depth_m": -1e-4}}, "mechanics.end_stop_damping_depth_m must be >= 0"),
        ({"mechanics": {"stribeck_peak_ratio": 0.9}}, "mechanics.stribeck_peak_ratio must be >= 1.0, got 0.9"),
        ({"mechanics": {"stribeck_velocity_m_per_s": 0.0}}, "mechanics.stribeck_velocity_m_per_s must be > 0"),
        ({"valve": {"critical_ratio": 1.2}}, "valve.critical_ratio must be in the open interval (0, 1), got 1.2"),
        ({"valve": {"critical_ratio": 0.0}}, "valve.critical_ratio must be in the open interval (0, 1), got 0.0"),
        ({"valve": {"laminar_ratio": 0.2}}, "valve.laminar_ratio must be > valve.critical_ratio = 0.3, got 0.2"),
        ({"valve": {"leak_fraction": 1.0}}, "valve.leak_fraction must be in [0, 1), got 1.0"),
        ({"valve": {"spool_lag_enabled": 1}}, "valve.spool_lag_enabled must be true or false, got 1"),
        # 0.4 x the 0.2 ms RK4 sub-step: a faster lag diverged (6e6 V at 71 us); 80 us is the bound
        ({"valve": {"spool_lag_enabled": True, "spool_lag_s": 7.9e-5}}, "valve.spool_lag_s must be >= 0.4 x"),
        ({"gas": {"polytropic_k": 1.67}}, "gas.polytropic_k must be in [1.0, 1.4], got 1.67"),
        ({"gas": {"supply_pressure_pa": 0.9e5}},
         "gas.supply_pressure_pa must be > gas.exhaust_pressure_pa = 100000.0, got 90000.0"),
        ({"sensors": {"position": {"bits": 0}}}, "sensors.position.bits must be in [1, 32], got 0"),
        ({"sensors": {"position": {"bits": 16.0}}}, "sensors.position.bits must be an integer, got 16.0"),
        ({"sensors": {"pressure": {"range_pa": [7e5, 0.0]}}},
         "sensors.pressure.range_pa must be [low, high] with low < high, got (700000.0, 0.0)"),
        ({"sensors": {"pressure": {"range_pa": [0.0]}}}, "sensors.pressure.range_pa must be a list of 2 numbers"),
        ({"sensors": {"pressure": {"noise_sigma_pa": -1.0}}}, "sensors.pressure.noise_sigma_pa must be >= 0"),
        ({"sensors": {"velocity": {"delay_samples": -1}}}, "sensors.velocity.delay_samples must be in [0, 1000]"),
        ({"sampling": {"period_s": 0.0}}, "sampling.period_s must be > 0, got 0.0"),
        ({"simulator": {"max_substep_s": -1e-4}}, "simulator.max_substep_s must be > 0"),
        ({"initial": {"position_m": 0.3}}, "initial.position_m must be inside the stroke [-0.25, 0.25] m, got 0.3"),
        ({"initial": {"pressure_n_pa": -2.0}}, "initial.pressure_n_pa must be > 0, got -2.0"),
        ({"load": {"kind": "impulse"}}, "load.kind must be one of ['none', 'step', 'ramp', 'sine'], got 'impulse'"),
        ({"load": {"kind": "ramp"}}, "load.duration_s must be > 0 for a ramp load, got 0.0"),
        ({"load": {"kind": "sine", "amplitude_n": 5.0}}, "load.frequency_hz must be > 0 for a sine load, got 0.0"),
        ({"mechanics": 47.0}, "override 'mechanics' must be a table (a mapping), got 47.0"),
    ],
)
def test_bad_value_raises_naming_the_key_and_the_value(overrides, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        RIG.with_overrides(overrides)


def test_unknown_or_missing_key_in_the_file_is_refused(tmp_path):
    text = RIG_FILE.read_text()
    typo = tmp_path / "typo.toml"
    typo.write_text(text.replace("mass_kg = 17.0", "mass_kgs = 17.0"))
    with pytest.raises(ValueError, match=r"unknown key 'mechanics.mass_kgs'"):
        load_rig_config(typo)
    missing = tmp_path / "missing.toml"
    missing.write_text(text.replace("mass_kg = 17.0", ""))
    with pytest.raises(ValueError, match=r"missing key 'mechanics.mass_kg'"):
        load_rig_config(missing)


def test_a_rig_file_without_the_simulation_tables_loads_with_defaults(tmp_path):
    text = RIG_FILE.read_text()
    head = text[: text.index("[simulator]")]
    head = re.sub(r"^end_stop_damping_depth_m.*\n.*\n", "", head, flags=re.M)
    old = tmp_path / "old.toml"
    old.write_text(head)
    rig = load_rig_config(old)
    assert rig.simulator == RIG.simulator and rig.initial == RIG.initial and rig.load == RIG.load
    assert rig.mechanics.end_stop_damping_depth_m == MechanicsParameters.__dataclass_fields__[
        "end_stop_damping_depth_m"].default


def test_round_trip_through_a_mapping_gives_the_same_config():
    assert RigConfig.from_mapping(RIG.to_mapping()) == RIG


@pytest.mark.parametrize(
    "profile, times, forces",
    [
        (LoadProfile(), [0.0, 1.0], [0.0, 0.0]),
        (LoadProfile("step", 120.0, start_s=0.5), [0.0, 0.4999, 0.5, 3.0], [0.0, 0.0, 120.0, 120.0]),
        (LoadProfile("ramp", -80.0, start_s=1.0, duration_s=2.0), [0.5, 1.0, 2.0, 3.0, 9.0],
         [0.0, 0.0, -40.0, -80.0, -80.0]),
        (LoadProfile("sine", 50.0, start_s=0.25, frequency_hz=2.0), [0.0, 0.25, 0.375, 0.5, 0.625],
         [0.0, 0.0, 50.0, 0.0, -50.0]),
    ],
)
def test_load_profile_evaluates_the_stated_force(profile, times, forces):
    # atol: sin(pi) is 1.2e-16, not 0, times the 50 N amplitude.
    assert_allclose(profile.force_n(np.array(times)), forces, rtol=1e-15, atol=1e-13)
    assert isinstance(profile.force_n(times[-1]), float)
