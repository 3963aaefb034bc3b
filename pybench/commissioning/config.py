"""The commissioning file: what the user measured, the limits of the run, the programme.

A commissioning run (``python -m pybench commission``) identifies a user's
rig through the real chain. It needs only what a user can measure with a
rule, a caliper and a scale, given in ``[geometry]``; everything else (the
valve's flow characteristics, the friction) is identified. The file::

    [geometry]                      # measured by the user
    bore_m = 0.08                   # m: piston diameter
    rod_m = 0.025                   # m: rod diameter, on chamber N's side
    stroke_m = 0.5                  # m: end stop to end stop; y = 0 mid-stroke
    dead_volume_p_m3 = 5.0e-5       # m^3: chamber P's volume with the carriage at the -y stop
    dead_volume_n_m3 = 5.0e-5       # m^3: chamber N's volume with the carriage at the +y stop
    moving_mass_kg = 17.0           # kg: carriage, rod, piston and payload
    supply_pressure_pa = 7.0e5      # Pa abs
    exhaust_pressure_pa = 1.0e5     # Pa abs (atmosphere)
    valve_input_limit_v = 10.0      # V: the valve's input range is +-this
    polytropic_k = 1.2              # assumed, not measured (1 isothermal .. 1.4 adiabatic)
    temperature_k = 293.0           # K: supply air temperature
    gas_constant_j_per_kg_k = 287.0

    [limits]                        # enforced by the bench: any breach aborts the run
    soft_stroke_m = [-0.23, 0.23]   # m: outside the flow step's end stops
    max_speed_m_per_s = 0.6         # m/s: |velocity estimate| above this aborts
    pressure_range_pa = [0.5e5, 7.3e5]   # Pa abs: a reading outside aborts
    end_stop_tolerance_m = 0.004    # m: in the flow step the carriage must stay this close to its stop
    holding_force_margin_n = 150.0  # N: a flow step ends before the force holding the carriage falls below this

    # Everything below is optional: left out, it follows from the geometry and from
    # what the run's probe measures (pybench.commissioning.programme.plan_programme).
    [flow]                          # step (a): carriage held at an end stop
    u_v = [0.25, 0.5, 1.0, 3.0, 10.0]   # V: step magnitudes, each applied with both signs at both stops
    hold_v = 10.0                   # V: the command that presses the carriage into its stop
    step_max_s = 2.0                # s: past this, a step that no longer progresses ends (8x: the longest)
    approach_speed_m_per_s = 0.03   # m/s: speed of the moves towards the stops
    phi_rungs = 9                   # phi's ladder: pressures held at u = 0 over the dead volume's range

    [friction]                      # step (b): constant-velocity moves, both directions
    speeds_m_per_s = [0.01, 0.02, 0.05, 0.1, 0.2, 0.3]
    travel_m = [-0.2, 0.2]          # m: the moves go from one end of this to the other
    acceleration_m_per_s2 = 1.0     # m/s^2: of the trapezoidal velocity profile
    cruise_max_s = 4.0              # s: longest constant-velocity stretch

    [validation]                    # step (c): held back from the fit
    kind = "chirp"                  # chirp | prbs: the position reference of the bench loop
    amplitude_m = 0.08              # m: about the centre of the travel
    frequency_hz = [0.2, 2.0]       # Hz: chirp start and end (prbs: its switching rate is the second)
    duration_s = 10.0               # s
    seed = 1                        # prbs only

    [gates]                         # identify's quality gates (pybench.commissioning.gates)
    max_fit_error = 0.15            # and the other limits of GateLimits, each with its default

Every value is checked once, at load (:func:`load_commissioning`), against
itself and against the others (a rod wider than the bore, a soft stroke
beyond the end stops, a friction speed above the speed limit, a step above
the valve's range are refused), with the file, the key and the value in the
message; nothing moves before that.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any

__all__ = [
    "CommissioningConfig",
    "CommissioningError",
    "FlowProgramme",
    "FrictionProgramme",
    "GateLimits",
    "Geometry",
    "Limits",
    "ValidationProgramme",
    "load_commissioning",
    "parse_commissioning",
]


class CommissioningError(ValueError):
    """A refused commissioning file: the message names the file, the key and the value."""


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CommissioningError(f"{where}.{key} must be a finite number, got {value!r}")
    return float(value)


def _numbers(where: str, key: str, value: Any, length: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or (length is not None and len(value) != length) or not value:
        want = f"a list of {length} numbers" if length else "a non-empty list of numbers"
        raise CommissioningError(f"{where}.{key} must be {want}, got {value!r}")
    return tuple(_number(where, key, v) for v in value)


def _table(cls, where: str, raw: Any):
    """Build the dataclass ``cls`` from the TOML table ``raw``: every key known, every number finite."""
    if not isinstance(raw, dict):
        raise CommissioningError(f"[{where}] must be a table, got {raw!r}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise CommissioningError(f"unknown key {where}.{unknown[0]} (known: {sorted(known)})")
    values = {}
    for name, f in known.items():
        if name not in raw:
            if f.default is not MISSING:
                continue
            raise CommissioningError(f"missing key {where}.{name}")
        value = raw[name]
        kind = str(f.type).replace(" | None", "")  # an optional key: absent means derived (see its table)
        if kind in ("float", "<class 'float'>"):
            value = _number(where, name, value)
        elif kind in ("int", "<class 'int'>"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise CommissioningError(f"{where}.{name} must be an integer, got {value!r}")
        elif kind in ("str", "<class 'str'>"):
            if not isinstance(value, str):
                raise CommissioningError(f"{where}.{name} must be a string, got {value!r}")
        elif kind == "tuple[float, float]":
            value = _numbers(where, name, value, 2)
        elif kind == "tuple[float, ...]":
            value = _numbers(where, name, value)
        values[name] = value
    return cls(**values)


def _require(condition: bool, where: str, key: str, rule: str, value: Any) -> None:
    if not condition:
        raise CommissioningError(f"{where}.{key} {rule}, got {value!r}")


@dataclass(frozen=True)
class Geometry:
    """What the user measures on the rig (SI units, pressures absolute); see the module docstring."""

    bore_m: float
    rod_m: float
    stroke_m: float
    dead_volume_p_m3: float
    dead_volume_n_m3: float
    moving_mass_kg: float
    supply_pressure_pa: float
    exhaust_pressure_pa: float
    valve_input_limit_v: float = 10.0
    polytropic_k: float = 1.2
    temperature_k: float = 293.0
    gas_constant_j_per_kg_k: float = 287.0

    def check(self, where: str = "geometry") -> None:
        for key in ("bore_m", "rod_m", "stroke_m", "dead_volume_p_m3", "dead_volume_n_m3", "moving_mass_kg",
                    "supply_pressure_pa", "exhaust_pressure_pa", "valve_input_limit_v", "temperature_k",
                    "gas_constant_j_per_kg_k"):
            _require(getattr(self, key) > 0, where, key, "must be > 0", getattr(self, key))
        _require(self.rod_m < self.bore_m, where, "rod_m", f"must be < geometry.bore_m = {self.bore_m!r}", self.rod_m)
        _require(self.supply_pressure_pa > self.exhaust_pressure_pa, where, "supply_pressure_pa",
                 f"must be > geometry.exhaust_pressure_pa = {self.exhaust_pressure_pa!r}", self.supply_pressure_pa)
        _require(1.0 <= self.polytropic_k <= 1.4, where, "polytropic_k", "must be in [1, 1.4]", self.polytropic_k)

    @property
    def area_p_m2(self) -> float:
        """S_P: the full piston area, m^2."""
        return math.pi * self.bore_m**2 / 4.0

    @property
    def area_n_m2(self) -> float:
        """S_N: the piston area less the rod's, m^2."""
        return math.pi * (self.bore_m**2 - self.rod_m**2) / 4.0

    @property
    def half_stroke_m(self) -> float:
        return 0.5 * self.stroke_m

    def volume_p_m3(self, y_m):
        """V_P(y) = V_DP + S_P (l/2 + y), m^3 (paper eq. 35)."""
        return self.dead_volume_p_m3 + self.area_p_m2 * (self.half_stroke_m + y_m)

    def volume_n_m3(self, y_m):
        """V_N(y) = V_DN + S_N (l/2 - y), m^3 (paper eq. 36)."""
        return self.dead_volume_n_m3 + self.area_n_m2 * (self.half_stroke_m - y_m)

    def pneumatic_force_n(self, p_p_pa, p_n_pa):
        """S_P p_P - S_N p_N - (S_P - S_N) P_E: the net force of the air on the carriage, N (+ towards +y)."""
        return (self.area_p_m2 * p_p_pa - self.area_n_m2 * p_n_pa
                - (self.area_p_m2 - self.area_n_m2) * self.exhaust_pressure_pa)


@dataclass(frozen=True)
class Limits:
    """The bench's limits (see the module docstring)."""

    soft_stroke_m: tuple[float, float]
    max_speed_m_per_s: float
    pressure_range_pa: tuple[float, float]
    end_stop_tolerance_m: float = 0.004
    holding_force_margin_n: float = 150.0

    def check(self, geometry: Geometry, where: str = "limits") -> None:
        lo, hi = self.soft_stroke_m
        half = geometry.half_stroke_m
        _require(-half < lo < hi < half, where, "soft_stroke_m",
                 f"must be [low, high] with -l/2 < low < high < l/2 = {half!r} m (inside the end stops)",
                 list(self.soft_stroke_m))
        _require(self.max_speed_m_per_s > 0, where, "max_speed_m_per_s", "must be > 0", self.max_speed_m_per_s)
        plo, phi = self.pressure_range_pa
        _require(0 <= plo < phi, where, "pressure_range_pa", "must be [low, high] with 0 <= low < high",
                 list(self.pressure_range_pa))
        _require(plo < geometry.exhaust_pressure_pa and phi > geometry.supply_pressure_pa, where,
                 "pressure_range_pa",
                 f"must contain [exhaust, supply] = [{geometry.exhaust_pressure_pa!r}, "
                 f"{geometry.supply_pressure_pa!r}] Pa (the flow step drives each chamber to both)",
                 list(self.pressure_range_pa))
        _require(0 < self.end_stop_tolerance_m < 0.25 * geometry.stroke_m, where, "end_stop_tolerance_m",
                 f"must be in (0, l/4 = {0.25 * geometry.stroke_m!r}) m", self.end_stop_tolerance_m)
        _require(self.holding_force_margin_n > 0, where, "holding_force_margin_n", "must be > 0",
                 self.holding_force_margin_n)


@dataclass(frozen=True)
class FlowProgramme:
    """Step (a): flow characteristics with the carriage held at an end stop.

    ``u_v`` absent: the levels follow from the probe (the smallest fills the smaller
    dead volume in about a second, then x2.5 up to the valve's range).
    ``phi_rungs``: phi's ladder, that many pressures evenly over the dead volume's
    range at each stop, each preset with the smallest level then held at u = 0.
    """

    u_v: tuple[float, ...] | None = None
    hold_v: float = 10.0
    step_max_s: float = 2.0
    approach_speed_m_per_s: float = 0.03
    phi_rungs: int = 9

    def check(self, geometry: Geometry, limits: Limits, where: str = "flow") -> None:
        lim = geometry.valve_input_limit_v
        for u in self.u_v or ():
            _require(0 < u <= lim, where, "u_v", f"must be magnitudes in (0, valve_input_limit_v = {lim!r}] V",
                     list(self.u_v))
        _require(0 < self.hold_v <= lim, where, "hold_v", f"must be in (0, {lim!r}] V", self.hold_v)
        _require(self.step_max_s > 0, where, "step_max_s", "must be > 0", self.step_max_s)
        _require(0 <= self.phi_rungs <= 50, where, "phi_rungs", "must be in [0, 50]", self.phi_rungs)
        _require(0 < self.approach_speed_m_per_s <= limits.max_speed_m_per_s, where, "approach_speed_m_per_s",
                 f"must be in (0, limits.max_speed_m_per_s = {limits.max_speed_m_per_s!r}]",
                 self.approach_speed_m_per_s)


@dataclass(frozen=True)
class FrictionProgramme:
    """Step (b): constant-velocity moves in both directions at several speeds.

    Absent keys follow from the geometry and the probe: ``speeds_m_per_s`` eight
    speeds from 4 mm/s to the smaller of half ``limits.max_speed_m_per_s`` and 0.6 of
    what the valve can drive; ``travel_m`` the soft stroke less 10 % of its span at each
    end; ``acceleration_m_per_s2`` 0.15 of the weaker side's largest force over the mass.
    A given speed or acceleration is still capped by those.
    """

    speeds_m_per_s: tuple[float, ...] | None = None
    travel_m: tuple[float, float] | None = None
    acceleration_m_per_s2: float | None = None
    cruise_max_s: float = 4.0

    def check(self, limits: Limits, where: str = "friction") -> None:
        for v in self.speeds_m_per_s or ():
            _require(0 < v < limits.max_speed_m_per_s, where, "speeds_m_per_s",
                     f"must be in (0, limits.max_speed_m_per_s = {limits.max_speed_m_per_s!r})",
                     list(self.speeds_m_per_s))
        if self.travel_m is not None:
            lo, hi = self.travel_m
            slo, shi = limits.soft_stroke_m
            _require(slo <= lo < hi <= shi, where, "travel_m",
                     f"must be [low, high] inside limits.soft_stroke_m = {list(limits.soft_stroke_m)!r}",
                     list(self.travel_m))
        if self.acceleration_m_per_s2 is not None:
            _require(self.acceleration_m_per_s2 > 0, where, "acceleration_m_per_s2", "must be > 0",
                     self.acceleration_m_per_s2)
        _require(self.cruise_max_s > 0, where, "cruise_max_s", "must be > 0", self.cruise_max_s)
        if self.speeds_m_per_s is not None and self.travel_m is not None and self.acceleration_m_per_s2 is not None:
            lo, hi = self.travel_m
            for v in self.speeds_m_per_s:  # each move must reach its speed with room to cruise
                ramp = v * v / self.acceleration_m_per_s2
                _require(ramp < 0.5 * (hi - lo), where, "speeds_m_per_s",
                         f"has {v!r} m/s, which needs {ramp:.3g} m to speed up and stop, more than half of "
                         f"travel_m ({hi - lo:.3g} m)", list(self.speeds_m_per_s))

    def travel(self, limits: Limits) -> tuple[float, float]:
        """``travel_m``, or the soft stroke less 10 % of its span at each end."""
        if self.travel_m is not None:
            return self.travel_m
        lo, hi = limits.soft_stroke_m
        return lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)


@dataclass(frozen=True)
class ValidationProgramme:
    """Step (c): an excitation held back from the fit.

    Absent keys: ``amplitude_m`` 0.3 of half the travel; ``frequency_hz`` [0.2, 2.0],
    the top capped so that the chirp's peak speed stays within the friction step's
    fastest cruise.
    """

    kind: str = "chirp"
    amplitude_m: float | None = None
    frequency_hz: tuple[float, float] | None = None
    duration_s: float = 12.0
    seed: int = 1

    def check(self, limits: Limits, friction: FrictionProgramme, where: str = "validation") -> None:
        _require(self.kind in ("chirp", "prbs"), where, "kind", "must be 'chirp' or 'prbs'", self.kind)
        lo_t, hi_t = friction.travel(limits)
        centre = 0.5 * (lo_t + hi_t)
        lo, hi = limits.soft_stroke_m
        if self.amplitude_m is not None:
            _require(0 < self.amplitude_m and lo < centre - self.amplitude_m and centre + self.amplitude_m < hi,
                     where, "amplitude_m",
                     f"must be > 0 and keep {centre!r} +- amplitude inside limits.soft_stroke_m = "
                     f"{list(limits.soft_stroke_m)!r}", self.amplitude_m)
        if self.frequency_hz is not None:
            f0, f1 = self.frequency_hz
            _require(0 < f0 < f1, where, "frequency_hz", "must be [start, end] with 0 < start < end",
                     list(self.frequency_hz))
            if self.amplitude_m is not None:
                peak_speed = 2 * math.pi * f1 * self.amplitude_m if self.kind == "chirp" else 0.0
                _require(peak_speed < limits.max_speed_m_per_s, where, "frequency_hz",
                         f"gives a peak reference speed 2 pi f amplitude = {peak_speed:.3g} m/s, not below "
                         f"limits.max_speed_m_per_s = {limits.max_speed_m_per_s!r}", list(self.frequency_hz))
        _require(self.duration_s > 0, where, "duration_s", "must be > 0", self.duration_s)


@dataclass(frozen=True)
class GateLimits:
    """The ``[gates]`` table: the quality gates' limits (:mod:`pybench.commissioning.gates` says why each)."""

    max_fit_error: float = 0.15
    max_interval_c_max: float = 0.10
    max_interval_critical_ratio: float = 0.05
    max_interval_leak: float = 0.01
    max_end_gap: float = 0.08
    max_end_gap_change: float = 0.02
    max_inner_gap: float = 0.2
    phi_gap_flow_fraction: float = 0.25
    max_validation_nrmse_position: float = 10.0
    max_validation_nrmse_force: float = 15.0
    min_steady_cruises: int = 2
    max_jackknife_coulomb: float = 0.1
    max_jackknife_viscous: float = 0.15
    max_dropped_fraction: float = 0.25

    def check(self, where: str = "gates") -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            _require(value > 0, where, f.name, "must be > 0", value)


@dataclass(frozen=True)
class CommissioningConfig:
    """A validated commissioning file; :attr:`text` is the file as read (it goes into every log)."""

    geometry: Geometry
    limits: Limits
    flow: FlowProgramme
    friction: FrictionProgramme
    validation: ValidationProgramme
    text: str
    source: str
    gates: GateLimits = GateLimits()


def parse_commissioning(text: str, source: str = "<commissioning>") -> CommissioningConfig:
    """Parse and check a commissioning file's text.

    Raises
    ------
    CommissioningError
        Naming ``source``, the key and the value of the first problem found.
    """
    try:
        raw = tomllib.loads(text)
        unknown = sorted(set(raw) - {"geometry", "limits", "flow", "friction", "validation", "gates"})
        if unknown:
            raise CommissioningError(f"unknown table [{unknown[0]}]")
        for name in ("geometry", "limits"):
            if name not in raw:
                raise CommissioningError(f"missing table [{name}]")
        geometry = _table(Geometry, "geometry", raw["geometry"])
        geometry.check()
        limits = _table(Limits, "limits", raw["limits"])
        limits.check(geometry)
        flow = _table(FlowProgramme, "flow", raw.get("flow", {}))
        flow.check(geometry, limits)
        friction = _table(FrictionProgramme, "friction", raw.get("friction", {}))
        friction.check(limits)
        validation = _table(ValidationProgramme, "validation", raw.get("validation", {}))
        validation.check(limits, friction)
        gates = _table(GateLimits, "gates", raw.get("gates", {}))
        gates.check()
    except tomllib.TOMLDecodeError as error:
        raise CommissioningError(f"{source}: not valid TOML: {error}") from None
    except CommissioningError as error:
        raise CommissioningError(f"{source}: {error}") from None
    return CommissioningConfig(geometry, limits, flow, friction, validation, text, source, gates)


def load_commissioning(path: str | Path) -> CommissioningConfig:
    """Read and check a commissioning file (see :func:`parse_commissioning`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise CommissioningError(f"{path}: cannot read: {error}") from None
    return parse_commissioning(text, str(path))
