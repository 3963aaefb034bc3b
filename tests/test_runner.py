"""The runner's repeat of a lockstep run whose log came back incomplete (pybench.hil.runner).

The logger losing a burst is a rare event on a shared machine and cannot be
provoked on demand, so the completeness check is made to report a loss on the
first attempt; everything else is real (logger, controller, plant, log files).
"""

from __future__ import annotations

import dataclasses
import json

import pytest

import pybench.hil.logs
from pybench.hil.logs import read_log
from pybench.hil.runner import LOCKSTEP_LOG_ATTEMPTS, run_scenario
from pybench.scenario import load_scenario


def _scenario(write_scenario, mode):
    """The short scenario, cut to 1 s, in ``mode``."""
    return load_scenario(write_scenario(replace=("duration_s = 2.0", f'duration_s = 1.0\nmode = "{mode}"'),
                                        name=f"{mode}.toml"))


@pytest.fixture
def loses_first_attempts(monkeypatch):
    """check_complete reports a loss (an orphan command) for its first ``calls["lose"]`` calls, then the truth."""
    real = pybench.hil.logs.check_complete
    calls = {"n": 0, "lose": 1}

    def check(contents, prefix=None, unsent_sensor_seqs=()):
        calls["n"] += 1
        result = real(contents, prefix, unsent_sensor_seqs)
        if calls["n"] <= calls["lose"]:
            return dataclasses.replace(result, orphan_commands=(123456,))
        return result

    monkeypatch.setattr(pybench.hil.logs, "check_complete", check)
    return calls


def test_an_incomplete_lockstep_log_is_kept_and_the_run_repeated(tmp_path, write_scenario, build_dir,
                                                                 loses_first_attempts):
    out = tmp_path / "run"
    result = run_scenario(_scenario(write_scenario, "lockstep"), out, progress=False, figures=False, verbose=False)
    assert loses_first_attempts["n"] == 2
    assert result.complete and result.metrics["log_complete"]
    record = json.loads((out / "metrics.json").read_text())
    assert record["log_attempts"] == 2
    # Which configuration ran: the hash of the config_t the log holds, carried by every status.
    (config,) = read_log(out / "run.lcmlog").of_kind("config")
    assert record["config_sha256"] == record["config_sha256_final"] == config["sha256"]
    assert record["config_published"] and record["config_changes"] == 0
    assert len(record["incomplete_attempts"]) == 1 and "123456" in record["incomplete_attempts"][0]
    kept, final = read_log(out / "run.attempt1.lcmlog"), read_log(out / "run.lcmlog")
    assert kept.of_kind("command")["u_v"].tolist() == final.of_kind("command")["u_v"].tolist(), \
        "the repeat of a deterministic lockstep run commands the same voltages"


def test_the_repeats_are_bounded_and_the_last_loss_fails_the_run(tmp_path, write_scenario, build_dir,
                                                                 loses_first_attempts):
    loses_first_attempts["lose"] = LOCKSTEP_LOG_ATTEMPTS
    out = tmp_path / "run"
    result = run_scenario(_scenario(write_scenario, "lockstep"), out, progress=False, figures=False, verbose=False)
    assert loses_first_attempts["n"] == LOCKSTEP_LOG_ATTEMPTS
    assert not result.complete and not result.passed
    assert any("log incomplete" in f for f in result.failures)
    assert sorted(p.name for p in out.glob("run*.lcmlog")) == [
        *(f"run.attempt{i}.lcmlog" for i in range(1, LOCKSTEP_LOG_ATTEMPTS)), "run.lcmlog"]


def test_a_realtime_run_is_never_repeated(tmp_path, write_scenario, build_dir, loses_first_attempts):
    out = tmp_path / "run"
    result = run_scenario(_scenario(write_scenario, "realtime"), out, progress=False, figures=False, verbose=False)
    assert loses_first_attempts["n"] == 1
    assert not result.complete and not list(out.glob("run.attempt*.lcmlog"))
