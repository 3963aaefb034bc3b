"""The results in the README and on the documentation site are rendered from the committed
record of ``make demo`` (``results/demo_comparison.json``), never typed.

``python -m pybench compare ... --results results/demo_comparison.json`` writes the record;
``python -m pybench docs-results`` rewrites the README's block from it; the MkDocs hook fills
the same block and the ``{{demo:...}}`` figures of ``docs/results.md`` and ``docs/index.md``
at build time. A hand edit of a figure in the README, a page whose block or figure does not
come from the record, or a record whose figures disagree with each other fails here.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import shutil
import sys
from pathlib import Path

import pytest

from pybench.analysis import report
from pybench.cli import main

REPO = Path(__file__).resolve().parents[1]
PAGES = ("docs/results.md", "docs/index.md")


@pytest.fixture(scope="module")
def record() -> dict:
    return report.load_results(REPO / "results" / "demo_comparison.json")


@pytest.fixture(scope="module")
def hook():
    spec = importlib.util.spec_from_file_location("generate_reference", REPO / "docs" / "hooks" / "generate_reference.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


def _table(markdown: str, first_header: str) -> list[list[str]]:
    """The body rows of the markdown table whose first header cell is ``first_header``."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split(" | ")])
    return rows


def test_the_readmes_results_block_is_the_records_rendering(record):
    readme = (REPO / "README.md").read_text()
    assert report.block_of(readme, "README.md") == report.demo_markdown(record), \
        "README.md's results block is not results/demo_comparison.json's: run python -m pybench docs-results"


@pytest.mark.parametrize("page", PAGES)
def test_each_results_page_as_built_holds_the_records_tables(record, hook, page):
    source = (REPO / page).read_text()
    assert report.BEGIN in source and report.END in source, f"{page} has no results block"
    # Outside the block, the page's source holds no table row of its own: a typed copy would go stale.
    outside = source.split(report.BEGIN)[0] + source.split(report.END)[1]
    assert "| amsmc |" not in outside and "Table 1, ours" not in outside, page
    built = hook.results_markdown(source, page)
    assert report.demo_markdown(record) in built
    assert "{{demo:" not in built
    # MkDocs runs the hook on every page: it is in mkdocs.yml's hooks, and defines on_page_markdown.
    assert "docs/hooks/generate_reference.py" in (REPO / "mkdocs.yml").read_text()
    assert hook.on_page_markdown.__code__.co_argcount == 4


def test_the_results_pages_figures_are_the_records(record, hook):
    source = (REPO / "docs" / "results.md").read_text()
    placeholders = re.findall(r"\{\{demo:([^{}:]+):([^{}:]*)\}\}", source)
    assert len(placeholders) >= 10, "the figures of 'What the table says' come from the record"
    built = hook.results_markdown(source, "docs/results.md")
    path = "matched_tracking.smc.ratio_to_amsmc"
    assert (path, ".0f") in placeholders
    assert f"classic SMC {record['matched_tracking']['smc']['ratio_to_amsmc']:.0f}×" in built
    with pytest.raises(ValueError, match=r"no 'nobody' in the demo record"):
        report.fill_figures("{{demo:laws.nobody.chatter_hf_rms_v:.3f}}", {"demo": record}, "page.md")
    with pytest.raises(ValueError, match="not a"):
        report.fill_figures("{{demo:laws.amsmc}}", {"demo": record}, "page.md")


def test_the_tables_cells_are_the_records_figures(record):
    """Read back from the markdown, each cell is its figure at the digits shown: within half a
    unit of its last digit (the rounding of the format)."""
    markdown = report.demo_markdown(record)

    def close(cell: str, value: float, digits: int) -> bool:
        return abs(float(cell) - value) <= 0.5 * 10 ** -digits + 1e-12

    law_of = {report.row_label(law): law for law in (*record["laws"], *record["matched_tracking"])}
    table_1 = _table(markdown, "controller")
    assert [law_of[r[0]] for r in table_1] == list(record["laws"])
    for row in table_1:
        m = record["laws"][law_of[row[0]]]
        paper = record["paper_table_1"].get(record["paper_row_of"].get(law_of[row[0]]) or "")
        assert close(row[1], m["max_dynamic_error_mm"], 3) and close(row[3], m["mean_static_error_mm"], 3), row
        assert close(row[5], m["chatter_tv_v_per_s"], 1) and close(row[6], m["chatter_hf_rms_v"], 3), row
        if paper is None:
            assert row[2] == row[4] == row[7] == "-", row
        else:
            assert close(row[2], paper["max_dynamic_error_mm"], 2) and close(row[4], paper["mean_static_error_mm"], 2)
            assert row[7] == paper["chattering"], row
    matched = _table(markdown[markdown.index("At matched tracking"):], "controller")
    assert [law_of[r[0]] for r in matched] == list(record["matched_tracking"])
    for row in matched:
        m = record["matched_tracking"][law_of[row[0]]]
        for cell, value, digits in ((row[1], m["matched_at_mm"], 3), (row[2], m["dynamic_error_mm"], 3),
                                    (row[3], m["chatter_hf_rms_v"], 3), (row[4], m["amsmc"]["chatter_hf_rms_v"], 3),
                                    (row[5], m["amsmc"]["dynamic_error_mm"], 3), (row[6], m["ratio_to_amsmc"], 2),
                                    (row[7], m["ratio_to_amsmc_shipped"], 2)):
            assert close(cell, value, digits), (row, value)
        assert row[8] == m["note"]


def test_the_command_prints_the_figures_the_pages_show(record):
    """``pybench compare`` prints table_1_text and matched_text: each printed row holds the
    markdown row's cells, in order."""
    markdown = report.demo_markdown(record)
    rows = _table(markdown, "controller")
    printed = report.table_1_text(record).splitlines()[3:3 + len(rows)]
    assert report.table_1_text(record).splitlines()[3 + len(rows)].startswith("super-twisting stands in")
    for line, row in zip(printed, rows, strict=True):
        assert line.split() == " ".join(row).split(), (line, row)
    printed = report.matched_text(record).splitlines()[2:-1]
    for line, row in zip(printed, _table(markdown[markdown.index("At matched tracking"):], "controller"), strict=True):
        assert line.split() == " ".join(row).split(), (line, row)


def test_the_record_agrees_with_itself(record):
    """A hand edit of one figure of the record shows against the others: each ratio is the quotient
    of the two HF figures beside it (the same division in double precision, so 1e-12), and
    AMSMC's matched row is its Table 1 run."""
    amsmc = record["laws"]["amsmc"]
    for law, m in record["matched_tracking"].items():
        assert math.isclose(m["ratio_to_amsmc"], m["chatter_hf_rms_v"] / m["amsmc"]["chatter_hf_rms_v"], rel_tol=1e-12)
        assert math.isclose(m["ratio_to_amsmc_shipped"], m["chatter_hf_rms_v"] / amsmc["chatter_hf_rms_v"],
                            rel_tol=1e-12), law
        if law in record["laws"]:
            shipped = next(p for p in m["points"] if p["trial"] == "shipped")
            assert shipped["max_dynamic_error_mm"] == record["laws"][law]["max_dynamic_error_mm"], law
            assert shipped["chatter_hf_rms_v"] == record["laws"][law]["chatter_hf_rms_v"], law
    assert record["matched_tracking"]["amsmc"]["chatter_hf_rms_v"] == amsmc["chatter_hf_rms_v"]
    for name, check in record["shape_checks"].items():
        assert check["passed"] == (check["value"] <= check["limit"]), name
    # What --results keeps: the command that wrote it, no path of that run, no wall-clock figure.
    assert "--results results/demo_comparison.json" in record["command"]
    assert "figures" not in record
    assert not {k for m in record["laws"].values() for k in m} & set(report.WALL_CLOCK_METRICS)


def test_docs_results_rewrites_a_stale_block_and_check_refuses_it(tmp_path, record, capsys):
    readme = tmp_path / "README.md"
    shutil.copy(REPO / "README.md", readme)
    text = readme.read_text()
    label = report.row_label("amsmc")
    amsmc_cell = f"| {label} | {record['laws']['amsmc']['max_dynamic_error_mm']:.3f} |"
    assert amsmc_cell in text
    stale = text.replace(amsmc_cell, f"| {label} | 9.999 |")
    readme.write_text(stale)
    assert main(["docs-results", "--readme", str(readme), "--check"]) == 1
    assert "differs" in capsys.readouterr().err
    assert readme.read_text() == stale, "--check only compares"
    assert main(["docs-results", "--readme", str(readme)]) == 0
    assert readme.read_text() == text
    assert main(["docs-results", "--readme", str(readme), "--check"]) == 0
    readme.write_text(text.replace(report.END, ""))
    assert main(["docs-results", "--readme", str(readme)]) == 2
    assert "results:end" in capsys.readouterr().err


def test_results_record_keeps_what_a_rerun_reproduces():
    """results_record on a record as compare builds it: the run's figure paths and the
    wall-clock metrics go, the command comes first, a fronts file in the repository is named
    relative to it."""
    run = {"scenario": "s", "description": "d", "seed": 3, "figures": ["/tmp/x/figures"],
           "laws": {"amsmc": {"max_dynamic_error_mm": 0.3, "latency_p99_us": 700.0, "lockstep_realtime_factor": 1.8}},
           "fronts_file": str(REPO / "config" / "pareto_fronts.json"), "matched_tracking": {}}
    out = report.results_record(run, "python -m pybench compare x.toml --results r.json")
    assert list(out)[0] == "command" and out["command"].endswith("--results r.json")
    assert out["laws"] == {"amsmc": {"max_dynamic_error_mm": 0.3}}
    assert "figures" not in out and out["fronts_file"] == "config/pareto_fronts.json"
    assert json.loads(json.dumps(out)) == out


def test_the_papers_amsmc_row_stands_right_under_ours_beside_the_same_paper_row(record):
    """Table 1: ``amsmc`` (labelled ours, its extensions named under the table) and right under
    it ``amsmc-paper``, both beside the paper's AMSMC row, with the same metrics recorded."""
    markdown = report.demo_markdown(record)
    rows = _table(markdown, "controller")
    labels = [r[0] for r in rows]
    ours = labels.index(report.row_label("amsmc"))
    assert "ours" in labels[ours] and labels[ours + 1] == report.row_label("amsmc-paper")
    paper = record["paper_table_1"]["AMSMC"]
    for row in rows[ours:ours + 2]:
        assert float(row[2]) == pytest.approx(paper["max_dynamic_error_mm"]) and row[7] == paper["chattering"]
    assert set(record["laws"]["amsmc-paper"]) == set(record["laws"]["amsmc"])
    assert "disturbance observer" in markdown and "inertia estimator" in markdown
    assert list(record["matched_tracking"])[:2] == ["amsmc", "amsmc-paper"]


# --- the other records: the robustness campaign, the hostile-input suite, the commissioning
# campaign and the ablation -------------------------------------------------------------------

def _records() -> dict:
    return {name: (report.load_results(path) if name == "demo" else json.loads(path.read_text()))
            for name, path in report.RECORDS.items()}


def test_the_results_page_renders_every_record_and_names_each_command(hook):
    source = (REPO / "docs" / "results.md").read_text()
    records = _records()
    for name in ("robustness", "fuzz", "commissioning", "ablation", "tuning_amsmc"):
        assert len(re.findall(r"\{\{" + name + r":", source)) >= 2, f"the page holds {name}'s figures"
        # The command shown is the one that wrote the record.
        assert "```sh\n.venv/bin/{{" + name + ":command:s}}\n```" in source, name
    built = hook.results_markdown(source, "docs/results.md")
    assert report.campaign_markdown(records["robustness"]) in built
    assert report.ablation_markdown(records["ablation"]) in built
    assert "{{" not in built
    for name in ("robustness", "fuzz", "commissioning", "ablation", "tuning_amsmc"):
        assert f".venv/bin/{records[name]['command']}" in built, name
    # Outside their blocks the page types no table of its own.
    outside = source.split(report.CAMPAIGN_BEGIN)[0] + source.split(report.CAMPAIGN_END)[1]
    assert "rate (95 % CI)" not in outside and "| amsmc-paper" not in outside
    with pytest.raises(ValueError, match="no 'nobody' in the fuzz record"):
        report.fill_figures("{{fuzz:controller.nobody:d}}", records, "page.md")


def test_the_robustness_sections_claims_hold_in_its_record():
    """The prose around the campaign table says which law is best at what: each claim, against the record."""
    laws = _records()["robustness"]["laws"]
    others = [law for law in laws if law != "amsmc"]
    assert laws["amsmc"]["loss_of_loop_count"] == 0 and all(laws[law]["loss_of_loop_count"] > 0 for law in others)
    p95 = {law: s["max_dynamic_error_mm"]["p95"] for law, s in laws.items()}
    assert min(p95, key=p95.get) == "amsmc"
    hf = {law: s["chatter_hf_rms_v"]["p95"] for law, s in laws.items()}
    assert min(hf, key=hf.get) == "amsmc-paper"
    static = {law: s["mean_static_error_mm"]["p95"] for law, s in laws.items()}
    assert [law for law in others if static[law] < static["amsmc"]] == ["super-twisting"]


def test_the_campaign_table_holds_the_records_figures():
    record = _records()["robustness"]
    rows = _table(report.campaign_markdown(record), "law")
    assert [r[0] for r in rows] == [report.row_label(law) for law in record["laws"]]
    for row, (law, s) in zip(rows, record["laws"].items()):
        assert row[1] == str(s["runs"]) and row[2] == str(s["loss_of_loop_count"])
        dyn = [float(x) for x in row[5].split(" / ")]
        q = s["max_dynamic_error_mm"]
        assert all(abs(a - b) <= 0.005 + 1e-12 for a, b in zip(dyn, (q["p50"], q["p95"], q["max"]))), row
        assert abs(float(row[6]) - s["mean_static_error_mm"]["p95"]) <= 0.0005 + 1e-12, row


def test_a_campaign_record_keeps_what_a_rerun_reproduces():
    from pybench.campaign.campaigns import campaign_record

    summary = {"campaign": "c", "file": str(REPO / "campaigns" / "smoke.toml"), "draws": 2, "seed": 1,
               "outcome_bounds": {"faults": 0.0},
               "laws": {"amsmc": {"runs": 2, "retries": 3, "retried_runs": 1, "loss_of_loop_count": 0}}}
    record = campaign_record(summary, "python -m pybench campaign campaigns/smoke.toml")
    assert record["file"] == "campaigns/smoke.toml" and record["command"].startswith("python -m pybench campaign")
    assert record["laws"] == {"amsmc": {"runs": 2, "loss_of_loop_count": 0}}, "the retries depend on the machine"


def test_the_tuning_sections_claims_hold_in_its_record():
    """The AMSMC study's paragraph: the shipped [amsmc] is trial 0's, which held the validation
    draws; the study's choice by J is another trial that beats it on J but not on the nominal
    run's 0.5 / 0.2 mm, which trial 0 meets: why the shipped gains stay."""
    import tomllib

    study = _records()["tuning_amsmc"]["laws"]["amsmc"]
    shipped = tomllib.loads((REPO / "config" / "reference_controller.toml").read_text())["amsmc"]
    incumbent, chosen = study["incumbent"], study["chosen"]
    for key, value in incumbent["values"]["amsmc"].items():
        assert key in shipped and shipped[key] == value, key
    assert incumbent["trial"] == 0 and incumbent["validation"]["qualified"]
    assert chosen["trial"] != 0 and chosen["validation"]["cost"] < incumbent["validation"]["cost"]
    assert chosen["nominal"]["max_dynamic_error_mm"] > 0.5
    assert incumbent["nominal"]["max_dynamic_error_mm"] <= 0.5 and incumbent["nominal"]["mean_static_error_mm"] <= 0.2


def test_the_ablation_sections_claims_hold_in_its_record():
    """The prose under the ablation's table, claim by claim, against the record."""
    variants = _records()["ablation"]["variants"]
    shipped = variants["shipped"]
    # of the variants that hold the loop (no more losses than the shipped law), the one without
    # the observer has the largest worsening of the dynamic p95
    ratios = {n: v["against_shipped"]["max_dynamic_error_mm_p95_ratio"] for n, v in variants.items()
              if n != "shipped" and v["losses"] <= shipped["losses"]}
    assert max(ratios, key=ratios.get) == "no-observer"
    # normalisation "holds the loop": many more losses without it, and a sign test that proves it
    norm = variants["no-normalisation"]
    assert norm["losses"] > 100 and norm["against_shipped"]["losses_sign_test_p"] < 1e-6
    assert norm["against_shipped"]["chatter_hf_rms_v_p95_ratio"] > 2
    # the inertia estimator holds the draws lost without it
    inertia = variants["no-inertia"]
    assert inertia["losses"] > shipped["losses"] and inertia["against_shipped"]["losses_sign_test_p"] < 0.05
    # leakage passes the line on HF alone, the dynamic p95 the same and the static better without it,
    # and its HF interval straddles the line: the weakest of the four
    leak = variants["no-leakage"]["against_shipped"]
    assert leak["worse_without"] == ["chatter_hf_rms_v"]
    assert abs(leak["max_dynamic_error_mm_p95_ratio"] - 1) < 0.01 and leak["mean_static_error_mm_p95_ratio"] < 1
    low, high = leak["chatter_hf_rms_v_p95_ratio_ci95"]
    assert low < 1.05 < high
    assert all(v["against_shipped"]["verdict"] == "earns its place" for n, v in variants.items() if n != "shipped")


def test_a_figure_the_record_cannot_show_is_refused_naming_the_placeholder():
    with pytest.raises(ValueError, match=r"page.md: \{\{demo:laws.amsmc.note:.3f\}\}: the record holds None"):
        report.fill_figures("{{demo:laws.amsmc.note:.3f}}", {"demo": {"laws": {"amsmc": {"note": None}}}}, "page.md")


def test_campaign_results_refuse_a_part_of_the_campaign(tmp_path):
    assert main(["campaign", str(REPO / "campaigns" / "smoke.toml"), "--out", str(tmp_path / "c"), "--runs", "1",
                 "--results", str(tmp_path / "r.json")]) == 2
    assert not (tmp_path / "c").exists() and not (tmp_path / "r.json").exists()
