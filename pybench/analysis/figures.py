"""Figures of a run like the paper's Figures 2-14, and a comparison of runs.

:func:`plot_run` draws one run (a :class:`pybench.analysis.metrics.RunArrays`, e.g.
from :func:`pybench.analysis.metrics.run_arrays_from_log`) into one PNG per quantity,
with the paper's figure numbers (SMC: Figs. 2-6, AMSMC: Figs. 7-14):

========================  ===========================================  ============
file                      content                                      paper
========================  ===========================================  ============
``position.png``          position y and reference y_d (m)              2, 7
``error.png``             error e = y - y_d (mm)                        3, 8
``control.png``           valve input u (V)                             4, 9
``pressures.png``         p_P and p_N (bar absolute)                    5-6, 10-11
``adaptive_gains.png``    k_p (1/s) and k_d (no unit), θ̂               12
``surface_slopes.png``    ĉ1 (1/s^2) and ĉ2 (1/s)                       13
``sliding_surface.png``   S (m/s^2)                                     14
``inertia.png``           the model's mass ratio λ (inertia estimator)  -
``dead_time.png``         the loop's dead time T (dead-time estimator)  -
``disturbance.png``       d̂ (m/s^2), AMSMC's disturbance observer       -
``overview.png``          the paper's figures on one page
========================  ===========================================  ============

Static stages (rests) are shaded grey when the run knows them. Quantities a
law does not have (θ̂ for SMC) are drawn as a note, so every run has the same
files. :func:`plot_comparison` puts every run's error and u side by side and
draws the Table 1 metrics next to the paper's (:data:`pybench.analysis.metrics.PAPER_TABLE_1`).

Figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg
renderer: no pyplot state, no display needed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from pybench.analysis.metrics import PAPER_TABLE_1, RunArrays, RunMetrics, metrics_from_arrays

__all__ = ["CAMPAIGN_FIGURES", "COMPARISON_FIGURES", "RUN_FIGURES", "plot_ablation", "plot_campaign", "plot_comparison",
           "plot_run"]

#: The files :func:`plot_run` writes, without ``.png``.
RUN_FIGURES = ("position", "error", "control", "pressures", "adaptive_gains", "surface_slopes", "sliding_surface",
               "inertia", "dead_time", "disturbance", "overview")
#: The files :func:`plot_comparison` writes, without ``.png``.
COMPARISON_FIGURES = ("comparison_signals", "comparison_table1")

_DPI = 100


def _as_run_arrays(arrays: RunArrays | Mapping) -> RunArrays:
    return arrays if isinstance(arrays, RunArrays) else RunArrays(**dict(arrays))


def _shade_static(ax, run: RunArrays) -> None:
    """Grey spans over the static stage (rests)."""
    if run.static_mask is None or len(run) == 0:
        return
    mask = run.static_mask.astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask, [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        ax.axvspan(run.t_s[start], run.t_s[stop - 1], color="0.9", lw=0, zorder=0)


def _time_axis(ax, run: RunArrays) -> None:
    """The run's whole time span, also on panels with nothing to draw."""
    if len(run) > 1:
        ax.set_xlim(run.t_s[0], run.t_s[-1])


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _draw(ax, run: RunArrays, quantity: str, *, second=None) -> None:
    """One quantity on one axes (`second`: the axes for the second panel of a pair)."""
    t = run.t_s
    _shade_static(ax, run)
    _time_axis(ax, run)
    if quantity == "position":
        ax.plot(t, run.y_ref_m, "k--", lw=1.0, label="reference $y_d$")
        ax.plot(t, run.y_m, "C0", lw=0.9, label="position $y$ (measured)")
        ax.set_ylabel("position (m)")
        ax.legend(loc="best", fontsize="small")
    elif quantity == "error":
        ax.plot(t, 1e3 * (run.y_m - run.y_ref_m), "C3", lw=0.8)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel("error $e = y - y_d$ (mm)")
    elif quantity == "control":
        ax.plot(t, run.u_v, "C2", lw=0.6)
        ax.set_ylabel("valve input $u$ (V)")
    elif quantity == "s":
        ax.plot(t, run.s, "C4", lw=0.7)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel("sliding surface $S$ (m/s$^2$)")
        if not np.any(np.isfinite(run.s)):
            _no_data(ax, "no S logged")
    elif quantity == "inertia":
        ax.set_ylabel(r"$\lambda = M / M_{model}$")
        if np.any(np.isfinite(run.inertia_ratio)):
            ax.plot(t, run.inertia_ratio, "C9", lw=0.9)
            ax.set_ylim(0.0, max(1.1, float(np.nanmax(run.inertia_ratio)) * 1.05))
        else:
            _no_data(ax, "no inertia ratio logged")
    elif quantity == "dead_time":
        ax.set_ylabel("dead time $T$ (ms)")
        if np.any(np.isfinite(run.dead_time_s)):
            ms = 1e3 * run.dead_time_s
            ax.plot(t, ms, "C9", lw=0.9)
            # 0 (none yet) must not hide under the axis: room below it and at least 15 ms above.
            ax.set_ylim(-0.5, max(15.0, 1.1 * float(np.nanmax(ms))))
            if not np.any(ms > 0.0):
                _no_data(ax, "estimate never trusted in this run")
        else:
            _no_data(ax, "no dead time logged")
    elif quantity == "disturbance":
        ax.set_ylabel(r"$\hat d$ (m/s$^2$)")
        if np.any(np.isfinite(run.disturbance_m_s2)):
            ax.plot(t, run.disturbance_m_s2, "C9", lw=0.7)
            ax.axhline(0.0, color="k", lw=0.5)
        else:
            _no_data(ax, f"{run.name or 'this law'}: no disturbance observer")
    elif quantity in ("pressures", "adaptive_gains", "surface_slopes"):
        if quantity == "pressures":
            pairs = [(run.p_p_pa / 1e5, "$p_P$ (bar abs.)", "C0"), (run.p_n_pa / 1e5, "$p_N$ (bar abs.)", "C1")]
            missing = "no pressures"
        elif quantity == "adaptive_gains":
            pairs = [(run.theta_hat[:, 0], "$k_p$ (1/s)", "C5"), (run.theta_hat[:, 1], "$k_d$ (no unit)", "C6")]
            missing = f"{run.name or 'this law'}: no adaptive PD gains"
        else:
            pairs = [(run.c_hat[:, 0], r"$\hat c_1$ (1/s$^2$)", "C7"), (run.c_hat[:, 1], r"$\hat c_2$ (1/s)", "C8")]
            missing = "no surface slopes logged"
        for target, (values, label, color) in zip((ax, second), pairs):
            if target is None:
                continue
            if target is not ax:
                _shade_static(target, run)
                _time_axis(target, run)
            if np.any(np.isfinite(values)):
                target.plot(t, values, color, lw=0.9)
            else:
                _no_data(target, missing)
            target.set_ylabel(label)
    else:  # pragma: no cover - internal
        raise ValueError(f"unknown quantity {quantity!r}")


_SINGLE = {
    "position": ("position", "position and reference (paper Figs. 2, 7)"),
    "error": ("error", "position error (paper Figs. 3, 8)"),
    "control": ("control", "control input (paper Figs. 4, 9)"),
    "sliding_surface": ("s", "sliding surface S (paper Fig. 14)"),
    "inertia": ("inertia", "the control model's mass over model.mass_kg (inertia estimator; 1 without it)"),
    "dead_time": ("dead_time", "the loop's dead time, which gates the oscillation backoff (dead-time estimator; "
                               "0: none yet)"),
    "disturbance": ("disturbance", "the acceleration the control model does not explain, d_hat (AMSMC's "
                                   "disturbance observer; S adds it to the model's)"),
}
_PAIRS = {
    "pressures": ("pressures", "chamber pressures (paper Figs. 5-6, 10-11)"),
    "adaptive_gains": ("adaptive_gains", r"adaptive PD gains $\hat\theta$ (paper Fig. 12)"),
    "surface_slopes": ("surface_slopes", r"moving-surface slopes $\hat c$ (paper Fig. 13)"),
}


def _finish(fig: Figure, axes, path: Path) -> Path:
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=_DPI)
    return path


def plot_run(arrays: RunArrays | Mapping, out_dir: str | Path, title: str) -> list[Path]:
    """Draw one run's figures (see the module docstring) into ``out_dir``.

    Parameters
    ----------
    arrays : RunArrays or mapping
        The run; a mapping is passed to ``RunArrays(**arrays)``.
    out_dir : str or pathlib.Path
        Created when missing; existing files of the same names are replaced.
    title : str
        Put at the top of every figure (e.g. ``"amsmc on paper_like, reference rig"``).

    Returns
    -------
    list of pathlib.Path
        The PNGs written, in :data:`RUN_FIGURES` order.
    """
    run = _as_run_arrays(arrays)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    note = " (grey: static stage)" if run.static_mask is not None else ""
    written = []
    for name in RUN_FIGURES:
        path = out / f"{name}.png"
        if name in _SINGLE:
            quantity, caption = _SINGLE[name]
            fig = Figure(figsize=(10, 4.2), layout="constrained")
            ax = fig.add_subplot()
            _draw(ax, run, quantity)
            ax.set_xlabel("t (s)")
            fig.suptitle(f"{title}\n{caption}{note}")
            written.append(_finish(fig, [ax], path))
        elif name in _PAIRS:
            quantity, caption = _PAIRS[name]
            fig = Figure(figsize=(10, 6), layout="constrained")
            top, bottom = fig.subplots(2, 1, sharex=True)
            _draw(top, run, quantity, second=bottom)
            bottom.set_xlabel("t (s)")
            fig.suptitle(f"{title}\n{caption}{note}")
            written.append(_finish(fig, [top, bottom], path))
        else:  # overview
            fig = Figure(figsize=(14, 13), layout="constrained")
            ax = fig.subplots(5, 2, sharex=True)
            _draw(ax[0, 0], run, "position")
            _draw(ax[0, 1], run, "error")
            _draw(ax[1, 0], run, "control")
            _draw(ax[1, 1], run, "s")
            _draw(ax[2, 0], run, "pressures", second=ax[2, 1])
            _draw(ax[3, 0], run, "adaptive_gains", second=ax[3, 1])
            _draw(ax[4, 0], run, "surface_slopes", second=ax[4, 1])
            for a in ax[-1]:
                a.set_xlabel("t (s)")
            fig.suptitle(f"{title}: overview (paper Figs. 2-14){note}")
            written.append(_finish(fig, ax.flat, path))
    return written


def _bar_labels(ax, bars, values) -> None:
    """The value above each bar; "n/a" at the bottom where there is none."""
    for bar, value in zip(bars, values):
        x = bar.get_x() + bar.get_width() / 2
        if math.isfinite(value):
            ax.annotate(f"{value:.3g}", (x, value), ha="center", va="bottom", fontsize="small", xytext=(0, 2),
                        textcoords="offset points")
        else:
            ax.annotate("n/a", (x, 0.02), xycoords=("data", "axes fraction"), ha="center", va="bottom",
                        fontsize="small", color="0.4")


def plot_comparison(runs: Mapping[str, RunArrays], out_dir: str | Path,
                    metrics: Mapping[str, RunMetrics] | None = None, title: str = "") -> list[Path]:
    """Every run's error and u side by side, and Table 1 next to the paper's.

    Parameters
    ----------
    runs : mapping of str to RunArrays
        Label (e.g. the law) to run, drawn in this order.
    out_dir : str or pathlib.Path
        Created when missing.
    metrics : mapping of str to RunMetrics, optional
        Metrics per label; missing ones are computed with
        :func:`pybench.analysis.metrics.metrics_from_arrays` (default cut-off) when the
        run has a static mask, else shown as absent.
    title : str
        Put at the top of both figures.

    Returns
    -------
    list of pathlib.Path
        ``comparison_signals.png`` and ``comparison_table1.png``.
    """
    if not runs:
        raise ValueError("runs must hold at least one run, got none")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = {label: _as_run_arrays(r) for label, r in runs.items()}
    heading = f"{title}: " if title else ""

    fig = Figure(figsize=(4.2 * len(runs) + 1.5, 6.5), layout="constrained")
    ax = fig.subplots(2, len(runs), sharex=True, squeeze=False)
    for a in ax[1, 1:]:
        a.sharey(ax[1, 0])  # u on one scale: chattering compares by eye; errors each on their own
    for col, (label, run) in enumerate(runs.items()):
        _draw(ax[0, col], run, "error")
        _draw(ax[1, col], run, "control")
        ax[0, col].set_title(label)
        ax[1, col].set_xlabel("t (s)")
        if col:
            ax[1, col].set_ylabel("")
            ax[1, col].tick_params(labelleft=False)
    fig.suptitle(f"{heading}error of every controller (own scales) and valve input (one scale)")
    written = [_finish(fig, ax.flat, out / "comparison_signals.png")]

    ours: dict[str, RunMetrics | None] = {}
    for label, run in runs.items():
        if metrics is not None and label in metrics:
            ours[label] = metrics[label]
        elif run.static_mask is not None:
            ours[label] = metrics_from_arrays(run)
        else:
            ours[label] = None
    paper_labels = [f"paper:\n{name} ({row.chattering})" for name, row in PAPER_TABLE_1.items()]
    our_labels = [f"ours:\n{label}" for label in ours]
    fig = Figure(figsize=(max(10.0, 1.0 * (len(paper_labels) + len(our_labels)) + 3), 9), layout="constrained")
    axes = fig.subplots(3, 1)
    columns = [
        ("max_dynamic_error_mm", "max |e|, dynamic stage (mm)"),
        ("mean_static_error_mm", "mean |e|, static stage (mm)"),
        ("chatter_tv_v_per_s", "chattering: total variation of u (V/s)"),
    ]
    x_paper = np.arange(len(paper_labels))
    x_ours = len(paper_labels) + 0.5 + np.arange(len(our_labels))
    for a, (key, label) in zip(axes, columns):
        if key != "chatter_tv_v_per_s":
            paper_values = [getattr(row, key) for row in PAPER_TABLE_1.values()]
            bars = a.bar(x_paper, paper_values, color="0.75", hatch="//", edgecolor="0.4", label="paper (experiment)")
            _bar_labels(a, bars, paper_values)
        chatter = key == "chatter_tv_v_per_s"
        x = np.arange(len(our_labels)) if chatter else x_ours
        our_values = [getattr(m, key) if m is not None else math.nan for m in ours.values()]
        bars = a.bar(x, our_values, width=0.5 if chatter else 0.8,
                     color=[f"C{i}" for i in range(len(our_values))], label="ours")
        _bar_labels(a, bars, our_values)
        a.set_ylabel(label)
        ticks, labels = (x, our_labels) if chatter else (np.concatenate([x_paper, x_ours]), paper_labels + our_labels)
        a.set_xticks(ticks, labels, fontsize="small")
        a.set_xlim(-0.6, max(ticks) + 0.6 if chatter else x_ours[-1] + 0.6)
        shown = np.array([b.get_height() for b in a.patches], dtype=float)
        shown = shown[np.isfinite(shown) & (shown > 0)]
        if shown.size and shown.max() > 30 * shown.min():
            a.set_yscale("log")  # a bad run next to the paper's tenths of a millimetre: keep both readable
            a.set_title("log scale", fontsize="small", color="0.3", loc="right")
        a.margins(y=0.15)
        a.grid(axis="y", alpha=0.3)
        if chatter:
            a.set_title("the paper rates chattering only with marks (++ best ... - worst), see the labels above",
                        fontsize="small", color="0.3")
        else:
            a.legend(loc="upper left", fontsize="small")
    fig.suptitle(f"{heading}Table 1 metrics, ours next to the paper's\n(paper: Table 1, experiment on the "
                 "authors' rig; the marks in brackets are its chattering column)")
    fig.savefig(out / "comparison_table1.png", dpi=_DPI)
    written.append(out / "comparison_table1.png")
    return written


#: The files :func:`plot_campaign` writes, without ``.png`` (``heatmap`` only for a 2-D grid).
CAMPAIGN_FIGURES = ("ecdf_dynamic_error", "sensitivity")


def plot_campaign(rows: list[dict], laws, parameters, out_dir: str | Path, title: str = "",
                  loss_bound_mm: float | None = None, grid: bool = False) -> list[Path]:
    """A campaign's figures: the ECDF of the dynamic error per law, the error
    against each numeric parameter (sensitivity), and for a 2-D grid a heat
    map of the median error per cell and law.

    Parameters
    ----------
    rows : list of dict
        The campaign's rows (``pybench.campaign.campaigns.read_runs(...).to_pylist()``).
    laws : sequence of str
    parameters : sequence of str
        Parameter paths (the rows' ``p.<path>`` columns).
    loss_bound_mm : float, optional
        Drawn as a line: the loss-of-loop bound on the dynamic error.
    grid : bool
        The campaign is a grid: with two numeric parameters, also ``heatmap.png``.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def errors(law):
        return np.array([r["max_dynamic_error_mm"] if r.get("max_dynamic_error_mm") is not None else np.inf
                         for r in rows if r["law"] == law and r["outcome"] != "error"], dtype=float)

    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    for law in laws:
        e = np.sort(errors(law))
        if e.size:
            ax.step(np.minimum(e, 1e4), np.arange(1, e.size + 1) / e.size, where="post", label=f"{law} ({e.size})")
    if loss_bound_mm is not None:
        ax.axvline(loss_bound_mm, color="k", ls="--", lw=0.8, label=f"loss of loop > {loss_bound_mm:g} mm")
    ax.set_xscale("log")
    ax.set_xlabel("max |e| in the dynamic stage (mm)")
    ax.set_ylabel("fraction of runs ≤")
    ax.set_title(f"{title}: ECDF of the dynamic error" if title else "ECDF of the dynamic error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    written.append(out / "ecdf_dynamic_error.png")
    fig.savefig(written[-1], dpi=_DPI, bbox_inches="tight")

    numeric = [p for p in parameters if all(isinstance(r.get(f"p.{p}"), (int, float)) and
                                            not isinstance(r.get(f"p.{p}"), bool) for r in rows)] if rows else []
    cols = max(1, min(3, len(numeric)))
    nrows = max(1, math.ceil(len(numeric) / cols))
    fig = Figure(figsize=(4.2 * cols, 3.2 * nrows))
    for i, p in enumerate(numeric or [None]):
        ax = fig.add_subplot(nrows, cols, i + 1)
        if p is None:
            ax.text(0.5, 0.5, "no numeric parameter", ha="center", va="center", transform=ax.transAxes)
            continue
        for law in laws:
            mine = [r for r in rows if r["law"] == law and r["outcome"] != "error"]
            x = [r[f"p.{p}"] for r in mine]
            y = [min(r["max_dynamic_error_mm"], 1e4) if r.get("max_dynamic_error_mm") is not None else 1e4
                 for r in mine]
            ax.scatter(x, y, s=6, alpha=0.5, label=law)
        if loss_bound_mm is not None:
            ax.axhline(loss_bound_mm, color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel(p, fontsize=8)
        ax.set_ylabel("max |e| dyn (mm)", fontsize=8)
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"{title}: sensitivity" if title else "sensitivity")
    written.append(out / "sensitivity.png")
    fig.savefig(written[-1], dpi=_DPI, bbox_inches="tight")

    if grid and len(numeric) == 2:
        px, py = numeric
        xs = sorted({r[f"p.{px}"] for r in rows})
        ys = sorted({r[f"p.{py}"] for r in rows})
        fig = Figure(figsize=(4.5 * len(laws), 3.8))
        for j, law in enumerate(laws):
            cells = np.full((len(ys), len(xs)), np.nan)
            for iy, vy in enumerate(ys):
                for ix, vx in enumerate(xs):
                    e = [r["max_dynamic_error_mm"] for r in rows if r["law"] == law and r[f"p.{px}"] == vx and
                         r[f"p.{py}"] == vy and r.get("max_dynamic_error_mm") is not None]
                    if e:
                        cells[iy, ix] = float(np.median(e))
            ax = fig.add_subplot(1, len(laws), j + 1)
            image = ax.imshow(cells, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], fontsize=7)
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
            ax.set_xlabel(px, fontsize=8)
            ax.set_ylabel(py, fontsize=8)
            ax.set_title(law, fontsize=9)
            fig.colorbar(image, ax=ax, label="median max |e| dyn (mm)")
        written.append(out / "heatmap.png")
        fig.savefig(written[-1], dpi=_DPI, bbox_inches="tight")
    return written


def plot_pareto(results: Mapping[str, list], fronts: Mapping[str, list], path: str | Path,
                matched: Mapping[str, float] | None = None) -> Path:
    """Tracking against chattering per law: every qualified tuning trial (p95 dynamic
    error over the set against its p95 HF RMS of u), the non-dominated front as a line,
    and the chosen trial (lowest cost) as a star.

    ``results`` maps a law to the trial rows its front is drawn from
    (``pybench.campaign.tuning.front_basis``), ``fronts`` to its front (``pareto.json``'s
    ``fronts``). ``matched``: vertical lines, by label, at
    dynamic errors (mm) where the comparison matches the laws.
    """
    fig = Figure(figsize=(7.5, 5))
    ax = fig.add_subplot()
    colours = {}
    for law, rows in results.items():
        ok = rows
        if not ok:
            continue
        qualified = all(r["qualified"] for r in ok)
        points = ax.scatter([r["p95_dynamic_mm"] for r in ok], [r["p95_hf_v"] for r in ok], s=8, alpha=0.35,
                            label=f"{law}: {len(ok)} {'qualified' if qualified else 'least-losing (none qualified)'} trials")
        colours[law] = points.get_facecolor()[0]
        best = min(ok, key=lambda r: r["cost"])
        ax.scatter([best["p95_dynamic_mm"]], [best["p95_hf_v"]], marker="*", s=160, color=colours[law],
                   edgecolor="k", zorder=5)
    for law, front in fronts.items():
        if front:
            ax.step([f["p95_dynamic_mm"] for f in front], [f["p95_hf_v"] for f in front], where="post",
                    color=colours.get(law), lw=1.5)
    for label, x in (matched or {}).items():
        ax.axvline(x, color="k", ls="--", lw=0.8, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("p95 over the set of the max |e| in the dynamic stage (mm)")
    ax.set_ylabel("p95 over the set of the HF RMS of u (V)")
    ax.set_title("tuning trials: tracking against chattering (line: front, star: chosen)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
    return path


ABLATION_METRICS = (("max_dynamic_error_mm", "p95 max dynamic error, mm"),
                    ("mean_static_error_mm", "p95 mean static error, mm"),
                    ("chatter_hf_rms_v", "p95 HF chattering of u, V rms"))


def plot_ablation(record: Mapping, path: str | Path) -> Path:
    """The ablation (``pybench ablate``'s record) as three panels, one per p95: a bar per variant
    with its 95 % bootstrap interval, the shipped law's value as a line, and each variant's
    losses of loop beside its bar."""
    variants = list(record["variants"])
    fig = Figure(figsize=(13, 0.45 * len(variants) + 1.8), layout="constrained")
    axes = fig.subplots(1, len(ABLATION_METRICS), sharey=True)
    y = np.arange(len(variants))[::-1]
    for ax, (metric, label) in zip(axes, ABLATION_METRICS):
        p95 = np.array([np.nan if record["variants"][v][metric]["p95"] is None else record["variants"][v][metric]["p95"]
                        for v in variants])
        ci = [record["variants"][v][metric]["p95_ci95"] or [np.nan, np.nan] for v in variants]
        err = np.array([[p - lo for p, (lo, _) in zip(p95, ci)], [hi - p for p, (_, hi) in zip(p95, ci)]])
        colours = ["#3f51b5" if v == "shipped" else "#9e9e9e" for v in variants]
        ax.barh(y, p95, xerr=err, color=colours, capsize=3)
        ax.axvline(p95[variants.index("shipped")], color="#3f51b5", lw=1, ls="--")
        ax.set_xlabel(label)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, [f"{v}  ({record['variants'][v]['losses']} lost)" for v in variants])
    fig.suptitle(f"{record['law']} without each extension: {record['draws']} draws of {record['file']} "
                 f"(seed {record['seed']}), 95 % bootstrap intervals")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
