"""Commissioning end to end on the virtual rig (``make commission-demo``).

1. The virtual rig (the true rig file) and ``amsmc-hwio`` on fresh ports;
   ``pybench commission``'s run (:func:`~pybench.commissioning.chain.run_commissioning`)
   through them in real time, each step logged. A run aborted by a lost link (the
   virtual rig, a Python process on a shared machine, answering late) is done again
   from the start, at most 3 times; ``aborted_attempts`` in the report says so.
2. ``identify --from-log``'s fit on those logs: the controller file
   ``DIR/commissioned_controller.toml`` (``config/reference_controller.toml``'s
   gains around the identified ``[model]`` block) and the rig file
   ``DIR/identified_rig.toml``; the validation report and figures.
3. The truth: today's ``identify`` on the true rig file gives the controller
   ``DIR/truth_controller.toml``; the identified polynomials and friction are
   compared with the true valve and friction.
4. The paper-like trajectory through the real-time chain (controller, driver,
   virtual rig, lcm-logger) with each controller, alternating, a fresh
   virtual rig each run; the medians of the dynamic error give
   ``tracking_ratio_vs_truth_model``. The same in lockstep (deterministic,
   the scenario runner) gives ``tracking_ratio_vs_truth_model_lockstep``.

``DIR/report.json`` holds every figure and every quality gate; the targets are
checked and printed (exit code 1 if one is missed, or a gate fails: one line each).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from pybench.commissioning.config import CommissioningConfig, load_commissioning
from pybench.commissioning.fit import Identification, errors_against
from pybench.commissioning.programme import is_limit_abort
from pybench.rig.identify import (default_input_grid_v, default_pressure_grid_pa, default_working_range_pa,
                                  identify_rig, render_model_block, splice_model_block)
from pybench.rig.rig_config import RigConfig, load_rig_config
from pybench.rig.valve import ServoValve

__all__ = ["TARGETS", "CommissioningAborted", "chain_dynamic_error_mm", "commission_on_virtual_rig",
           "commission_with_retries",
           "controller_text", "demo_command", "lockstep_dynamic_error_mm", "run_demo", "truth_comparison"]

REPO = Path(__file__).resolve().parents[2]
CONTROLLER_TEMPLATE = REPO / "config" / "reference_controller.toml"
STALL_S = 0.005  # s: a gap between samples this long is a stall of the chain (no sample reached the controller)
AFTER_STALL_S = 0.05  # s: not judged after a stall (see chain_dynamic_error_mm)
VIRTUAL_RIG_RESPONSE_TIMEOUT_S = 0.1  # s: the driver's Modbus time-out against the virtual rig (see below)
LOSS_OF_LOOP_MM = 10.0  # mm: a dynamic error above this is a loss of loop (as in the campaigns)
COMMISSION_ATTEMPTS = 3  # runs at most, when one is aborted by a lost link (see commission_with_retries)

#: the demo's targets: key -> bound
TARGETS = {
    "phi_error_vs_truth": 0.10,
    "psi_pos_error_vs_truth": 0.10,
    "psi_neg_error_vs_truth": 0.10,
    "coulomb_friction_relative_error": 0.15,
    "viscous_friction_relative_error": 0.15,
    "tracking_ratio_vs_truth_model": 1.2,
}


def truth_comparison(ident: Identification, truth: RigConfig) -> dict:
    """The identified polynomials against the true valve (today's metric, fractions) and the friction against the truth.

    ``data_polynomials_error_vs_truth``: the bins' own polynomials' (not shipped) largest branch error, beside.
    """
    valve = ServoValve.from_rig(truth)
    grid_p = default_pressure_grid_pa(default_working_range_pa(truth))
    e = errors_against(ident.model, valve.mass_flow, default_input_grid_v(truth), grid_p)
    d = errors_against(ident.data_model, valve.mass_flow, default_input_grid_v(truth), grid_p)
    m = truth.mechanics
    fr = ident.friction
    return {
        "phi_error_vs_truth": e.phi, "psi_pos_error_vs_truth": e.psi_pos, "psi_neg_error_vs_truth": e.psi_neg,
        "data_polynomials_error_vs_truth": max(d.phi, d.psi_pos, d.psi_neg),
        "coulomb_friction_n": fr.coulomb_friction_n, "viscous_friction_n_s_per_m": fr.viscous_friction_n_s_per_m,
        "coulomb_friction_truth_n": m.coulomb_friction_n,
        "viscous_friction_truth_n_s_per_m": m.viscous_friction_n_s_per_m,
        "stribeck_peak_ratio": fr.stribeck_peak_ratio, "stribeck_peak_ratio_truth": m.stribeck_peak_ratio,
        "stribeck_velocity_m_per_s": fr.stribeck_velocity_m_per_s,
        "stribeck_velocity_truth_m_per_s": m.stribeck_velocity_m_per_s,
        "coulomb_friction_relative_error": abs(fr.coulomb_friction_n / m.coulomb_friction_n - 1.0)
        if m.coulomb_friction_n > 0 else math.nan,
        "viscous_friction_relative_error": abs(fr.viscous_friction_n_s_per_m / m.viscous_friction_n_s_per_m - 1.0)
        if m.viscous_friction_n_s_per_m > 0 else math.nan,
    }


def controller_text(block: str) -> str:
    """``config/reference_controller.toml`` (its gains, loop and limits) with ``block`` as its model."""
    return splice_model_block(CONTROLLER_TEMPLATE.read_text(encoding="utf-8"), block)


def commission_on_virtual_rig(rig_file: Path, config: CommissioningConfig, out_dir: Path, logger: str = "amsmc-logger",
                              seed: int = 1, steps=("flow", "friction", "validation"), lockstep: bool = False,
                              caution: float = 1.0, io_config: Path | None = None):
    """The virtual rig and the driver on fresh ports, the commissioning run through them, all stopped after.

    On the wall clock by default, as on a rig; with ``lockstep`` the rig integrates a
    period per read and the driver waits for each sample's command (the tests: a
    loaded machine then slows the run down instead of delaying the bench's commands).
    """
    from pybench.commissioning.chain import run_commissioning
    from pybench.hil.hwio_chain import HwioProcess, VirtualRigProcess, free_tcp_port
    from pybench.hil.lcm_link import free_udpm_url

    port, url = free_tcp_port(), free_udpm_url()
    out_dir.mkdir(parents=True, exist_ok=True)
    io = io_config or hwio_config_for_virtual_rig(out_dir / "hwio.toml")
    with VirtualRigProcess(port, seed=seed, rig=rig_file, io=io, lockstep=lockstep):
        with HwioProcess(port, url, rt_priority=70, config=io, lockstep=lockstep):
            return run_commissioning(config, out_dir, url, steps=tuple(steps), logger=logger, rt_priority=65,
                                     caution=caution)


def hwio_config_for_virtual_rig(path: Path, response_timeout_s: float = VIRTUAL_RIG_RESPONSE_TIMEOUT_S) -> Path:
    """``config/hwio_virtual_rig.toml`` with a longer Modbus response time-out, written to ``path``.

    The virtual rig is a Python process on a shared machine, not an I/O module: now and
    then it answers a transaction late (20-40 ms with other work on both cores), which the
    driver's 20 ms time-out calls a lost link, and a lost link aborts a commissioning run,
    as it should on a rig. A run of a minute or more is then aborted by the machine's load
    rather than by anything on the rig, so the demo and the tests give the driver 100 ms.
    """
    from pybench.hil.hwio_chain import HWIO_CONFIG

    text, count = re.subn(r"(?m)^response_timeout_s\s*=\s*[0-9.eE+-]+", f"response_timeout_s = {response_timeout_s!r}",
                          HWIO_CONFIG.read_text(encoding="utf-8"))
    if count != 1:
        raise ValueError(f"{HWIO_CONFIG}: expected one response_timeout_s line, found {count}")
    path.write_text(text, encoding="utf-8")
    return path


def chain_dynamic_error_mm(contents, trajectory) -> tuple[float, dict]:
    """Max |e| of the dynamic stage from a real-time log, outside the 50 ms after each stall of the chain.

    A shared VM without a real-time kernel stalls the chain now and then; the
    bound is for the loop. (``tests/test_hwio_chain.py`` runs the chain in
    lockstep instead, where no stall can happen.)
    Returns the error and the run's metrics.
    """
    from pybench.analysis.metrics import metrics_from_log, run_arrays_from_log

    metrics = metrics_from_log(contents, trajectory).to_dict()
    run = run_arrays_from_log(contents, trajectory)
    run = run.select(run.tracking_mask)
    t = run.t_s
    stall_ends = t[1:][np.diff(t) > STALL_S]
    judged = np.ones(t.size, dtype=bool)
    for end in stall_ends:
        judged &= ~((t >= end) & (t <= end + AFTER_STALL_S))
    dynamic = judged & ~run.static_mask
    error = float(1e3 * np.max(np.abs(run.y_m[dynamic] - run.y_ref_m[dynamic]))) if dynamic.any() else math.nan
    metrics["stalls"] = int(stall_ends.size)
    return error, metrics


def track_on_chain(controller_file: Path, rig_file: Path, log_path: Path, seed: int = 1,
                   lockstep: bool = False) -> tuple[float, dict]:
    """The paper-like trajectory through the chain with ``controller_file``; see :func:`chain_dynamic_error_mm`.

    On the wall clock by default (the real-time chain, as on a rig); with ``lockstep``
    on simulation time (the virtual rig's ``--lockstep``, the driver's ``--clock
    lockstep``), where it runs until the trajectory's end in simulated time. The
    metrics get ``wall_s``, the wall time from the trajectory's acceptance to its end,
    and ``simulated_s``, the rig's time over the same span (nominally, on the wall clock).
    """
    from pybench.hil.hwio_chain import HwioProcess, VirtualRigProcess, free_tcp_port
    from pybench.hil.lcm_link import LockstepLink, free_udpm_url
    from pybench.hil.logs import read_log
    from pybench.hil.processes import ControllerProcess, ManagedProcess
    from pybench.hil.runner import RECV_BUF, lcm_logger_binary
    from pybench.trajectories import paper_like

    port, url = free_tcp_port(), free_udpm_url()
    log_path.unlink(missing_ok=True)
    procs = []
    try:
        logger = ManagedProcess([str(lcm_logger_binary()), f"--lcm-url={url}&recv_buf_size={RECV_BUF}", "--quiet",
                                 str(log_path)], fifo_priority=10).start()
        procs.append(logger)
        procs.append(VirtualRigProcess(port, seed=seed, rig=rig_file, lockstep=lockstep).start())
        controller = ControllerProcess(controller_file, url, ["--watchdog-timeout", "0.2", "--no-mlock"],
                                       realtime=True).start()
        procs.append(controller)
        hwio = HwioProcess(port, url, rt_priority=70, lockstep=lockstep).start()
        procs.append(hwio)
        link = LockstepLink(url)
        try:
            types = link.types
            link.pump_until(lambda: len(link.statuses) > 50, 10, "the controller to see samples from the driver")
            link.request(types.request_t.ENABLE)
            link.pump_until(lambda: link.statuses[-1].state == types.status_t.RUNNING, 5, "RUNNING")
            trajectory = paper_like(start_m=link.statuses[-1].reference[0])
            link.send_trajectory(trajectory.as_tuples())
            link.pump_until(lambda: link.statuses[-1].trajectory_seq == 1, 5, "the trajectory to be accepted")
            started = time.monotonic()
            if lockstep:
                end_us = link.statuses[-1].utime + int(1e6 * (trajectory.duration_s + 0.5))
                link.pump_until(lambda: link.statuses[-1].utime >= end_us, 20 * trajectory.duration_s,
                                "the trajectory's end in simulated time")
            else:
                link.pump(trajectory.duration_s + 0.5)
            wall_s = time.monotonic() - started
        finally:
            link.close()
        hwio.stop()
        controller.stop()
        time.sleep(0.2)
    finally:
        for proc in reversed(procs):
            proc.stop()
    error, metrics = chain_dynamic_error_mm(read_log(log_path), trajectory)
    metrics["wall_s"] = wall_s
    metrics["simulated_s"] = trajectory.duration_s + 0.5
    return error, metrics


def lockstep_dynamic_error_mm(controller_file: Path, rig_file: Path, out_dir: Path) -> float:
    """The paper-like scenario in lockstep (the scenario runner: real processes, deterministic) with these files."""
    from pybench.hil.runner import run_scenario
    from pybench.scenario import load_scenario

    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = out_dir / "scenario.toml"
    scenario.write_text(
        f'name = "{out_dir.name}"\nseed = 1\nmode = "lockstep"\nenable_at_s = 0.002\nduration_s = 10.0\n'
        f'[rig]\nfile = "{Path(rig_file).resolve()}"\n[controller]\nfile = "{Path(controller_file).resolve()}"\n'
        '[trajectory]\nkind = "paper_like"\nstart_s = 0.5\n')
    result = run_scenario(load_scenario(scenario), out_dir, progress=False, figures=False)
    return float(result.metrics["max_dynamic_error_mm"])


def commission_with_retries(rig_file: Path, config: CommissioningConfig, out: Path, logger: str = "amsmc-logger",
                            attempts: int = COMMISSION_ATTEMPTS, lockstep: bool = False):
    """:func:`commission_on_virtual_rig`, done again from the start when a run is aborted by a lost
    link or by a limit (at most ``attempts`` runs); returns (the run, the aborted attempts).

    A lost link on this shared machine is the virtual rig answering late, not the rig; a
    limit abort (the programme stopped before a breach, or at one) is retried where that
    is safe (the bench stopped the motion and the carriage is held at the safe voltage),
    with the programme's speeds and loop halved (``caution``). Each aborted run's logs are
    kept aside in ``out/aborted_attempt<k>``. Any other abort, or one on the last attempt,
    raises :class:`CommissioningAborted`, whose message is one line.
    """
    aborted_attempts = []
    caution = 1.0
    for attempt in range(1, attempts + 1):
        result = commission_on_virtual_rig(rig_file, config, out, logger, lockstep=lockstep, caution=caution)
        if not result.aborted:
            return result, aborted_attempts
        kept = out / f"aborted_attempt{attempt}"
        kept.mkdir(exist_ok=True)
        for log in result.logs:
            Path(log).rename(kept / Path(log).name)
        aborted_attempts.append({"attempt": attempt, "reason": result.abort_reason, "logs": str(kept),
                                 "caution": caution})
        print(f"commission-demo: attempt {attempt} aborted ({result.abort_reason}); logs kept in {kept}",
              file=sys.stderr, flush=True)
        if is_limit_abort(result.abort_reason):
            caution *= 0.5
        elif not result.abort_reason.startswith("lost link"):
            break
    raise CommissioningAborted(f"the commissioning run aborted after {len(aborted_attempts)} attempt(s): "
                               f"{result.abort_reason}")


class CommissioningAborted(RuntimeError):
    """A commissioning run that could not be completed; the message is one line to act on."""


def run_demo(rig_file: Path, commissioning_file: Path, out_dir: Path, tracking_runs: int = 3,
             logger: str = "amsmc-logger", config: CommissioningConfig | None = None,
             chain_tracking: bool = True, lockstep: bool = False) -> dict:
    """Steps 1-4 of the module docstring; returns (and writes) ``DIR/report.json``.

    ``lockstep`` runs the commissioning through the chain in lockstep (see
    :func:`commission_on_virtual_rig`); the tracking through the chain stays real time.
    The identification passes ``identify``'s quality gates or the demo stops there
    (the report says which failed, ``targets`` has ``gates`` unmet).
    """
    from pybench.commissioning.fit import load_step_logs, rig_toml
    from pybench.commissioning.gates import assess
    from pybench.commissioning.report import plot_identification

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = config or load_commissioning(commissioning_file)
    truth = load_rig_config(rig_file)
    started = time.monotonic()
    result, aborted_attempts = commission_with_retries(Path(rig_file), config, out, logger, lockstep=lockstep)
    commission_s = time.monotonic() - started
    steps = load_step_logs(result.logs)
    verdict = assess(steps, out)
    ident = verdict.ident
    from pybench.commissioning.fit import _provenance
    from pybench.rig.identify import StaticCharacteristics

    measured = StaticCharacteristics(np.unique(ident.flow.u_v), np.unique(ident.flow.p_pa), np.zeros((1, 1)))
    commissioned = out / "commissioned_controller.toml"
    commissioned.write_text(controller_text(render_model_block(ident.rig, ident.model, measured,
                                                               provenance=_provenance(ident))))
    (out / "identified_rig.toml").write_text(rig_toml(ident.rig, "Identified by pybench commission-demo."))
    truth_model, truth_measured = identify_rig(truth)
    truth_controller = out / "truth_controller.toml"
    truth_controller.write_text(controller_text(render_model_block(truth, truth_model, truth_measured)))

    report = {"rig_file": str(rig_file), "commissioning_file": str(commissioning_file), "commission_wall_s": commission_s,
              "logs": list(result.logs), "aborted_attempts": aborted_attempts,
              "logs_complete": all(bool(s.log_complete) for s in result.steps)}
    report.update(verdict.report())
    report.update(truth_comparison(ident, truth))
    plot_identification(ident, out, ServoValve.from_rig(truth).mass_flow, _true_friction(truth))
    if not verdict.passed:
        report["targets"] = {"gates": {"bound": "all pass", "value": [g.name for g in verdict.failed], "met": False}}
        (out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
        return report

    lock_c = lockstep_dynamic_error_mm(commissioned, rig_file, out / "lockstep_commissioned")
    lock_t = lockstep_dynamic_error_mm(truth_controller, rig_file, out / "lockstep_truth")
    report.update({"lockstep_dynamic_error_commissioned_mm": lock_c, "lockstep_dynamic_error_truth_mm": lock_t,
                   "tracking_ratio_vs_truth_model_lockstep": lock_c / lock_t})
    if chain_tracking:
        errors: dict[str, list[float]] = {"commissioned": [], "truth": []}
        for k in range(tracking_runs):
            for label, path in (("commissioned", commissioned), ("truth", truth_controller)):
                error, metrics = track_on_chain(path, Path(rig_file), out / f"track_{label}_{k + 1}.lcmlog", seed=k + 1)
                errors[label].append(error)
                print(f"commission-demo: paper-like through the chain, {label} model, run {k + 1}: "
                      f"{error:.3f} mm dynamic (stalls {metrics['stalls']}, faults {metrics['faults']})", flush=True)
        med_c, med_t = statistics.median(errors["commissioned"]), statistics.median(errors["truth"])
        losses = {label: sum(e > LOSS_OF_LOOP_MM for e in errs) for label, errs in errors.items()}
        report.update({"chain_dynamic_errors_commissioned_mm": errors["commissioned"],
                       "chain_dynamic_errors_truth_mm": errors["truth"],
                       "chain_losses_of_loop_commissioned": losses["commissioned"],
                       "chain_losses_of_loop_truth": losses["truth"],
                       "tracking_ratio_vs_truth_model": med_c / med_t})
        if any(losses.values()):
            # The ratio of medians is then about the gains, not the model: say so.
            print(f"commission-demo: WARNING: runs above {LOSS_OF_LOOP_MM:g} mm (a loss of loop, the campaigns' "
                  f"rule): commissioned {losses['commissioned']}, truth {losses['truth']} of {tracking_runs}; the "
                  "controller's gains, tuned on the reference rig, do not hold this rig through the real-time "
                  "chain with either model, and tracking_ratio_vs_truth_model says little (see the lockstep ratio)",
                  file=sys.stderr, flush=True)
    else:
        report["tracking_ratio_vs_truth_model"] = report["tracking_ratio_vs_truth_model_lockstep"]
        report["tracking_ratio_source"] = "lockstep"
    report["targets"] = {key: {"bound": bound, "value": report.get(key), "met": bool(report.get(key, math.inf) <= bound)}
                         for key, bound in TARGETS.items()}
    report["targets"]["gates"] = {"bound": "all pass", "value": [], "met": True}
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    return report


def _true_friction(rig: RigConfig):
    m = rig.mechanics

    def force(v):
        v = np.asarray(v, float)
        level = m.coulomb_friction_n + (m.stribeck_peak_ratio - 1.0) * m.coulomb_friction_n * \
            np.exp(-(v / m.stribeck_velocity_m_per_s) ** 2)
        return level * np.tanh(v / m.coulomb_smoothing_m_per_s) + m.viscous_friction_n_s_per_m * v

    return force


def demo_command(args: argparse.Namespace) -> int:
    from pybench.commissioning.gates import FitRefused

    try:
        report = run_demo(Path(args.rig), Path(args.commissioning), Path(args.out), args.tracking_runs, args.logger)
    except CommissioningAborted as error:
        print(f"commission-demo: {error}", file=sys.stderr)
        return 1
    except FitRefused as error:  # no steady cruise, a branch without bins: nothing to gate
        print(f"commission-demo: the identification refused the data: {error}", file=sys.stderr)
        return 1
    if not report["targets"]["gates"]["met"]:
        for gate in report["gates"]:
            if not gate["passed"]:
                print(f"commission-demo: GATE FAILED {gate['name']}: {gate['message']}", file=sys.stderr)
        print(f"commission-demo: the identification failed its quality gates; report in "
              f"{Path(args.out) / 'report.json'}", file=sys.stderr)
        return 1
    keys = ("phi_error_vs_truth", "psi_pos_error_vs_truth", "psi_neg_error_vs_truth", "coulomb_friction_n",
            "coulomb_friction_truth_n", "viscous_friction_n_s_per_m", "viscous_friction_truth_n_s_per_m",
            "validation_nrmse_position", "validation_nrmse_force", "validation_nrmse_pressure",
            "tracking_ratio_vs_truth_model",
            "tracking_ratio_vs_truth_model_lockstep")
    for key in keys:
        print(f"commission-demo: {key} = {report[key]:.4g}")
    missed = [k for k, t in report["targets"].items() if not t["met"]]
    print(f"commission-demo: report in {Path(args.out) / 'report.json'}; targets "
          + ("all met" if not missed else f"MISSED: {', '.join(missed)}"))
    return 1 if missed else 0
