"""``python -m pybench compare`` (``make demo``): every law on the same scenario,
our Table 1 beside the paper's.

Each law runs the scenario end to end (:func:`pybench.hil.runner.run_scenario`).
The table puts our simulated figures next to the paper's experimental ones:
our ``smc`` (η = 50, as in the paper) against the paper's SMC, ``super-twisting``
(a second-order sliding mode) against its high-order SMC, ``amsmc`` against
AMSMC; boundary-layer SMC has no row in the paper, and the paper's
backstepping and passivity controllers are not implemented here. Chattering is
a number here, where the paper gives a mark (++, +, −).

It also checks the shape the paper reports, on both chattering measures:

* AMSMC's max dynamic error within 10 % of SMC's, or better;
* its mean static error at or below SMC's;
* its chattering (TV of u per second, and RMS of u above the cut-off) at least
  10 times below SMC's.

``DIR/comparison.json`` holds every law's metrics, the paper's table and the
shape checks; ``DIR/figures`` the side-by-side figures; ``DIR/<law>/`` each run.
"""

from __future__ import annotations

import json
from pathlib import Path

from pybench.analysis.metrics import PAPER_TABLE_1, PAPER_TABLE_1_SOURCE
from pybench.scenario import LAWS, Scenario

__all__ = ["PAPER_ROW_OF", "compare", "shape_checks"]

#: Which row of the paper's Table 1 each of our laws stands beside.
PAPER_ROW_OF = {"smc": "SMC", "smc-boundary": None, "super-twisting": "High-order SMC", "amsmc": "AMSMC"}


def shape_checks(metrics: dict[str, dict]) -> dict[str, dict]:
    """The paper's shape, checked on our figures (needs the smc and amsmc rows)."""
    a, s = metrics["amsmc"], metrics["smc"]
    checks = {
        "amsmc_dynamic_within_10pct_of_smc": (a["max_dynamic_error_mm"], 1.1 * s["max_dynamic_error_mm"]),
        "amsmc_static_at_or_below_smc": (a["mean_static_error_mm"], s["mean_static_error_mm"]),
        "amsmc_tv_10x_below_smc": (a["chatter_tv_v_per_s"], s["chatter_tv_v_per_s"] / 10.0),
        "amsmc_hf_rms_10x_below_smc": (a["chatter_hf_rms_v"], s["chatter_hf_rms_v"] / 10.0),
    }
    return {name: {"value": v, "limit": lim, "passed": bool(v <= lim)} for name, (v, lim) in checks.items()}


def _cell(value, digits=3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def compare(scenario: Scenario, out_dir: str | Path, laws=LAWS, progress: bool = True) -> dict:
    """Run every law in ``laws`` on ``scenario``; print and write the comparison."""
    from pybench.analysis.figures import plot_comparison
    from pybench.hil.runner import print_metrics_table, run_scenario

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for law in laws:
        results[law] = run_scenario(scenario.for_law(law), out / law, progress=progress, verbose=False)
    print(f"\n{scenario.name}: {scenario.description}")
    print_metrics_table(list(results.values()))

    print(f"\nTable 1, ours (simulated rig, sensor noise) beside the paper's (real rig):")
    print(f"{'controller':<26} {'max|e| dyn mm':>22} {'mean|e| static mm':>22} {'chattering':>26}")
    print(f"{'':<26} {'ours':>10} {'paper':>11} {'ours':>10} {'paper':>11} {'TV V/s':>9} {'HF V':>7} {'paper':>8}")
    for law, r in results.items():
        paper = PAPER_TABLE_1.get(PAPER_ROW_OF.get(law) or "")
        m = r.metrics
        print(f"{law:<26} {_cell(m['max_dynamic_error_mm']):>10} {_cell(paper and paper.max_dynamic_error_mm, 2):>11} "
              f"{_cell(m['mean_static_error_mm']):>10} {_cell(paper and paper.mean_static_error_mm, 2):>11} "
              f"{_cell(m['chatter_tv_v_per_s'], 1):>9} {_cell(m['chatter_hf_rms_v']):>7} "
              f"{(paper.chattering if paper else '-'):>8}")
    for name in ("Backstepping", "Passivity"):
        p = PAPER_TABLE_1[name]
        print(f"{name.lower() + ' (paper only)':<26} {'-':>10} {p.max_dynamic_error_mm:>11.2f} {'-':>10} "
              f"{p.mean_static_error_mm:>11.2f} {'-':>9} {'-':>7} {p.chattering:>8}")

    metrics = {law: r.metrics for law, r in results.items()}
    checks = shape_checks(metrics) if {"smc", "amsmc"} <= set(metrics) else {}
    if checks:
        print("\nthe paper's shape on our figures:")
        for name, c in checks.items():
            print(f"  {name:<36} {c['value']:10.3f} <= {c['limit']:10.3f}  {'yes' if c['passed'] else 'NO'}")
    figures = plot_comparison({law: r.arrays for law, r in results.items()}, out / "figures",
                              title=f"{scenario.name} on the simulated rig")
    record = {
        "scenario": scenario.name, "description": scenario.description, "seed": scenario.seed,
        "laws": metrics,
        "paper_table_1": {k: vars(v) for k, v in PAPER_TABLE_1.items()}, "paper_source": PAPER_TABLE_1_SOURCE,
        "paper_row_of": PAPER_ROW_OF, "shape_checks": checks,
        "figures": [str(p) for p in figures] + [str(out / law / "figures") for law in results],
    }
    (out / "comparison.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
    print(f"\ncomparison.json and figures in {out}")
    return record
