"""An independent reference model of the simulated rig, for the tests only.

It is written again from the reference rig's equations (docs/design/simulated-rig.md) and the paper's eqs. 31-36
in plain Python/numpy, sharing nothing with the compiled kernels of
``pybench.rig.simulator`` and ``pybench.rig.valve`` but the parameter values, and is
integrated with scipy's ``solve_ivp`` (Radau, rtol 1e-9), restarted at every
change of the zero-order-held input so that the integrator never steps across
an input discontinuity.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from pybench.rig.rig_config import RigConfig

__all__ = ["ReferenceRig", "reference_flow"]


def reference_flow(conductance, p_up, p_down, b, laminar_ratio, rho0, t0, temperature):
    """ISO 6358 mass flow p_up -> p_down, kg/s, negative when p_down > p_up."""
    if p_down > p_up:
        return -reference_flow(conductance, p_down, p_up, b, laminar_ratio, rho0, t0, temperature)
    r = p_down / p_up
    choked = conductance * rho0 * p_up * math.sqrt(t0 / temperature)
    if r <= b:
        return choked
    if r <= laminar_ratio:
        return choked * math.sqrt(1.0 - ((r - b) / (1.0 - b)) ** 2)
    at_boundary = choked * math.sqrt(1.0 - ((laminar_ratio - b) / (1.0 - b)) ** 2)
    return at_boundary * (1.0 - r) / (1.0 - laminar_ratio)


class ReferenceRig:
    """Right-hand side ``f(t, x, u)`` of the rig, x = (y, v, p_P, p_N[, u_s]).

    The spool state u_s is present only when the rig's spool lag is enabled.
    """

    def __init__(self, rig: RigConfig) -> None:
        self.rig = rig
        self.spool = rig.valve.spool_lag_enabled

    def chamber_flow(self, u, p):
        """q_m(u, p) = q(C_s(u); P_S -> p) - q(C_e(u); p -> P_E), kg/s."""
        v, g = self.rig.valve, self.rig.gas
        u = float(np.clip(u, -v.input_limit_v, v.input_limit_v))
        c_max = v.sonic_conductance_max_m3_per_s_pa
        c_leak = v.leak_fraction * c_max
        opening = c_max / v.input_limit_v
        args = (v.critical_ratio, v.laminar_ratio, v.reference_density_kg_per_m3, v.reference_temperature_k,
                g.temperature_k)
        into = reference_flow(c_leak + opening * max(u, 0.0), g.supply_pressure_pa, p, *args)
        out_of = reference_flow(c_leak + opening * max(-u, 0.0), p, g.exhaust_pressure_pa, *args)
        return into - out_of

    def load(self, t, t_segment_mid):
        """F_load; a step load is evaluated at the middle of the integration segment, which
        ``simulate`` splits at the step's switching instant (pass it in ``breaks``)."""
        ld = self.rig.load
        if ld.kind == "step":
            return ld.amplitude_n if t_segment_mid >= ld.start_s else 0.0
        if ld.kind == "none" or t < ld.start_s:
            return 0.0
        if ld.kind == "ramp":
            return ld.amplitude_n * min(1.0, (t - ld.start_s) / ld.duration_s)
        return ld.amplitude_n * math.sin(2 * math.pi * ld.frequency_hz * (t - ld.start_s))

    def stop_force(self, y, v):
        """Contact force, N, along -y (it pushes the carriage back into the stroke)."""
        m = self.rig.mechanics
        upper = y - m.stroke_m / 2
        lower = -m.stroke_m / 2 - y
        depth = m.end_stop_damping_depth_m
        for penetration, inward in ((upper, 1.0), (lower, -1.0)):
            if penetration > 0:
                ramp = 1.0 if depth == 0 else min(1.0, penetration / depth)
                push = m.end_stop_stiffness_n_per_m * penetration + ramp * m.end_stop_damping_n_s_per_m * inward * v
                return inward * max(push, 0.0)
        return 0.0

    def __call__(self, t, x, u, t_segment_mid=0.0):
        m, g = self.rig.mechanics, self.rig.gas
        y, v, p_p, p_n = x[0], x[1], x[2], x[3]
        u_valve = x[4] if self.spool else u  # chamber_flow clips to the input limit
        volume_p = m.dead_volume_p_m3 + m.piston_area_p_m2 * (m.stroke_m / 2 + y)
        volume_n = m.dead_volume_n_m3 + m.piston_area_n_m2 * (m.stroke_m / 2 - y)
        rt = g.gas_constant_j_per_kg_k * g.temperature_k
        k = g.polytropic_k
        # eq. 34 as written in the paper
        dp_p = k * rt / volume_p * (self.chamber_flow(u_valve, p_p) - m.piston_area_p_m2 / rt * p_p * v)
        dp_n = k * rt / volume_n * (self.chamber_flow(-u_valve, p_n) + m.piston_area_n_m2 / rt * p_n * v)
        # Stribeck: the dry friction level falls from F_s at rest to F_c over v_s
        dry = m.coulomb_friction_n * (1.0 + (m.stribeck_peak_ratio - 1.0) * math.exp(-(v / m.stribeck_velocity_m_per_s) ** 2))
        friction = m.viscous_friction_n_s_per_m * v + dry * math.tanh(v / m.coulomb_smoothing_m_per_s)
        force = (m.piston_area_p_m2 * p_p - m.piston_area_n_m2 * p_n - friction
                 - (m.piston_area_p_m2 - m.piston_area_n_m2) * g.exhaust_pressure_pa
                 - self.load(t, t_segment_mid) - self.stop_force(y, v))
        dx = [v, force / m.mass_kg, dp_p, dp_n]
        if self.spool:
            u_cmd = float(np.clip(u, -self.rig.valve.input_limit_v, self.rig.valve.input_limit_v))
            dx.append((u_cmd - x[4]) / self.rig.valve.spool_lag_s)
        return dx

    def simulate(self, x0, u_sequence, dt, method="Radau", rtol=1e-9, breaks=()):
        """States at the sample instants, shape (n + 1, len(x0)); u held over each sample.

        The integration restarts wherever u changes and at the sample indices in
        ``breaks`` (e.g. where a step load switches), nowhere else, and its
        absolute tolerances are set per state: 1e-12 m, 1e-10 m/s, 1e-4 Pa
        (and 1e-10 V for the spool), far below the tolerances of the comparison.
        """
        u_sequence = np.asarray(u_sequence, dtype=float)
        atol = [1e-12, 1e-10, 1e-4, 1e-4, 1e-10][: len(x0)]
        out = np.empty((u_sequence.size + 1, len(x0)))
        out[0] = x0
        x = np.asarray(x0, dtype=float)
        i = 0
        while i < u_sequence.size:
            j = i
            while j + 1 < u_sequence.size and u_sequence[j + 1] == u_sequence[i] and j + 1 not in breaks:
                j += 1
            t_eval = dt * np.arange(i + 1, j + 2)
            sol = solve_ivp(self, (dt * i, dt * (j + 1)), x, method=method, t_eval=t_eval, rtol=rtol,
                            atol=atol, args=(u_sequence[i], dt * (i + j + 1) / 2))
            if not sol.success:
                raise RuntimeError(sol.message)
            out[i + 1 : j + 2] = sol.y.T
            x = sol.y[:, -1]
            i = j + 1
        return out
