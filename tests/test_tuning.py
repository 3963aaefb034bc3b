"""The tuner (pybench.campaign.tuning): its cost on hand-made runs, the Pareto front
against a brute-force reference, search spaces that only ever give controller files
the real loop accepts, the warm start at the shipped gains, the finalists' validation
rule, and a smoke-sized study on Ray that writes every trial, validates its finalists
on runs checked one by one against the engine, and resumes exactly."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from pybench.campaign.tuning import (DISQUALIFIED, HARD_POOL, SPACES, VALIDATION_FIRST_DRAW, apply_values, choose,
                                     cost, delay_load_s, finalists, front_basis, hardest_draws, pareto_front,
                                     set_values, shipped_params, tune, validation_rounds, values_of)
from pybench.scenario import LAWS, load_scenario

GOOD = {"outcome": "ok", "max_dynamic_error_mm": 0.7, "mean_static_error_mm": 0.2, "chatter_hf_rms_v": 0.1}


def runs_with(dyn, static, hf):
    return [{**GOOD, "max_dynamic_error_mm": d, "mean_static_error_mm": s, "chatter_hf_rms_v": h}
            for d, s, h in zip(dyn, static, hf)]


def test_the_cost_is_the_documented_sum_of_p95s():
    dyn = np.linspace(0.5, 2.4, 20)  # p95 of 20 evenly spaced values: linear interpolation
    static, hf = np.linspace(0.0, 0.19, 20), np.linspace(0.1, 1.05, 20)
    score = cost(runs_with(dyn, static, hf))
    p95 = lambda lo, hi: lo + 0.95 * (hi - lo)  # noqa: E731 - np.percentile's linear rule on a uniform grid
    assert score["qualified"] and score["losses"] == 0
    assert score["p95_dynamic_mm"] == pytest.approx(p95(0.5, 2.4))
    assert score["cost"] == pytest.approx(p95(0.5, 2.4) + 2 * p95(0.0, 0.19) + 2 * p95(0.1, 1.05))


def test_one_loss_of_loop_or_error_in_the_set_disqualifies():
    runs = runs_with([0.5] * 16, [0.0] * 16, [0.1] * 16)
    lost = cost(runs + [{**GOOD, "outcome": "loss_of_loop", "max_dynamic_error_mm": 40.0}])
    assert not lost["qualified"] and lost["losses"] == 1
    assert lost["p95_dynamic_mm"] == pytest.approx(0.5 + 0.2 * (40.0 - 0.5))  # index 15.2 of 17 sorted values
    assert lost["cost"] == pytest.approx(DISQUALIFIED + 10 + 0.5 / 10)
    errored = cost(runs + [{"outcome": "error", "error": "RunError"}])
    assert not errored["qualified"] and errored["errors"] == 1 and errored["p95_dynamic_mm"] == math.inf
    # Worse losses score worse, so TPE learns the direction.
    many = cost([{**GOOD, "outcome": "loss_of_loop", "max_dynamic_error_mm": 80.0}] * 17)
    assert many["cost"] > lost["cost"] > cost(runs)["cost"]


def test_a_law_without_a_qualified_trial_draws_its_front_from_the_least_losing_ones():
    def trial(n, losses, dyn):
        runs = [{**GOOD, "outcome": "loss_of_loop" if i < losses else "ok", "max_dynamic_error_mm": dyn}
                for i in range(17)]
        return {"trial": n, "runs": runs, **cost(runs)}

    rows = [trial(0, 5, 20.0), trial(1, 2, 30.0), trial(2, 2, 12.0), trial(3, 9, 11.0)]
    basis, how = front_basis(rows)
    assert [r["trial"] for r in basis] == [1, 2] and "fewest losses of loop (2 of 17 runs)" in how
    rows.append(trial(4, 0, 3.0))
    basis, how = front_basis(rows)
    assert [r["trial"] for r in basis] == [4] and how == "qualified trials"


def _row(n, set_cost, qualified=True, validation=None):
    row = {"trial": n, "cost": set_cost, "qualified": qualified}
    if validation is not None:
        losses, v_cost = validation
        row["validation"] = {"qualified": losses == 0, "losses": losses, "errors": 0, "cost": v_cost}
    return row


def test_finalists_are_the_best_qualified_trials_by_the_set_cost():
    rows = [_row(0, 9.0), _row(1, 5.0, qualified=False), _row(2, 7.0), _row(3, 6.0), _row(4, 7.0)]
    assert [r["trial"] for r in finalists(rows, 3)] == [3, 2, 4]  # a tie goes to the earlier trial
    assert [r["trial"] for r in finalists(rows, 10)] == [3, 2, 4, 0] and finalists(rows, 0) == []


def test_the_choice_is_the_held_finalist_with_the_lowest_validation_cost():
    # Without validation: the lowest set J among the qualified trials.
    assert choose([_row(0, 9.0), _row(1, 5.0, qualified=False), _row(2, 7.0)]) == (_row(2, 7.0), None)
    assert choose([_row(0, 1e3, qualified=False)]) == (None, None)
    # The set's best lost a validation draw: out, although its validation J is the lowest.
    rows = [_row(0, 6.0, validation=(1, 5.0)), _row(1, 6.5, validation=(0, 7.5)), _row(2, 7.0, validation=(0, 7.2)),
            _row(3, 8.0)]
    chosen, validated = choose(rows)
    assert chosen["trial"] == 2 and validated is True
    # No finalist held: the fewest validation losses, then the lowest set J, flagged.
    rows = [_row(0, 6.0, validation=(3, 1e3)), _row(1, 6.5, validation=(1, 1e3)), _row(2, 6.2, validation=(1, 1e3))]
    chosen, validated = choose(rows)
    assert chosen["trial"] == 2 and validated is False


def test_validation_goes_down_the_ranking_a_round_at_a_time_until_a_finalist_holds():
    # Trials 0-9 by set J 1.0 ... 10.0 (9 is not qualified); the ones in `holds` hold the draws.
    def study(holds):
        rows = [_row(n, 1.0 + n, qualified=n != 9) for n in range(10)]
        batches = []

        def validate(batch):
            batches.append([r["trial"] for r in batch])
            for r in batch:
                r.setdefault("validation", {"qualified": r["trial"] in holds, "losses": int(r["trial"] not in holds),
                                            "errors": 0, "cost": 20.0 - r["trial"]})
        return rows, batches, validate

    rows, batches, validate = study(holds={1, 4})
    assert validation_rounds(rows, 3, 8, validate) == 1 and batches == [[0, 1, 2]]  # trial 0 ranks first already
    assert choose(rows) == (rows[1], True)
    rows, batches, validate = study(holds={4, 5, 7})
    assert validation_rounds(rows, 3, 8, validate) == 2 and batches == [[0, 1, 2], [3, 4, 5]]
    assert choose(rows)[0]["trial"] == 5, "the held finalist with the lowest validation J, not set J"
    # The cap: no round beyond `rounds`, and the choice is then flagged.
    rows, batches, validate = study(holds={7})
    assert validation_rounds(rows, 3, 2, validate) == 2 and batches == [[0, 1, 2], [3, 4, 5]]
    assert choose(rows)[1] is False
    # The qualified trials run out: the last round is short, and nothing more is asked.
    rows, batches, validate = study(holds=set())
    assert validation_rounds(rows, 4, 8, validate) == 3 and batches == [[0, 1, 2, 3], [4, 5, 6, 7], [8]]
    assert validation_rounds(rows, 0, 8, validate) == 0 and len(batches) == 3
    # The incumbent (the shipped gains, trial 0 by default) runs in the first round wherever it
    # ranks, and holding does not end the rounds: only a trial there on its set J does.
    rows, batches, validate = study(holds={7, 8})
    assert validation_rounds(rows, 3, 8, validate, incumbent=8) == 3
    assert batches == [[0, 1, 2, 8], [3, 4, 5], [6, 7, 8]]  # validate() keeps 8's first validation
    assert choose(rows)[0]["trial"] == 8, "validation J 12 against the challenger 7's 13"
    rows, batches, validate = study(holds={8})
    assert validation_rounds(rows, 3, 2, validate, incumbent=8) == 2 and choose(rows) == (rows[8], True)
    rows, batches, validate = study(holds={9})
    assert validation_rounds(rows, 3, 1, validate, incumbent=9) == 1 and batches == [[0, 1, 2]], "9 did not qualify"


def test_the_pareto_front_is_the_non_dominated_set():
    rng = random.Random(4)
    points = [(rng.uniform(0, 10), rng.uniform(0, 10)) for _ in range(300)] + [(1.0, 5.0), (1.0, 5.0)]
    front = set(pareto_front(points))

    def dominated(i):
        return any(q[0] <= points[i][0] and q[1] <= points[i][1] and q != points[i] for q in points)

    reference = {i for i in range(len(points)) if not dominated(i)}
    # Ties: one of two equal points is kept.
    assert {points[i] for i in front} == {points[i] for i in reference}
    assert len(front) == len({points[i] for i in reference})


@pytest.mark.parametrize("law", LAWS)
def test_every_point_of_a_space_gives_a_file_the_real_loop_accepts(law, repo_dir, build_dir):
    from pybench.campaign.inproc import load_bindings

    bindings = load_bindings()
    base = (repo_dir / "config" / "reference_controller.toml").read_text()
    rng = np.random.default_rng(7)
    space = SPACES[law]
    numeric = {k: v for k, v in space.items() if v[0] != "choice"}
    choices = {k: v[1] for k, v in space.items() if v[0] == "choice"}
    corners = [{**{k: (lo if (i >> j) & 1 else hi) for j, (k, (lo, hi, _)) in enumerate(numeric.items())},
                **{k: options[i % len(options)] for k, options in choices.items()}}
               for i in (0, (1 << len(numeric)) - 1)]
    randoms = [{**{k: float(np.exp(rng.uniform(np.log(lo), np.log(hi))) if log else rng.uniform(lo, hi))
                   for k, (lo, hi, log) in numeric.items()},
                **{k: options[int(rng.integers(len(options)))] for k, options in choices.items()}}
               for _ in range(40)]
    for point in corners + randoms:
        text = apply_values(base, values_of(law, point))
        bindings.ControlLoop.from_toml(text, "candidate", law=law)  # raises ConfigError naming the key


@pytest.mark.parametrize("law", LAWS)
def test_the_warm_start_is_the_shipped_gain_set(law, repo_dir):
    import tomllib

    from pybench.campaign.tuning import TABLES

    text = (repo_dir / "config" / "reference_controller.toml").read_text()
    table = TABLES[law]
    shipped = tomllib.loads(text)[table]
    again = values_of(law, shipped_params(law, text))[table]
    for key, value in again.items():
        if isinstance(value, str):
            assert value == shipped[key], key
        elif key in ("theta_min",) or (law == "amsmc" and key in ("c_bound", "theta_bound")):
            continue  # built by values_of from the other keys (AMSMC's c_bound = 2 c_max), not read back
        else:  # exact: a study's trial 0 is the file
            assert np.allclose(value, shipped[key], rtol=1e-12), key


def test_the_delay_load_is_the_dead_time_times_the_model_over_the_rig_mass(repo_dir):
    import tomllib

    from pybench.campaign.campaigns import scenario_for

    base = repo_dir / "scenarios" / "paper_like.toml"
    reference = load_scenario(base)
    assert delay_load_s(reference) == 0.0, "the reference rig: no delay, no spool lag"
    model_kg = tomllib.loads(reference.controller_path.read_text())["model"]["mass_kg"]
    light_late = scenario_for(base, {"rig.mechanics.mass_kg": model_kg / 2, "rig.valve.spool_lag_enabled": True,
                                     "rig.valve.spool_lag_s": 0.003, "sensors.delay_samples": 2}, "amsmc", 1, None)
    # 2 samples of 1 ms and 3 ms of spool lag, on a rig half the model's mass: 5 ms x 2.
    assert delay_load_s(light_late) == pytest.approx(0.010, rel=1e-12)
    # A lag that is switched off is not counted.
    off = scenario_for(base, {"rig.valve.spool_lag_enabled": False, "rig.valve.spool_lag_s": 0.004,
                              "sensors.delay_samples": 1}, "amsmc", 1, None)
    assert delay_load_s(off) == pytest.approx(0.001, rel=1e-12)


def test_the_hard_draws_are_the_pools_largest_delay_loads(repo_dir):
    from pybench.campaign.campaigns import load_campaign

    campaign = load_campaign(repo_dir / "campaigns" / "robustness.toml")
    pool = range(HARD_POOL.start, HARD_POOL.start + 40)
    # Independently of the scenario code: the load from the draw's own parameters
    # (the campaign draws every sensor's delay together, and enables the spool lag).
    by_draw = {}
    for d in pool:
        p = campaign.draw(d)
        by_draw[d] = (p["sensors.delay_samples"] * 1e-3 + p["rig.valve.spool_lag_s"]) * 17.0 / p["rig.mechanics.mass_kg"]
    hard = hardest_draws(campaign, 5, pool=pool)
    assert hard == sorted(hard) and len(set(hard)) == 5 and set(hard) <= set(pool)
    assert min(by_draw[d] for d in hard) >= max(by_draw[d] for d in pool if d not in hard)
    assert hardest_draws(campaign, 0, pool=pool) == []
    with pytest.raises(ValueError, match="--hard-draws 41: the pool 1500-1539 has only 40 draws"):
        hardest_draws(campaign, 41, pool=pool)
    # The pool lies between the set's draws and the validation's.
    assert 1048 <= HARD_POOL.start and HARD_POOL.stop <= VALIDATION_FIRST_DRAW


def test_set_values_keeps_comments_and_appends_missing_keys():
    text = "[a]\nx = 1.0   # note\n\n[b]\ny = 2.0\n"
    out = set_values(text, "a", {"x": 3.0, "z": [1, 2], "mode": "damped", "on": True})
    assert out.startswith("[a]\nx = 3.0   # note\n")
    assert 'z = [1.0, 2.0]\nmode = "damped"\non = true\n' in out and out.endswith("[b]\ny = 2.0\n")


@pytest.fixture(scope="module")
def ray_session(build_dir):
    pytest.importorskip("ray")
    from pybench.campaign.campaigns import start_local_ray
    import ray

    start_local_ray(2)
    yield
    ray.shutdown()


def test_a_smoke_study_scores_every_trial_over_the_set_and_writes_them(ray_session, repo_dir, tmp_path):
    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml", duration_s=3.0)
    seen = []
    smoke = repo_dir / "campaigns" / "smoke.toml"
    summary = tune(scenario, tmp_path, laws=("super-twisting",), trials=3, set_size=2, robustness=smoke,
                   progress=False, on_trial=seen.append, finalists_k=2, validation_draws=3)
    lines = [json.loads(line) for line in (tmp_path / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in lines] == [0, 1, 2] == [r["trial"] for r in seen]
    assert all(len(r["runs"]) == 3 for r in lines), "the nominal run and 2 draws"
    assert [r["member"] for r in lines[0]["runs"]] == ["nominal", "draw 1000", "draw 1001"]
    # Trial 0 is the shipped gain set, and its score is the cost of its own runs.
    import tomllib

    shipped = tomllib.loads(scenario.controller_path.read_text())["super_twisting"]
    assert lines[0]["values"]["super_twisting"]["lambda"] == pytest.approx(shipped["lambda"], rel=1e-12)
    for r in lines:
        assert r["cost"] == pytest.approx(cost(r["runs"])["cost"])
    written = json.loads((tmp_path / "tuning.json").read_text())
    assert len(written["all"]["super-twisting"]) == 3 and len(written["set"]) == 3
    assert (tmp_path / "pareto.json").exists() and (tmp_path / "pareto.png").exists()
    # The finalists: the 2 best qualified trials and trial 0, then 2 more a round until one
    # held, each over the 3 validation draws (replayed here through the rule with the
    # recorded outcomes); every validation run is the engine's own run of that draw with
    # that trial's file.
    validations = [json.loads(line) for line in (tmp_path / "validation.jsonl").read_text().splitlines()]
    recorded, asked = {v["trial"]: v["validation"] for v in validations}, []

    def replay(batch):
        for r in batch:
            if "validation" not in r:
                asked.append(r["trial"])
                r["validation"] = recorded[r["trial"]]

    validation_rounds([dict(r) for r in lines], 2, 8, replay)
    assert [v["trial"] for v in validations] == asked and set(asked) >= {r["trial"] for r in finalists(lines, 2)}
    from pybench.campaign.campaigns import load_campaign, run_member

    campaign = load_campaign(smoke)
    for v in validations:
        runs = v["validation"]["runs"]
        assert [r["member"] for r in runs] == [f"draw {VALIDATION_FIRST_DRAW + i}" for i in range(3)]
        text = apply_values(scenario.controller_path.read_text(), lines[v["trial"]]["values"])
        for i, r in enumerate(runs):
            if r["outcome"] == "skipped":
                continue
            own = run_member(campaign.scenario(VALIDATION_FIRST_DRAW + i, "super-twisting"), campaign.outcome, text)
            assert r["outcome"] == own["outcome"]
            assert r["max_dynamic_error_mm"] == pytest.approx(own["max_dynamic_error_mm"], rel=1e-9)
        assert v["validation"]["cost"] == pytest.approx(cost(runs)["cost"])
    if summary["best"]:
        best = summary["best"]["super-twisting"]
        by_trial = {v["trial"]: v["validation"] for v in validations}
        chosen, validated = choose([{**r, **({"validation": by_trial[r["trial"]]} if r["trial"] in by_trial else {})}
                                    for r in lines])
        assert best["trial"] == chosen["trial"] and best["validated"] is validated
        assert (tmp_path / "super-twisting.toml").exists()
        front = json.loads((tmp_path / "pareto.json").read_text())["fronts"]["super-twisting"]
        assert front and all(math.isfinite(f["p95_dynamic_mm"]) for f in front)

    # --resume: the 3 recorded trials are replayed, not run; the study goes on to a 4th
    # exactly as one that never stopped would (checked against a fresh 4-trial study).
    before = (tmp_path / "trials.jsonl").read_text()
    tune(scenario, tmp_path, laws=("super-twisting",), trials=4, set_size=2, robustness=smoke, progress=False,
         finalists_k=2, validation_draws=3, resume=True)
    after = (tmp_path / "trials.jsonl").read_text()
    assert after.startswith(before) and len(after.splitlines()) == 4
    fresh = tmp_path / "fresh"
    tune(scenario, fresh, laws=("super-twisting",), trials=4, set_size=2, robustness=smoke, progress=False,
         finalists_k=2, validation_draws=3)
    resumed, straight = (json.loads((d / "tuning.json").read_text()) for d in (tmp_path, fresh))
    assert [r["params"] for r in resumed["all"]["super-twisting"]] == \
        [r["params"] for r in straight["all"]["super-twisting"]]
    # the documentation's record holds no wall time, so the resumed and the straight study's match
    from pybench.campaign.tuning import tuning_record

    records = [tuning_record(x, "cmd") for x in (resumed, straight)]
    assert records[0] == records[1]
    law = records[0]["laws"]["super-twisting"]
    assert law["trials"] == 4 and law["qualified"] == resumed["qualified"]["super-twisting"]
    assert law["finalists_validated"] == sum("validation" in r for r in resumed["all"]["super-twisting"])
    if law["chosen"] is not None:
        assert law["chosen"]["trial"] == resumed["best"]["super-twisting"]["trial"]
    for best in (resumed["best"], straight["best"]):  # the one figure that is a wall time
        best["super-twisting"].get("validation", {}).pop("wall_s", None)
    assert resumed["best"] == straight["best"]


def test_a_resumed_study_that_diverges_from_its_record_is_refused(ray_session, repo_dir, tmp_path):
    from pybench.campaign.campaigns import CampaignError

    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml", duration_s=1.0)
    smoke = repo_dir / "campaigns" / "smoke.toml"
    tune(scenario, tmp_path, laws=("smc",), trials=1, set_size=0, robustness=smoke, progress=False, finalists_k=0)
    row = json.loads((tmp_path / "trials.jsonl").read_text())
    row["params"]["eta"] = row["params"]["eta"] * 2.0
    (tmp_path / "trials.jsonl").write_text(json.dumps(row) + "\n")
    with pytest.raises(CampaignError, match=r"smc trial 0 was recorded with .*cannot be resumed"):
        tune(scenario, tmp_path, laws=("smc",), trials=2, set_size=0, robustness=smoke, progress=False,
             finalists_k=0, resume=True)


def test_the_hard_draws_join_the_set_and_a_resume_over_another_set_is_refused(ray_session, repo_dir, tmp_path):
    from pybench.campaign.campaigns import CampaignError, load_campaign

    scenario = load_scenario(repo_dir / "scenarios" / "paper_like.toml", duration_s=1.0)
    smoke = repo_dir / "campaigns" / "smoke.toml"
    tune(scenario, tmp_path, laws=("smc",), trials=1, set_size=1, robustness=smoke, progress=False, finalists_k=0,
         hard_draws=2)
    row = json.loads((tmp_path / "trials.jsonl").read_text())
    hard = hardest_draws(load_campaign(smoke), 2)
    assert [r["member"] for r in row["runs"]] == ["nominal", "draw 1000"] + [f"hard draw {d}" for d in hard]
    written = json.loads((tmp_path / "tuning.json").read_text())["set"]
    assert [m["label"] for m in written] == [r["member"] for r in row["runs"]]
    # tuning.json gives each member's load; the smoke rig has no spool lag, so it is the
    # sensor delay alone, times the 17 kg model over the drawn mass.
    for m in written[1:]:
        assert m["delay_load_ms"] == pytest.approx(m["sensors.delay_samples"] * 17.0 / m["rig.mechanics.mass_kg"],
                                                   rel=1e-12)
    with pytest.raises(CampaignError, match=r"smc trial 0 was run over 4 members, not this set's 2"):
        tune(scenario, tmp_path, laws=("smc",), trials=2, set_size=1, robustness=smoke, progress=False,
             finalists_k=0, resume=True)


@pytest.mark.parametrize("flags, named", [(["--finalists", "-1"], "--finalists must be >= 0"),
                                          (["--validation-draws", "0"], "--validation-draws >= 1, got 5 and 0"),
                                          (["--set-size", "1001"], "--set-size 1001 would reach the validation draws"),
                                          (["--finalist-rounds", "0"], "--finalist-rounds must be >= 1, got 0"),
                                          (["--hard-draws", "-1"], "--set-size and --hard-draws >= 0, got 200, 48 and -1"),
                                          (["--set-size", "600", "--hard-draws", "4"],
                                           "--set-size 600 would reach the hard draws' pool (from 1500)")])
def test_the_command_refuses_a_bad_validation_before_it_starts(flags, named, repo_dir, tmp_path, capsys):
    from pybench.cli import main

    out = tmp_path / "out"
    assert main(["tune", str(repo_dir / "scenarios" / "paper_like.toml"), "--out", str(out), "--no-progress",
                 *flags]) == 2
    assert named in capsys.readouterr().err
    assert not (out / "trials.jsonl").exists(), "refused before anything ran"
