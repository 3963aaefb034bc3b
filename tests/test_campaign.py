"""Campaigns on Ray: the file refused before anything runs, the same draw giving
the same row on any worker, rows streamed and resumed without duplicates (the rows and summary of a
straight run, byte for byte), a worker death counted against the run it killed, a run
that raises recorded, and the summary's statistics.

One local Ray session (2 CPUs, no dashboard, a small object store) serves the
module; the campaigns are smoke-sized.
"""

from __future__ import annotations

import math
import shutil

import pytest

from pybench.campaign.campaigns import (MAX_RETRIES, CampaignError, load_campaign, read_runs, row_schema, run_campaign, run_one,
                              start_local_ray, summarize, wilson_interval)

METRIC_KEYS = ("max_dynamic_error_mm", "mean_static_error_mm", "chatter_hf_rms_v", "chatter_tv_v_per_s", "faults",
               "saturated_fraction", "outcome")


@pytest.fixture(scope="module")
def ray_session(build_dir):
    ray = pytest.importorskip("ray")
    start_local_ray(2)
    yield ray
    ray.shutdown()


# Where and how long a run ran: the only columns two runs of the same pair may differ in.
PROVENANCE = ("host", "pid", "node", "wall_s")


def rows_bytes(out) -> bytes:
    """A campaign's rows in (run_id, law) order, but for PROVENANCE, as Arrow IPC bytes."""
    import pyarrow as pa

    table = read_runs(out).sort_by([("run_id", "ascending"), ("law", "ascending")]).drop_columns(list(PROVENANCE)).combine_chunks()
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


@pytest.fixture
def smoke(repo_dir):
    return load_campaign(repo_dir / "campaigns" / "smoke.toml")


def write_campaign(tmp_path, repo_dir, body: str, name: str = "c.toml"):
    path = tmp_path / name
    path.write_text(f'scenario = "{repo_dir}/scenarios/paper_like.toml"\n' + body)
    return path


@pytest.mark.parametrize("body, message", [
    ('colour = "red"\n', "colour is not a known key"),
    ('laws = ["amsmc", "pid"]\n', "laws must be a non-empty list of distinct laws"),
    ('draws = 0\n', "draws must be an integer >= 1, got 0"),
    ('[parameters]\n"rig.mechanics.mass_kg" = { uniform = [60.0, 10.0] }\n', "must have lo < hi"),
    ('[parameters]\n"rig.mechanics.mass_kg" = { gaussian = [1, 2] }\n', "must name one distribution"),
    ('[parameters]\n"controller.psi_scale" = { normal = [1.0, 0.1], bounds = [1.1, 1.2] }\n',
     "must contain the mean 1.0"),
    ('[parameters]\n"plant.mass" = { fixed = 3 }\n', "is not a parameter path"),
    ('[parameters]\n"rig.mechanics.mass_kgs" = { fixed = 20.0 }\n', "mass_kgs"),
    ('[parameters]\n"rig.mechanics.mass_kg" = { fixed = -5.0 }\n', "mass_kg"),
    ('sampling = "grid"\n[parameters]\n"rig.mechanics.mass_kg" = { uniform = [10.0, 60.0] }\n',
     "grid needs grid (or fixed) parameters"),
    ('sampling = "grid"\ndraws = 5\n[parameters]\n"rig.mechanics.mass_kg" = { grid = [10.0, 60.0] }\n',
     "draws must be the grid's size 2"),
    ('[outcome]\nmax_error = 3.0\n', "outcome.max_error is not an outcome bound"),
])
def test_a_bad_campaign_is_refused_naming_the_file_the_key_and_the_value(tmp_path, repo_dir, body, message):
    path = write_campaign(tmp_path, repo_dir, body)
    with pytest.raises(CampaignError) as error:
        load_campaign(path)
    assert str(path) in str(error.value) and message in str(error.value), str(error.value)


def test_draws_follow_from_the_seed_and_the_draw_id_alone(smoke, tmp_path, repo_dir):
    assert smoke.draw(2) == smoke.draw(2) and smoke.draw(2) != smoke.draw(3)
    assert all(10.0 <= smoke.draw(d)["rig.mechanics.mass_kg"] <= 60.0 for d in range(50))
    assert all(0.95 <= smoke.draw(d)["controller.psi_scale"] <= 1.05 for d in range(50))
    grid = load_campaign(write_campaign(tmp_path, repo_dir, 'sampling = "grid"\n[parameters]\n'
                                        '"rig.mechanics.mass_kg" = { grid = [10.0, 30.0] }\n'
                                        '"sensors.delay_samples" = { grid = [0, 2, 3] }\n'))
    assert grid.draws == 6 and {tuple(grid.draw(d).values()) for d in range(6)} == {
        (m, k) for m in (10.0, 30.0) for k in (0, 2, 3)}
    scenario = grid.scenario(5, "amsmc")
    assert scenario.rig.mechanics.mass_kg == 30.0 and scenario.rig.sensors.pressure.delay_samples == 3


def test_a_campaign_runs_on_ray_streams_its_rows_and_resumes_without_duplicates(ray_session, smoke, tmp_path):
    out = tmp_path / "c"
    first = run_campaign(smoke, out, runs=2, progress=False)
    assert first["laws"]["amsmc"]["runs"] == 2
    rows = read_runs(out).to_pylist()
    assert sorted((r["run_id"], r["law"]) for r in rows) == [(d, law) for d in (0, 1) for law in smoke.laws]
    with pytest.raises(CampaignError, match="already holds 4 runs: pass --resume"):
        run_campaign(smoke, out, progress=False)
    # A campaign killed part-way leaves its finished parts; resume adds exactly the rest.
    summary = run_campaign(smoke, out, resume=True, progress=False)
    rows = read_runs(out).to_pylist()
    pairs = [(r["run_id"], r["law"]) for r in rows]
    assert len(pairs) == len(set(pairs)) == smoke.draws * len(smoke.laws), "no duplicate, none missing"
    assert sum(s["runs"] for s in summary["laws"].values()) == len(rows)
    # ... and the very rows, and summary, of the campaign run straight through.
    straight = tmp_path / "straight"
    run_campaign(smoke, straight, progress=False, figures=False)
    assert rows_bytes(out) == rows_bytes(straight)
    assert (out / "summary.json").read_bytes() == (straight / "summary.json").read_bytes()
    # The same draw on a Ray worker and here: the same row, bit for bit.
    here = run_one(smoke, 3, "amsmc")
    there = next(r for r in rows if r["run_id"] == 3 and r["law"] == "amsmc")
    for key in METRIC_KEYS:
        assert here[key] == there[key], key
    assert there["error"] == "" and there["host"] and there["wall_s"] > 0
    # The row says which configuration ran: the draw's controller (its valve model scaled) as the loop loaded it.
    from pybench.campaign.inproc import load_bindings
    from pybench.scenario import scaled_controller_text

    scenario = smoke.scenario(3, "amsmc")
    text = scaled_controller_text(scenario.controller_path, "amsmc", scenario.phi_scale, scenario.psi_scale)
    loaded = load_bindings().ControlLoop.from_toml(text, str(scenario.controller_path), law="amsmc",
                                                    watchdog_timeout_s=scenario.watchdog_s)
    assert there["config_sha256"] == here["config_sha256"] == loaded.config_sha256
    assert len({r["config_sha256"] for r in rows}) > 1, "draws with another valve model ran another configuration"


def test_a_run_that_raises_is_recorded_with_its_error(ray_session, repo_dir, tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text((repo_dir / "scenarios" / "paper_like.toml").read_text().replace(
        '"../config/', f'"{repo_dir}/config/'))
    path = tmp_path / "c.toml"
    path.write_text(f'scenario = "{scenario}"\nlaws = ["amsmc"]\ndraws = 2\nduration_s = 1.0\n')
    campaign = load_campaign(path)
    scenario.unlink()  # after validation: every run now fails
    summary = run_campaign(campaign, tmp_path / "out", progress=False)
    rows = read_runs(tmp_path / "out").to_pylist()
    assert [r["outcome"] for r in rows] == ["error", "error"]
    assert set(rows[0]) == set(row_schema(campaign).names) and rows[0]["max_dynamic_error_mm"] is None
    assert all("no such scenario file" in r["error"] for r in rows)
    assert summary["laws"]["amsmc"]["errors"] == 2 and summary["laws"]["amsmc"]["loss_of_loop_count"] == 0


def test_a_worker_that_dies_is_retried_and_the_retries_are_reported(ray_session, smoke, tmp_path):
    # Real worker deaths (os._exit in the task): (0, smc-boundary) loses its worker on its
    # first attempt only, draw 1 on every attempt; the other draws run normally.
    # (0, smc-boundary) runs second in its batch, right after (0, amsmc) has given its row:
    # the death counts against the pair that was running, not its batch.
    from pybench.campaign.campaigns import _batches

    assert _batches([(d, law) for d in range(3) for law in smoke.laws], 2)[0] == [(0, "amsmc"), (0, "smc-boundary")]
    marker = tmp_path / "died-once"

    def dying(campaign, draw_id, law):
        import os

        from pybench.campaign.campaigns import run_one
        if draw_id == 0 and law == "smc-boundary" and not marker.exists():
            marker.touch()
            os._exit(3)
        if draw_id == 1:
            os._exit(3)
        return run_one(campaign, draw_id, law)

    summary = run_campaign(smoke, tmp_path / "out", runs=3, progress=False, run=dying)
    rows = {(r["run_id"], r["law"]): r for r in read_runs(tmp_path / "out").to_pylist()}
    assert len(rows) == 3 * len(smoke.laws), "no run dropped"
    assert rows[(0, "amsmc")]["attempt"] == 1, "the batch's death is not counted against the pair that had finished"
    assert rows[(0, "smc-boundary")]["attempt"] == 2 and rows[(0, "smc-boundary")]["error"] == ""
    assert rows[(0, "smc-boundary")]["max_dynamic_error_mm"] == run_one(smoke, 0, "smc-boundary")["max_dynamic_error_mm"]
    for law in smoke.laws:
        died = rows[(1, law)]
        assert died["outcome"] == "error" and died["attempt"] == MAX_RETRIES + 1, died
        assert f"after {MAX_RETRIES + 1} attempts" in died["error"]
        assert rows[(2, law)]["attempt"] == 1
    assert summary["laws"]["smc-boundary"]["retries"] == 1 + MAX_RETRIES
    assert summary["laws"]["smc-boundary"]["retried_runs"] == 2
    assert summary["laws"]["amsmc"]["retries"] == MAX_RETRIES
    assert summary["laws"]["amsmc"]["retried_runs"] == 1


def test_the_summary_counts_losses_with_a_wilson_interval(smoke):
    # Wilson's interval for 0 of 10 and 5 of 10 (closed forms, z = 1.96).
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(3.8415 / 13.8415, rel=1e-4)
    lo, hi = wilson_interval(5, 10)
    z2 = 1.959964**2  # half-width z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n) at p = 1/2, n = 10
    assert (lo + hi) / 2 == pytest.approx(0.5) and hi - lo == pytest.approx(
        2 * math.sqrt(z2) * math.sqrt(0.025 + z2 / 400) / (1 + z2 / 10), rel=1e-12)
    assert hi - lo == pytest.approx(0.5268, abs=1e-4)
    rows = [{"run_id": i, "law": "amsmc", "outcome": "loss_of_loop" if i < 3 else "ok",
             "max_dynamic_error_mm": float(i), "mean_static_error_mm": 0.1, "chatter_hf_rms_v": 0.2, "p.x": i}
            for i in range(10)]
    s = summarize(smoke, rows)["laws"]["amsmc"]
    assert s["runs"] == 10 and s["loss_of_loop_count"] == 3 and s["loss_of_loop_rate"] == 0.3
    assert s["max_dynamic_error_mm"]["max"] == 9.0 and s["max_dynamic_error_mm"]["p50"] == 4.5
    assert [w["run_id"] for w in s["worst"]] == [9, 8, 7, 6, 5] and s["worst"][0]["parameters"] == {"x": 9}
    assert math.isclose(s["loss_of_loop_rate_ci95"][0], wilson_interval(3, 10)[0])
    assert summarize(smoke, [])["laws"]["smc-boundary"]["runs"] == 0


def test_the_command_line_refuses_a_bad_file_before_anything_runs(tmp_path, repo_dir, capsys):
    from pybench.cli import main

    path = write_campaign(tmp_path, repo_dir, "draws = -1\n")
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "draws must be an integer >= 1, got -1" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_a_grid_campaign_draws_its_ecdf_sensitivity_and_heat_map(ray_session, tmp_path, repo_dir):
    path = write_campaign(tmp_path, repo_dir, 'laws = ["amsmc"]\nsampling = "grid"\nduration_s = 1.5\n'
                                              '[parameters]\n"rig.mechanics.mass_kg" = { grid = [15.0, 40.0] }\n'
                                              '"sensors.delay_samples" = { grid = [0, 2] }\n'
                                              '"trajectory" = { fixed = { kind = "points", positions = [0.0, 0.01], '
                                              'move_s = 0.5, start_s = 0.2 } }\n')
    campaign = load_campaign(path)
    run_campaign(campaign, tmp_path / "out", progress=False)
    rows = read_runs(tmp_path / "out").to_pylist()
    assert len(rows) == 4 and all(r["outcome"] == "ok" for r in rows), [r["reasons"] or r["error"] for r in rows]
    assert rows[0]["p.trajectory"].startswith('{"kind": "points"')
    for name in ("ecdf_dynamic_error", "sensitivity", "heatmap"):
        png = tmp_path / "out" / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, name


def test_the_worst_runs_replayed_through_the_lcm_engine_give_the_same_metrics(ray_session, smoke, tmp_path):
    """The worst draw of each law again through the real processes, logged: the
    metrics equal the in-process row's, and the log is kept for lcm-spy."""
    from pybench.campaign.campaigns import replay_worst

    run_campaign(smoke, tmp_path, runs=2, progress=False, figures=False)
    replays = replay_worst(smoke, tmp_path, 1)
    assert sorted(r["law"] for r in replays) == sorted(smoke.laws)
    for r in replays:
        assert r["log_complete"] and r["equal"], r
        assert (tmp_path / "replay" / f"{r['law']}-{r['run_id']:06d}" / "run.lcmlog").exists()
    rows = read_runs(tmp_path).to_pylist()
    worst = {law: max((x for x in rows if x["law"] == law), key=lambda x: x["max_dynamic_error_mm"])["run_id"]
             for law in smoke.laws}
    assert {r["law"]: r["run_id"] for r in replays} == worst
    assert (tmp_path / "replay.json").exists()
