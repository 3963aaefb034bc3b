"""Figures of an offline closed-loop run (``make demo``).

``amsmc-offline --out DIR`` writes one CSV per law and ``summary.json``; this
module draws, for each law, the paper's panels (Figures 2-14): position and
reference, tracking error, valve input u, both chamber pressures, the surface
slopes and adaptive gains, and the sliding variable S. It also draws one
figure that puts every law's error and u side by side.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["load_offline_run", "plot_offline"]


def load_offline_run(run_dir: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Read ``summary.json`` and every ``<law>.csv`` of an offline run.

    Returns
    -------
    summary : dict
        The parsed ``summary.json``.
    runs : dict of str to numpy structured array
        One record array per law, with the CSV's columns (SI units, u in V).
    """
    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not summary_path.exists():
        raise FileNotFoundError(f"{summary_path} not found: run amsmc-offline --out {run_dir} first")
    summary = json.loads(summary_path.read_text())
    runs = {}
    for law in summary["laws"]:
        runs[law] = np.genfromtxt(run_dir / f"{law}.csv", delimiter=",", names=True)
    return summary, runs


def plot_offline(run_dir: str | Path) -> list[Path]:
    """Draw the figures of an offline run into ``<run_dir>/figures``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary, runs = load_offline_run(run_dir)
    out = Path(run_dir) / "figures"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for law, r in runs.items():
        t = r["t_s"]
        fig, ax = plt.subplots(4, 2, figsize=(13, 11), sharex=True)
        ax[0, 0].plot(t, r["y_d_m"], "k--", lw=1, label="reference $y_d$")
        ax[0, 0].plot(t, r["y_m"], lw=1, label="position $y$")
        ax[0, 0].set_ylabel("position (m)")
        ax[0, 0].legend(loc="upper right")
        ax[0, 1].plot(t, 1e3 * r["e_m"], lw=1)
        ax[0, 1].set_ylabel("error e (mm)")
        ax[1, 0].plot(t, r["u_v"], lw=0.7)
        ax[1, 0].set_ylabel("valve input u (V)")
        ax[1, 1].plot(t, r["p_p_pa"] / 1e5, lw=1, label="$p_P$")
        ax[1, 1].plot(t, r["p_n_pa"] / 1e5, lw=1, label="$p_N$")
        ax[1, 1].set_ylabel("pressure (bar abs.)")
        ax[1, 1].legend(loc="upper right")
        ax[2, 0].plot(t, r["c1"], lw=1)
        ax[2, 0].set_ylabel("$\\hat c_1$ (1/s$^2$)")
        ax[2, 1].plot(t, r["c2"], lw=1)
        ax[2, 1].set_ylabel("$\\hat c_2$ (1/s)")
        if np.all(np.isnan(r["kp"])):
            ax[3, 0].text(0.5, 0.5, f"{law}: no adaptive PD term", ha="center", transform=ax[3, 0].transAxes)
        else:
            ax[3, 0].plot(t, r["kp"], lw=1, label="$k_p$ (1/s)")
            ax2 = ax[3, 0].twinx()
            ax2.plot(t, r["kd"], "C1", lw=1, label="$k_d$")
            ax[3, 0].set_ylabel("$k_p$ (1/s)")
            ax2.set_ylabel("$k_d$", color="C1")
        ax[3, 1].plot(t, r["s"], lw=0.7)
        ax[3, 1].set_ylabel("S (m/s$^2$)")
        for a in ax[3]:
            a.set_xlabel("t (s)")
        for a in ax.flat:
            a.grid(alpha=0.3)
        m = summary["laws"][law]
        fig.suptitle(
            f"{law} on the control model: max|e| dynamic {m['max_dynamic_error_mm']:.3f} mm, "
            f"mean|e| static {m['mean_static_error_mm']:.4f} mm, TV(u) {m['chatter_tv_v_per_s']:.1f} V/s"
        )
        fig.tight_layout()
        path = out / f"{law}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)

    fig, ax = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    for law, r in runs.items():
        ax[0].plot(r["t_s"], 1e3 * r["e_m"], lw=0.8, label=law)
        ax[1].plot(r["t_s"], r["u_v"], lw=0.6, label=law)
    ax[0].set_ylabel("error e (mm)")
    ax[1].set_ylabel("valve input u (V)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper right")
    fig.suptitle("every law on the same paper-like trajectory (offline, control model as plant)")
    fig.tight_layout()
    path = out / "comparison.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)
    for p in written:
        print(f"figure: {p}")
    return written
