"""The commissioning campaign: commission many drawn rigs, and check that each fit is right or refused.

``python -m pybench commission-campaign FILE --out DIR [--workers N] [--draws N] [--resume]``

A rig is drawn (:func:`draw_rig`) from ranges much wider than the shipped rigs
(``campaigns/commissioning.toml``; the defaults are :data:`DEFAULT_RANGES`):
bore 32-100 mm, stroke 0.3-1 m, mass 3-60 kg, supply 4-8 bar abs, dead
volumes 0.3-3 times the reference's, valve C_max 5e-9 to 5e-8 m^3/(s Pa),
critical ratio 0.2-0.5, leakage 0-3 %, spool lag 0-5 ms (off below 0.2 ms,
which at 1 kHz is no lag), Coulomb 10-150 N, viscous 20-300 N s/m, Stribeck
peak ratio 1-1.5 over 5-20 mm/s, sensor noise 0.25-2 times the reference's,
0-2 samples of sensor delay. Scale-like ranges are drawn log-uniform. The rig
starts where a valve at 0 V for five seconds leaves it (often against a stop),
as a user finds a rig.

Each draw is then commissioned as a user would commission it: a commissioning
file with only what a user measures (the geometry, the supply) and the limits
a user would set for that stroke and supply (:func:`commissioning_text`),
the programme of :mod:`pybench.commissioning.programme` run by
:func:`pybench.commissioning.inprocess.commission_in_process` (the lockstep
chain's conversions, bit for bit; a run stopped by a limit is run again at
half the speeds, at most three times, as ``make commission-demo`` does), then
``identify``'s fit and quality gates
(:func:`pybench.commissioning.gates.assess`). For every draw with a fit it
builds the controller (``config/reference_controller.toml``'s gains around the
identified model, its limits set for the stroke) and, beside it, one around the
model fitted to the drawn truth's static characteristics (today's ``identify
--rig``), and tracks the paper-like trajectory in process with each: the ratio
of their dynamic errors is the model's cost in tracking.

A row per draw (``DIR/rows.jsonl``, appended as draws finish, so that
``--resume`` runs only the draws that have none) holds the drawn and the
identified values, the phi/psi errors against the truth, every gate, and the
tracking. ``DIR/summary.json`` and ``DIR/commissioning_campaign.png`` sum them
up (:func:`summarize`). A draw meets the targets (``ok``) when its gates pass,
its phi/psi errors against the truth are <= 0.10 and its Coulomb and viscous
friction are within 15 %; a **bad fit passing the gates** is a draw whose
gates passed with a phi/psi error above 0.15.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pybench.campaign.campaigns import Parameter, wilson_interval

__all__ = ["DEFAULT_RANGES", "CommissioningCampaign", "commission_campaign_main", "commissioning_text",
           "controller_for_rig", "draw_rig", "load_commissioning_campaign", "run_commissioning_campaign",
           "run_draw", "summarize"]

REPO = Path(__file__).resolve().parents[2]
REFERENCE_RIG = REPO / "config" / "reference_rig.toml"
CONTROLLER_TEMPLATE = REPO / "config" / "reference_controller.toml"
SCENARIO = REPO / "scenarios" / "paper_like.toml"
MAX_MODEL_ERROR = 0.10  # the phi/psi error against the truth a draw must meet
BAD_MODEL_ERROR = 0.15  # a fit above this that passes the gates is a bad fit passing
MAX_FRICTION_ERROR = 0.15
MAX_TRACKING_RATIO = 1.2
PRE_ROLL_S = 5.0  # s at 0 V before commissioning starts: where the air leaves the carriage
ATTEMPTS = 3  # runs of a draw at most, the next at half the caution after a limit abort (as the demo)

#: name -> (distribution, args): what each draw varies, and over what.
DEFAULT_RANGES: dict[str, tuple[str, tuple]] = {
    "bore_m": ("loguniform", (0.032, 0.100)),
    "rod_to_bore": ("uniform", (0.25, 0.4)),
    "stroke_m": ("uniform", (0.3, 1.0)),
    "mass_kg": ("loguniform", (3.0, 60.0)),
    "supply_pressure_pa": ("uniform", (4.0e5, 8.0e5)),
    "dead_volume_p_scale": ("loguniform", (0.3, 3.0)),
    "dead_volume_n_scale": ("loguniform", (0.3, 3.0)),
    "c_max_m3_per_s_pa": ("loguniform", (5e-9, 5e-8)),
    "critical_ratio": ("uniform", (0.2, 0.5)),
    "leak_fraction": ("uniform", (0.0, 0.03)),
    "spool_lag_s": ("uniform", (0.0, 0.005)),
    "coulomb_friction_n": ("loguniform", (10.0, 150.0)),
    "viscous_friction_n_s_per_m": ("loguniform", (20.0, 300.0)),
    "stribeck_peak_ratio": ("uniform", (1.0, 1.5)),
    "stribeck_velocity_m_per_s": ("uniform", (0.005, 0.02)),
    "noise_scale": ("uniform", (0.25, 2.0)),
    "delay_samples": ("choice", (0, 1, 2)),
}
SPOOL_LAG_OFF_S = 2e-4  # s: a drawn lag below this is no lag at 1 kHz: the lag is off


@dataclass(frozen=True)
class CommissioningCampaign:
    """A validated commissioning-campaign file."""

    name: str
    path: Path
    draws: int
    seed: int
    parameters: tuple[Parameter, ...]
    intervals: bool = True
    source_text: str = ""

    def draw(self, draw_id: int) -> dict[str, Any]:
        """The drawn values of draw ``draw_id``: from the seed and the id alone."""
        rng = np.random.default_rng([self.seed, draw_id])
        return {p.path: p.draw(rng) for p in self.parameters}

    def noise_seed(self, draw_id: int) -> int:
        return int(np.random.default_rng([self.seed, draw_id, 7]).integers(0, 2**31 - 1))


class CommissioningCampaignError(ValueError):
    """A commissioning-campaign file that cannot run; names the file, the key and the value."""


def load_commissioning_campaign(path: str | Path) -> CommissioningCampaign:
    """Read and check a campaign file::

        name = "commissioning"
        draws = 200
        seed = 2026
        intervals = true          # the valve's bootstrap intervals (the interval gates need them)
        [ranges]                  # optional: any of DEFAULT_RANGES, as { uniform = [lo, hi] } etc.
        mass_kg = { loguniform = [3.0, 60.0] }

    Raises
    ------
    CommissioningCampaignError
        Naming the file, the key and the value.
    """
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
        raw = tomllib.loads(text)
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise CommissioningCampaignError(f"{source}: {error}") from None
    known = {"name", "description", "draws", "seed", "intervals", "ranges"}
    for key in raw:
        if key not in known:
            raise CommissioningCampaignError(f"{source}: unknown key {key!r} (known: {', '.join(sorted(known))})")
    draws, seed = raw.get("draws", 200), raw.get("seed", 1)
    for key, value in (("draws", draws), ("seed", seed)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (1 if key == "draws" else 0):
            raise CommissioningCampaignError(f"{source}: {key} must be an integer >= {1 if key == 'draws' else 0}, "
                                             f"got {value!r}")
    intervals = raw.get("intervals", True)
    if not isinstance(intervals, bool):
        raise CommissioningCampaignError(f"{source}: intervals must be true or false, got {intervals!r}")
    ranges = dict(DEFAULT_RANGES)
    spec = raw.get("ranges", {})
    if not isinstance(spec, dict):
        raise CommissioningCampaignError(f"{source}: [ranges] must be a table, got {spec!r}")
    for key, value in spec.items():
        if key not in DEFAULT_RANGES:
            raise CommissioningCampaignError(f"{source}: ranges.{key} is not a drawn quantity (known: "
                                             f"{', '.join(DEFAULT_RANGES)})")
        if not isinstance(value, dict) or len(value) != 1:
            raise CommissioningCampaignError(f"{source}: ranges.{key} must be one distribution such as "
                                             f"{{ uniform = [lo, hi] }}, got {value!r}")
        (kind, args), = value.items()
        if kind not in ("uniform", "loguniform", "choice", "fixed"):
            raise CommissioningCampaignError(f"{source}: ranges.{key}: {kind!r} is not uniform, loguniform, choice "
                                             "or fixed")
        args = tuple(args) if isinstance(args, list) else (args,)
        if kind in ("uniform", "loguniform") and not (len(args) == 2 and all(
                isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in args)
                and args[0] < args[1] and (kind == "uniform" or args[0] > 0)):
            raise CommissioningCampaignError(f"{source}: ranges.{key}.{kind} must be [lo, hi] with lo < hi"
                                             f"{' and lo > 0' if kind == 'loguniform' else ''}, got {list(args)!r}")
        ranges[key] = (kind, args)
    parameters = tuple(Parameter(k, kind, tuple(float(a) if kind != "choice" else a for a in args))
                       for k, (kind, args) in ranges.items())
    campaign = CommissioningCampaign(str(raw.get("name", path.stem)), path, draws, seed, parameters, intervals, text)
    try:
        draw_rig(campaign, 0)
    except ValueError as error:
        raise CommissioningCampaignError(f"{source}: draw 0 makes a rig that is refused: {error}") from None
    return campaign


# ---------------------------------------------------------------------------
# One draw: the rig, the commissioning file, the controllers
# ---------------------------------------------------------------------------
def draw_rig(campaign: CommissioningCampaign, draw_id: int):
    """``(truth rig, commissioning file text, drawn values)`` of one draw (see the module docstring)."""
    from pybench.rig.rig_config import load_rig_config
    from pybench.rig.simulator import RigSimulator

    d = campaign.draw(draw_id)
    ref = load_rig_config(REFERENCE_RIG)
    bore, stroke = d["bore_m"], d["stroke_m"]
    rod = bore * d["rod_to_bore"]
    area_p = math.pi / 4 * bore**2
    area_n = area_p - math.pi / 4 * rod**2
    ps = d["supply_pressure_pa"]
    lag = d["spool_lag_s"]
    sensor_top = 7.0e5 if ps <= 6.5e5 else 1.0e6  # a 0-7 bar or a 0-10 bar sensor, as a user would fit
    noise = d["noise_scale"]
    delay = int(d["delay_samples"])
    overrides = {
        "mechanics": {"mass_kg": d["mass_kg"], "stroke_m": stroke, "piston_area_p_m2": area_p,
                      "piston_area_n_m2": area_n,
                      "dead_volume_p_m3": ref.mechanics.dead_volume_p_m3 * d["dead_volume_p_scale"],
                      "dead_volume_n_m3": ref.mechanics.dead_volume_n_m3 * d["dead_volume_n_scale"],
                      "viscous_friction_n_s_per_m": d["viscous_friction_n_s_per_m"],
                      "coulomb_friction_n": d["coulomb_friction_n"], "stribeck_peak_ratio": d["stribeck_peak_ratio"],
                      "stribeck_velocity_m_per_s": d["stribeck_velocity_m_per_s"]},
        "gas": {"supply_pressure_pa": ps},
        "valve": {"sonic_conductance_max_m3_per_s_pa": d["c_max_m3_per_s_pa"], "critical_ratio": d["critical_ratio"],
                  "leak_fraction": d["leak_fraction"], "spool_lag_s": max(lag, SPOOL_LAG_OFF_S),
                  "spool_lag_enabled": lag >= SPOOL_LAG_OFF_S},
        "sensors": {"position": {"range_m": [-stroke / 2, stroke / 2],
                                 "noise_sigma_m": ref.sensors.position.noise_sigma_m * noise, "delay_samples": delay},
                    "pressure": {"range_pa": [0.0, sensor_top],
                                 "noise_sigma_pa": ref.sensors.pressure.noise_sigma_pa * noise,
                                 "delay_samples": delay}},
        "simulator": {"noise_seed": campaign.noise_seed(draw_id)},
    }
    rig = ref.with_overrides(overrides)
    sim = RigSimulator(rig, seed=0)
    for _ in range(int(round(PRE_ROLL_S / 0.1))):
        sim.advance(0.0, 0.1)
    st = sim.state
    half = stroke / 2
    overrides["initial"] = {"position_m": float(min(max(st.y_m, -half), half)), "velocity_m_per_s": 0.0,
                            "pressure_p_pa": float(st.p_p_pa), "pressure_n_pa": float(st.p_n_pa)}
    rig = ref.with_overrides(overrides)
    return rig, commissioning_text(rig), {**d, "rod_m": rod}


def commissioning_text(rig) -> str:
    """The commissioning file a user writes for ``rig``: what they measure, the limits they would set
    for its stroke and supply, and no programme (it follows from the probe)."""
    m, g = rig.mechanics, rig.gas
    bore = math.sqrt(4 * m.piston_area_p_m2 / math.pi)
    rod = math.sqrt(4 * (m.piston_area_p_m2 - m.piston_area_n_m2) / math.pi)
    half = m.stroke_m / 2
    soft = half - max(0.02, 0.05 * half)
    return f"""# A drawn rig of the commissioning campaign: what a user measures, and the limits they set.
[geometry]
bore_m = {bore!r}
rod_m = {rod!r}
stroke_m = {m.stroke_m!r}
dead_volume_p_m3 = {m.dead_volume_p_m3!r}
dead_volume_n_m3 = {m.dead_volume_n_m3!r}
moving_mass_kg = {m.mass_kg!r}
supply_pressure_pa = {g.supply_pressure_pa!r}
exhaust_pressure_pa = {g.exhaust_pressure_pa!r}
valve_input_limit_v = {rig.valve.input_limit_v!r}

[limits]
soft_stroke_m = [{-soft!r}, {soft!r}]
max_speed_m_per_s = 0.6
pressure_range_pa = [0.3e5, {g.supply_pressure_pa + 1.5e5!r}]
end_stop_tolerance_m = 0.004
holding_force_margin_n = 150.0
"""


def controller_for_rig(block: str, stroke_m: float) -> str:
    """``config/reference_controller.toml``'s gains around ``block`` (a [model] block), its limits set
    for the stroke: the soft stroke 10 mm inside the stops, samples refused 10 mm beyond them."""
    import re

    from pybench.rig.identify import splice_model_block

    text = splice_model_block(CONTROLLER_TEMPLATE.read_text(encoding="utf-8"), block)
    half = stroke_m / 2
    for key, value in (("soft_stroke_m", half - 0.01), ("position_range_m", half + 0.01)):
        text, n = re.subn(rf"(?m)^{key}\s*=\s*\[[^\]]*\]", f"{key} = [{-value!r}, {value!r}]", text)
        if n != 1:
            raise ValueError(f"{CONTROLLER_TEMPLATE}: expected one {key} line, found {n}")
    return text


def _track(rig, controller_text: str, seed: int) -> float:
    """The paper-like trajectory in process: max |e| of the dynamic stage, mm (inf when the loop is lost)."""
    from pybench.campaign.campaigns import run_member
    from pybench.scenario import load_scenario

    mapping = rig.to_mapping()
    mapping.pop("initial")  # from mid-stroke at the leakage equilibrium, as every campaign starts
    scenario = load_scenario(SCENARIO, rig={"file": str(REFERENCE_RIG), "overrides": mapping}, seed=int(seed))
    metrics = run_member(scenario, {"faults": 0.0}, controller_text)
    value = metrics.get("max_dynamic_error_mm")
    return float(value) if value is not None and math.isfinite(value) else math.inf


def run_draw(campaign: CommissioningCampaign, draw_id: int) -> dict[str, Any]:
    """One draw, end to end; its row, whatever happens (an error is recorded, never raised)."""
    from pybench.commissioning.config import parse_commissioning
    from pybench.commissioning.demo import truth_comparison
    from pybench.commissioning.fit import _provenance
    from pybench.commissioning.gates import assess
    from pybench.commissioning.inprocess import commission_in_process
    from pybench.commissioning.programme import is_limit_abort
    from pybench.rig.identify import StaticCharacteristics, identify_rig, render_model_block

    started = time.perf_counter()
    row: dict[str, Any] = {"draw": int(draw_id), "host": socket.gethostname(), "pid": os.getpid()}
    try:
        rig, text, drawn = draw_rig(campaign, draw_id)
        row.update({f"p.{k}": v for k, v in drawn.items()})
        config = parse_commissioning(text, f"{campaign.name} draw {draw_id}")
        caution, retries = 1.0, []
        for _ in range(ATTEMPTS):
            run = commission_in_process(rig, config, seed=campaign.noise_seed(draw_id), caution=caution)
            if not (run.aborted and is_limit_abort(run.abort_reason)):
                break
            retries.append(f"{run.aborted_step}: {run.abort_reason}")
            caution *= 0.5  # as the demo retries: the runner stopped the motion, a gentler run is safe
        row["retries"] = retries
        row["caution"] = caution
        row["simulated_s"] = float(sum(d.t_s[-1] - d.t_s[0] for d in run.steps.values() if d.t_s.size))
        if run.aborted:
            row.update(status="aborted", reason=f"{run.aborted_step}: {run.abort_reason}")
            return row
        try:
            verdict = assess(run.steps, intervals=campaign.intervals)
        except ValueError as error:
            row.update(status="fit_refused", reason=str(error))
            return row
        ident = verdict.ident
        report = verdict.report()
        row.update({k: v for k, v in report.items() if k not in ("gates", "coverage", "valve_by_direction",
                                                                  "dropped_segments")})
        row["gates"] = {g.name: bool(g.passed) for g in verdict.gates}
        row["failed_gates"] = [g.name for g in verdict.failed]
        row["coverage"] = report["coverage"]
        row["valve_by_direction"] = report["valve_by_direction"]
        row.update(truth_comparison(ident, rig))
        row["truth_c_max"] = rig.valve.sonic_conductance_max_m3_per_s_pa
        row["truth_critical_ratio"] = rig.valve.critical_ratio
        row["truth_leak_fraction"] = rig.valve.leak_fraction
        measured = StaticCharacteristics(np.unique(ident.flow.u_v), np.unique(ident.flow.p_pa), np.zeros((1, 1)))
        commissioned = controller_for_rig(render_model_block(ident.rig, ident.model, measured,
                                                             provenance=_provenance(ident)), rig.mechanics.stroke_m)
        truth_model, truth_measured = identify_rig(rig)
        truth = controller_for_rig(render_model_block(rig, truth_model, truth_measured), rig.mechanics.stroke_m)
        seed = campaign.noise_seed(draw_id)
        row["tracking_commissioned_mm"] = _track(rig, commissioned, seed)
        row["tracking_truth_mm"] = _track(rig, truth, seed)
        row["tracking_ratio"] = (row["tracking_commissioned_mm"] / row["tracking_truth_mm"]
                                 if row["tracking_truth_mm"] > 0 else math.nan)
        model_error = max(row["phi_error_vs_truth"], row["psi_pos_error_vs_truth"], row["psi_neg_error_vs_truth"])
        row["model_error_vs_truth"] = model_error
        row["ok"] = bool(verdict.passed and model_error <= MAX_MODEL_ERROR
                         and row["coulomb_friction_relative_error"] <= MAX_FRICTION_ERROR
                         and row["viscous_friction_relative_error"] <= MAX_FRICTION_ERROR)
        row["bad_fit_passing_gates"] = bool(verdict.passed and model_error > BAD_MODEL_ERROR)
        row["status"] = "identified"
    except Exception as error:  # noqa: BLE001 - a draw that raises is a finding: recorded with its error
        row.update(status="error", reason=f"{type(error).__name__}: {error}")
    finally:
        row["wall_s"] = time.perf_counter() - started
    return row


# ---------------------------------------------------------------------------
# The campaign on Ray
# ---------------------------------------------------------------------------
def _read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by an interruption: the draw runs again
                continue
    return rows


def run_commissioning_campaign(campaign: CommissioningCampaign, out_dir: str | Path, workers: int | None = None,
                               draws: int | None = None, resume: bool = False, progress: bool = True,
                               figure: bool = True, command: str = "") -> dict:
    """Every draw on Ray (one task each), rows streamed to ``DIR/rows.jsonl``; returns the summary.

    ``resume`` runs only the draws with no row yet; without it the rows file must not exist.
    """
    from tqdm import tqdm

    from pybench.campaign.campaigns import ray_session

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "rows.jsonl"
    if rows_path.exists() and not resume:
        raise FileExistsError(f"{rows_path} exists: --resume to go on with it, or another --out")
    n = min(draws or campaign.draws, campaign.draws)
    done = {r["draw"] for r in _read_rows(rows_path)}
    todo = [d for d in range(n) if d not in done]
    if todo:
        with ray_session(workers) as ray:
            task = ray.remote(num_cpus=1, max_retries=2)(run_draw)
            pending = {task.remote(campaign, d): d for d in todo}
            bar = tqdm(total=len(todo), desc=campaign.name, unit="rig", disable=not progress, file=sys.stderr)
            with open(rows_path, "a", encoding="utf-8") as sink:
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        draw_id = pending.pop(ref)
                        try:
                            row = ray.get(ref)
                        except Exception as error:  # noqa: BLE001 - a lost worker: recorded, never dropped
                            row = {"draw": draw_id, "status": "error", "reason": f"{type(error).__name__}: {error}"}
                        sink.write(json.dumps(row, default=_json_default) + "\n")
                        sink.flush()
                        bar.update(1)
            bar.close()
    rows = sorted((r for r in _read_rows(rows_path) if r["draw"] < n), key=lambda r: r["draw"])
    summary = summarize(campaign, rows, command)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    if figure:
        plot_campaign(rows, out / "commissioning_campaign.png")
    return summary


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _finite(values) -> np.ndarray:
    return np.array([v for v in values if v is not None and isinstance(v, (int, float)) and math.isfinite(v)],
                    dtype=float)


def _percentiles(values) -> dict:
    v = _finite(values)
    if v.size == 0:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def summarize(campaign: CommissioningCampaign, rows: list[dict], command: str = "") -> dict:
    """The campaign's figures (see the module docstring), with 95 % Wilson intervals on the rates."""
    n = len(rows)
    identified = [r for r in rows if r.get("status") == "identified"]
    passing = [r for r in identified if all(r["gates"].values())]
    ok = sum(bool(r.get("ok")) for r in identified)
    bad = sum(bool(r.get("bad_fit_passing_gates")) for r in identified)
    ratio_ok = sum(r.get("tracking_ratio") is not None and math.isfinite(r["tracking_ratio"])
                   and r["tracking_ratio"] <= MAX_TRACKING_RATIO for r in passing)
    failed: dict[str, int] = {}
    for r in identified:
        for name in r.get("failed_gates", []):
            failed[name] = failed.get(name, 0) + 1
    by_status: dict[str, int] = dict.fromkeys(("identified", "aborted", "fit_refused", "error"), 0)
    for r in rows:
        by_status[r.get("status", "?")] = by_status.get(r.get("status", "?"), 0) + 1
    keys = ("phi_error_vs_truth", "psi_pos_error_vs_truth", "psi_neg_error_vs_truth",
            "coulomb_friction_relative_error", "viscous_friction_relative_error", "validation_nrmse_position",
            "validation_nrmse_force", "validation_nrmse_pressure", "worst_cruise_speed_error",
            "data_polynomials_error_vs_truth")
    return {
        "name": campaign.name, "command": command, "seed": campaign.seed, "draws": n,
        "campaign_file": campaign.source_text,
        "targets": {"max_model_error_vs_truth": MAX_MODEL_ERROR, "bad_model_error": BAD_MODEL_ERROR,
                    "max_friction_error": MAX_FRICTION_ERROR, "max_tracking_ratio": MAX_TRACKING_RATIO},
        "by_status": by_status,
        "pass_rate": ok / n if n else None, "pass_rate_interval": wilson_interval(ok, n),
        "gates_pass_rate": len(passing) / n if n else None,
        "bad_fits_passing_gates": bad,
        "tracking_ratio_ok_rate": ratio_ok / len(passing) if passing else None,
        "tracking_ratio_ok_rate_interval": wilson_interval(ratio_ok, len(passing)),
        "failed_gates": dict(sorted(failed.items(), key=lambda kv: -kv[1])),
        "errors_identified": {k: _percentiles(r.get(k) for r in identified) for k in keys},
        "errors_passing": {k: _percentiles(r.get(k) for r in passing) for k in keys},
        "tracking_ratio_passing": _percentiles(r.get("tracking_ratio") for r in passing),
        "not_ok": [{"draw": r["draw"], "status": r.get("status"), "reason": r.get("reason", ""),
                    "failed_gates": r.get("failed_gates", []), "model_error_vs_truth": r.get("model_error_vs_truth")}
                   for r in rows if not r.get("ok")],
        "rows": rows,
    }


def plot_campaign(rows: list[dict], path: Path) -> None:
    """The error distributions (passing and refused draws apart) and the tracking ratios."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    identified = [r for r in rows if r.get("status") == "identified"]
    passing = [r for r in identified if all(r["gates"].values())]
    refused = [r for r in identified if not all(r["gates"].values())]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    panels = (("phi_error_vs_truth", "phi error vs truth"), ("psi_pos_error_vs_truth", "psi(+) error vs truth"),
              ("psi_neg_error_vs_truth", "psi(-) error vs truth"),
              ("coulomb_friction_relative_error", "Coulomb friction, relative error"),
              ("viscous_friction_relative_error", "viscous friction, relative error"),
              ("tracking_ratio", "tracking: commissioned / truth model"))
    for ax, (key, title) in zip(axes.ravel(), panels):
        for group, label, colour in ((passing, "gates passed", "tab:blue"), (refused, "gates refused", "tab:red")):
            v = np.sort(_finite(r.get(key) for r in group))
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", color=colour,
                        label=f"{label} ({v.size})")
        for x, style in ((MAX_TRACKING_RATIO, ":"),) if key == "tracking_ratio" else (
                ((MAX_MODEL_ERROR, ":"), (BAD_MODEL_ERROR, "--")) if "psi" in key or "phi" in key else
                ((MAX_FRICTION_ERROR, ":"),)):
            ax.axvline(x, color="k", ls=style, lw=0.8)
        ax.set_title(title, fontsize=10)
        ax.set_ylabel("share of draws")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"commissioning campaign: {len(rows)} drawn rigs, {len(passing)} passed the gates")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def add_campaign_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("campaign", help="commissioning-campaign file, e.g. campaigns/commissioning.toml")
    p.add_argument("--out", required=True, help="directory for rows.jsonl, summary.json and the figure")
    p.add_argument("--workers", type=int, default=None, help="local Ray CPUs (default: every core)")
    p.add_argument("--draws", type=int, default=None, help="only the first N draws")
    p.add_argument("--resume", action="store_true", help="go on with DIR/rows.jsonl: only the draws with no row")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def commission_campaign_main(args: argparse.Namespace) -> int:
    """Exit 0 when every draw ran (whatever its verdict), 2 on a refused file."""
    try:
        campaign = load_commissioning_campaign(args.campaign)
    except CommissioningCampaignError as error:
        print(f"pybench commission-campaign: {error}", file=sys.stderr)
        return 2
    command = "python -m pybench commission-campaign " + " ".join(sys.argv[2:])
    try:
        summary = run_commissioning_campaign(campaign, args.out, args.workers, args.draws, args.resume,
                                             not args.no_progress, command=command)
    except FileExistsError as error:
        print(f"pybench commission-campaign: {error}", file=sys.stderr)
        return 2
    print(f"commission-campaign: {summary['draws']} draws: pass rate {summary['pass_rate']:.3f} "
          f"(gates passed {summary['gates_pass_rate']:.3f}), bad fits passing the gates "
          f"{summary['bad_fits_passing_gates']}, tracking ratio <= {MAX_TRACKING_RATIO} on "
          f"{summary['tracking_ratio_ok_rate'] if summary['tracking_ratio_ok_rate'] is not None else float('nan'):.3f}"
          f" of the passing draws; {Path(args.out) / 'summary.json'}")
    return 0

