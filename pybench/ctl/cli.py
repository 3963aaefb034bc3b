"""The ``ctl`` subcommands (``python -m pybench ctl ...``)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "reference_controller.toml"

__all__ = ["add_ctl_arguments"]


def _signer(args: argparse.Namespace):
    """The signer of ``--key-file`` (none: unsigned, on this host only); KeyFileError."""
    from pybench.hil.auth import signer_for

    return signer_for(args.lcm_url, args.key_file, "what ctl sends")


def _key_file_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--key-file", help="the shared key (pybench keygen): sign what is sent, as a controller with a "
                                      "key requires; required on a URL that leaves this host")


def _cmd_set(args: argparse.Namespace) -> int:
    from pybench.ctl.client import ControllerClient, CtlError, assignments_text
    from pybench.hil.auth import KeyFileError

    try:
        text = assignments_text(args.assignments)
        signer = _signer(args)
    except (CtlError, KeyFileError) as error:
        print(f"pybench ctl set: {error}", file=sys.stderr)
        return 2
    with ControllerClient(args.lcm_url, args.channel_prefix, signer=signer) as client:
        try:
            answer = client.wait_answer(client.send_set(text), args.timeout)
        except CtlError as error:
            print(f"pybench ctl set: {error}", file=sys.stderr)
            return 3
    if not answer.accepted:
        print(f"pybench ctl set: refused: {answer.reason}", file=sys.stderr)
        return 1
    print(f"accepted by {answer.instance_id & 0xFFFFFFFFFFFFFFFF:016x}, in force from its next control step: "
          f"configuration {answer.sha256} (since start: {answer.accepted_changes} accepted, "
          f"{answer.refused_changes} refused)")
    return 0


def _exit_codes_text() -> str:
    from pybench.ctl.operator import EXIT_CODES

    return "Exit codes: " + "; ".join(f"{code} {text}" for code, text in EXIT_CODES.items()) + "."


def _print(outcome, as_json: bool) -> int:
    if as_json:
        print(json.dumps(outcome.as_dict(), sort_keys=False))
    else:
        print(outcome.text(), file=sys.stdout if outcome.exit_code == 0 else sys.stderr)
    return outcome.exit_code


def _operator_run(args: argparse.Namespace, body, printer=None) -> int:
    """Open the client and the operator, run ``body(operator)``, print its outcome."""
    from pybench.ctl.client import ControllerClient, CtlError
    from pybench.ctl.operator import EXIT_NOT_SENT, Operator, ProgressBar
    from pybench.trajectories import TrajectoryLimits

    t_command = time.monotonic()
    config = Path(args.controller_config)
    try:
        signer = _signer(args)
    except (CtlError, ValueError) as error:  # KeyFileError is a ValueError
        print(f"pybench ctl {args.ctl_command}: {error}", file=sys.stderr)
        return EXIT_NOT_SENT
    try:
        limits = TrajectoryLimits.from_controller_config(config)
    except (OSError, ValueError) as error:
        print(f"pybench ctl {args.ctl_command}: the controller's limits: {error}", file=sys.stderr)
        return EXIT_NOT_SENT
    with ControllerClient(args.lcm_url, args.channel_prefix, signer=signer) as client:
        operator = Operator(client, limits, f"limits of {config}", args.timeout)
        bar = ProgressBar(args.ctl_command)
        if not args.json:
            operator.on_event = lambda text: print(text, file=sys.stderr, flush=True)
            operator.on_progress = bar.update
        previous = signal.signal(signal.SIGINT, lambda *_: operator.interrupt())
        try:
            outcome = body(operator)
        except CtlError as error:
            print(f"pybench ctl {args.ctl_command}: {error}", file=sys.stderr)
            return EXIT_NOT_SENT
        finally:
            signal.signal(signal.SIGINT, previous)
            bar.close()
    if "wall_s" in outcome.detail:
        outcome.detail["command_wall_s"] = time.monotonic() - t_command
    return (printer or _print)(outcome, args.json)


def _cmd_status(args: argparse.Namespace) -> int:
    if not args.watch:
        return _operator_run(args, lambda op: op.status(), _status_print)
    # Every refresh is printed as it comes; afterwards only a failure is.
    return _operator_run(args, lambda op: _watch(op, args),
                         lambda outcome, as_json: outcome.exit_code if outcome.exit_code == 0
                         else _print(outcome, as_json))


def _watch(operator, args):
    """Refresh the one-screen view until Ctrl-C (or --count refreshes); the last outcome."""
    from pybench.ctl.operator import snapshot, status_text

    shown = 0
    outcome = operator.status()
    while outcome.exit_code == 0 and operator.interrupts == 0:
        if args.json:
            print(json.dumps(outcome.as_dict()), flush=True)
        else:
            print("\x1b[H\x1b[2J" + status_text(outcome.snapshot) + "\n(Ctrl-C to leave)", flush=True)
        shown += 1
        if args.count and shown >= args.count:
            break
        deadline = time.monotonic() + args.interval
        while time.monotonic() < deadline and operator.interrupts == 0:
            operator.client.pump(20)
        outcome = operator.status()
    outcome.detail["refreshes"] = shown
    return outcome


def _status_print(outcome, as_json: bool) -> int:
    from pybench.ctl.operator import status_text

    if as_json or outcome.snapshot is None:
        return _print(outcome, as_json)
    print(status_text(outcome.snapshot))
    return outcome.exit_code


def add_ctl_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``ctl`` group's subcommands on ``parser``."""
    sub = parser.add_subparsers(dest="ctl_command", required=True)
    exits = _exit_codes_text()

    def common(p: argparse.ArgumentParser, limits: bool = False) -> None:
        p.add_argument("--lcm-url", default=DEFAULT_URL, help=f"the controller's LCM URL (default {DEFAULT_URL})")
        p.add_argument("--channel-prefix", default="", help="its channel prefix (default none)")
        _key_file_argument(p)
        p.add_argument("--timeout", type=float, default=2.0,
                       help="seconds to wait for the controller's status to answer (default 2)")
        p.add_argument("--json", action="store_true", help="print the outcome as one JSON object (a line per "
                                                           "refresh with --watch)")
        p.add_argument("--controller-config", default=str(DEFAULT_CONFIG),
                       help="the controller's TOML file, for its [limits] (soft stroke, speed, acceleration, "
                            "start tolerance): a move or play is checked against them before it is sent "
                            f"(default {DEFAULT_CONFIG})" if limits else argparse.SUPPRESS)

    p = sub.add_parser("status", help="the controller's state, fault, position, reference, error, u, estimates, "
                                      "counters (one-shot, or --watch)",
                       description="Reads the controller's newest status_t (and the driver's hwio_status_t when "
                                   "it is heard). With --watch, a one-screen view refreshed until Ctrl-C. " + exits)
    common(p)
    p.add_argument("--watch", action="store_true", help="refresh a one-screen view until Ctrl-C")
    p.add_argument("--interval", type=float, default=0.2, help="seconds between refreshes (default 0.2)")
    p.add_argument("--count", type=int, default=0, help="with --watch: stop after this many refreshes (0: never)")
    p.set_defaults(func=_cmd_status)

    requests = {
        "enable": "IDLE -> RUNNING: the controller holds the position it has when enabled. It refuses in FAULT "
                  "(reset first), before any valid sample, and until it has answered a sample after a stop.",
        "disable": "RUNNING -> IDLE (the safe command). Latched as the e-stop is: bypasses every queue, honoured "
                   "at the controller's next step.",
        "estop": "Any state -> FAULT at once (fault e-stop, the safe command; needs reset). It relies on the "
                 "controller's stop latch: the e-stop is latched when it is received, bypassing every queue, "
                 "and honoured at the start of the next control step, before anything else; until the "
                 "controller has answered a sample after it, an ENABLE or RESET is refused (its reason names "
                 "the e-stop's request seq), so no later request can crowd it out.",
        "reset": "FAULT -> IDLE. Refused while a stop is latched and unanswered.",
    }
    for name, text in requests.items():
        p = sub.add_parser(name, help=text.split(".")[0], description=text + " Prints what the controller "
                           "answered and the state it is in. " + exits)
        common(p)
        p.set_defaults(func=lambda args, name=name: _operator_run(args, lambda op: op.request(name)))

    p = sub.add_parser("hold", help="stop where the reference is going, at rest, and hold there",
                       description="Sends a trajectory from the reference the controller follows (its velocity, "
                                   "acceleration and jerk) to rest, and waits until it holds. RUNNING only. "
                                   + exits)
    common(p, limits=True)
    p.set_defaults(func=lambda args: _operator_run(args, lambda op: op.hold()))

    p = sub.add_parser("move", help="a smooth move from the measured position to --to, checked against the "
                                    "controller's limits first",
                       description="A septic smoothstep from the measured position to Y (at rest at both ends), "
                                   "in T seconds or at peak speed V. Checked against the controller's limits "
                                   "(--controller-config) before anything is sent; waits until the controller "
                                   "reports its end (status_t.trajectory_time_s). Ctrl-C sends a stop that holds position; a second Ctrl-C an "
                                   "e-stop. " + exits)
    common(p, limits=True)
    p.add_argument("--to", type=float, required=True, metavar="Y", help="target position, m")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--in", dest="in_s", type=float, metavar="T", help="duration, s")
    how.add_argument("--speed", type=float, metavar="V", help="peak speed, m/s (default 0.05 without --in)")
    p.set_defaults(func=lambda args: _operator_run(
        args, lambda op: op.move(args.to, args.in_s, None if args.in_s is not None else (args.speed or 0.05))))

    p = sub.add_parser("play", help="play a trajectory file (config/trajectories/ TOML, or CSV of t, y)",
                       description="Plays FILE: TOML knots = [[t, y, v, a, j], ...] as config/trajectories/, "
                                   "or CSV rows t, y (velocity, acceleration and jerk from finite differences, "
                                   "zero at both ends) or t, y, v, a, j, of any length: beyond 256 knots (one "
                                   "trajectory_t) it is streamed into the controller's queue in segments, with "
                                   "a progress bar; a refused segment stops it (holding) and says why. Its "
                                   "first knot must be where the carriage is (move there first). Checked "
                                   "against the controller's limits before anything is sent; waits until its "
                                   "last knot. Ctrl-C sends a stop "
                                   "that holds position; a second Ctrl-C an e-stop. " + exits)
    common(p, limits=True)
    p.add_argument("file", metavar="FILE")
    p.set_defaults(func=lambda args: _operator_run(args, lambda op: op.play(args.file)))

    p = sub.add_parser("set", help="change live keys of a running controller's configuration (the laws' gains)",
                       description="Sends KEY=VALUE ... as one change (config_set_t): the controller checks it as "
                                   "it checks its file at load, applies it whole between two control steps, or "
                                   "refuses it saying why. Exit 0 accepted, 1 refused, 2 bad arguments, 3 no "
                                   "answer.")
    p.add_argument("assignments", nargs="+", metavar="KEY=VALUE",
                   help="e.g. amsmc.leakage_c=0.5 'amsmc.gamma_theta=[900.0, 1e-6]' amsmc.saturated_adaptation=leak")
    p.add_argument("--lcm-url", default=DEFAULT_URL, help=f"the controller's LCM URL (default {DEFAULT_URL})")
    p.add_argument("--channel-prefix", default="", help="its channel prefix (default none)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the answer (default 2)")
    _key_file_argument(p)
    p.set_defaults(func=_cmd_set)
