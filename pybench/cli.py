"""The bench's command line: one subcommand per task.

Each subcommand is a plain function taking parsed arguments, so that tests can
call it without a subprocess.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence

from pathlib import Path

from pybench.scenario import LAWS

DEFAULT_FRONTS = Path(__file__).resolve().parent.parent / "config" / "pareto_fronts.json"
DEFAULT_README = Path(__file__).resolve().parent.parent / "README.md"

__all__ = ["build_parser", "main"]


def _cmd_plot_offline(args: argparse.Namespace) -> int:
    from pybench.analysis.offline_report import plot_offline

    plot_offline(args.run_dir)
    return 0


def _cmd_commission_campaign(args: argparse.Namespace) -> int:
    from pybench.commissioning.campaign import commission_campaign_main

    return commission_campaign_main(args)


def _cmd_keygen(args: argparse.Namespace) -> int:
    from pybench.hil.auth import keygen

    try:
        path = keygen(args.path)
    except FileExistsError:
        print(f"pybench keygen: {args.path} exists: not overwritten (a key in use would stop matching)",
              file=sys.stderr)
        return 2
    print(f"pybench keygen: wrote a 32-byte key to {path} (mode 0600); copy it to every host of the rig and give "
          f"it to every process (lcm.key_file = \"{path}\", or --key-file {path})")
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    if (args.rig is None) == (not args.from_log):
        print("pybench identify: give either --rig (the simulated valve) or --from-log LOG... (a commissioning run)",
              file=sys.stderr)
        return 2
    if args.from_log:
        from pybench.commissioning.cli import identify_from_logs_command

        return identify_from_logs_command(args)
    from pybench.rig.identify import identify_main

    return identify_main(args)


def _cmd_commission(args: argparse.Namespace) -> int:
    from pybench.commissioning.cli import commission_command

    return commission_command(args)


def _cmd_commission_demo(args: argparse.Namespace) -> int:
    from pybench.commissioning.demo import demo_command

    return demo_command(args)


def _cmd_bench(args: argparse.Namespace) -> int:
    from pybench.benchmarks import bench_main

    return bench_main(args)


def _cmd_plant(args: argparse.Namespace) -> int:
    from pybench.hil.plant_node import plant_main

    return plant_main(args)


def _cmd_run(args: argparse.Namespace) -> int:
    from pybench.hil.runner import run_scenario
    from pybench.scenario import ScenarioError, load_scenario

    from pybench.hil.auth import KeyFileError
    from pybench.hil.schedule import RunError

    try:
        scenario = load_scenario(args.scenario)
        if args.law:
            scenario = scenario.for_law(args.law)
        if args.engine == "inproc" and scenario.mode != "lockstep":
            raise ScenarioError(f"{scenario.path}: mode = {scenario.mode!r} needs the processes: the inproc engine "
                                "runs lockstep scenarios only (use --engine lcm)")
        if args.log and args.engine != "inproc":
            raise ScenarioError("--log is for --engine inproc: the lcm engine always writes run.lcmlog")
        if args.key_file and args.engine != "lcm":
            raise ScenarioError("--key-file is for --engine lcm: the inproc engine sends nothing over a network")
        if args.target and (args.engine != "lcm" or args.log):
            raise ScenarioError("--target runs on the live rig: no --engine inproc, no --log (the run is logged)")
    except ScenarioError as error:
        print(f"pybench run: {error}", file=sys.stderr)
        return 2
    if args.target:
        from pybench.ctl.target import TargetError, run_on_target

        try:
            result = run_on_target(scenario, args.target, args.out, args.channel_prefix, args.key_file,
                                   progress=not args.no_progress, timeout_s=args.timeout)
        except (TargetError, KeyFileError) as error:  # refused before anything was sent
            print(f"pybench run: {error}", file=sys.stderr)
            return 2
        return 0 if result.passed else 1
    try:
        result = run_scenario(scenario, args.out, progress=not args.no_progress, engine=args.engine, log=args.log,
                              key_file=args.key_file)
    except KeyFileError as error:  # refused before anything starts
        print(f"pybench run: {error}", file=sys.stderr)
        return 2
    except RunError as error:
        print(f"pybench run: {error}", file=sys.stderr)
        return 3
    return 0 if result.passed else 1


def _cmd_tune(args: argparse.Namespace) -> int:
    from pybench.campaign.campaigns import CampaignError
    from pybench.campaign.tuning import tune
    from pybench.scenario import ScenarioError, load_scenario

    if args.trials < 1 or args.set_size < 0 or args.hard_draws < 0:
        print(f"pybench tune: --trials must be >= 1, --set-size and --hard-draws >= 0, got {args.trials}, "
              f"{args.set_size} and {args.hard_draws}", file=sys.stderr)
        return 2
    if args.finalists < 0 or args.validation_draws < 1:
        print(f"pybench tune: --finalists must be >= 0 and --validation-draws >= 1, got {args.finalists} and "
              f"{args.validation_draws}", file=sys.stderr)
        return 2
    if args.finalist_rounds < 1:
        print(f"pybench tune: --finalist-rounds must be >= 1, got {args.finalist_rounds}", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario)
        summary = tune(scenario, args.out, laws=tuple(args.law or LAWS), trials=args.trials, set_size=args.set_size,
                       robustness=args.robustness, seed=args.seed, workers=args.workers, address=args.address,
                       progress=not args.no_progress, finalists_k=args.finalists,
                       validation_draws=args.validation_draws, resume=args.resume, rounds=args.finalist_rounds,
                       hard_draws=args.hard_draws)
    except (ScenarioError, CampaignError) as error:
        print(f"pybench tune: {error}", file=sys.stderr)
        return 2
    if args.results:
        import json

        from pybench.campaign.tuning import tuning_record

        record = tuning_record(summary, _command_line(args, drop=("--resume",)))
        Path(args.results).write_text(json.dumps(record, indent=1, default=float) + "\n")
        print(f"the record: {args.results}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from pybench.analysis.comparison import compare
    from pybench.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(f"pybench compare: {error}", file=sys.stderr)
        return 2
    from pybench.analysis.comparison import load_fronts

    path = args.fronts if args.fronts is not None else (DEFAULT_FRONTS if DEFAULT_FRONTS.exists() else None)
    try:
        fronts = None if path is None else load_fronts(path)
    except ValueError as error:
        print(f"pybench compare: --fronts {error}", file=sys.stderr)
        return 2
    command = _command_line(args) if args.results else ""
    compare(scenario, args.out, progress=not args.no_progress, fronts=fronts, fronts_file=path,
            results_file=args.results, command=command)
    return 0


def _cmd_docs_results(args: argparse.Namespace) -> int:
    from pybench.analysis.report import block_of, demo_markdown, load_results, replace_block

    try:
        markdown = demo_markdown(load_results(args.results))
        readme = Path(args.readme)
        text = readme.read_text()
        block_of(text, str(readme))
        new = replace_block(text, markdown, str(readme))
    except (OSError, ValueError) as error:
        print(f"pybench docs-results: {error}", file=sys.stderr)
        return 2
    if new == text:
        print(f"{readme}: its results block is {args.results}'s")
        return 0
    if args.check:
        print(f"{readme}: its results block differs from {args.results}'s: run python -m pybench docs-results",
              file=sys.stderr)
        return 1
    readme.write_text(new)
    print(f"{readme}: results block rewritten from {args.results}")
    return 0


def _command_line(args: argparse.Namespace, drop: Sequence[str] = ()) -> str:
    """The command as a user types it, for a results record (less the flags ``drop``)."""
    words = [a for a in getattr(args, "words", sys.argv[1:]) if a not in drop]
    return " ".join(["python -m pybench", *(shlex.quote(a) for a in words)])


def _cmd_ablate(args: argparse.Namespace) -> int:
    from pybench.campaign.ablation import ablate_main

    return ablate_main(args, command=_command_line(args) if args.results else "")


def _cmd_campaign(args: argparse.Namespace) -> int:
    from pybench.campaign.campaigns import campaign_main

    return campaign_main(args, command=_command_line(args) if args.results else "")


def _cmd_fuzz(args: argparse.Namespace) -> int:
    from pybench.hil.fuzz import fuzz_main

    if args.packets < 1 or args.hwio_packets < 1 or not args.watchdog > 0:
        print(f"pybench fuzz: --packets and --hwio-packets must be >= 1 and --watchdog > 0, got {args.packets}, "
              f"{args.hwio_packets} and {args.watchdog}", file=sys.stderr)
        return 2
    return fuzz_main(args)


def _cmd_virtual_rig(args: argparse.Namespace) -> int:
    from pybench.hil.virtual_rig import virtual_rig_main

    return virtual_rig_main(args)


CTL_HELP = ("the operator's console for a running controller over LCM: status, enable, disable, estop, reset, "
            "hold, move, play, set (live gain changes)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pybench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plot-offline", help="draw the figures of an offline closed-loop run (make demo)")
    p.add_argument("run_dir", help="directory written by amsmc-offline --out")
    p.set_defaults(func=_cmd_plot_offline)

    p = sub.add_parser("identify", help="fit the control model's phi/psi polynomials on the simulated valve, "
                                        "or from the logs of a commissioning run (--from-log)")
    p.add_argument("--rig", help="rig TOML file, e.g. config/reference_rig.toml (the simulated valve)")
    p.add_argument("--from-log", nargs="+", metavar="LOG",
                   help="the logs of `pybench commission` (flow, friction, and validation for --report)")
    p.add_argument("--rig-out", metavar="RIG.toml", help="--from-log: also write a rig file for the simulator")
    p.add_argument("--report", metavar="DIR", help="--from-log: report.json and figures (validation included), "
                                                    "written also when a quality gate fails")
    p.add_argument("--accept-failed-gates", action="store_true",
                   help="--from-log: write the files even when quality gates fail, the failures stamped in a "
                        "comment at their top (default: a failed gate writes nothing and exits 1)")
    p.add_argument("--out", required=True, help="controller TOML file to write the model into")
    p.add_argument("--working-range", nargs=2, type=float, metavar=("LO_PA", "HI_PA"),
                   help="fit range, Pa abs (default: [P_E + 5 kPa, P_S - 5 kPa])")
    p.add_argument("--noise-sigma", type=float, default=0.0, metavar="KG_PER_S",
                   help="Gaussian flow-meter noise added to the measurement, kg/s (default 0: noise-free)")
    p.add_argument("--seed", type=int, default=0, help="seed of the measurement noise (default 0)")
    p.add_argument("--plot", metavar="FILE.png", help="also draw measured vs fitted flow into this PNG")
    p.set_defaults(func=_cmd_identify)

    p = sub.add_parser("commission", help="identify a rig through the real chain: flow at the end stops, "
                                          "friction, validation, one lcm-logger log per step")
    from pybench.commissioning.cli import add_commission_arguments, add_demo_arguments

    add_commission_arguments(p)
    p.set_defaults(func=_cmd_commission)

    p = sub.add_parser("commission-demo", help="virtual rig, driver and logger; commission, identify, build a "
                                               "controller, track the paper-like trajectory (make commission-demo)")
    add_demo_arguments(p)
    p.set_defaults(func=_cmd_commission_demo)

    p = sub.add_parser("commission-campaign", help="commission many drawn rigs in process, with the quality "
                                                   "gates, and compare each fit and its tracking with the truth")
    from pybench.commissioning.campaign import add_campaign_arguments

    add_campaign_arguments(p)
    p.set_defaults(func=_cmd_commission_campaign)

    p = sub.add_parser("bench", help="run the Python benchmarks and print 'bench:' lines")
    p.add_argument("--rig", default=None,
                   help="rig TOML file (default: config/reference_rig.toml of this checkout)")
    p.add_argument("--repeats", type=int, default=5,
                   help="timed repetitions of the 9 s trajectory; the median is reported (default 5)")
    p.add_argument("--plant-only", action="store_true", help="only the plant benchmark (no lockstep loop)")
    p.add_argument("--auth-only", action="store_true",
                   help="only the signed-against-unsigned lockstep round trip (auth_roundtrip_ratio)")
    p.add_argument("--campaign-only", action="store_true",
                   help="only the campaign engine's figures (campaign_runs_per_minute_*, campaign_fixed_cost_ms_per_run)")
    p.set_defaults(func=_cmd_bench)
    p = sub.add_parser("run", help="run one scenario end to end: controller, plant, logger, metrics, figures")
    p.add_argument("scenario", help="scenario TOML file, e.g. scenarios/paper_like.toml")
    p.add_argument("--out", required=True, help="directory for the log, figures and metrics.json")
    p.add_argument("--law", help="override the scenario's control law")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--engine", choices=("lcm", "inproc"), default="lcm",
                   help="lcm (default): the real processes over LCM, logged by lcm-logger (HIL); inproc: the same "
                        "ControlLoop in this process, no transport, the same commands bit for bit (lockstep only)")
    p.add_argument("--log", action="store_true",
                   help="inproc: also write run.lcmlog (lcm-logger format) of every message")
    p.add_argument("--key-file", help="lcm: a signed run with this shared key (mode 0600, `pybench keygen`): the "
                                      "controller gets it, the plant signs what it sends and applies only "
                                      "commands signed with it; --target: the key the running controller verifies")
    p.add_argument("--target", metavar="URL",
                   help="run against a controller and amsmc-hwio already running on this LCM URL, on the live rig: "
                        "no simulated plant; refused unless the controller is IDLE and healthy and the driver's link "
                        "is up, and for scenario parts only a simulator plays (loads, rig overrides, sensor faults); "
                        "logged by amsmc-logger, metrics from the measured position, DISABLE at the end")
    p.add_argument("--channel-prefix", default="", help="--target: the running controller's channel prefix")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="--target: wall seconds to wait for the controller's and the driver's status (default 5)")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("compare", help="every law on one scenario: our Table 1 beside the paper's (make demo)")
    p.add_argument("scenario", help="scenario TOML file, e.g. scenarios/paper_like.toml")
    p.add_argument("--out", required=True, help="directory for every run, the figures and comparison.json")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--fronts", help="the tuner's pareto.json for the comparison at matched tracking "
                                     "(default config/pareto_fronts.json when it exists)")
    p.add_argument("--results", metavar="FILE",
                   help="also write the record the documentation's tables come from (make demo: "
                        "results/demo_comparison.json, committed), without this run's paths and wall-clock figures")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("docs-results", help="rewrite the README's results block from results/demo_comparison.json "
                                            "(make demo does it)")
    from pybench.analysis.report import DEMO_RESULTS

    p.add_argument("--results", default=str(DEMO_RESULTS), help="the record (default results/demo_comparison.json)")
    p.add_argument("--readme", default=str(DEFAULT_README), help="the file with the block (default README.md)")
    p.add_argument("--check", action="store_true", help="only compare: exit 1 if the block is not the record's")
    p.set_defaults(func=_cmd_docs_results)

    p = sub.add_parser("tune", help="every law tuned by seeded TPE with the same trial budget over a robustness set")
    p.add_argument("scenario", help="the nominal scenario, e.g. scenarios/paper_like.toml")
    p.add_argument("--out", required=True, help="directory for trials.jsonl, tuning.json, pareto.json and the files")
    p.add_argument("--law", action="append", choices=LAWS, help="only this law (repeatable)")
    p.add_argument("--trials", type=int, default=200, help="trials per law (default 200)")
    p.add_argument("--set-size", type=int, default=48, help="draws of the robustness campaign besides the nominal run")
    p.add_argument("--hard-draws", type=int, default=0,
                   help="also the K draws of 1500-1999 hardest on the delay margin: the largest dead time x "
                        "model mass / rig mass (default 0)")
    p.add_argument("--robustness", help="the campaign the set's draws come from (default campaigns/robustness.toml)")
    p.add_argument("--seed", type=int, default=2026, help="the TPE sampler's seed")
    p.add_argument("--finalists", type=int, default=5,
                   help="each law's best qualified trials that run the validation draws (default 5; 0 = no validation)")
    p.add_argument("--validation-draws", type=int, default=1000,
                   help="draws of the robustness campaign, from 2000 on, each finalist must hold (default 1000)")
    p.add_argument("--finalist-rounds", type=int, default=8,
                   help="when no finalist of a round holds, validate the next --finalists by set J, up to this "
                        "many rounds (default 8)")
    p.add_argument("--resume", action="store_true",
                   help="keep the trials already in DIR/trials.jsonl and validation.jsonl, run only the rest")
    p.add_argument("--workers", type=int, help="local Ray CPUs (default: every core)")
    p.add_argument("--address", help="an existing Ray cluster")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--results", metavar="FILE",
                   help="also write the record the documentation's tuning figures come from, with the command "
                        "line (without --resume: a replay of a finished study writes the same record), e.g. "
                        "results/tuning_amsmc.json (committed)")
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("campaign", help="many in-process runs over a rig's spread, on Ray, streamed to DIR/runs")
    p.add_argument("campaign", help="campaign TOML file, e.g. campaigns/smoke.toml")
    p.add_argument("--out", required=True, help="directory for runs/part-*.parquet and summary.json")
    p.add_argument("--workers", type=int, help="local Ray: CPUs to use (default: every core)")
    p.add_argument("--address", help="join this Ray cluster instead (ray start --head prints it)")
    p.add_argument("--runs", type=int, help="only the first N draws")
    p.add_argument("--resume", action="store_true", help="run only the (draw, law) pairs DIR/runs has no row for")
    p.add_argument("--replay-worst", type=int, default=0, metavar="K",
                   help="then run the K worst draws of each law through the lcm engine and compare the metrics")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--results", metavar="FILE",
                   help="also write the record the documentation's campaign table comes from (the summary "
                        "without this run's paths and retries, with the command line), e.g. "
                        "results/robustness_campaign.json (committed)")
    p.set_defaults(func=_cmd_campaign)

    p = sub.add_parser("ablate", help="the robust AMSMC with each extension removed, one at a time, on a campaign's "
                                      "draws and its nominal run")
    p.add_argument("campaign", help="campaign TOML file whose draws every variant runs, e.g. campaigns/robustness.toml")
    p.add_argument("--out", required=True, help="directory: DIR/<variant>/runs and DIR/ablation.json")
    p.add_argument("--draws", type=int, help="only the first N draws (default: the campaign's)")
    p.add_argument("--variant", action="append", metavar="NAME",
                   help="only this variant (again for more; the shipped law always runs); default: every one")
    p.add_argument("--workers", type=int, help="local Ray: CPUs to use (default: every core)")
    p.add_argument("--address", help="join this Ray cluster instead")
    p.add_argument("--resume", action="store_true", help="run only the draws each variant's runs lack")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--results", metavar="FILE",
                   help="also write the record the documentation's ablation table comes from, with the command "
                        "line, e.g. results/ablation.json (committed)")
    p.set_defaults(func=_cmd_ablate)

    p = sub.add_parser("fuzz", help="the hostile-input suite: the real controller (and amsmc-hwio) against every "
                                    "kind of hostile packet, checked against the reaction table")
    p.add_argument("--target", choices=("controller", "hwio", "both"), default="both",
                   help="which process (default both)")
    p.add_argument("--packets", type=int, default=20000, help="hostile packets for the controller (default 20000)")
    p.add_argument("--hwio-packets", type=int, default=3000, help="hostile packets for amsmc-hwio (default 3000)")
    p.add_argument("--seed", type=int, default=2028, help="the packets' seed (default 2028)")
    p.add_argument("--watchdog", type=float, default=5.0,
                   help="the controller's watchdog, s: long, so that a paused suite is never a trip; the clock-jump "
                        "rows take it as their threshold (default 5)")
    p.add_argument("--out", help="write the summary as JSON (e.g. results/fuzz_20000.json)")
    p.set_defaults(func=_cmd_fuzz)

    p = sub.add_parser("virtual-rig", help="serve the simulated rig in real time as a Modbus/TCP remote I/O module")
    from pybench.hil.virtual_rig import add_virtual_rig_arguments

    add_virtual_rig_arguments(p)
    p.set_defaults(func=_cmd_virtual_rig)

    p = sub.add_parser("ctl", help=CTL_HELP)
    from pybench.ctl.cli import add_ctl_arguments

    add_ctl_arguments(p)

    p = sub.add_parser("keygen", help="write a fresh shared key for signed LCM messages (mode 0600)")
    p.add_argument("path", help="the key file to create (it must not exist)")
    p.set_defaults(func=_cmd_keygen)

    p = sub.add_parser("plant", help="run the simulated rig as an LCM plant node for one scenario")
    p.add_argument("--scenario", required=True, help="scenario TOML file")
    p.add_argument("--lcm-url", required=True, help="LCM URL shared with the controller")
    p.add_argument("--channel-prefix", default="", help="channel prefix (as the controller's)")
    p.add_argument("--law", help="override the scenario's control law (only recorded here)")
    p.add_argument("--out", help="directory for truth.npz")
    p.add_argument("--progress", action="store_true", help="print 'progress k n' lines")
    p.set_defaults(func=_cmd_plant)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    if words[:1] == ["ctl"]:
        # The operator's console: its own parser, without importing the simulator and
        # the rest (seconds on a loaded host, before an e-stop is sent).
        from pybench.ctl.cli import add_ctl_arguments

        parser = argparse.ArgumentParser(prog="python -m pybench ctl", description=CTL_HELP)
        add_ctl_arguments(parser)
        args = parser.parse_args(words[1:])
    else:
        args = build_parser().parse_args(words)
        args.words = words  # the command line, for the records that name their command
    return int(args.func(args))
