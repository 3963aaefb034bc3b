"""The demo's results as text and markdown, from one comparison record.

``python -m pybench compare`` prints Table 1 and the comparison at matched tracking
with :func:`table_1_text` and :func:`matched_text`; with ``--results FILE`` it also
writes :func:`results_record` of its record to FILE (``make demo``:
``results/demo_comparison.json``, committed). From that file, :func:`demo_markdown`
gives the same figures as markdown tables, and they reach the reader in two places:

* the README's block between :data:`BEGIN` and :data:`END`, rewritten by
  ``python -m pybench docs-results`` (``--check`` only compares);
* the documentation site: the MkDocs hook (``docs/hooks/generate_reference.py``)
  fills the same block in ``docs/results.md`` and ``docs/index.md`` at build time,
  and replaces each ``{{demo:PATH:FORMAT}}`` in a page with that figure of the
  record (``{{demo:laws.amsmc.max_dynamic_error_mm:.3f}}``).

The other committed records (:data:`RECORDS`: the robustness campaign, the hostile-input
suite, the commissioning campaign, the ablation) reach the pages the same way:
``{{NAME:PATH:FORMAT}}`` for a figure, :func:`campaign_markdown` for the robustness
campaign's table and :func:`ablation_markdown` for the ablation's.

Nothing here imports the bench's simulation: the docs build and the README command
need only this module and the JSON.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

__all__ = ["ABLATION_BEGIN", "ABLATION_END", "ABLATION_HEADER", "BEGIN", "CAMPAIGN_BEGIN", "CAMPAIGN_END", "DEMO_RESULTS", "END", "RECORDS", "ROW_LABELS",
           "ablation_markdown", "ablation_rows", "campaign_markdown", "demo_markdown", "fill_figures", "has_figures", "matched_markdown",
           "matched_text", "replace_block", "results_record", "row_label", "table_1_markdown", "table_1_text"]

REPO = Path(__file__).resolve().parents[2]
#: The committed record of ``make demo``.
DEMO_RESULTS = REPO / "results" / "demo_comparison.json"
BEGIN = "<!-- results:begin -->"
END = "<!-- results:end -->"

#: Metrics measured on the wall clock: they vary from run to run with the machine's load,
#: no table shows them, and a committed record keeps only what a rerun reproduces.
WALL_CLOCK_METRICS = ("latency_median_us", "latency_p99_us", "compute_median_us", "compute_p99_us",
                      "lockstep_realtime_factor")
#: Per run whatever the figures: the hash of the effective configuration, which holds the run's LCM URL.
PER_RUN_METRICS = ("config_sha256", "config_sha256_final")

STANDS_IN = ("super-twisting stands in for the paper's high-order SMC [24] (the second-order SMC most used for "
             "pneumatics); boundary-layer SMC has no row in the paper")
#: The label of a law's row where it is not the law's name: ours and the paper's AMSMC.
ROW_LABELS = {"amsmc": "amsmc (ours, robust)", "amsmc-paper": "amsmc-paper (paper's)"}
ROBUST = ("amsmc (ours, robust) is the paper's AMSMC with our extensions: a disturbance observer, leakage, "
          "normalisation, the adaptation while saturated and the inertia estimator; amsmc-paper (paper's) is the "
          "paper's eqs. 13-18 with the projection of eqs. 28-30 alone")
RATIOS = ("x AMSMC: over AMSMC's lowest HF among its shipped gains and its front's that track at least as well "
          "at that level; x shipped: over AMSMC's shipped gains")


def row_label(law: str) -> str:
    """The name a law's row shows (:data:`ROW_LABELS`, else the law's own)."""
    return ROW_LABELS.get(law, law)


def _notes(record: dict) -> list[str]:
    """The lines under Table 1: what stands in for what, and which AMSMC is whose."""
    return [STANDS_IN] + ([ROBUST] if "amsmc" in record["laws"] else [])


def _cell(value, digits=3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


# --------------------------------------------------------------------------- rows

def _table_1_rows(record: dict) -> list[list[str]]:
    """[controller, dyn ours, dyn paper, static ours, static paper, TV, HF, chattering paper] per row:
    each law of ``record["laws"]``, then each paper row none of them stands beside."""
    paper_table, row_of, laws = record["paper_table_1"], record["paper_row_of"], record["laws"]
    rows = []
    for law, m in laws.items():
        paper = paper_table.get(row_of.get(law) or "")
        rows.append([row_label(law), _cell(m["max_dynamic_error_mm"]), _cell(paper and paper["max_dynamic_error_mm"], 2),
                     _cell(m["mean_static_error_mm"]), _cell(paper and paper["mean_static_error_mm"], 2),
                     _cell(m["chatter_tv_v_per_s"], 1), _cell(m["chatter_hf_rms_v"]),
                     paper["chattering"] if paper else "-"])
    shown = {row_of.get(law) for law in laws}
    for law, row in row_of.items():
        if row is not None and law not in laws and row not in shown:
            shown.add(row)
            p = paper_table[row]
            rows.append([row.lower() + " (paper only)", "-", _cell(p["max_dynamic_error_mm"], 2), "-",
                         _cell(p["mean_static_error_mm"], 2), "-", "-", p["chattering"]])
    return rows


def _matched_caption(record: dict) -> str:
    a = record["laws"]["amsmc"]
    return (f"at matched tracking (each baseline's front, run here; AMSMC {a['max_dynamic_error_mm']:.3f} mm, "
            f"HF {a['chatter_hf_rms_v']:.3f} V):")


def _matched_rows(record: dict) -> list[list[str]]:
    """[controller, at mm, its dyn mm, HF, AMSMC HF, AMSMC mm, x AMSMC, x shipped, note] per row."""
    return [[row_label(law), f"{m['matched_at_mm']:.3f}", f"{m['dynamic_error_mm']:.3f}", f"{m['chatter_hf_rms_v']:.3f}",
             f"{m['amsmc']['chatter_hf_rms_v']:.3f}", f"{m['amsmc']['dynamic_error_mm']:.3f}",
             f"{m['ratio_to_amsmc']:.2f}", f"{m['ratio_to_amsmc_shipped']:.2f}", m["note"]]
            for law, m in record["matched_tracking"].items()]


# --------------------------------------------------------------------------- text (the command's)

def table_1_text(record: dict) -> str:
    """Table 1 as ``pybench compare`` prints it; needs ``laws``, ``paper_table_1`` and ``paper_row_of``."""
    lines = ["Table 1, ours (simulated rig, sensor noise) beside the paper's (real rig):",
             f"{'controller':<26} {'max|e| dyn mm':>22} {'mean|e| static mm':>22} {'chattering':>26}",
             f"{'':<26} {'ours':>10} {'paper':>11} {'ours':>10} {'paper':>11} {'TV V/s':>9} {'HF V':>7} {'paper':>8}"]
    for r in _table_1_rows(record):
        lines.append(f"{r[0]:<26} {r[1]:>10} {r[2]:>11} {r[3]:>10} {r[4]:>11} {r[5]:>9} {r[6]:>7} {r[7]:>8}")
    lines.extend(_notes(record))
    return "\n".join(lines) + "\n"


def matched_text(record: dict) -> str:
    """The comparison at matched tracking as ``pybench compare`` prints it."""
    lines = [_matched_caption(record),
             f"{'controller':<26} {'at mm':>8} {'its dyn mm':>11} {'HF V':>8} {'AMSMC HF V':>11} {'(mm)':>7} "
             f"{'x AMSMC':>8} {'x shipped':>10}  note"]
    for r in _matched_rows(record):
        lines.append(f"{r[0]:<26} {r[1]:>8} {r[2]:>11} {r[3]:>8} {r[4]:>11} {r[5]:>7} {r[6]:>8} {r[7]:>10}  {r[8]}")
    lines.append(RATIOS)
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- markdown (the docs')

def _markdown_table(header: list[str], rows: list[list[str]], align: str) -> list[str]:
    """``align``: one character a column, ``l`` or ``r``."""
    rule = ["---" if a == "l" else "--:" for a in align]
    return ["| " + " | ".join(cells) + " |" for cells in (header, rule, *rows)]


def table_1_markdown(record: dict) -> str:
    header = ["controller", "max dynamic error mm, ours", "paper", "mean static error mm, ours", "paper",
              "TV of u V/s", "HF of u V", "chattering, paper"]
    lines = ["Table 1, ours (simulated rig, sensor noise) beside the paper's (real rig):", "",
             *_markdown_table(header, _table_1_rows(record), "lrrrrrrr"), "",
             "\n\n".join(note + "." for note in _notes(record))]
    return "\n".join(lines) + "\n"


def matched_markdown(record: dict) -> str:
    header = ["controller", "at mm", "its dynamic error mm", "its HF V", "AMSMC's HF V", "AMSMC's mm",
              "x AMSMC", "x shipped", "note"]
    caption = _matched_caption(record)
    lines = [caption[0].upper() + caption[1:], "",
             *_markdown_table(header, _matched_rows(record), "lrrrrrrrl"), "", RATIOS + "."]
    return "\n".join(lines) + "\n"


def demo_markdown(record: dict) -> str:
    """Both tables, and the command and the file they come from: the README's block and the site's."""
    return "\n".join([
        f"From `{record['command']}` (`make demo`), recorded in `results/demo_comparison.json`: "
        f"{record['scenario']}, {record['description']}, seed {record['seed']}.",
        "",
        table_1_markdown(record),
        matched_markdown(record),
    ])


# --------------------------------------------------------------------------- the record and the pages

def results_record(record: dict, command: str) -> dict:
    """What ``--results`` commits of ``compare``'s record: everything the tables and the pages
    use, and ``command``, without the paths of this run's figures, the wall-clock metrics and
    the configuration hashes (each run's effective configuration holds its own LCM URL, a
    fresh port): so the same run writes the same record, and ``make demo`` leaves it as it is."""
    out = {"command": command}
    out.update({k: v for k, v in record.items() if k not in ("figures", "laws")})
    out["laws"] = {law: {k: v for k, v in m.items() if k not in WALL_CLOCK_METRICS + PER_RUN_METRICS}
                   for law, m in record["laws"].items()}
    fronts = record.get("fronts_file")
    if fronts is not None and Path(fronts).resolve().is_relative_to(REPO):
        out["fronts_file"] = str(Path(fronts).resolve().relative_to(REPO))
    return out


def load_results(path: str | Path = DEMO_RESULTS) -> dict:
    """The committed record; ValueError names the file and what is missing."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: cannot read the results record ({type(error).__name__}: {error})")
    missing = [k for k in ("command", "scenario", "description", "seed", "laws", "paper_table_1",
                           "paper_row_of", "matched_tracking") if k not in record]
    if missing:
        raise ValueError(f"{path}: not a results record of pybench compare --results: no {', '.join(missing)}")
    return record


def replace_block(text: str, content: str, source: str, begin: str = BEGIN, end: str = END) -> str:
    """``text`` with what stands between ``begin`` and ``end`` (by default :data:`BEGIN` and
    :data:`END`) replaced by ``content``.

    ValueError (naming ``source``) unless the markers are there once each, in order."""
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{source}: needs one {begin} and, after it, one {end} around the generated results")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return f"{head}{begin}\n{content.rstrip()}\n{end}{tail}"


def block_of(text: str, source: str) -> str:
    """What stands between the markers (the inverse of :func:`replace_block`)."""
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise ValueError(f"{source}: needs one {BEGIN} and one {END}")
    return text.split(BEGIN)[1].split(END)[0].strip("\n") + "\n"


#: The committed records a page's figures come from, by the name a placeholder gives:
#: ``{{NAME:PATH:FORMAT}}``. Each is written by the command it names in its ``command``.
RECORDS = {
    "demo": DEMO_RESULTS,                                               # make demo
    "robustness": REPO / "results" / "robustness_campaign.json",        # pybench campaign --results
    "fuzz": REPO / "results" / "fuzz_20000.json",                       # pybench fuzz --out
    "commissioning": REPO / "results" / "commissioning_campaign.json",  # pybench commission-campaign
    "ablation": REPO / "results" / "ablation.json",                     # pybench ablate --results
    "tuning_amsmc": REPO / "results" / "tuning_amsmc.json",             # pybench tune --results
}
_FIGURE = re.compile(r"\{\{(" + "|".join(RECORDS) + r"):([^{}:]+):([^{}:]*)\}\}")
_ANY_FIGURE = re.compile(r"\{\{(" + "|".join(RECORDS) + r"):")


def has_figures(text: str) -> bool:
    """Whether ``text`` holds a ``{{NAME:...}}`` placeholder of one of :data:`RECORDS`."""
    return _ANY_FIGURE.search(text) is not None


def fill_figures(text: str, records, source: str) -> str:
    """``text`` with each ``{{NAME:PATH:FORMAT}}`` replaced by ``format(records[NAME] at PATH, FORMAT)``.

    ``records`` maps a name of :data:`RECORDS` to its record (a dict), or is a callable
    ``name -> record`` (the hook reads each file once, when a page first needs it). PATH is
    dot-separated keys (``matched_tracking.smc.ratio_to_amsmc``; a list is indexed by a
    number); ValueError names the page and the placeholder whose path is not in the record,
    or the text of one that is not of that form (which would otherwise reach the reader as
    it is)."""
    get = records if callable(records) else records.__getitem__

    def figure(match: re.Match) -> str:
        try:
            value = get(match.group(1))
        except (OSError, ValueError) as error:
            raise ValueError(f"{source}: {match.group(0)}: cannot read the {match.group(1)} record "
                             f"({type(error).__name__}: {error})") from None
        for key in match.group(2).split("."):
            if isinstance(value, list) and key.isdigit() and int(key) < len(value):
                value = value[int(key)]
                continue
            if not isinstance(value, dict) or key not in value:
                raise ValueError(f"{source}: {match.group(0)}: no {key!r} in the {match.group(1)} record")
            value = value[key]
        try:
            return format(value, match.group(3))
        except (TypeError, ValueError) as error:
            raise ValueError(f"{source}: {match.group(0)}: the record holds {value!r}, which the format "
                             f"{match.group(3)!r} cannot show ({error})") from None

    filled = _FIGURE.sub(figure, text)
    left = _ANY_FIGURE.search(filled)
    if left is not None:
        at = left.start()
        raise ValueError(f"{source}: {filled[at:at + 60]!r}...: not a {{{{NAME:PATH:FORMAT}}}} placeholder")
    return filled


CAMPAIGN_BEGIN = "<!-- campaign:robustness:begin -->"
CAMPAIGN_END = "<!-- campaign:robustness:end -->"


def campaign_markdown(record: dict) -> str:
    """A campaign's record (``pybench campaign --results``) as its table: per law the runs, the
    losses of loop with their rate and Wilson 95 % interval, the errors, and the quantiles the
    command prints."""
    def f(x, digits=2) -> str:
        return "-" if x is None else f"{x:.{digits}f}"

    rows = []
    for law, s in record["laws"].items():
        lo, hi = s["loss_of_loop_rate_ci95"]
        d, st, hf = s["max_dynamic_error_mm"], s["mean_static_error_mm"], s["chatter_hf_rms_v"]
        rate = "-" if s["loss_of_loop_rate"] is None else f"{s['loss_of_loop_rate']:.3f} ({lo:.3f}-{hi:.3f})"
        rows.append([row_label(law), str(s["runs"]), str(s["loss_of_loop_count"]), rate, str(s["errors"]),
                     f"{f(d['p50'])} / {f(d['p95'])} / {f(d['max'])}", f(st["p95"], 3), f(hf["p95"], 3)])
    bounds = ", ".join(f"{k} > {v:g}" for k, v in record["outcome_bounds"].items())
    lines = [f"From `{record['command']}`, recorded in `results/robustness_campaign.json`: {record['draws']} draws "
             f"of `{record['file']}` (seed {record['seed']}) per law; a loss of loop is any of {bounds}.", ""]
    lines += _markdown_table(["law", "runs", "losses", "rate (95 % CI)", "errors", "dyn mm p50 / p95 / max",
                              "static mm p95", "HF V p95"], rows, "lrrrrrrr")
    return "\n".join(lines) + "\n"


ABLATION_BEGIN = "<!-- ablation:begin -->"
ABLATION_END = "<!-- ablation:end -->"
ABLATION_HEADER = ["variant", "removes", "losses (95 % CI)", "p95 dyn mm", "p95 static mm", "p95 HF V",
                   "nominal dyn mm", "nominal static mm", "verdict"]


def ablation_rows(record: dict) -> list[list[str]]:
    """The ablation's rows (``pybench ablate``'s record): variant, what it removes, losses with their
    Wilson 95 % interval, each p95 with its ratio to the shipped law's over the same draws, the
    nominal dynamic and static errors, and the verdict."""
    def f(x, digits=2) -> str:
        return "-" if x is None else f"{x:.{digits}f}"

    rows = []
    for name, v in record["variants"].items():
        against = v.get("against_shipped")
        lo, hi = v["loss_rate_ci95"]

        def cell(metric: str, digits: int) -> str:
            p = v[metric]["p95"]
            if against is None or against.get(f"{metric}_p95_ratio") is None:
                return f(p, digits)
            return f"{f(p, digits)} (×{against[f'{metric}_p95_ratio']:.2f})"

        rows.append([name, v["removes"], f"{v['losses']} ({100 * lo:.1f}–{100 * hi:.1f} %)",
                     cell("max_dynamic_error_mm", 2), cell("mean_static_error_mm", 3), cell("chatter_hf_rms_v", 3),
                     f(v["nominal"]["max_dynamic_error_mm"], 3), f(v["nominal"]["mean_static_error_mm"], 3),
                     "-" if against is None else against["verdict"]])
    return rows


def ablation_markdown(record: dict) -> str:
    """The ablation's table with the line that says where it comes from."""
    pairs = sum(bool(v.get("pair")) for v in record["variants"].values())
    lines = [f"From `{record.get('command', 'python -m pybench ablate')}`, recorded in `results/ablation.json`: {record['law']} with each extension "
             f"removed{f', and {pairs} pairs together' if pairs else ''}, on the same {record['draws']} draws of `{record['file']}` (seed {record['seed']}) and on "
             f"the nominal run (`{record['nominal_scenario']}`). In brackets, the p95 over the shipped law's on the "
             f"same draws; the verdict: *earns its place* when the removal raises the losses beyond the shipped "
             f"law's interval or worsens a p95 by more than {100 * record['change_threshold']:.0f} %, *costs* when "
             "it only improves, *no effect* otherwise.", ""]
    lines += _markdown_table(ABLATION_HEADER, ablation_rows(record), "llrrrrrrl")
    return "\n".join(lines) + "\n"
