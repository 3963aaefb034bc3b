"""Identification of the control model's valve polynomials (pybench.rig.identify)."""

from __future__ import annotations

import argparse
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.polynomial import Polynomial
from numpy.testing import assert_allclose

from pybench.rig.identify import (
    MARKER_BEGIN,
    MARKER_END,
    extract_model_block,
    fit_control_model,
    identify_main,
    identify_rig,
    measure_static_characteristics,
    render_model_block,
    splice_model_block,
    write_model_block,
)
from pybench.rig.rig_config import load_rig_config

ROOT = Path(__file__).resolve().parent.parent
RIG_FILE = ROOT / "config" / "reference_rig.toml"
CONTROLLER_FILE = ROOT / "config" / "reference_controller.toml"
RIG = load_rig_config(RIG_FILE)
WORKING_RANGE = (1.05e5, 6.95e5)
U_GRID = np.arange(-20, 21) * 0.5
P_GRID = np.linspace(*WORKING_RANGE, 119)
MODEL_KEYS = [
    "mass_kg", "stroke_m", "piston_area_p_m2", "piston_area_n_m2", "dead_volume_p_m3", "dead_volume_n_m3",
    "viscous_friction_n_s_per_m", "polytropic_k", "gas_constant_j_per_kg_k", "temperature_k",
    "supply_pressure_pa", "exhaust_pressure_pa",
]
VALVE_KEYS = ["pressure_unit_pa", "working_range_pa", "phi_kg_per_s", "psi_pos_kg_per_s_per_v",
              "psi_neg_kg_per_s_per_v", "max_relative_fit_error"]


def synthetic_flow(phi, psi_pos, psi_neg):
    """A valve whose flow IS phi(x) + psi(x, sgn u) u, x = p / 1e5 (coefficients ascending)."""
    def flow(u, p):
        x = np.asarray(p) / 1e5
        u = np.asarray(u, dtype=float)
        return Polynomial(phi)(x) + np.where(u >= 0, Polynomial(psi_pos)(x), Polynomial(psi_neg)(x)) * u
    return flow


# Degree-5 polynomials of the size of the real valve's (kg/s and kg/(s V) over x in [1, 7]);
# both psi stay positive over the working range.
PHI = (4.0e-4, 1.0e-4, -6.0e-5, 1.0e-5, -8.0e-7, 2.0e-8)
PSI_POS = (2.5e-3, 2.0e-4, -1.5e-4, 3.0e-5, -3.0e-6, 1.0e-7)
PSI_NEG = (1.0e-4, 3.0e-4, 1.0e-5, -2.0e-6, 1.0e-7, 1.0e-9)


@pytest.fixture(scope="module")
def identified():
    return identify_rig(RIG)


def test_reference_fit_meets_the_papers_bar_and_reproduces_the_measurement(identified):
    model, measured = identified
    e = model.errors
    assert e.overall == max(e.phi, e.psi_pos, e.psi_neg) < 0.10
    # Recompute the reported error from its definition on the measured points: identical up to
    # the rounding of the polynomial evaluation (~1e-16 of the flow).
    fitted = model.mass_flow(measured.u_v[:, None], measured.p_pa[None, :])
    full_scale = np.abs(measured.q_kg_per_s).max(axis=1, keepdims=True)
    relative = np.abs(fitted - measured.q_kg_per_s) / full_scale
    assert_allclose([relative[measured.u_v == 0].max(), relative[measured.u_v > 0].max(),
                     relative[measured.u_v < 0].max()], [e.phi, e.psi_pos, e.psi_neg], rtol=1e-9)


def test_fit_error_between_the_measured_points_stays_near_the_reported_one(identified):
    model, _ = identified
    dense = measure_static_characteristics(lambda u, p: _reference_valve_flow(u, p),
                                           np.arange(-40, 41) * 0.25, np.linspace(*WORKING_RANGE, 2951))
    fitted = model.mass_flow(dense.u_v[:, None], dense.p_pa[None, :])
    relative = np.abs(fitted - dense.q_kg_per_s) / np.abs(dense.q_kg_per_s).max(axis=1, keepdims=True)
    # The residual is smooth between the 5 kPa measurement points except near P_S, where the
    # sqrt branch bends fastest; 25 % headroom over the reported maximum covers both that and
    # the quarter-volt inputs that were not measured.
    assert relative.max() <= 1.25 * model.errors.overall


def _reference_valve_flow(u, p):
    from pybench.rig.valve import ServoValve

    return ServoValve.from_rig(RIG).mass_flow(u, p)


def test_synthetic_valve_with_exact_polynomials_is_recovered():
    measured = measure_static_characteristics(synthetic_flow(PHI, PSI_POS, PSI_NEG), U_GRID, P_GRID)
    model = fit_control_model(measured, WORKING_RANGE)
    # Least squares in a Chebyshev basis (condition ~10) then conversion to the power basis in
    # x in [1.05, 6.95] (coefficients mix with factors up to ~7^5): errors ~1e-13 of the largest
    # coefficient; 1e-9 is the bar of the issue.
    for got, true in ((model.phi_kg_per_s, PHI), (model.psi_pos_kg_per_s_per_v, PSI_POS),
                      (model.psi_neg_kg_per_s_per_v, PSI_NEG)):
        assert_allclose(got, true, rtol=1e-9, atol=1e-9 * max(abs(c) for c in true))
    assert model.errors.overall < 1e-9


@pytest.mark.parametrize(
    "name, psi_pos, psi_neg",
    [
        ("psi_pos", (-2.5e-3, 1.0e-3, 0, 0, 0, 0), PSI_NEG),  # crosses zero at 2.5 bar
        ("psi_neg", PSI_POS, (1.0e-3, -2.0e-4, 0, 0, 0, 0)),  # crosses zero at 5 bar
    ],
)
def test_fit_with_non_positive_psi_is_refused(name, psi_pos, psi_neg):
    measured = measure_static_characteristics(synthetic_flow(PHI, psi_pos, psi_neg), U_GRID, P_GRID)
    with pytest.raises(ValueError, match=rf"{name}.*not positive.*{name}\(p = [0-9.e+]+ Pa\) = -?[0-9.e+-]+ kg/\(s V\)"):
        fit_control_model(measured, WORKING_RANGE)


def test_cli_refuses_a_non_positive_fit_and_leaves_the_file_alone(tmp_path, capsys, monkeypatch):
    import pybench.rig.identify as identify

    out = tmp_path / "controller.toml"
    original = f"[controller]\n{MARKER_BEGIN}\nold = 1\n{MARKER_END}\n"
    out.write_text(original)

    def crafted_rig_fit(rig, working_range=None, noise=0.0, seed=0):
        measured = measure_static_characteristics(
            synthetic_flow(PHI, (-2.5e-3, 1.0e-3, 0, 0, 0, 0), PSI_NEG), U_GRID, P_GRID)
        return fit_control_model(measured, WORKING_RANGE), measured

    monkeypatch.setattr(identify, "identify_rig", crafted_rig_fit)
    rc = identify_main(argparse.Namespace(rig=str(RIG_FILE), out=str(out), working_range=None,
                                          noise_sigma=0.0, seed=0, plot=None))
    assert rc == 1
    err = capsys.readouterr().err
    assert "psi_pos" in err and "Pa" in err and "kg/(s V)" in err
    assert out.read_text() == original


BEFORE = "# héllo\r\n[controller]\r\nlaw = \"amsmc\"   # trailing spaces kept   \r\n\r\n"
AFTER = "\n[estimator]\ntau = 0.002\n# no newline at the end"


def test_splice_replaces_only_the_block_and_keeps_everything_else_byte_for_byte():
    text = f"{BEFORE}{MARKER_BEGIN}\r\nold block\nmore\n{MARKER_END}{AFTER}"
    spliced = splice_model_block(text, "[model]\nmass_kg = 1.0\n")
    assert spliced == f"{BEFORE}{MARKER_BEGIN}\r\n[model]\nmass_kg = 1.0\n{MARKER_END}{AFTER}"
    assert splice_model_block(spliced, "[model]\nmass_kg = 1.0\n") == spliced  # idempotent
    assert extract_model_block(spliced) == "[model]\nmass_kg = 1.0\n"


@pytest.mark.parametrize(
    "text",
    [
        "[controller]\nlaw = 1\n",  # no markers
        f"{MARKER_BEGIN}\n[model]\n",  # no end marker
        f"[model]\n{MARKER_END}\n",  # no begin marker
        f"{MARKER_END}\n{MARKER_BEGIN}\n",  # wrong order
        f"{MARKER_BEGIN}\n{MARKER_END}\n{MARKER_BEGIN}\n{MARKER_END}\n",  # two blocks
        f"  {MARKER_BEGIN}\n{MARKER_END}\n",  # a marker must be the whole line
    ],
)
def test_splice_refuses_a_file_without_exactly_one_marker_pair(text, tmp_path):
    with pytest.raises(ValueError, match="marker"):
        splice_model_block(text, "[model]\n")
    path = tmp_path / "controller.toml"
    path.write_bytes(text.encode())
    with pytest.raises(ValueError, match="marker"):
        write_model_block(path, "[model]\n")
    assert path.read_bytes() == text.encode()


def test_missing_out_file_is_created_with_the_markers_and_the_block(tmp_path):
    path = tmp_path / "new.toml"
    write_model_block(path, "[model]\nmass_kg = 2.0\n")
    assert path.read_text() == f"{MARKER_BEGIN}\n[model]\nmass_kg = 2.0\n{MARKER_END}\n"


def test_model_block_is_the_agreed_toml_and_round_trips_exactly(identified):
    model, measured = identified
    block = tomllib.loads(render_model_block(RIG, model, measured))
    assert list(block) == ["model"]
    assert list(block["model"]) == MODEL_KEYS + ["valve"]
    assert list(block["model"]["valve"]) == VALVE_KEYS
    m, g = RIG.mechanics, RIG.gas
    assert [block["model"][k] for k in MODEL_KEYS] == [
        m.mass_kg, m.stroke_m, m.piston_area_p_m2, m.piston_area_n_m2, m.dead_volume_p_m3, m.dead_volume_n_m3,
        m.viscous_friction_n_s_per_m, g.polytropic_k, g.gas_constant_j_per_kg_k, g.temperature_k,
        g.supply_pressure_pa, g.exhaust_pressure_pa]
    valve = block["model"]["valve"]
    # Shortest round-trip reprs: the file reads back to the very same doubles (==, no tolerance).
    assert valve["pressure_unit_pa"] == 1.0e5
    assert valve["working_range_pa"] == list(WORKING_RANGE)
    assert valve["phi_kg_per_s"] == list(model.phi_kg_per_s)
    assert valve["psi_pos_kg_per_s_per_v"] == list(model.psi_pos_kg_per_s_per_v)
    assert valve["psi_neg_kg_per_s_per_v"] == list(model.psi_neg_kg_per_s_per_v)
    assert valve["max_relative_fit_error"] == model.errors.overall
    assert all(len(valve[k]) == 6 for k in ("phi_kg_per_s", "psi_pos_kg_per_s_per_v", "psi_neg_kg_per_s_per_v"))


def _run_cli(out: Path, plot: Path | None = None) -> int:
    from pybench.cli import main

    argv = ["identify", "--rig", str(RIG_FILE), "--out", str(out)]
    if plot is not None:
        argv += ["--plot", str(plot)]
    return main(argv)


def test_committed_controller_file_is_the_tools_output(tmp_path, capsys):
    regenerated = tmp_path / "reference_controller.toml"
    shutil.copyfile(CONTROLLER_FILE, regenerated)
    assert _run_cli(regenerated, tmp_path / "fit.png") == 0
    printed = capsys.readouterr().out
    assert "phi" in printed and "psi_pos" in printed and "psi_neg" in printed and "overall" in printed
    assert (tmp_path / "fit.png").stat().st_size > 10_000
    committed_text = CONTROLLER_FILE.read_text()
    regenerated_text = regenerated.read_text()
    committed, fresh = extract_model_block(committed_text), extract_model_block(regenerated_text)
    # Only the block may differ, and it must hold the same model. The comparison of the parsed
    # values allows 1e-12 relative: a different BLAS/LAPACK build may change the last bits of the
    # least squares; any real change of the rig or the procedure moves them by far more.
    assert splice_model_block(committed_text, fresh) == regenerated_text
    assert [line for line in committed.splitlines() if line.startswith("#") or "=" not in line] == \
        [line for line in fresh.splitlines() if line.startswith("#") or "=" not in line]
    a, b = tomllib.loads(committed)["model"], tomllib.loads(fresh)["model"]
    assert list(a) == list(b) and list(a["valve"]) == list(b["valve"])
    for key in MODEL_KEYS:
        assert a[key] == b[key]
    for key in VALVE_KEYS:
        assert_allclose(a["valve"][key], b["valve"][key], rtol=1e-12, atol=0)


def test_noisy_measurement_is_reproducible_and_still_fits(identified):
    model_clean, _ = identified
    noisy_a, _ = identify_rig(RIG, noise_sigma_kg_per_s=2e-5, seed=3)
    noisy_b, _ = identify_rig(RIG, noise_sigma_kg_per_s=2e-5, seed=3)
    assert noisy_a == noisy_b
    assert noisy_a.phi_kg_per_s != model_clean.phi_kg_per_s
    # 2e-5 kg/s of noise is ~5 % of the u = 0 full scale (~4.6e-4 kg/s): the error measured
    # against the noisy points grows by a few noise sigmas, not more.
    assert noisy_a.errors.phi < model_clean.errors.phi + 5 * 2e-5 / 4.6e-4
