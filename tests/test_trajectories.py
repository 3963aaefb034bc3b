"""Trajectories: the controller's septic Hermite interpolation re-done in numpy,
the generators, the file format and the controller's acceptance checks.

Expected values come from analysis (polynomials, the septic smoothstep, the
sine and its derivatives), from the repository's trajectory file, or from the
controller's own refusal rules (cpp/core/src/septic_hermite_trajectory.cpp).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pybench.hil.lcm_link import Channels, LockstepLink, free_udpm_url
from pybench.hil.processes import ControllerProcess
from pybench.trajectories import (
    MAX_KNOTS,
    Trajectory,
    TrajectoryError,
    TrajectoryLimits,
    from_function,
    from_knots,
    load_trajectory_file,
    multi_step,
    paper_like,
    point_to_point,
    segments,
    sinusoid,
    validate,
)

EPS = np.finfo(float).eps
LIMITS = TrajectoryLimits()  # the controller's defaults: stroke +-0.24 m, 1 m/s, 20 m/s^2, 5 mm


def polynomial_knots(poly: np.polynomial.Polynomial, times: np.ndarray) -> np.ndarray:
    return np.column_stack([times] + [poly.deriv(m)(times) for m in range(4)])


def rounding_allowance(knots: np.ndarray, m: int, factor: float = 20.0) -> float:
    """What double rounding may cost in the m-th derivative: a few tens of eps
    on the data's scale on each interval (|y| + h|v| + h^2|a| + h^3|j| at both
    ends, which bounds the Hermite coefficients up to the basis constants),
    times the derivative's factor 7!/(7-m)! h^-m; the worst interval counts."""
    h = np.diff(knots[:, 0])
    powers = np.stack([h**k for k in range(4)], axis=1)
    ends = np.maximum(np.abs(knots[:-1, 1:]), np.abs(knots[1:, 1:]))
    scale = np.sum(ends * powers, axis=1)
    return float(np.max(factor * EPS * math.perm(7, m) * scale / h**m))


# ---------------------------------------------------------------- interpolation


@pytest.mark.parametrize("seed, n_knots", [(0, 2), (1, 5), (2, 12), (3, 40)])
def test_interpolation_reproduces_knot_values_and_derivatives(seed, n_knots):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.05, 1.0, n_knots))
    knots = np.column_stack([times, rng.normal(0, 0.1, n_knots), rng.normal(0, 0.5, n_knots),
                             rng.normal(0, 5, n_knots), rng.normal(0, 50, n_knots)])
    tr = from_knots(knots)
    # Evaluate on each side of an interior knot: the interval that starts there
    # (the default) and the one that ends there (just inside, via s = 1).
    at_knots = tr.evaluate(times)[:, :4]
    ends = tr._evaluate_segments(np.arange(n_knots - 1), times[1:])[:, :4]
    for m in range(4):
        # Only rounding separates them: the allowance of rounding_allowance().
        tol = rounding_allowance(knots, m)
        assert_allclose(at_knots[:, m], knots[:, 1 + m], rtol=0, atol=tol, err_msg=f"derivative {m}, left ends")
        assert_allclose(ends[:, m], knots[1:, 1 + m], rtol=0, atol=tol, err_msg=f"derivative {m}, right ends")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_interpolation_is_exact_on_random_degree_7_polynomials(seed):
    rng = np.random.default_rng(seed)
    poly = np.polynomial.Polynomial(rng.normal(size=8))
    knots = polynomial_knots(poly, np.cumsum(rng.uniform(0.1, 0.6, 6)))
    t = np.linspace(knots[0, 0], knots[-1, 0], 1001)
    got = Trajectory(knots).evaluate(t)
    for m in range(5):
        # Exact in exact arithmetic (the Hermite polynomial of a degree-7 polynomial is itself),
        # so only rounding is allowed (see rounding_allowance()).
        assert_allclose(got[:, m], poly.deriv(m)(t), rtol=0, atol=rounding_allowance(knots, m),
                        err_msg=f"derivative {m}")


@pytest.mark.parametrize("seed", [0, 1])
def test_a_degree_8_polynomial_is_not_reproduced_so_the_exactness_test_has_teeth(seed):
    rng = np.random.default_rng(seed)
    poly = np.polynomial.Polynomial(rng.normal(size=9))
    knots = polynomial_knots(poly, np.cumsum(rng.uniform(0.1, 0.6, 6)))
    t = np.linspace(knots[0, 0], knots[-1, 0], 1001)
    error = np.abs(Trajectory(knots).evaluate(t)[:, 0] - poly(t)).max()
    # The degree-8 term's truncation error is far above the rounding allowance.
    assert error > 1e3 * rounding_allowance(knots, 0)


@pytest.mark.parametrize(
    "t, expected",
    [
        (-1.0, [0.01, 0, 0, 0, 0]),  # before the first knot: its position, zero derivatives
        (0.5, [0.01, 0, 0, 0, 0]),
        (3.0, [0.03, 0, 0, 0, 0]),   # after the last knot: its position, even though its v != 0
        (100.0, [0.03, 0, 0, 0, 0]),
    ],
)
def test_the_reference_is_held_outside_the_knots(t, expected):
    tr = from_knots([(1.0, 0.01, 0.0, 0.0, 0.0), (2.0, 0.03, 0.02, 0.0, 0.0)])
    # Held values are copies of the knot: exact.
    assert_array_equal(tr.evaluate(t)[0], expected)


def test_a_single_knot_holds_its_position_with_zero_derivatives_like_the_controller():
    tr = from_knots([(0.0, 0.02, 0.3, 1.0, 2.0)])
    assert_array_equal(tr.evaluate([-1.0, 0.0, 5.0]), [[0.02, 0, 0, 0, 0]] * 3)  # copies: exact


# ---------------------------------------------------------------- generators


def test_paper_like_equals_the_repository_trajectory_file(repo_dir):
    from_file = load_trajectory_file(repo_dir / "config" / "trajectories" / "paper_like.toml")
    # Both are the same decimal literals and sums of 1.5 s (exact in binary): bit for bit.
    assert_array_equal(paper_like().knots, from_file.knots)
    assert paper_like().duration_s == 9.0


@pytest.mark.parametrize("move, t_start, distance_m", [(0, 0.0, 0.125), (1, 3.0, -0.25), (2, 6.0, 0.125)])
def test_paper_like_moves_peak_at_35_16_of_the_mean_velocity(move, t_start, distance_m):
    tr = paper_like()
    t = np.linspace(t_start, t_start + 1.5, 64 * 6 + 1)  # includes the midpoint, where the peak is
    v = tr.evaluate(t)[:, 1]
    expected = 35.0 / 16.0 * distance_m / 1.5  # smoothstep' = 140 s^3 (1-s)^3, 35/16 at s = 1/2
    peak = v[np.argmax(np.abs(v))]
    # Analytic value, evaluated in double precision: a few ulps.
    assert_allclose(peak, expected, rtol=1e-13)
    assert_allclose(tr.evaluate(t_start + 0.75)[0, 1], expected, rtol=1e-13)


def test_paper_like_shifted_by_start_keeps_its_shape():
    base, shifted = paper_like(), paper_like(start_m=0.01)
    assert_array_equal(shifted.knots[:, 0], base.knots[:, 0])
    # y + 0.01 in double precision: one rounding each.
    assert_allclose(shifted.knots[:, 1], base.knots[:, 1] + 0.01, rtol=0, atol=2 * EPS)


def test_point_to_point_and_multi_step_place_their_knots():
    p2p = point_to_point([0.0, 0.1, 0.0], move_s=1.0, rest_s=0.5, start_time_s=2.0)
    assert_array_equal(p2p.knots[:, :2], [[2.0, 0.0], [3.0, 0.1], [3.5, 0.1], [4.5, 0.0], [5.0, 0.0]])
    steps = multi_step([0.0, 0.05, -0.05], hold_s=1.0, move_s=0.5)
    assert_array_equal(steps.knots[:, :2], [[0.0, 0.0], [1.0, 0.0], [1.5, 0.05], [2.5, 0.05], [3.0, -0.05],
                                            [4.0, -0.05]])
    assert not np.any(p2p.knots[:, 2:]) and not np.any(steps.knots[:, 2:])  # rest-to-rest moves


@pytest.mark.parametrize("amplitude, frequency, periods, center, per_period",
                         [(0.1, 1.0, 4, 0.0, 40), (0.05, 2.0, 6, 0.02, 20), (0.02, 0.5, 3, -0.05, 64)])
def test_sinusoid_matches_the_sine_between_the_ramps(amplitude, frequency, periods, center, per_period):
    duration = periods / frequency
    tr = sinusoid(amplitude, frequency, duration, center_m=center, knots_per_period=per_period)
    omega, h = 2 * math.pi * frequency, 1.0 / (frequency * per_period)
    # The whole periods between the one-period ramps: there the target is exactly center + A sin.
    t = np.linspace(1.0 / frequency, duration - 1.0 / frequency, 4001)
    y = tr.evaluate(t)[:, 0]
    # Rounding of the phase omega t (up to omega * duration rad, plus the pi/2 shifts the generator
    # uses for the derivatives) moves each sine by about eps * |phase|: allow 4 eps (|phase| + 2 pi).
    phase_ulps = 4 * EPS * (omega * duration + 2 * math.pi)
    # Hermite error (4 conditions at each end, degree 7): |f^(8)| / 8! * max |(t-t0)^4 (t-t1)^4|
    # = A omega^8 / 8! * (h/2)^8, plus that phase rounding and 16 ulps for the polynomial evaluation.
    bound = abs(amplitude) * omega**8 * (h / 2) ** 8 / math.factorial(8)
    atol = bound + abs(amplitude) * phase_ulps + 16 * EPS * (abs(center) + abs(amplitude))
    assert_allclose(y, center + amplitude * np.sin(omega * t), rtol=0, atol=atol)
    # The knots there carry the exact derivatives of A sin(omega t), up to the phase rounding.
    knots = tr.knots[(tr.knots[:, 0] >= 1.0 / frequency) & (tr.knots[:, 0] <= duration - 1.0 / frequency)]
    tk = knots[:, 0]
    for m, expected in enumerate([np.cos(omega * tk), -omega * np.sin(omega * tk), -omega**2 * np.cos(omega * tk)],
                                 start=1):
        scale = abs(amplitude) * omega**m
        assert_allclose(knots[:, 1 + m], amplitude * omega * expected, rtol=0, atol=scale * phase_ulps)


def _envelope_sine(t, amplitude, frequency, duration):
    """The documented sinusoid, written out directly: A w(t) sin(omega t) with septic ramps of one period."""
    ramp = min(1.0 / frequency, duration / 2)
    tau = np.clip(np.minimum(t, duration - t) / ramp, 0.0, 1.0)
    w = 35 * tau**4 - 84 * tau**5 + 70 * tau**6 - 20 * tau**7
    return amplitude * w * np.sin(2 * math.pi * frequency * t)


@pytest.mark.parametrize("amplitude, frequency, duration", [(0.1, 1.0, 3.0), (0.05, 2.0, 0.7)])
def test_sinusoid_knot_derivatives_are_those_of_the_blended_sine(amplitude, frequency, duration):
    tr = sinusoid(amplitude, frequency, duration, knots_per_period=40)
    tk = tr.knots[1:-1, 0]
    step = 1e-4
    # Central differences (5-point for v, 3/5-point stencils for a and j) of the direct formula:
    # truncation O(step^2..step^4) times higher derivatives (A omega^5 ~ 1e3 at most) -> ~1e-5 relative.
    f = lambda dt: _envelope_sine(tk + dt, amplitude, frequency, duration)  # noqa: E731
    v = (f(-2 * step) - 8 * f(-step) + 8 * f(step) - f(2 * step)) / (12 * step)
    a = (f(-step) - 2 * f(0) + f(step)) / step**2
    j = (-f(-2 * step) + 2 * f(-step) - 2 * f(step) + f(2 * step)) / (2 * step**3)
    omega = 2 * math.pi * frequency
    # Same formula, evaluated another way: the smoothstep's terms reach 84 times its unit range, so
    # the two evaluations may differ by some hundred ulps of A (256 allowed), plus the phase rounding.
    assert_allclose(tr.knots[1:-1, 1], f(0.0), rtol=0,
                    atol=256 * EPS * amplitude + 4 * EPS * amplitude * (omega * duration + 2 * math.pi))
    # Finite differences: truncation ~ step^2 * higher derivative, rounding ~ eps * A / step^m.
    assert_allclose(tr.knots[1:-1, 2], v, rtol=0, atol=1e-6 * amplitude * omega)
    assert_allclose(tr.knots[1:-1, 3], a, rtol=0, atol=1e-5 * amplitude * omega**2)
    assert_allclose(tr.knots[1:-1, 4], j, rtol=0, atol=1e-3 * amplitude * omega**3)


@pytest.mark.parametrize("center", [0.0, 0.1, -0.2])
def test_sinusoid_starts_and_ends_at_rest_at_the_center(center):
    tr = sinusoid(0.03, 1.5, 2.0, center_m=center)
    # The envelope and its first three derivatives vanish at both ends: exact zeros and the centre.
    assert_array_equal(tr.knots[0, 1:], [center, 0, 0, 0])
    assert_array_equal(tr.knots[-1, 1:], [center, 0, 0, 0])
    assert tr.knots[-1, 0] == 2.0
    validate(tr, LIMITS, start_position_m=center)


def test_a_long_trajectory_goes_as_segments_that_share_their_boundary_knots():
    whole = sinusoid(0.05, 1.0, 25.0, knots_per_period=40)  # 1001 knots
    pieces = segments(whole)
    assert [len(p) for p in pieces] == [256, 256, 256, 236]  # 255 + 255 + 255 + 235 intervals = 1000
    for a, b in zip(pieces, pieces[1:]):
        assert_array_equal(a.knots[-1], b.knots[0])  # continuity exact: the controller's check sees 0
    assert_array_equal(np.concatenate([pieces[0].knots] + [p.knots[1:] for p in pieces[1:]]), whole.knots)
    # The pieces have the whole's intervals, so piece by piece the reference is the whole's.
    for p in pieces:
        t = np.linspace(p.start_time_s, p.end_time_s, 2001)[:-1]  # at its last knot the whole is in the next interval
        assert_array_equal(p.evaluate(t), whole.evaluate(t))
    short = sinusoid(0.05, 1.0, 6.375, knots_per_period=40)  # 256 knots: one message
    assert segments(short) == [short]
    with pytest.raises(ValueError, match="max_knots must be an integer in \\[2, 256\\], got 1"):
        segments(whole, max_knots=1)


def test_from_function_samples_y_and_its_derivatives_and_reproduces_a_degree_7_polynomial():
    poly = np.polynomial.Polynomial([0.01, -0.02, 0.03, 0.0, -0.004, 0.0005, 0.0, -1e-6])  # degree 7
    trajectory = from_function(lambda t: [poly.deriv(m)(t) for m in range(4)], 12.0, knots_per_s=25.0)
    assert len(trajectory) == 301 and trajectory.knots[-1, 0] == 12.0
    t = np.linspace(0.0, 12.0, 5001)
    # Exact for degree <= 7 up to rounding: the coefficients' scale ~1e-6 t^7 ~ 36 at t = 12.
    assert_allclose(trajectory.evaluate(t)[:, 0], poly(t), rtol=0, atol=1e-11)
    rows = from_function(lambda t: np.column_stack([np.sin(t), np.cos(t), -np.sin(t), -np.cos(t)]), 3.0, 10.0)
    assert_array_equal(rows.knots[:, 1:3], np.column_stack([np.sin(rows.knots[:, 0]), np.cos(rows.knots[:, 0])]))
    with pytest.raises(ValueError, match=r"f\(t\) must return \(y, v, a, j\) for the 31 knot times, got an array of "
                                         r"shape \(31,\)"):
        from_function(np.sin, 3.0, 10.0)
    with pytest.raises(ValueError, match="knots_per_s must be finite and > 0, got 0"):
        from_function(np.sin, 3.0, 0)


def test_a_segmented_trajectory_is_checked_whole_and_a_single_message_is_bounded():
    whole = sinusoid(0.05, 1.0, 25.0, knots_per_period=40)
    with pytest.raises(TrajectoryError, match="trajectory has 1001 knots, more than the bound of 256"):
        validate(whole, LIMITS, start_position_m=0.0)
    validate(whole, LIMITS, start_position_m=0.0, segmented=True)
    knots = np.array(whole.knots)
    knots[900:, 1] += 0.3  # a jump in the fourth segment: named by the whole's interval
    with pytest.raises(TrajectoryError, match="^interval 899: "):
        validate(from_knots(knots), LIMITS, start_position_m=0.0, segmented=True)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: point_to_point([], 1.0, 1.0), "at least one position"),
        (lambda: point_to_point([0.0, math.nan], 1.0, 1.0), "positions must be finite"),
        (lambda: point_to_point([0.0, 0.1], 0.0, 1.0), "move_s must be finite and > 0, got 0.0"),
        (lambda: point_to_point([0.0, 0.1], 1.0, -1.0), "rest_s must be finite and >= 0, got -1.0"),
        (lambda: multi_step([0.0, 0.1], 0.0, 1.0), "hold_s must be finite and > 0, got 0.0"),
        (lambda: sinusoid(0.1, -1.0, 2.0), "frequency_hz must be finite and > 0, got -1.0"),
        (lambda: sinusoid(0.1, 1.0, math.inf), "duration_s must be finite and > 0, got inf"),
        (lambda: sinusoid(0.1, 1.0, 2.0, knots_per_period=2), "knots_per_period must be an integer >= 4, got 2"),
        (lambda: paper_like(math.nan), "start_m must be finite, got nan"),
        (lambda: from_knots([(0.0, 1.0, 2.0)]), r"shape \(n, 5\)"),
    ],
)
def test_generators_refuse_bad_arguments_naming_the_value(make, message):
    with pytest.raises(ValueError, match=message):
        make()


# ---------------------------------------------------------------- stages


@pytest.mark.parametrize(
    "t, static",
    [
        (-0.5, True),   # before the first knot: held
        (0.0, False),   # the first move starts at once
        (0.75, False),
        (1.5, True),    # first rest [1.5, 3.0)
        (2.99, True),
        (3.0, False),   # second move [3.0, 4.5)
        (4.49, False),
        (5.0, True),
        (6.5, False),
        (7.5, True),    # last rest, then after the last knot
        (9.0, True),
        (12.0, True),
    ],
)
def test_stages_split_the_paper_like_trajectory_at_its_rests(t, static):
    assert paper_like().stages(t)[0] == static


def test_stages_count_the_dynamic_time_of_the_paper_like_trajectory():
    t = np.arange(0, 9000) * 1e-3
    # Three 1.5 s moves at 1 kHz: 4500 dynamic samples exactly (half-open intervals).
    assert np.count_nonzero(~paper_like().stages(t)) == 4500


def test_a_hold_with_nonzero_jerk_at_a_knot_is_not_a_rest():
    tr = from_knots([(0, 0.0, 0, 0, 0), (1, 0.0, 0, 0, 1.0), (2, 0.0, 0, 0, 0)])
    assert_array_equal(tr.stages([0.5, 1.5, 2.5]), [False, False, True])


# ---------------------------------------------------------------- validation

GOOD = [(0.0, 0.0, 0, 0, 0), (1.0, 0.1, 0, 0, 0)]


def _overshooting_knots():
    # Inside the stroke at both knots, but leaving 0.23 m upwards at 0.3 m/s and
    # arriving at rest at 0.235 m: the interpolant bulges beyond 0.24 m in between.
    return [(0.0, 0.23, 0.3, 0.0, 0.0), (1.0, 0.235, 0.0, 0.0, 0.0)]


# Every check of the controller, once (and its order where two checks fail):
# knots, start position, check, knot or interval, words of the message.
REFUSED = [
    ([], None, "count", -1, "trajectory has no knot"),
    ([(0.01 * i, 0.0, 0, 0, 0) for i in range(MAX_KNOTS + 1)], None, "count", -1,
     "257 knots, more than the bound of 256"),
    ([GOOD[0], (1.0, math.nan, 0, 0, 0)], None, "non_finite", 1, "knot 1 has a non-finite value"),
    ([GOOD[0], (1.0, 0.1, 0, math.inf, 0)], None, "non_finite", 1, "knot 1 has a non-finite value"),
    ([GOOD[0], (0.0, 0.01, 0, 0, 0)], None, "time_order", 1, "does not increase"),
    ([GOOD[0], (1.0, 0.01, 0, 0, 0), (0.5, 0.0, 0, 0, 0)], None, "time_order", 2, "does not increase"),
    # Knot by knot, like the controller: the bad time at knot 1 comes before the NaN at knot 2.
    ([GOOD[0], (0.0, 0.0, 0, 0, 0), (1.0, math.nan, 0, 0, 0)], None, "time_order", 1, "does not increase"),
    ([GOOD[0], (1.0, 0.245, 0, 0, 0)], None, "stroke", 0, "beyond the soft stroke limit 0.24 m"),
    ([GOOD[0], (1.0, -0.25, 0, 0, 0)], None, "stroke", 0, "beyond the soft stroke limit -0.24 m"),
    (_overshooting_knots(), 0.23, "stroke", 0, "beyond the soft stroke"),
    ([GOOD[0], (0.3, 0.2, 0, 0, 0)], None, "velocity", 0, "|velocity|"),        # peak 35/16*0.2/0.3 = 1.46 m/s
    ([GOOD[0], (0.1, 0.035, 0, 0, 0)], None, "acceleration", 0, "|acceleration|"),  # peak 26.3 m/s^2
    ([(0.0, 0.0, 2.0, 0, 0)], None, "velocity", 0, "|velocity|"),            # a lone knot's own v counts
    ([GOOD[0], (1.0, 0.1, 0, 0, 0), (1.1, 0.135, 0, 0, 0)], None, "acceleration", 1, "interval 1"),
    ([(0.0, 0.05, 0, 0, 0), (1.0, 0.05, 0, 0, 0)], 0.0, "start", 0, "first knot is 0.05 m"),
    # The start check comes before the dense check: both fail, the start is reported.
    ([(0.0, 0.05, 0, 0, 0), (1.0, 0.3, 0, 0, 0)], 0.0, "start", 0, "first knot is"),
]


@pytest.mark.parametrize("knots, start, check, index, message", REFUSED)
def test_every_trajectory_the_controller_refuses_is_refused(knots, start, check, index, message):
    tr = from_knots(knots)
    with pytest.raises(TrajectoryError) as caught:
        validate(tr, LIMITS, start_position_m=start)
    assert caught.value.check == check
    assert caught.value.index == index
    assert message in str(caught.value), str(caught.value)
    assert isinstance(caught.value, ValueError)


def test_the_overshoot_case_really_has_its_knots_inside_the_stroke():
    knots = np.array(_overshooting_knots())
    assert np.all(np.abs(knots[:, 1]) < LIMITS.position_max_m)
    assert np.all(np.abs(knots[:, 2]) < LIMITS.velocity_max_m_s)


@pytest.mark.parametrize(
    "knots, start, limits",
    [
        (GOOD, 0.0, LIMITS),
        (GOOD, 0.004, LIMITS),                       # within the 5 mm tolerance
        (GOOD, None, LIMITS),                        # no start position: not checked
        ([(0.0, 0.24, 0, 0, 0)], 0.24, LIMITS),      # exactly on the stroke limit: allowed (strict >)
        ([GOOD[0], (0.3, 0.2, 0, 0, 0)], 0.0, TrajectoryLimits(velocity_max_m_s=1.5)),
    ],
)
def test_trajectories_within_the_limits_pass(knots, start, limits):
    validate(from_knots(knots), limits, start_position_m=start)


GENERATED = [
    (paper_like(), 0.0),
    (paper_like(start_m=0.1), 0.1),
    (sinusoid(0.1, 1.0, 5.0), 0.0),
    (sinusoid(0.2, 0.5, 6.0, knots_per_period=20), 0.0),
    (multi_step([0.0, 0.05, 0.1, -0.1, 0.0], hold_s=1.0, move_s=0.5), 0.0),
]


@pytest.mark.parametrize("trajectory, start", GENERATED)
def test_the_generated_trajectories_pass_the_controllers_checks(trajectory, start):
    validate(trajectory, LIMITS, start_position_m=start)


def test_the_velocity_check_is_at_the_analytic_peak():
    # A 0.2 m move in 0.3 s peaks at 35/16*0.2/0.3 m/s at its midpoint, which is one of the 65 samples.
    tr = from_knots([GOOD[0], (0.3, 0.2, 0, 0, 0)])
    with pytest.raises(TrajectoryError) as caught:
        validate(tr, TrajectoryLimits(velocity_max_m_s=1.4))
    # The first sample beyond 1.4 m/s, not necessarily the peak: between 1.4 and the peak.
    assert 1.4 < caught.value.value <= 35 / 16 * 0.2 / 0.3 * (1 + 1e-12)
    validate(tr, TrajectoryLimits(velocity_max_m_s=35 / 16 * 0.2 / 0.3 * (1 + 1e-12)))


# ---------------------------------------------------------------- files and limits


def test_limits_come_from_the_controller_config(repo_dir):
    limits = TrajectoryLimits.from_controller_config(repo_dir / "config" / "reference_controller.toml")
    assert limits == TrajectoryLimits(-0.24, 0.24, 1.0, 20.0, 0.005, 256)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("", TrajectoryLimits(-0.24, 0.24, 1.0, 20.0, 0.005)),  # the controller's defaults
        ("[limits]\nsoft_stroke_m = [-0.1, 0.2]\n", TrajectoryLimits(-0.1, 0.2, 1.0, 20.0, 0.005)),
        ("[limits]\nvelocity_max_m_s = 0.5\nacceleration_max_m_s2 = 5\nstart_tolerance_m = 0.001\n",
         TrajectoryLimits(-0.24, 0.24, 0.5, 5.0, 0.001)),
    ],
)
def test_missing_limits_take_the_controllers_defaults(tmp_path, text, expected):
    path = tmp_path / "controller.toml"
    path.write_text(text)
    assert TrajectoryLimits.from_controller_config(path) == expected


@pytest.mark.parametrize(
    "text, message",
    [
        ("[limits]\nsoft_stroke_m = [0.2, -0.2]\n", "position_max_m must be finite and > position_min_m"),
        ("[limits]\nsoft_stroke_m = [0.2]\n", "limits.soft_stroke_m must be"),
        ("[limits]\nvelocity_max_m_s = 0.0\n", "velocity_max_m_s must be finite and > 0, got 0.0"),
        ("[limits]\nstart_tolerance_m = -1\n", "start_tolerance_m must be finite and > 0, got -1.0"),
        ("[limits]\nacceleration_max_m_s2 = \"fast\"\n", "limits.acceleration_max_m_s2 must be a number"),
    ],
)
def test_bad_limits_are_refused_naming_the_key_and_value(tmp_path, text, message):
    path = tmp_path / "controller.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        TrajectoryLimits.from_controller_config(path)


@pytest.mark.parametrize(
    "text, message",
    [
        ("title = 'none'\n", "missing key knots"),
        ("knots = [[0.0, 0.0, 0.0, 0.0]]\n", r"knots\[0\] must be \[t_s, y_m, v_m_s, a_m_s2, j_m_s3\]"),
        ("knots = [[0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 'a', 0.0, 0.0, 0.0]]\n", r"knots\[1\] must be"),
        ("knots = [[0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.1, 0.0, 0.0, 0.0]]\n", "knot 1: t = 0 s does not increase"),
        ("knots = [[0.0, nan, 0.0, 0.0, 0.0]]\n", "knot 0 has a non-finite value"),
    ],
)
def test_bad_trajectory_files_are_refused_naming_the_row(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_trajectory_file(path)


def test_a_trajectory_file_round_trips_with_integers_allowed(tmp_path):
    path = tmp_path / "steps.toml"
    path.write_text("knots = [[0, 0, 0, 0, 0], [1, 0.05, 0, 0, 0], [2.5, 0.05, 0, 0, 0]]\n")
    tr = load_trajectory_file(path)
    assert tr.name == "steps"
    assert_array_equal(tr.knots, [[0, 0, 0, 0, 0], [1, 0.05, 0, 0, 0], [2.5, 0.05, 0, 0, 0]])
    assert tr.as_tuples()[1] == (1.0, 0.05, 0.0, 0.0, 0.0)
    assert all(type(x) is float for row in tr.as_tuples() for x in row)


def test_a_trajectory_is_immutable():
    tr = paper_like()
    with pytest.raises(ValueError):
        tr.knots[0, 1] = 1.0
    with pytest.raises(AttributeError):
        tr.name = "other"  # type: ignore[misc]


def test_the_dense_check_samples_64_steps_per_interval_ends_included():
    # An asymmetric move whose velocity peak (near s = 0.5126) falls between the samples
    # s = j / 64: the controller sees only the samples, so a limit between the sampled
    # maximum and the true one is accepted, one just below the sampled maximum refused.
    tr = from_knots([(0.0, 0.0, 0, 0, 0), (1.0, 0.1, 0.03, 0, 0)])
    sampled = np.abs(tr.evaluate(np.arange(65) / 64)[:, 1]).max()
    true_peak = np.abs(tr.evaluate(np.linspace(0.0, 1.0, 100001))[:, 1]).max()
    assert true_peak > sampled * (1 + 1e-5)  # the case is what it claims to be
    # 1e-9 relative either side of the sampled maximum: far above rounding (1e-15), far below the
    # 1e-4 gap to the true peak and to the next coarser grid (s = j / 8 peaks 0.17 % lower).
    validate(tr, TrajectoryLimits(velocity_max_m_s=sampled * (1 + 1e-9)))
    with pytest.raises(TrajectoryError, match="velocity"):
        validate(tr, TrajectoryLimits(velocity_max_m_s=sampled * (1 - 1e-9)))


# ---------------------------------------------------------------- the real controller


@pytest.fixture(scope="module")
def controller(build_dir, repo_dir):
    """amsmc-controller with the reference config, fed fake samples at a chosen position."""
    url = free_udpm_url()
    channels = Channels("TV_")
    proc = ControllerProcess(repo_dir / "config" / "reference_controller.toml", url,
                             ["--channel-prefix", channels.prefix, "--watchdog-timeout", "5"]).start()
    link = LockstepLink(url, channels)
    seq = [0]

    def step(position_m: float):
        seq[0] += 1
        command = link.exchange(1_000_000 + 1000 * seq[0], seq[0], position_m, 4e5, 4e5)
        return link.status_for(command)

    yield link, step
    link.close()
    proc.stop()


def _sampled_peak_at(limit_factor: float) -> list[tuple]:
    """The asymmetric move of the 64-sample test, slowed so that its sampled peak velocity
    is limit_factor m/s (the reference config's limit is 1 m/s); the true peak is 1e-4 higher."""
    tr = from_knots([(0.0, 0.0, 0, 0, 0), (1.0, 0.1, 0.03, 0, 0)])
    c = np.abs(tr.evaluate(np.arange(65) / 64)[:, 1]).max() / limit_factor  # time scale
    k = tr.knots.copy()
    k[:, 0] *= c
    k[:, 2:] /= np.array([c, c**2, c**3])
    return [tuple(row) for row in k]


CROSS_CHECK = ([(knots, start) for knots, start, *_ in REFUSED]
               + [(tr.as_tuples(), start) for tr, start in GENERATED]
               # Either side of the limit by 1e-9 relative: the same 64 samples decide on both sides.
               + [(_sampled_peak_at(1 + 1e-9), 0.0), (_sampled_peak_at(1 - 1e-9), 0.0)])


@pytest.mark.parametrize("knots, start", CROSS_CHECK)
def test_the_real_controller_refuses_exactly_what_validate_refuses(controller, repo_dir, knots, start):
    link, step = controller
    # The carriage where the case puts it (the first knot when the case has no start position).
    position = start if start is not None else (knots[0][1] if knots else 0.0)
    link.request(link.types.request_t.DISABLE)
    step(position)
    link.request(link.types.request_t.ENABLE)
    step(position)
    before = step(position).rejected_trajectories
    link.send_trajectory(knots)
    step(position)
    status = step(position)
    refused = status.rejected_trajectories > before
    limits = TrajectoryLimits.from_controller_config(repo_dir / "config" / "reference_controller.toml")
    try:
        validate(from_knots(knots), limits, start_position_m=position)
        ours = None
    except TrajectoryError as error:
        ours = error
    assert refused == (ours is not None), f"controller: {status.reason!r}, validate: {ours}"
    if ours is not None and ours.check not in ("count", "non_finite"):
        # Same check, same interval and the same value to the 9 digits both print.
        assert str(ours).split(" (at t =")[0] in status.reason, (status.reason, str(ours))
