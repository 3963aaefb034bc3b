"""The tuning cost and its delay-margin rule (pybench.campaign.tuning), on hand-made metrics."""

from __future__ import annotations

import math

import pytest

from pybench.campaign.tuning import DELAY_MARGIN_MAX_DYNAMIC_MM, cost, grid, keeps_delay_margin

GOOD = {"faults": 0, "log_complete": True, "max_dynamic_error_mm": 0.7, "mean_static_error_mm": 0.2,
        "chatter_hf_rms_v": 0.1}


def test_cost_is_the_documented_sum():
    assert cost(GOOD) == pytest.approx(0.7 + 2 * 0.2 + 2 * 0.1)


@pytest.mark.parametrize("change", [{"faults": 1}, {"log_complete": False}, {"chatter_hf_rms_v": math.nan}])
def test_a_fault_an_incomplete_log_or_a_missing_figure_is_ineligible(change):
    assert cost({**GOOD, **change}) == math.inf


def test_the_delay_margin_admits_up_to_2_mm_or_twice_the_nominal_error():
    lagged = {**GOOD, "max_dynamic_error_mm": DELAY_MARGIN_MAX_DYNAMIC_MM}
    assert keeps_delay_margin(GOOD, lagged) and cost(GOOD, lagged) == cost(GOOD)
    assert not keeps_delay_margin(GOOD, {**lagged, "max_dynamic_error_mm": 2.01})
    assert cost(GOOD, {**lagged, "max_dynamic_error_mm": 35.8}) == math.inf  # the old 6 ms filter's failure
    slow = {**GOOD, "max_dynamic_error_mm": 16.0}  # classic SMC's level: the bound is twice its own error
    assert keeps_delay_margin(slow, {**GOOD, "max_dynamic_error_mm": 31.9})
    assert not keeps_delay_margin(slow, {**GOOD, "max_dynamic_error_mm": 32.1})


@pytest.mark.parametrize("change", [{"faults": 2}, {"log_complete": False}, {"max_dynamic_error_mm": math.nan}])
def test_a_lagged_run_that_faults_or_is_incomplete_loses_the_margin(change):
    assert not keeps_delay_margin(GOOD, {**GOOD, **change})


@pytest.mark.parametrize("law", ["smc", "smc-boundary", "super-twisting", "amsmc"])
def test_every_law_gets_the_same_number_of_candidates(law):
    assert len(grid(law, 1)) == len(grid(law, 2)) == 12
