"""Figures: every expected PNG is written, is a real PNG with pixels in it, from
synthetic runs (an adaptive law with every signal, a fixed-surface law without
adaptive gains, a run without a stage split)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from pybench.analysis.figures import COMPARISON_FIGURES, RUN_FIGURES, plot_comparison, plot_run
from pybench.analysis.metrics import RunArrays, metrics_from_arrays
from pybench.trajectories import paper_like

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def synthetic_run(adaptive: bool, with_stages: bool = True, name: str = "amsmc") -> RunArrays:
    t = np.arange(0, 9.5, 4e-3)  # coarse: the figures' content does not matter here, their drawing time does
    tr = paper_like()
    ref = tr.evaluate(t)[:, 0]
    rng = np.random.default_rng(0)
    e = 1e-3 * np.sin(2 * np.pi * 0.5 * t) + 5e-6 * rng.standard_normal(t.size)
    u = 3 * np.sin(2 * np.pi * 0.3 * t) + (0 if adaptive else 0.5 * np.sign(np.sin(2 * np.pi * 80 * t)))
    n = t.size
    return RunArrays(
        t_s=t, y_m=ref + e, y_ref_m=ref, u_v=u,
        p_p_pa=4e5 + 2e4 * np.sin(t), p_n_pa=3e5 - 2e4 * np.sin(t),
        c_hat=np.column_stack([1600 + 10 * np.tanh(t), 80 - np.tanh(t)]),
        theta_hat=np.column_stack([100 + 5 * t, 0.01 * t]) if adaptive else np.full((n, 2), np.nan),
        s=np.cos(3 * t) * np.exp(-t),
        inertia_ratio=0.6 + 0.4 * np.exp(-t) if adaptive else None,
        dead_time_s=np.where(t > 1.0, 0.01, 0.0) if adaptive else None,
        disturbance_m_s2=-2.0 * (1.0 - np.exp(-5.0 * t)) if adaptive else None,
        static_mask=tr.stages(t) if with_stages else None,
        name=name,
    )


def assert_real_png(path) -> None:
    assert path.exists(), path
    with open(path, "rb") as f:
        assert f.read(8) == PNG_SIGNATURE, f"{path} is not a PNG"
    image = imread(path)
    assert image.shape[0] >= 300 and image.shape[1] >= 600, f"{path}: {image.shape}"
    # Something was drawn: not a single flat colour.
    assert np.ptp(image[..., :3]) > 0.5, f"{path} looks blank"


@pytest.mark.parametrize("adaptive, with_stages", [(True, True), (False, False)])
def test_plot_run_writes_every_figure(tmp_path, adaptive, with_stages):
    run = synthetic_run(adaptive, with_stages, name="amsmc" if adaptive else "smc")
    written = plot_run(run, tmp_path / "figs", "synthetic run")
    assert [p.name for p in written] == [f"{name}.png" for name in RUN_FIGURES]
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(f"{n}.png" for n in RUN_FIGURES)
    for path in written:
        assert_real_png(path)


def test_plot_run_accepts_a_mapping(tmp_path):
    run = synthetic_run(True)
    fields = {k: getattr(run, k) for k in ("t_s", "y_m", "y_ref_m", "u_v", "p_p_pa", "p_n_pa", "c_hat",
                                           "theta_hat", "s")}
    written = plot_run(fields, tmp_path, "from a dict")
    assert len(written) == len(RUN_FIGURES)
    assert_real_png(tmp_path / "overview.png")


def test_plot_comparison_writes_signals_and_table(tmp_path):
    runs = {"smc": synthetic_run(False, name="smc"), "amsmc": synthetic_run(True),
            "no stages": synthetic_run(True, with_stages=False, name="x")}
    metrics = {"smc": metrics_from_arrays(runs["smc"])}
    written = plot_comparison(runs, tmp_path / "cmp", metrics=metrics, title="synthetic")
    assert [p.name for p in written] == [f"{name}.png" for name in COMPARISON_FIGURES]
    for path in written:
        assert_real_png(path)


def test_plot_comparison_needs_a_run(tmp_path):
    with pytest.raises(ValueError, match="at least one run"):
        plot_comparison({}, tmp_path)
