"""The validation report: the identified model against the held-back excitation.

The validation step's excitation is replayed on the simulator built from the
identified rig file (:func:`pybench.commissioning.fit.identified_rig`), from
the measured state at the excitation's start, under the same bench loop and
the same reference, with the same one-sample transport delay as the chain.
Closing the same loop is what keeps a replay of an integrating plant from
drifting away in position over seconds; the pressures, which that loop does
not hold, carry most of a wrong flow or friction model.

NRMSE (%) of a signal: ``100 RMS(simulated - measured) / (max - min of measured)``
over the excitation, the simulation interpolated at the measured sample times.
``validation_nrmse_pressure`` is the larger of the two chambers', and
``validation_nrmse_force`` that of the pneumatic force ``S_P p_P - S_N p_N -
(S_P - S_N) P_E``, the combination of the pressures that moves the carriage.

The gate holds the position and the force, and reports the chambers. One valve
drives both chambers, so their common mode (the sum the force does not see) is
an internal state that no position loop holds: it settles where the leakage's
flows balance. A wide bore carrying a light load tracks the excitation with both
chambers near supply, moving by a few kPa; there the replay's common mode drifts
by a few kPa (an error at the sensors' calibration level) and reads as 40 % of
that span, while the force is within 5 % and the position within 0.2 %. A
doubled friction, by contrast, puts the force 27 % off.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pybench.commissioning.fit import Identification, StepData
from pybench.commissioning.programme import (loop_state_from_segments, plan_from_segments, run_on_simulator,
                                             valve_from_segments)
from pybench.rig.simulator import PlantState, RigSimulator

__all__ = ["nrmse_percent", "plot_identification", "validate"]


def nrmse_percent(simulated: np.ndarray, measured: np.ndarray) -> float:
    """``100 RMS(simulated - measured) / (max - min of measured)``, %."""
    span = float(np.max(measured) - np.min(measured))
    return 100.0 * float(np.sqrt(np.mean((simulated - measured) ** 2))) / span if span > 0 else math.nan


def _excitation(data: StepData):
    segs = [s for s in data.segments if s.kind == "excitation"]
    if not segs:
        raise ValueError(f"{data.source or 'the validation log'} has no excitation segment (aborted before it?)")
    return segs[0]


def validate(ident: Identification, validation: StepData, out_dir: str | Path | None = None) -> dict:
    """Replay the excitation on the identified model; NRMSE of position and pressures, and figures.

    Returns a dict with ``validation_nrmse_position``, ``validation_nrmse_pressure_p``,
    ``validation_nrmse_pressure_n``, ``validation_nrmse_pressure``, ``validation_nrmse_force`` (%) and the
    excitation's duration; with ``out_dir`` also ``DIR/validation.png``.
    """
    seg = _excitation(validation)
    idx = validation.indices(seg)
    t_meas = validation.t_s[idx] - seg.first_t_s
    start = PlantState(0.0, float(validation.y_m[idx[0]]), 0.0, float(validation.p_p_pa[idx[0]]),
                       float(validation.p_n_pa[idx[0]]), 0.0)
    sim = RigSimulator(ident.rig, initial_state=start, seed=0)
    # the loop the rig saw: the probe's estimate from the log (no probe on the model)
    rows, _, segments, reason = run_on_simulator(validation.config, "validation", sim, delay_samples=0,
                                                 valve=valve_from_segments(validation.segments), predict=False,
                                                 plan=plan_from_segments(validation.segments), replay=True,
                                                 loop_state=loop_state_from_segments(validation.segments))
    if reason:
        raise ValueError(f"the replay on the identified model aborted: {reason}")
    replay = [s for s in segments if s.kind == "excitation"][0]
    inside = (rows[:, 1] >= replay.first_seq) & (rows[:, 1] <= replay.last_seq)
    t_sim = rows[inside, 0] - replay.first_t_s
    keep = t_meas <= t_sim[-1]
    t_meas = t_meas[keep]
    idx = idx[keep]
    series = {}
    for name, column, measured in (("position", 2, validation.y_m[idx]), ("pressure_p", 3, validation.p_p_pa[idx]),
                                   ("pressure_n", 4, validation.p_n_pa[idx])):
        series[name] = (measured, np.interp(t_meas, t_sim, rows[inside, column]))
    g = ident.config.geometry
    result = {
        "validation_nrmse_position": nrmse_percent(*series["position"][::-1]),
        "validation_nrmse_pressure_p": nrmse_percent(*series["pressure_p"][::-1]),
        "validation_nrmse_pressure_n": nrmse_percent(*series["pressure_n"][::-1]),
        "validation_duration_s": float(t_meas[-1]) if t_meas.size else 0.0,
    }
    result["validation_nrmse_pressure"] = max(result["validation_nrmse_pressure_p"],
                                              result["validation_nrmse_pressure_n"])
    force = [g.pneumatic_force_n(series["pressure_p"][k], series["pressure_n"][k]) for k in (0, 1)]
    result["validation_nrmse_force"] = nrmse_percent(force[1], force[0])
    if out_dir is not None:
        _plot_validation(t_meas, series, result, Path(out_dir) / "validation.png")
    return result


def _plot_validation(t, series, result, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for ax, (name, scale, unit) in zip(axes, (("position", 1e3, "mm"), ("pressure_p", 1e-5, "bar"),
                                              ("pressure_n", 1e-5, "bar"))):
        measured, simulated = series[name]
        ax.plot(t, measured * scale, label="measured (through the chain)", lw=1)
        ax.plot(t, simulated * scale, "--", label="identified model (replay)", lw=1)
        key = "validation_nrmse_position" if name == "position" else f"validation_nrmse_{name}"
        ax.set_ylabel(f"{name.replace('_', ' ')} ({unit})")
        ax.set_title(f"{name.replace('_', ' ')}: NRMSE {result[key]:.2f} %", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("time since the start of the excitation (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_identification(ident: Identification, out_dir: str | Path, truth_flow=None, truth_friction=None) -> None:
    """``DIR/flow_fit.png`` (bins against the fitted eq. 37, and the truth when given) and
    ``DIR/friction_fit.png`` (cruises against the fitted friction, and the truth when given)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    fp = ident.flow
    fig, ax = plt.subplots(figsize=(10, 6))
    p_dense = np.linspace(*ident.model.working_range_pa, 300)
    for level in np.unique(fp.u_v):
        rows = fp.u_v == level
        (line,) = ax.plot(p_dense / 1e5, ident.model.mass_flow(level, p_dense) * 1e3, lw=1, label=f"u = {level:g} V")
        ax.plot(fp.p_pa[rows] / 1e5, fp.q_kg_per_s[rows] * 1e3, ".", ms=2, color=line.get_color())
        if truth_flow is not None:
            ax.plot(p_dense / 1e5, truth_flow(level, p_dense) * 1e3, ":", lw=1, color=line.get_color())
    ax.set(xlabel="chamber pressure (bar abs)", ylabel="mass flow into the chamber (g/s)",
           title="flow from dp/dt at the end stops (dots), eq. 37 of the fitted ISO valve (lines)"
           + (", true valve (dotted)" if truth_flow is not None else ""))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "flow_fit.png", dpi=110)
    plt.close(fig)

    fr = ident.friction_data
    fig, ax = plt.subplots(figsize=(8, 5))
    v = np.linspace(min(fr.v_m_per_s.min(), -0.01), max(fr.v_m_per_s.max(), 0.01), 400)
    ax.plot(fr.v_m_per_s, fr.force_n, "o", label="cruises (force balance)")
    ax.plot(v, ident.friction.force_n(v), label="fitted friction")
    if truth_friction is not None:
        ax.plot(v, truth_friction(v), ":", label="true friction")
    ax.set(xlabel="velocity (m/s)", ylabel="friction force (N)", title="friction from constant-velocity moves")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "friction_fit.png", dpi=110)
    plt.close(fig)
