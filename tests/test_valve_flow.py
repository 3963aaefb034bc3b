"""ISO 6358 flow of the simulated servovalve (pybench.rig.valve) against its closed form.

The expected values come from the closed-form ISO 6358 expressions, written
again here and in ``rig_reference.reference_flow``, never from the module
under test.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pybench.rig.rig_config import load_rig_config
from pybench.rig.valve import ServoValve, chamber_mass_flow, iso6358_mass_flow
from rig_reference import reference_flow

RIG = load_rig_config(Path(__file__).resolve().parent.parent / "config" / "reference_rig.toml")
VALVE = ServoValve.from_rig(RIG)
B = RIG.valve.critical_ratio
R_LAM = RIG.valve.laminar_ratio
C_MAX = RIG.valve.sonic_conductance_max_m3_per_s_pa
C_LEAK = RIG.valve.leak_fraction * C_MAX
P_S = RIG.gas.supply_pressure_pa
P_E = RIG.gas.exhaust_pressure_pa
K_REF = RIG.valve.reference_density_kg_per_m3 * math.sqrt(RIG.valve.reference_temperature_k / RIG.gas.temperature_k)
S_LAM = (R_LAM - B) / (1 - B)
# Same formulas evaluated in a different order: a few ulps apart at most.
RTOL_SAME_FORMULA = 1e-14


def q(c, p_up, p_down):
    return iso6358_mass_flow(c, p_up, p_down, B, R_LAM, K_REF)


def choked(c, p_up):
    return c * K_REF * p_up


def ref(c, p_up, p_down):
    return reference_flow(c, p_up, p_down, B, R_LAM, RIG.valve.reference_density_kg_per_m3,
                          RIG.valve.reference_temperature_k, RIG.gas.temperature_k)


def test_choked_flow_of_the_full_valve_has_the_expected_size():
    # C_max rho0 P_S sqrt(T0/T) = 2.75e-8 * 1.185 * 7e5 * sqrt(293.15/293): a ~700 l/min valve, in kg/s.
    assert_allclose(q(C_MAX, P_S, 0.0), 2.75e-8 * 1.185 * 7e5 * math.sqrt(293.15 / 293.0), rtol=RTOL_SAME_FORMULA)


@pytest.mark.parametrize("p_up", [2.0e5, 4.5e5, 7.0e5])
@pytest.mark.parametrize("ratio", [0.0, 0.05, 0.15, 0.25, 0.3])
def test_choked_flow_does_not_depend_on_downstream_pressure(p_up, ratio):
    assert_allclose(q(C_MAX, p_up, ratio * p_up), choked(C_MAX, p_up), rtol=RTOL_SAME_FORMULA)


@pytest.mark.parametrize("p", [1.0e5, 3.3e5, 5.3e5, 7.0e5])
@pytest.mark.parametrize("c", [C_LEAK, C_MAX])
def test_flow_is_zero_at_equal_pressures(p, c):
    assert q(c, p, p) == 0.0


@pytest.mark.parametrize(
    "p_a, p_b",
    [(7.0e5, 1.0e5), (7.0e5, 3.0e5), (5.0e5, 4.9e5), (6.0e5, 5.997e5), (1.00005e5, 1.0e5)],
)
def test_flow_sign_flips_when_pressures_swap(p_a, p_b):
    assert q(C_MAX, p_a, p_b) > 0
    assert q(C_MAX, p_b, p_a) == -q(C_MAX, p_a, p_b)


@pytest.mark.parametrize(
    "ratio, shape",
    [
        (0.1, 1.0),  # choked
        (0.3, 1.0),  # choked, at b
        (0.5, math.sqrt(1 - ((0.5 - 0.3) / 0.7) ** 2)),  # subsonic
        (0.9, math.sqrt(1 - ((0.9 - 0.3) / 0.7) ** 2)),  # subsonic
        (0.999, math.sqrt(1 - (0.699 / 0.7) ** 2)),  # subsonic, at the laminar boundary
        (0.9995, math.sqrt(1 - (0.699 / 0.7) ** 2) * 0.5),  # laminar: half-way from 0.999 to 1
        (1.0, 0.0),
    ],
)
def test_flow_matches_the_closed_form_of_each_branch(ratio, shape):
    p_up = 6.0e5
    # rtol: 1e-12, the closed form here is written with the literal b = 0.3 and r_lam = 0.999
    # while the kernel computes from the configured doubles; a few hundred ulps of the sqrt's
    # argument near r = 1 (where 1 - s^2 is ~3e-3) bound the difference.
    assert_allclose(q(C_MAX, p_up, ratio * p_up), choked(C_MAX, p_up) * shape, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("boundary", [B, R_LAM])
def test_flow_is_continuous_at_the_branch_boundaries(boundary):
    p_up = 7.0e5
    delta = 1e-12
    below = q(C_MAX, p_up, (boundary - delta) * p_up)
    above = q(C_MAX, p_up, (boundary + delta) * p_up)
    # A jump would be O(q_choked); continuity leaves |slope| * 2 delta (slope < 60 q_choked per
    # unit ratio on both sides) plus rounding.
    assert abs(above - below) <= 60 * 2 * delta * choked(C_MAX, p_up) + 1e-15


@pytest.mark.parametrize("delta", [1e-2, 1e-3, 1e-4, 1e-5])
def test_flow_is_c1_at_the_critical_ratio(delta):
    # Left of b the choked flow is flat in r; right of b the one-sided difference quotient
    # is (sqrt(1 - (delta/(1-b))^2) - 1) / delta ~ -delta / (2 (1-b)^2), which -> 0 with
    # delta: the slopes match at r = b. The bound delta / (1-b)^2 is twice that asymptote.
    p_up = 7.0e5
    qc = choked(C_MAX, p_up)
    left = (q(C_MAX, p_up, B * p_up) - q(C_MAX, p_up, (B - delta) * p_up)) / delta / qc
    right = (q(C_MAX, p_up, (B + delta) * p_up) - q(C_MAX, p_up, B * p_up)) / delta / qc
    assert abs(left) <= 1e-9  # exactly flat up to rounding of (b - delta) * p_up
    assert abs(right) <= delta / (1 - B) ** 2


def test_flow_is_only_c0_at_the_laminar_ratio_with_the_stated_slope_ratio():
    # At r_lam the laminar chord joins the square-root branch to zero flow at r = 1, so it is
    # steeper than the subsonic branch by (1 + s)/s, s = (r_lam - b)/(1 - b) (~2.0014): the flow
    # is continuous (previous test) but its slope jumps. One-sided difference quotients with
    # delta = 1e-8: truncation delta q''/(2 q') ~ 3e-6 relative on the subsonic side (q'' ~ 1.7e4
    # q_choked near r_lam), zero on the linear side; rounding eps / delta ~ 2e-8. Hence rtol 1e-4.
    p_up = 7.0e5
    qc = choked(C_MAX, p_up)
    delta = 1e-8
    left = (q(C_MAX, p_up, R_LAM * p_up) - q(C_MAX, p_up, (R_LAM - delta) * p_up)) / delta / qc
    right = (q(C_MAX, p_up, (R_LAM + delta) * p_up) - q(C_MAX, p_up, R_LAM * p_up)) / delta / qc
    assert_allclose(left, -S_LAM / ((1 - B) * math.sqrt(1 - S_LAM**2)), rtol=1e-4)
    assert_allclose(right, -math.sqrt(1 - S_LAM**2) / (1 - R_LAM), rtol=1e-4)
    assert_allclose(right / left, (1 + S_LAM) / S_LAM, rtol=1e-4)


def test_flow_reaches_choked_value_exactly_at_b_and_decreases_monotonically_above():
    p_up = 7.0e5
    assert q(C_MAX, p_up, B * p_up) == choked(C_MAX, p_up)
    ratios = np.linspace(B, 1.0, 20001)
    flows = VALVE.path_mass_flow(C_MAX, p_up, ratios * p_up)
    assert np.all(np.diff(flows) < 0)
    assert flows[-1] == 0.0


@pytest.mark.parametrize("u", [-12.0, -10.0, -7.5, -2.0, -0.5, 0.0, 0.5, 1.0, 4.0, 10.0, 12.0])
def test_chamber_flow_is_supply_path_minus_exhaust_path(u):
    # Against the independent reference, over pressures that include reverse flow on both
    # paths (p < P_E and p > P_S). The kernel's supply/exhaust paths are the general formula
    # specialised to a fixed pressure (a multiplication by 1/P_S instead of a division): they
    # agree to rounding, relative to the full-scale flow of the valve.
    p = np.r_[np.linspace(0.5e5, 7.5e5, 1401), P_E, P_S, B * P_S, P_E / B, R_LAM * P_S, P_E / R_LAM]
    u_clip = min(max(u, -10.0), 10.0)
    c_s = C_LEAK + C_MAX * max(u_clip, 0) / 10.0
    c_e = C_LEAK + C_MAX * max(-u_clip, 0) / 10.0
    expected = np.array([ref(c_s, P_S, pk) - ref(c_e, pk, P_E) for pk in p])
    full_scale = choked(C_MAX, P_S)
    assert_allclose(VALVE.mass_flow(u, p), expected, rtol=0, atol=1e-13 * full_scale)


@pytest.mark.parametrize("u_over, u_limit", [(15.0, 10.0), (1e6, 10.0), (-15.0, -10.0), (-1e6, -10.0)])
def test_input_saturates_at_the_limit(u_over, u_limit):
    p = np.linspace(1e5, 7e5, 61)
    assert_array_equal(VALVE.mass_flow(u_over, p), VALVE.mass_flow(u_limit, p))


@pytest.mark.parametrize("p", [1.5e5, 3.0e5, 5.0e5, 6.5e5])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_flow_is_affine_in_u_for_each_sign(p, sign):
    # q is linear in the conductance and C_s, C_e are affine in max(+-u, 0): eq. 37's structure.
    # rtol: three flows of ~1e-2 kg/s combined, a few ulps each.
    q0, q5, q10 = (chamber_mass_flow(sign * u, p, VALVE.constant_array()) for u in (0.0, 5.0, 10.0))
    assert_allclose(q5 - q0, 0.5 * (q10 - q0), rtol=1e-12)


def test_leakage_flows_at_zero_input_and_balance_at_the_equilibrium_pressure():
    p_eq = VALVE.leakage_equilibrium_pressure_pa()
    phi = VALVE.mass_flow(0.0, np.array([P_E * 1.05, p_eq, P_S * 0.95]))
    assert phi[0] > 0 > phi[2]  # positive at low pressure, negative near supply
    # At the root the two leak flows (~4e-4 kg/s each) cancel to brentq's tolerance.
    assert abs(phi[1]) < 1e-12 * choked(C_LEAK, P_S)
    # The balance, from the closed forms: supply path subsonic, exhaust path choked at p_eq.
    assert_allclose(ref(C_LEAK, P_S, p_eq), choked(C_LEAK, p_eq), rtol=1e-10)
    assert P_E / B < p_eq < P_S
