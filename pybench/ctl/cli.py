"""The ``ctl`` subcommands (``python -m pybench ctl ...``)."""

from __future__ import annotations

import argparse
import sys

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"

__all__ = ["add_ctl_arguments"]


def _cmd_set(args: argparse.Namespace) -> int:
    from pybench.ctl.client import ControllerClient, CtlError, assignments_text
    from pybench.hil.auth import KEYGEN_HINT, KeyFileError, Signer, leaves_host

    try:
        text = assignments_text(args.assignments)
        if leaves_host(args.lcm_url) and not args.key_file:
            raise CtlError(f"{args.lcm_url} leaves this host (ttl > 0): a change must be signed there (--key-file); "
                           f"{KEYGEN_HINT}")
        signer = Signer.from_file(args.key_file)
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


def add_ctl_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``ctl`` group's subcommands on ``parser``."""
    sub = parser.add_subparsers(dest="ctl_command", required=True)
    p = sub.add_parser("set", help="change live keys of a running controller's configuration (the laws' gains)",
                       description="Sends KEY=VALUE ... as one change (config_set_t): the controller checks it as "
                                   "it checks its file at load, applies it whole between two control steps, or "
                                   "refuses it saying why. Exit 0 accepted, 1 refused, 2 bad arguments, 3 no "
                                   "answer.")
    p.add_argument("assignments", nargs="+", metavar="KEY=VALUE",
                   help="e.g. amsmc.dead_zone=0.02 'amsmc.gamma_theta=[900.0, 1e-6]' amsmc.saturated_adaptation=leak")
    p.add_argument("--lcm-url", default=DEFAULT_URL, help=f"the controller's LCM URL (default {DEFAULT_URL})")
    p.add_argument("--channel-prefix", default="", help="its channel prefix (default none)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the answer (default 2)")
    p.add_argument("--key-file", help="the shared key (pybench keygen): sign the change, as a controller with a "
                                      "key requires; required on a URL that leaves this host")
    p.set_defaults(func=_cmd_set)
