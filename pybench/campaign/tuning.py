"""``python -m pybench tune``: the same tuning effort for every law.

Each law gets a grid of 12 candidate gain sets over its own parameters, and
every candidate runs the same scenario (the paper-like trajectory on the
simulated rig, with sensor noise, in lockstep) through the real processes
(:func:`pybench.hil.runner.run_scenario`). The winner minimises one cost, the
same for all laws:

    J = max_dynamic_error_mm + 2 * mean_static_error_mm + 2 mm/V * chatter_hf_rms_v

(a fault, or an incomplete log, makes a candidate ineligible). A candidate
must also keep a delay margin: the same scenario with every sensor
``DELAY_MARGIN_SAMPLES`` = 3 samples late (the real-time Modbus chain adds about
one) must run without a fault and within ``DELAY_MARGIN_MAX_DYNAMIC_MM`` = 2 mm
of dynamic error (the robustness set's bound) or within twice its own nominal
dynamic error, whichever is larger (classic SMC tracks to ~16 mm at best here),
or the candidate is ineligible.
The lockstep runs see no delay, so J alone picked surfaces that lost the loop
with 2 to 3 ms of delay. The static
error is weighted because it is an order of magnitude smaller; chattering
enters through its high-frequency RMS, so a law cannot win by tracking
precisely with a valve that buzzes. The estimator (velocity differentiator,
pressure low-pass) is the same for every law and is not tuned here.

Two rounds of 12 candidates per law; ω is the double root of the surface
polynomial, c = [ω², 2ζω] (ζ = 1 unless given). Round 1 spans each law's
parameters coarsely; round 2 refines around each law's round-1 winner
(recorded in ``tuning.json``), so every law gets the same 24 runs.

Round 1:

* smc: η = 50 m/s³ fixed (the paper's value); ω ∈ {5, 7.5, 10, 15, 20, 30} rad/s, ζ ∈ {1, 2}.
* smc-boundary: ω ∈ {10, 20, 40, 60}; (η, φ) ∈ {(50, 0.5), (200, 1), (500, 2)}.
* super-twisting: ω ∈ {10, 20, 40, 60}; (λ, α) ∈ {(10, 100), (30, 400), (60, 1600)}.
* amsmc: ω ∈ {40, 50, 60, 70} for ĉ(0), with the box [ω²/4, 4ω²] × [ω/2, 4ω];
  (k_p(0), γ_kp, dead zone) ∈ {(10, 30, 0.2), (30, 100, 0.1), (100, 300, 0.05)}.

Round 2 (round-1 winners: smc ω = 10, ζ = 1; smc-boundary ω = 60, η = 500,
φ = 2; super-twisting ω = 60, λ = 60, α = 1600; amsmc ω = 70, k_p(0) = 30,
γ_kp = 100, ε = 0.1; all with the 3 ms pressure low-pass and the delay margin):

* smc: η = 50; ω ∈ {8, 10, 12.5}, ζ ∈ {0.7, 1, 1.4, 2}.
* smc-boundary: ω ∈ {60, 80, 100}; (η, φ) ∈ {(500, 2), (1000, 4), (1000, 2), (2000, 4)}.
* super-twisting: ω ∈ {60, 80, 100}; (λ, α) ∈ {(60, 1600), (100, 4000), (150, 8000), (60, 4000)}.
* amsmc: ω ∈ {60, 70, 80}; (k_p max, γ_kp) ∈ {(50, 100), (150, 100), (150, 30), (150, 300)},
  with k_p(0) = 30, ε = 0.1 and k_d fixed at 0 (γ_kd = 0). Round 1 showed k_p
  growing to 150 and k_d running to its cap: with noise, E[S · Ṡ_filtered] > 0, so
  eq. 18 drifts k_d upwards. Worse, with γ_kd = 1 it flips k_d between 0 and its
  cap within a step (S · Ṡ reaches 1e4 in SI units): a surface that needs k_d at
  its cap loses the loop when k_d falls to 0. Through the real-time chain the
  round-2 winner with γ_kd = 1 (−80 rad/s) did so in 1 run out of 22 (a 32 mm
  limit cycle), and γ_kd = 1e-3 tuned the same as 0 (J equal to 0.002).

Results go to ``DIR/tuning.json`` and a table; the chosen gains are what
``config/reference_controller.toml`` carries, with this cost in its comments.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

from pybench.scenario import Scenario

__all__ = ["DELAY_MARGIN_MAX_DYNAMIC_MM", "DELAY_MARGIN_SAMPLES", "GRIDS", "cost", "grid", "keeps_delay_margin",
           "set_values", "tune"]

DELAY_MARGIN_SAMPLES = 3  # every sensor this many samples late in the margin run
DELAY_MARGIN_MAX_DYNAMIC_MM = 2.0  # mm: max dynamic error allowed in the margin run (the robustness set's bound)


def set_values(text: str, table: str, values: dict) -> str:
    """``text`` (a controller TOML) with ``key = value`` lines of ``[table]`` set.

    Keys that the table lacks are appended to it; comments after values are kept.
    """
    header = f"[{table}]\n"
    start = text.index(header)
    end = text.find("\n[", start + len(header))
    end = len(text) if end < 0 else end
    block = text[start:end]
    for key, value in values.items():
        rendered = ("[" + ", ".join(repr(float(v)) for v in value) + "]") if isinstance(value, (list, tuple)) \
            else repr(float(value))
        block, n = re.subn(rf"^{re.escape(key)} = [^#\n]*?(\s*#|$)", lambda m: f"{key} = {rendered}{m.group(1)}",
                           block, count=1, flags=re.MULTILINE)
        if n == 0:
            block = block.rstrip("\n") + f"\n{key} = {rendered}\n"
    return text[:start] + block + text[end:]


def _surface(w: float, zeta: float = 1.0) -> list[float]:
    return [w * w, 2.0 * zeta * w]


def grid(law: str, round_: int = 1) -> list[dict[str, dict]]:
    """The 12 candidates of ``law`` in round 1 or 2: each a mapping table -> {key: value}."""
    if round_ == 2:
        return _refined_grid(law)
    if law == "smc":
        return [{"smc": {"eta": 50.0, "c": _surface(w, z)}} for w in (5, 7.5, 10, 15, 20, 30) for z in (1.0, 2.0)]
    if law == "smc-boundary":
        return [{"smc_boundary": {"c": _surface(w), "eta": e, "boundary_width": phi}}
                for w in (10, 20, 40, 60) for e, phi in ((50, 0.5), (200, 1.0), (500, 2.0))]
    if law == "super-twisting":
        return [{"super_twisting": {"c": _surface(w), "lambda": lam, "alpha": a}}
                for w in (10, 20, 40, 60) for lam, a in ((10, 100), (30, 400), (60, 1600))]
    if law == "amsmc":
        return [{"amsmc": {"c_initial": _surface(w), "c_min": [w * w / 4, w / 2], "c_max": [4 * w * w, 4 * w],
                           "c_bound": [8 * w * w, 8 * w], "theta_initial": [kp, 0.0], "gamma_theta": [g, 1.0],
                           "dead_zone": dz}}
                for w in (40, 50, 60, 70) for kp, g, dz in ((10, 30, 0.2), (30, 100, 0.1), (100, 300, 0.05))]
    raise ValueError(f"no tuning grid for law {law!r}")

def _refined_grid(law: str) -> list[dict[str, dict]]:
    if law == "smc":
        return [{"smc": {"eta": 50.0, "c": _surface(w, z)}} for w in (8, 10, 12.5) for z in (0.7, 1.0, 1.4, 2.0)]
    if law == "smc-boundary":
        return [{"smc_boundary": {"c": _surface(w), "eta": e, "boundary_width": phi}}
                for w in (60, 80, 100) for e, phi in ((500, 2.0), (1000, 4.0), (1000, 2.0), (2000, 4.0))]
    if law == "super-twisting":
        return [{"super_twisting": {"c": _surface(w), "lambda": lam, "alpha": a}}
                for w in (60, 80, 100) for lam, a in ((60, 1600), (100, 4000), (150, 8000), (60, 4000))]
    if law == "amsmc":
        return [{"amsmc": {"c_initial": _surface(w), "c_min": [w * w / 4, w / 2], "c_max": [4 * w * w, 4 * w],
                           "c_bound": [8 * w * w, 8 * w], "theta_initial": [30.0, 0.0], "gamma_theta": [g_kp, 0.0],
                           "theta_max": [kp_max, 0.5], "dead_zone": 0.1}}
                for w in (60, 70, 80) for kp_max, g_kp in ((50, 100.0), (150, 100.0), (150, 30.0), (150, 300.0))]
    raise ValueError(f"no tuning grid for law {law!r}")


GRIDS = {(law, r): grid(law, r) for law in ("smc", "smc-boundary", "super-twisting", "amsmc") for r in (1, 2)}


def _ran_cleanly(metrics: dict) -> bool:
    """No fault, and a complete log (runs from before the completeness check count as complete)."""
    return not metrics.get("faults") and metrics.get("log_complete", True)


def keeps_delay_margin(nominal: dict, lagged: dict) -> bool:
    """Whether the run with lagging sensors stayed in the loop: no fault, a complete log, and a
    dynamic error within 2 mm or twice the nominal run's, whichever is larger."""
    dyn, dyn_nominal = lagged.get("max_dynamic_error_mm"), nominal.get("max_dynamic_error_mm")
    if not _ran_cleanly(lagged) or dyn is None or dyn_nominal is None:
        return False
    return math.isfinite(dyn) and dyn <= max(DELAY_MARGIN_MAX_DYNAMIC_MM, 2.0 * dyn_nominal)


def cost(metrics: dict, lagged: dict | None = None) -> float:
    """The tuning cost J of a run (see the module docstring); inf when ineligible.

    ``lagged`` is the same candidate's run with every sensor late
    (:data:`DELAY_MARGIN_SAMPLES`); when given, failing the margin makes J inf.
    """
    if not _ran_cleanly(metrics):
        return math.inf
    if lagged is not None and not keeps_delay_margin(metrics, lagged):
        return math.inf
    values = [metrics.get(k) for k in ("max_dynamic_error_mm", "mean_static_error_mm", "chatter_hf_rms_v")]
    if any(v is None or not math.isfinite(v) for v in values):
        return math.inf
    return values[0] + 2.0 * values[1] + 2.0 * values[2]


def tune(scenario: Scenario, out_dir: str | Path, laws=("smc", "smc-boundary", "super-twisting", "amsmc"),
         rounds=(1, 2)) -> dict:
    """Run every law's grids on ``scenario``; returns and writes the results."""
    from pybench.hil.runner import run_scenario

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = scenario.controller_path.read_text()
    results: dict[str, list] = {}
    for law in laws:
        results[law] = []
        candidates = [c for r in rounds for c in grid(law, r)]
        for i, candidate in enumerate(candidates):
            text = base
            for table, values in candidate.items():
                text = set_values(text, table, values)
            path = out / law / f"candidate_{i:02d}.toml"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            nominal = dataclasses.replace(scenario.for_law(law), controller_path=path)
            run = run_scenario(nominal, out / law / f"run_{i:02d}", progress=False, figures=False, verbose=False)
            lagged = run_scenario(nominal.with_sensor_delay(DELAY_MARGIN_SAMPLES), out / law / f"run_{i:02d}_lag",
                                  progress=False, figures=False, verbose=False)
            j = cost(run.metrics, lagged.metrics)
            results[law].append({"candidate": candidate, "cost": j, "metrics": run.metrics,
                                 "lagged_metrics": lagged.metrics})
            m = run.metrics
            print(f"{law:<15} {i:2d} J={j:8.3f}  dyn {m['max_dynamic_error_mm']:8.3f} mm  static "
                  f"{m['mean_static_error_mm']:7.3f} mm  HF {m['chatter_hf_rms_v']:.3f} V  TV "
                  f"{m['chatter_tv_v_per_s']:7.1f} V/s  lag{DELAY_MARGIN_SAMPLES} dyn "
                  f"{lagged.metrics['max_dynamic_error_mm']:8.3f} mm  {json.dumps(candidate)}", flush=True)
    summary = {law: min(rows, key=lambda r: r["cost"]) for law, rows in results.items()}
    (out / "tuning.json").write_text(json.dumps({"cost": "J = max_dyn_mm + 2 mean_static_mm + 2 hf_rms_V; inf without "
                                                         f"the delay margin ({DELAY_MARGIN_SAMPLES} samples, "
                                                         f"<= max({DELAY_MARGIN_MAX_DYNAMIC_MM} mm, 2x nominal))",
                                                 "best": summary, "all": results}, indent=2, default=str) + "\n")
    print("\nchosen (lowest J):")
    for law, row in summary.items():
        print(f"  {law:<15} J={row['cost']:.3f}  {json.dumps(row['candidate'])}")
    return summary
