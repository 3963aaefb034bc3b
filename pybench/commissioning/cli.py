"""Command-line entry points of commissioning: ``pybench commission``, ``pybench identify --from-log``
and ``pybench commission-demo`` (the argument definitions live here so that :mod:`pybench.cli`
only wires them)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["add_commission_arguments", "add_demo_arguments", "commission_command", "identify_from_logs_command"]


def add_commission_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("commissioning", help="commissioning file: geometry, limits, programme "
                                         "(e.g. config/commissioning/reference_rig.toml)")
    p.add_argument("--out", required=True, help="directory for <step>.lcmlog and commission.json")
    p.add_argument("--lcm-url", required=True, help="the driver's LCM URL (amsmc-hwio --lcm-url)")
    p.add_argument("--channel-prefix", default="", help="the driver's channel prefix")
    p.add_argument("--steps", nargs="+", default=["flow", "friction", "validation"],
                   choices=["flow", "friction", "validation"], help="steps to run, in this order (default: all)")
    p.add_argument("--logger", choices=["lcm-logger", "amsmc-logger"], default="amsmc-logger",
                   help="the logger of each step: amsmc-logger (default; lcm-logger's format, a deep queue) or "
                        "lcm-logger, which drops bursts on a loaded machine (docs/user-guide/scenarios.md)")
    p.add_argument("--link-timeout", type=float, default=0.2, metavar="S",
                   help="abort when no sample comes for this long (default 0.2 s)")
    p.add_argument("--safe-voltage", type=float, default=0.0, metavar="V",
                   help="what the bench sends on an abort (default 0 V; the driver's own is in its config)")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="SCHED_FIFO priority of the bench loop (0: none; on a rig, below the driver's)")
    p.add_argument("--key-file", help="the driver's shared key (pybench keygen): sign every command and record, use "
                                      "only signed samples; required on a URL that leaves this host")


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="config/reference_rig.toml", help="the virtual rig's (true) rig file")
    p.add_argument("--commissioning", default="config/commissioning/reference_rig.toml",
                   help="the commissioning file (the geometry a user would measure on that rig)")
    p.add_argument("--out", required=True, help="directory for the logs, the files and report.json")
    p.add_argument("--tracking-runs", type=int, default=3,
                   help="real-time paper-like runs per controller (alternating); medians are compared (default 3)")
    p.add_argument("--logger", choices=["lcm-logger", "amsmc-logger"], default="amsmc-logger")


def commission_command(args: argparse.Namespace) -> int:
    """Exit 0 when every step finished, 1 on an abort (logs kept), 2 on a refused file (nothing moved)."""
    from pybench.commissioning.chain import run_commissioning
    from pybench.commissioning.config import CommissioningError, load_commissioning

    from pybench.hil.auth import KeyFileError, signer_for

    try:
        config = load_commissioning(args.commissioning)
        signer = signer_for(args.lcm_url, args.key_file, "the commands to the driver")
    except (CommissioningError, KeyFileError) as error:
        print(f"pybench commission: {error}", file=sys.stderr)
        return 2
    result = run_commissioning(config, args.out, args.lcm_url, args.channel_prefix, tuple(args.steps), args.logger,
                               args.link_timeout, args.safe_voltage, rt_priority=args.rt_priority, signer=signer)
    if result.aborted:
        print(f"pybench commission: aborted: {result.abort_reason}; logs kept: {', '.join(result.logs)}",
              file=sys.stderr)
        return 1
    return 0


def identify_from_logs_command(args: argparse.Namespace) -> int:
    """``identify --from-log``: fit, validate, check every quality gate, then write (or refuse).

    Exit 0 when every gate passed and the files were written; 1 when a log or a fit
    is refused (the reason on stderr), or when a gate failed (one line per failed
    gate on stderr: what, by how much, what to do) and nothing was written;
    0 with ``--accept-failed-gates``, the files then stamped with the failures.
    With ``--report DIR`` the report (``report.json``, the figures) is written in
    every case but the first, since it is where a failure is read.
    """
    from pybench.commissioning.fit import load_step_logs, print_identification, write_identification
    from pybench.commissioning.gates import assess, failed_gates_header
    from pybench.commissioning.report import plot_identification

    if not args.out:
        print("pybench identify: --out is required", file=sys.stderr)
        return 2
    report_dir = Path(args.report) if args.report else None
    try:
        steps = load_step_logs(args.from_log)
        if report_dir is not None:
            report_dir.mkdir(parents=True, exist_ok=True)
        verdict = assess(steps, report_dir)
    except (ValueError, OSError) as error:
        print(f"identify: error: {error}", file=sys.stderr)
        return 1
    print_identification(verdict.ident, steps["flow"].source)
    if report_dir is not None:
        plot_identification(verdict.ident, report_dir)
        (report_dir / "report.json").write_text(json.dumps(verdict.report(), indent=2, default=float) + "\n")
        print(f"identify: report in {report_dir / 'report.json'}")
    print(f"identify: {sum(g.passed for g in verdict.gates)} of {len(verdict.gates)} quality gates passed")
    for gate in verdict.failed:
        print(f"identify: GATE FAILED {gate.name}: {gate.message}", file=sys.stderr)
    if verdict.failed and not args.accept_failed_gates:
        print("identify: nothing written (--accept-failed-gates writes the files with the failures stamped in them)",
              file=sys.stderr)
        return 1
    header = failed_gates_header(verdict.gates) if verdict.failed else ""
    try:
        write_identification(verdict.ident, args.out, getattr(args, "rig_out", None), args.from_log, header)
    except (ValueError, OSError) as error:
        print(f"identify: error: {error}", file=sys.stderr)
        return 1
    print(f"identify: wrote the model block into {args.out}"
          + (f", the rig file {args.rig_out}" if getattr(args, "rig_out", None) else "")
          + (f" (with {len(verdict.failed)} failed gates stamped in them)" if verdict.failed else ""))
    return 0
