"""Laws with settings that suit a shipped plant, and its reference: a starting point.

The settings come from the plant's ``example`` dict (:class:`smcsiso.plants.Plant`):
the surface slopes ``c``, ``u_max``, a switching gain ``eta`` and the reference sine.
The other gains follow from them by the rules below, the same for every plant, so a
comparison of the laws on one plant has the same surface and the same robustness
budget eta for all of them.
"""

from __future__ import annotations

import math

import numpy as np

from smcsiso.laws import LAWS, Law
from smcsiso.plants import Plant, custom_plant
from smcsiso.simulation import sine_reference

__all__ = ["example_law", "example_reference", "pendulum"]


def _pendulum_f(t, x, p):
    # p = [g0/l (1/s^2), b (1/s), 1/(m l^2) (1/(kg m^2))]
    return -p[0] * math.sin(x[0]) - p[1] * x[1]


def _pendulum_g(t, x, p, branch):
    return p[2]


def _pendulum_dynamics(t, x, u, p, dx):
    dx[0] = x[1]
    dx[1] = -p[0] * math.sin(x[0]) - p[1] * x[1] + p[2] * u


def pendulum(mass_kg: float = 1.0, length_m: float = 0.5, damping_per_s: float = 0.2) -> Plant:
    """A user-defined plant as a user writes one: a damped pendulum driven by a torque, built
    by :func:`smcsiso.custom_plant` from three functions (n = 2).

    ``theta'' = -(g0/l) sin(theta) - b theta' + u / (m l^2)``: the point-mass pendulum of
    mechanics textbooks (e.g. Khalil, *Nonlinear Systems*, 3rd ed., 2002, Section 1.2.1),
    with viscous damping b per unit of inertia; x = [theta (rad), omega (rad/s)], U in N m.
    """
    return custom_plant("pendulum", 2, 2, _pendulum_f, _pendulum_g, _pendulum_dynamics,
                        params=[9.81 / length_m, damping_per_s, 1.0 / (mass_kg * length_m**2)],
                        output_unit="rad", input_unit="N m",
                        example={"c": [10.0], "u_max": 20.0, "eta": 5.0, "boundary_width": 0.05, "kp": 10.0,
                                 "gamma_c": 10.0, "gamma_k": 100.0, "reference": (0.5, 0.25, 0.0),
                                 "disturbance": 0.5})


def example_reference(plant: Plant, duration_s: float = 20.0, dt: float = 1.0e-3) -> np.ndarray:
    """The plant's example sine (started by a 1 s smooth ramp), sampled every ``dt`` over ``duration_s``."""
    amplitude, frequency_hz, offset = plant.example["reference"]
    t = np.arange(int(round(duration_s / dt)) + 1) * dt
    return sine_reference(t, plant.order, amplitude, frequency_hz, offset, ramp_s=1.0)


def example_law(table: str, plant: Plant, **overrides) -> Law:
    """The law of table ``table`` (a key of :data:`smcsiso.LAWS`) with settings for ``plant``.

    Rules, with c and eta from ``plant.example``:

    - smc: c, eta; smc_boundary: also ``boundary_width = plant.example["boundary_width"]``;
    - super_twisting: ``lambda = 1.5 sqrt(eta)``, ``alpha = 1.1 eta`` (Levant's
      rule for a disturbance whose derivative is bounded by eta);
    - amsmc_paper and amsmc: c_hat(0) = c in the box [c/2, 2c]; theta(0) =
      [example kp, 0]; gamma_c and gamma_k from the example, theta_bound 10 kp;
      S' filtered with tau = 2 ms;
    - backstepping: k_i = c_{n-1} / 2 (or 10 1/s for n = 1).

    ``overrides`` replace any key.

    Raises
    ------
    KeyError
        An unknown table.
    """
    e = plant.example
    n = plant.order
    c = list(e["c"])
    common = {"u_max": e["u_max"]}
    if table in ("smc", "smc_boundary", "super_twisting"):
        params = {"c": c}
        if table == "super_twisting":
            params.update({"lambda": 1.5 * float(np.sqrt(e["eta"])), "alpha": 1.1 * e["eta"]})
        else:
            params["eta"] = e["eta"]
        if table == "smc_boundary":
            params["boundary_width"] = e["boundary_width"]
    elif table in ("amsmc_paper", "amsmc"):
        lo = [0.5 * v for v in c]
        hi = [2.0 * v for v in c]
        kp = e["kp"]
        params = {"c_initial": c, "c_min": lo, "gamma_c": [e["gamma_c"]] * (n - 1), "theta_initial": [kp, 0.0],
                  "theta_bound": 10.0 * kp, "s_dot_filter_tau_s": 0.002}
        if table == "amsmc_paper":
            params.update({"c_bound": hi, "gamma_k": e["gamma_k"]})
        else:
            params.update({"c_max": hi, "c_bound": hi, "gamma_theta": [e["gamma_k"], e["gamma_k"]],
                           "theta_min": [0.0, 0.0], "theta_max": [10.0 * kp, 1.0]})
    elif table == "backstepping":
        params = {"k": [c[-1] / 2.0 if n > 1 else 10.0] * n}
    else:
        raise KeyError(f"unknown law table {table!r}: expected one of {', '.join(LAWS)}")
    params.update(common)
    params.update(overrides)
    return LAWS[table](n, **params)
