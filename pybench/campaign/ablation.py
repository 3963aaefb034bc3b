"""The ablation of the robust AMSMC: the shipped law with each extension removed, one at a time.

``python -m pybench ablate campaigns/robustness.toml --out out/ablation --results results/ablation.json``

Each variant is the shipped controller file with the keys of :data:`ABLATIONS` set (the
extension switched off by its own keys: nothing else changes), run as ``amsmc`` on

* the campaign's draws: the same draws, the same sensor noise and the same outcome bounds
  for every variant (a campaign of its own under ``DIR/<variant>/``, so that ``--resume``
  continues where a run stopped), and
* the nominal run: the campaign's base scenario (``scenarios/paper_like.toml``), in process.

Per variant it reports the losses of loop with their Wilson 95 % interval, the p50/p95
dynamic error, the p95 static error and the p95 HF chattering of u, each p95 with a 95 %
bootstrap interval, and the nominal figures. Against the shipped law, over the same draws:
the draws lost by one and not the other, and the ratio of each p95 with a paired bootstrap
interval (the draws resampled together for both). The verdict follows one rule: an
extension **earns its place** when its removal raises the losses beyond the shipped law's
interval or worsens a p95 by more than 5 %; removing it otherwise changes nothing beyond
5 % (**no effect**), or only improves (**costs**). Beside the rule, for judging it: an exact
sign test of the draws lost by one side alone (``losses_sign_test_p``), the p95s whose paired
interval straddles the 5 % line (``marginal``), and whether the variant's runs are the shipped
law's to the bit (``identical``: the extension never acted on these draws).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pybench.build_tree import REPO
from pybench.campaign.campaigns import (Campaign, CampaignError, load_campaign, ray_session, read_runs, row_schema,
                                        run_campaign, run_member, run_one, wilson_interval)

__all__ = ["ABLATIONS", "PAIRS", "SHIPPED", "ablate", "ablate_main", "compare", "print_ablation", "variant_summary",
           "variant_text"]

SHIPPED = "shipped"
LAW = "amsmc"
#: Each extension of the robust AMSMC and the keys that switch it off, {table: {key: value}}.
ABLATIONS: dict[str, tuple[str, dict[str, dict[str, Any]]]] = {
    "no-observer": ("the disturbance observer", {"amsmc": {"disturbance_observer_rad_s": 0.0}}),
    "no-leakage": ("leakage (sigma-modification) of c_hat and [k_p, k_d]",
                   {"amsmc": {"leakage_c": 0.0, "leakage_theta": 0.0}}),
    "no-normalisation": ("normalised adaptation", {"amsmc": {"theta_normalisation": 0.0, "c_normalisation": 0.0}}),
    "no-inertia": ("the inertia estimator", {"estimator": {"inertia": False}}),
}
#: The variants of :data:`ABLATIONS` that remove two extensions together (which may do one
#: job and cover for each other); none among these.
PAIRS: tuple[str, ...] = ()
METRICS = ("max_dynamic_error_mm", "mean_static_error_mm", "chatter_hf_rms_v")
CHANGE = 0.05  # the rule's threshold: a p95 that moves by more than 5 % is a change
BOOTSTRAP = 2000


def variant_text(shipped_text: str, variant: str) -> str:
    """The controller file of ``variant``: the shipped text with its keys set."""
    from pybench.campaign.tuning import apply_values

    if variant == SHIPPED:
        return shipped_text
    if variant not in ABLATIONS:
        raise CampaignError(f"no ablation {variant!r}: the variants are {', '.join([SHIPPED, *ABLATIONS])}")
    return apply_values(shipped_text, ABLATIONS[variant][1])


def _values(rows: list[dict], metric: str) -> np.ndarray:
    """Per draw (in run_id order) the metric, NaN where the run gave none."""
    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        v = r.get(metric)
        if v is not None and math.isfinite(v):
            out[i] = v
    return out


def _p95(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(np.percentile(v, 95)) if v.size else None


def _bootstrap_p95(samples: np.ndarray, index: np.ndarray) -> tuple[float, float]:
    """The 2.5 and 97.5 percentiles of the p95 over the resamples ``index`` (rows of draw indices)."""
    stats = np.nanpercentile(samples[index], 95, axis=1)
    return float(np.percentile(stats, 2.5)), float(np.percentile(stats, 97.5))


def variant_summary(rows: list[dict], index: np.ndarray) -> dict[str, Any]:
    """One variant's figures over its rows (one per draw, in run_id order)."""
    n = len(rows)
    lost = [r["outcome"] == "loss_of_loop" for r in rows]
    losses = int(sum(lost))
    lo, hi = wilson_interval(losses, n)
    out: dict[str, Any] = {"runs": n, "losses": losses, "loss_rate": losses / n if n else None,
                           "loss_rate_ci95": [lo, hi], "errors": sum(r["outcome"] == "error" for r in rows)}
    for metric in METRICS:
        v = _values(rows, metric)
        out[metric] = {"p50": None if not np.isfinite(v).any() else float(np.nanpercentile(v, 50)),
                       "p95": _p95(v), "p95_ci95": list(_bootstrap_p95(v, index)) if np.isfinite(v).any() else None}
    return out


def _sign_test(a: int, b: int) -> float:
    """Exact two-sided sign test of a against b discordant draws (1 when there are none)."""
    n = a + b
    if n == 0:
        return 1.0
    k = min(a, b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def compare(shipped: list[dict], variant: list[dict], index: np.ndarray) -> dict[str, Any]:
    """The variant against the shipped law over the same draws (``shipped[i]`` and ``variant[i]``
    are one draw): the draws lost by one alone, each p95's ratio with a paired bootstrap interval,
    the verdict (see the module's rule), the sign test, the marginal p95s and ``identical``."""
    a = [r["outcome"] == "loss_of_loop" for r in shipped]
    b = [r["outcome"] == "loss_of_loop" for r in variant]
    only_variant = sum(y and not x for x, y in zip(a, b))
    only_shipped = sum(x and not y for x, y in zip(a, b))
    out: dict[str, Any] = {"lost_by_variant_only": only_variant, "lost_by_shipped_only": only_shipped}
    worse, better = [], []
    lo, hi = wilson_interval(sum(a), len(a))
    rate = sum(b) / len(b)
    if rate > hi:
        worse.append("losses")
    elif rate < lo:
        better.append("losses")
    for metric in METRICS:
        x, y = _values(shipped, metric), _values(variant, metric)
        px, py = _p95(x), _p95(y)
        if px is None or py is None or px == 0:
            out[f"{metric}_p95_ratio"] = None
            continue
        ratios = np.nanpercentile(y[index], 95, axis=1) / np.nanpercentile(x[index], 95, axis=1)
        out[f"{metric}_p95_ratio"] = py / px
        out[f"{metric}_p95_ratio_ci95"] = [float(np.percentile(ratios, 2.5)), float(np.percentile(ratios, 97.5))]
        if py / px > 1 + CHANGE:
            worse.append(metric)
        elif py / px < 1 - CHANGE:
            better.append(metric)
    out["worse_without"] = worse
    out["better_without"] = better
    # The paired view the rule does not use: an exact two-sided sign test on the draws lost by one
    # side alone, and the p95s whose paired interval straddles the 5 % line (a marginal change).
    out["losses_sign_test_p"] = _sign_test(only_variant, only_shipped)
    out["marginal"] = [m for m in METRICS if out.get(f"{m}_p95_ratio_ci95") is not None
                       and (out[f"{m}_p95_ratio_ci95"][0] <= 1 + CHANGE <= out[f"{m}_p95_ratio_ci95"][1]
                            or out[f"{m}_p95_ratio_ci95"][0] <= 1 - CHANGE <= out[f"{m}_p95_ratio_ci95"][1])]
    out["identical"] = all(x.get("outcome") == y.get("outcome") and all(x.get(m) == y.get(m) for m in METRICS)
                           for x, y in zip(shipped, variant))
    out["verdict"] = "earns its place" if worse else ("costs" if better else "no effect")
    return out


def _draw_rows(rows: list[dict], n: int, directory: Path) -> list[dict]:
    """The rows of draws 0..n-1, one a draw, in draw order (the comparison pairs them by index);
    CampaignError names the directory and the draws missing or doubled (a resumed directory of
    another campaign, or a run stopped part-way)."""
    mine = [r for r in rows if 0 <= r["run_id"] < n]
    ids = [r["run_id"] for r in mine]
    missing = sorted(set(range(n)) - set(ids))
    doubled = sorted({i for i in ids if ids.count(i) > 1}) if len(ids) != len(set(ids)) else []
    if missing or doubled:
        raise CampaignError(f"{directory}: the runs of draws 0..{n - 1} are not one a draw "
                            f"(missing {missing[:10]}{'...' if len(missing) > 10 else ''}, doubled {doubled[:10]}): "
                            "run it again with --resume, or use another --out")
    return sorted(mine, key=lambda r: r["run_id"])


def _nominal(campaign: Campaign, text: str) -> dict[str, float]:
    from pybench.scenario import load_scenario

    scenario = load_scenario(campaign.scenario_path).for_law(LAW)
    m = run_member(scenario, campaign.outcome, text)
    return {k: m.get(k) for k in (*METRICS, "chatter_tv_v_per_s", "faults")}


def ablate(campaign: Campaign, out_dir: str | Path, variants: tuple[str, ...] | None = None, draws: int | None = None,
           workers: int | None = None, address: str | None = None, resume: bool = False, progress: bool = True,
           seed: int = 0) -> dict[str, Any]:
    """Run every variant of :data:`ABLATIONS` (and the shipped law) on ``campaign``'s draws and its
    base scenario; returns the ablation (also written to ``DIR/ablation.json``, and drawn in
    ``DIR/ablation.png``: :func:`pybench.analysis.figures.plot_ablation`)."""
    variants = (SHIPPED, *ABLATIONS) if variants is None else tuple(dict.fromkeys((SHIPPED, *variants)))
    for v in variants:
        if v != SHIPPED and v not in ABLATIONS:
            raise CampaignError(f"no ablation {v!r}: the variants are {', '.join([SHIPPED, *ABLATIONS])}")
    if draws is not None and (isinstance(draws, bool) or not isinstance(draws, int) or draws < 1):
        raise CampaignError(f"--draws must be a whole number >= 1, got {draws!r}")
    n = campaign.draws if draws is None else min(int(draws), campaign.draws)
    if LAW not in campaign.laws:
        raise CampaignError(f"{campaign.path}: the ablation runs {LAW}, which the campaign's laws do not hold")
    base = dataclasses.replace(campaign, laws=(LAW,), draws=n)
    shipped_text = base.scenario(0, LAW).controller_path.read_text()
    out = Path(out_dir)
    rows: dict[str, list[dict]] = {}
    nominal: dict[str, dict] = {}
    with ray_session(workers, address):
        for i, variant in enumerate(variants):
            text = variant_text(shipped_text, variant)
            if progress:
                print(f"ablate: {variant} ({i + 1} of {len(variants)}): {n} draws", file=sys.stderr)
            variant_dir = out / variant
            run_campaign(base, variant_dir, resume=resume, progress=progress, figures=False,
                         run=functools.partial(run_one, controller_text=text))
            rows[variant] = _draw_rows(read_runs(variant_dir, row_schema(base)).to_pylist(), n, variant_dir)
            nominal[variant] = _nominal(base, text)
    index = np.random.default_rng(seed).integers(0, n, size=(BOOTSTRAP, n))
    table = {}
    for variant in variants:
        entry = {"removes": "nothing" if variant == SHIPPED else ABLATIONS[variant][0], "pair": variant in PAIRS,
                 "keys": {} if variant == SHIPPED else ABLATIONS[variant][1],
                 **variant_summary(rows[variant], index), "nominal": nominal[variant]}
        if variant != SHIPPED:
            entry["against_shipped"] = compare(rows[SHIPPED], rows[variant], index)
        table[variant] = entry
    verdicts = {key: ", ".join(f"`{v}`" for v, e in table.items() if e.get("against_shipped", {}).get("verdict") == name)
                or "none" for key, name in (("earns_its_place", "earns its place"), ("no_effect", "no effect"),
                                            ("costs", "costs"))}
    verdicts["identical"] = ", ".join(f"`{v}`" for v, e in table.items()
                                      if e.get("against_shipped", {}).get("identical")) or "none"
    record = {"campaign": campaign.name, "file": _relative(campaign.path), "draws": n, "seed": campaign.seed,
              "law": LAW, "outcome_bounds": dict(campaign.outcome), "nominal_scenario": _relative(campaign.scenario_path),
              "bootstrap_resamples": BOOTSTRAP, "change_threshold": CHANGE, "verdicts": verdicts, "variants": table}
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.json").write_text(json.dumps(record, indent=2, default=float) + "\n")
    from pybench.analysis.figures import plot_ablation

    plot_ablation(record, out / "ablation.png")
    return record


def _relative(path: Path) -> str:
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def print_ablation(record: Mapping[str, Any]) -> None:
    """The ablation's table as the documentation shows it (:func:`pybench.analysis.report.ablation_rows`)."""
    from pybench.analysis.report import ABLATION_HEADER, ablation_rows

    rows = [ABLATION_HEADER, *ablation_rows(record)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(ABLATION_HEADER))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))


def ablate_main(args: argparse.Namespace, command: str = "") -> int:
    """``python -m pybench ablate``."""
    try:
        campaign = load_campaign(args.campaign)
        record = ablate(campaign, args.out, variants=tuple(args.variant) if args.variant else None, draws=args.draws,
                        workers=args.workers, address=args.address, resume=args.resume,
                        progress=not args.no_progress)
    except CampaignError as error:
        print(f"pybench ablate: {error}", file=sys.stderr)
        return 2
    print_ablation(record)
    print(f"the ablation in {Path(args.out) / 'ablation.json'}")
    if args.results:
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps({"command": command, **record}, indent=2, default=float) + "\n")
        print(f"the results record in {args.results} (the documentation's ablation table)")
    return 0
