"""ISO 6358 flow through the simulated rig's three-way servovalves.

Each chamber has a three-way servovalve with two flow paths: supply -> chamber
(sonic conductance ``C_s(u)``) and chamber -> exhaust (``C_e(u)``)::

    C_s(u) = C_leak + C_max max(u, 0) / u_lim
    C_e(u) = C_leak + C_max max(-u, 0) / u_lim        u clipped to [-u_lim, u_lim]

Chamber P gets u, chamber N gets -u. The mass flow through one path, from the
upstream pressure p_u to the downstream pressure p_d (r = p_d / p_u), is ISO
6358 with a laminar end region::

    q = C rho0 p_u sqrt(T0 / T) * 1                               r <= b   (choked)
    q = C rho0 p_u sqrt(T0 / T) * sqrt(1 - ((r - b) / (1 - b))^2)  b < r <= r_lam
    q = q(r_lam) (1 - r) / (1 - r_lam)                             r > r_lam (laminar)

and when p_d > p_u the flow reverses: ``q(C; p_u -> p_d) = -q(C; p_d -> p_u)``.
The net mass flow into a chamber at pressure p is::

    q_m(u, p) = q(C_s(u); P_S -> p) - q(C_e(u); p -> P_E)      kg/s

Smoothness, which the tests check:

* at r = b the flow is C1: the choked branch is flat in r and the subsonic
  branch leaves it with zero slope;
* at r = r_lam the flow is only C0: the laminar chord is steeper than the
  subsonic branch by the factor ``(1 + s) / s`` with ``s = (r_lam - b)/(1 - b)``
  (about 2.0 for the reference valve), because it joins the end point of a
  square-root branch to zero flow at r = 1.

For each sign of u, q_m is affine in u (q is linear in C), which is the
structure of the control model's eq. 37. At u = 0 the two leak paths give
phi(p): positive at low pressure, negative near supply, with one zero, the
leakage equilibrium pressure.

The scalar functions are numba kernels (the simulator calls them from its
compiled right-hand side); :class:`ServoValve` wraps them for array use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import brentq

from pybench.rig.rig_config import GasParameters, RigConfig, ValveParameters

__all__ = ["N_VALVE_CONSTANTS", "ServoValve", "chamber_mass_flow", "iso6358_mass_flow", "valve_constant_array"]


@njit(cache=True, error_model="numpy")
def iso6358_mass_flow(
    conductance: float, p_up: float, p_down: float, b: float, laminar_ratio: float, k_ref: float
) -> float:
    """Mass flow through one valve path, kg/s (negative when it reverses).

    Parameters
    ----------
    conductance : float
        Sonic conductance C, m^3/(s Pa).
    p_up, p_down : float
        Nominal upstream and downstream pressures, Pa abs (> 0).
    b : float
        Critical pressure ratio.
    laminar_ratio : float
        Pressure ratio above which the flow is laminar.
    k_ref : float
        ``rho0 sqrt(T0 / T)``, kg/m^3.
    """
    if p_up >= p_down:
        sign, hi, lo = 1.0, p_up, p_down
    else:
        sign, hi, lo = -1.0, p_down, p_up
    if hi <= 0.0:
        return 0.0
    r = lo / hi
    q_choked = conductance * k_ref * hi
    if r <= b:
        return sign * q_choked
    if r <= laminar_ratio:
        s = (r - b) / (1.0 - b)
        return sign * q_choked * math.sqrt(1.0 - s * s)
    s_lam = (laminar_ratio - b) / (1.0 - b)
    return sign * q_choked * math.sqrt(1.0 - s_lam * s_lam) * (1.0 - r) / (1.0 - laminar_ratio)


# Indices of the valve constant vector (see valve_constant_array); the simulator
# stores these constants at the start of its workspace.
(V_C_MAX, V_C_LEAK, V_U_LIMIT, V_INV_U_LIMIT, V_P_SUPPLY, V_P_EXHAUST, V_B, V_INV_ONE_MINUS_B,
 V_LAMINAR_RATIO, V_LAMINAR_COEF, V_K_REF, V_K_REF_P_SUPPLY, V_B_P_SUPPLY, V_INV_P_SUPPLY,
 V_P_EXHAUST_OVER_B) = range(15)
N_VALVE_CONSTANTS = 15


def valve_constant_array(valve: ValveParameters, gas: GasParameters) -> np.ndarray:
    """The constants of :func:`chamber_mass_flow`, packed (SI units), with derived terms precomputed."""
    vc = np.zeros(N_VALVE_CONSTANTS)
    b = valve.critical_ratio
    r_lam = valve.laminar_ratio
    k_ref = valve.reference_density_kg_per_m3 * math.sqrt(valve.reference_temperature_k / gas.temperature_k)
    s_lam = (r_lam - b) / (1.0 - b)
    vc[V_C_MAX] = valve.sonic_conductance_max_m3_per_s_pa
    vc[V_C_LEAK] = valve.leak_fraction * valve.sonic_conductance_max_m3_per_s_pa
    vc[V_U_LIMIT] = valve.input_limit_v
    vc[V_INV_U_LIMIT] = 1.0 / valve.input_limit_v
    vc[V_P_SUPPLY] = gas.supply_pressure_pa
    vc[V_P_EXHAUST] = gas.exhaust_pressure_pa
    vc[V_B] = b
    vc[V_INV_ONE_MINUS_B] = 1.0 / (1.0 - b)
    vc[V_LAMINAR_RATIO] = r_lam
    vc[V_LAMINAR_COEF] = math.sqrt(1.0 - s_lam * s_lam) / (1.0 - r_lam)
    vc[V_K_REF] = k_ref
    vc[V_K_REF_P_SUPPLY] = k_ref * gas.supply_pressure_pa
    vc[V_B_P_SUPPLY] = b * gas.supply_pressure_pa
    vc[V_INV_P_SUPPLY] = 1.0 / gas.supply_pressure_pa
    vc[V_P_EXHAUST_OVER_B] = gas.exhaust_pressure_pa / b
    return vc


@njit(cache=True, error_model="numpy", inline="always")
def _supply_path_flow(c, p, vc):  # pragma: no cover - compiled
    """q(c; P_S -> p), the general formula specialised to a fixed upstream pressure."""
    if p > vc[V_P_SUPPLY]:  # reverse flow, chamber above supply
        return iso6358_mass_flow(c, vc[V_P_SUPPLY], p, vc[V_B], vc[V_LAMINAR_RATIO], vc[V_K_REF])
    if p <= vc[V_B_P_SUPPLY]:
        return c * vc[V_K_REF_P_SUPPLY]
    r = p * vc[V_INV_P_SUPPLY]
    if r <= vc[V_LAMINAR_RATIO]:
        s = (r - vc[V_B]) * vc[V_INV_ONE_MINUS_B]
        return c * vc[V_K_REF_P_SUPPLY] * math.sqrt(1.0 - s * s)
    return c * vc[V_K_REF_P_SUPPLY] * vc[V_LAMINAR_COEF] * (1.0 - r)


@njit(cache=True, error_model="numpy", inline="always")
def _exhaust_path_flow(c, p, vc):  # pragma: no cover - compiled
    """q(c; p -> P_E), the general formula specialised to a fixed downstream pressure."""
    if p < vc[V_P_EXHAUST]:  # reverse flow, chamber below exhaust
        return iso6358_mass_flow(c, p, vc[V_P_EXHAUST], vc[V_B], vc[V_LAMINAR_RATIO], vc[V_K_REF])
    q_choked = c * vc[V_K_REF] * p
    if p >= vc[V_P_EXHAUST_OVER_B]:
        return q_choked
    r = vc[V_P_EXHAUST] / p
    if r <= vc[V_LAMINAR_RATIO]:
        s = (r - vc[V_B]) * vc[V_INV_ONE_MINUS_B]
        return q_choked * math.sqrt(1.0 - s * s)
    return q_choked * vc[V_LAMINAR_COEF] * (1.0 - r)


@njit(cache=True, error_model="numpy", inline="always")
def chamber_mass_flow(u: float, p: float, vc: np.ndarray) -> float:
    """Net mass flow into a chamber at pressure ``p`` (Pa) for input ``u`` (V), kg/s.

    ``q(C_s(u); P_S -> p) - q(C_e(u); p -> P_E)`` with ``u`` clipped to the
    input limit first (input saturation). ``vc`` is :func:`valve_constant_array`
    (or any array that starts with it). The two paths are the general
    :func:`iso6358_mass_flow` specialised to their fixed supply or exhaust
    pressure, which saves divisions in the simulator's inner loop; they agree
    with it to rounding (tested).
    """
    u_limit = vc[V_U_LIMIT]
    if u > u_limit:
        u = u_limit
    elif u < -u_limit:
        u = -u_limit
    opening = vc[V_C_MAX] * vc[V_INV_U_LIMIT]
    c_supply = vc[V_C_LEAK] + opening * max(u, 0.0)
    c_exhaust = vc[V_C_LEAK] + opening * max(-u, 0.0)
    return _supply_path_flow(c_supply, p, vc) - _exhaust_path_flow(c_exhaust, p, vc)


@njit(cache=True, error_model="numpy")
def _path_flow_array(c, p_up, p_down, b, laminar_ratio, k_ref, out):  # pragma: no cover - compiled
    for i in range(out.size):
        out[i] = iso6358_mass_flow(c[i], p_up[i], p_down[i], b, laminar_ratio, k_ref)


@njit(cache=True, error_model="numpy")
def _chamber_flow_array(u, p, vc, out):  # pragma: no cover - compiled
    for i in range(out.size):
        out[i] = chamber_mass_flow(u[i], p[i], vc)


@dataclass(frozen=True)
class ServoValve:
    """The simulated three-way servovalve of one chamber, for array use.

    Parameters
    ----------
    valve : ValveParameters
        Conductances, critical and laminar ratios, input limit, ISO references.
    gas : GasParameters
        Temperature and supply/exhaust pressures.
    """

    valve: ValveParameters
    gas: GasParameters

    @classmethod
    def from_rig(cls, rig: RigConfig) -> ServoValve:
        """The valve of the rig ``rig``."""
        return cls(rig.valve, rig.gas)

    @property
    def c_max(self) -> float:
        """Sonic conductance of a fully open path, m^3/(s Pa)."""
        return self.valve.sonic_conductance_max_m3_per_s_pa

    @property
    def c_leak(self) -> float:
        """Leakage sonic conductance of each path, m^3/(s Pa)."""
        return self.valve.leak_fraction * self.valve.sonic_conductance_max_m3_per_s_pa

    @property
    def k_ref(self) -> float:
        """``rho0 sqrt(T0 / T)``, kg/m^3: mass flow per unit conductance and upstream pressure."""
        return self.valve.reference_density_kg_per_m3 * math.sqrt(
            self.valve.reference_temperature_k / self.gas.temperature_k
        )

    def constant_array(self) -> np.ndarray:
        """The constants argument ``vc`` of :func:`chamber_mass_flow`."""
        return valve_constant_array(self.valve, self.gas)

    def path_mass_flow(self, conductance_m3_per_s_pa, p_up_pa, p_down_pa):
        """ISO 6358 mass flow through one path, kg/s (arrays broadcast; scalars give a scalar)."""
        shape = np.broadcast(conductance_m3_per_s_pa, p_up_pa, p_down_pa).shape
        c, pu, pd = (np.ascontiguousarray(np.broadcast_to(a, shape), dtype=float).ravel()
                     for a in (conductance_m3_per_s_pa, p_up_pa, p_down_pa))
        out = np.empty(c.size)
        _path_flow_array(c, pu, pd, self.valve.critical_ratio, self.valve.laminar_ratio, self.k_ref, out)
        return out.reshape(shape)[()]

    def mass_flow(self, u_v, p_pa):
        """Net mass flow q_m(u, p) into a chamber, kg/s (arrays broadcast; scalars give a scalar).

        Parameters
        ----------
        u_v : array_like
            Valve input, V (clipped to the input limit).
        p_pa : array_like
            Chamber pressure, Pa abs.
        """
        shape = np.broadcast(u_v, p_pa).shape
        u, p = (np.ascontiguousarray(np.broadcast_to(a, shape), dtype=float).ravel() for a in (u_v, p_pa))
        out = np.empty(u.size)
        _chamber_flow_array(u, p, self.constant_array(), out)
        return out.reshape(shape)[()]

    def leakage_equilibrium_pressure_pa(self) -> float:
        """The chamber pressure where the u = 0 leak flows balance, Pa abs.

        q_m(0, p) decreases from > 0 at P_E to < 0 at P_S, so the root is unique.

        Raises
        ------
        ValueError
            If there is no leakage (``valve.leak_fraction`` = 0): every pressure
            is then an equilibrium.
        """
        if self.c_leak <= 0.0:
            raise ValueError(
                f"valve.leak_fraction must be > 0 for a leakage equilibrium, got {self.valve.leak_fraction!r}"
            )
        vc = self.constant_array()
        return float(brentq(lambda p: chamber_mass_flow(0.0, p, vc),
                            self.gas.exhaust_pressure_pa, self.gas.supply_pressure_pa,
                            xtol=1e-9, rtol=4 * np.finfo(float).eps))
