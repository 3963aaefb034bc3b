"""Python benchmarks (``python -m pybench bench``, run by ``make bench``).

The plant benchmark steps the simulated rig through the open-loop input of the
paper-like trajectory (0 -> +125 mm -> -125 mm -> 0, 1.5 s per move, 1.5 s
rests, 9 s), one ``advance(u, 1 ms)`` call per sample, sub-steps included:
the same per-step interface a lockstep plant node uses. The input is a scaled
velocity feed-forward of the degree-7 reference, clipped to the valve limit
(open loop: the carriage does not track it, which does not matter here).

Output: progress on stderr; human lines and ``bench:`` lines on stdout, among
them::

    bench: plant_realtime_factor <simulated seconds per wall second> x

the median over the repetitions, after a warm-up run that excludes numba's
compilation (or cache loading) time; ``plant_compiled_realtime_factor`` is the
same input through :meth:`RigSimulator.simulate` (one compiled loop, the
plant's own floor). Unless ``--plant-only``, the same run then measures the
lockstep round trip with signed messages against without (:func:`auth_bench`,
``auth_roundtrip_ratio``; ``--auth-only`` runs only that), the
lockstep closed loop through the processes (:func:`lockstep_bench`), the
in-process engine (:func:`inproc_bench`) and their ratios
(``inproc_vs_plant_ratio``, ``inproc_vs_plant_compiled_ratio``,
``inproc_vs_lockstep_speedup``), then the Modbus chain.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from pybench.rig.rig_config import RigConfig, load_rig_config
from pybench.rig.simulator import RigSimulator

__all__ = ["bench_main", "campaign_bench", "siso_bench", "ctl_move_bench", "inproc_bench", "lockstep_bench", "paper_like_feedforward_v", "paper_like_reference", "time_plant"]

SAMPLE_PERIOD_S = 1.0e-3
MOVES_M = ((0.0, 0.125), (0.125, -0.125), (-0.125, 0.0))
MOVE_S = 1.5
REST_S = 1.5
FEEDFORWARD_GAIN_V_S_PER_M = 16.0  # about 10 V for the valve's ~0.6 m/s full-open speed


def paper_like_reference(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and velocity (m/s) of the paper-like trajectory at times ``t_s``.

    Each move is the degree-7 polynomial with zero velocity, acceleration and
    jerk at both ends: ``s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7``.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.zeros_like(t)
    v = np.zeros_like(t)
    start = 0.0
    for y0, y1 in MOVES_M:
        tau = np.clip((t - start) / MOVE_S, 0.0, 1.0)
        s = tau**4 * (35 - 84 * tau + 70 * tau**2 - 20 * tau**3)
        ds = 140 * tau**3 * (1 - tau) ** 3 / MOVE_S
        inside = (t >= start) & (t < start + MOVE_S + REST_S)
        y = np.where(inside, y0 + (y1 - y0) * s, y)
        v = np.where(inside & (t < start + MOVE_S), (y1 - y0) * ds, v)
        start += MOVE_S + REST_S
    return y, v


def paper_like_feedforward_v(rig: RigConfig, n_samples: int, period_s: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """Open-loop valve input, V: scaled velocity feed-forward, clipped to the input limit."""
    _, v = paper_like_reference(period_s * np.arange(n_samples))
    limit = rig.valve.input_limit_v
    return np.clip(FEEDFORWARD_GAIN_V_S_PER_M * v, -limit, limit)


def time_plant(sim: RigSimulator, u: np.ndarray, period_s: float) -> float:
    """Wall time, s, of one ``advance`` per input from a reset simulator."""
    sim.reset()
    advance = sim.advance
    inputs = u.tolist()
    start = time.perf_counter()
    for uk in inputs:
        advance(uk, period_s)
    return time.perf_counter() - start


def _default_rig_path() -> Path:
    return Path(__file__).resolve().parent.parent / "config" / "reference_rig.toml"


def auth_bench(sessions: int = 6, round_trips: int = 1500, warmup: int = 200) -> dict[str, float]:
    """The lockstep round trip with signed messages against without, side by side in one run.

    Each session starts three ``amsmc-controller`` processes at once, each enabled
    behind its own Python lockstep plant
    (:class:`pybench.hil.lockstep_plant.LockstepPlant`): one with a key (the plant
    signs each sample and the controller verifies it, and signs its command and
    status) and two without. They take turns one round trip at a time, the order
    cycled through all six orders (so that each set-up follows each other one as
    often, and what a round trip leaves running lands on every set-up alike),
    ``round_trips`` each; every round trip is timed on its own. The medians pool
    every session's round trips of a set-up.

    - ``auth_roundtrip_ratio``: signed against unsigned, the two unsigned set-ups'
      round trips pooled (they are the same set-up: pooling halves the noise of
      the baseline).
    - ``auth_roundtrip_aa_ratio``: the second unsigned set-up against the first, two
      identical set-ups: how far this method reads from 1 when there is no
      difference, the floor of what the run resolves.

    Why this design: on a 2-core machine a set-up's round trip depends on where the
    scheduler puts its processes' threads (the plant, the controller, and LCM's
    receive thread in each), and that placement holds for a whole session, so one
    session of two set-ups compares placements as much as signing. Fresh sessions
    draw fresh placements, and single round trips taken in turn leave a preemption
    on one round trip of one set-up, not on a run of them.
    """
    import contextlib
    import itertools
    import tempfile

    from pybench.hil.auth import Signer, keygen, read_key
    from pybench.hil.lcm_link import LockstepLink, free_udpm_url
    from pybench.hil.lockstep_plant import LockstepPlant
    from pybench.hil.processes import ControllerProcess

    repo = Path(__file__).resolve().parents[1]
    rig = load_rig_config(repo / "config" / "reference_rig.toml")
    kinds = ("signed", "unsigned", "unsigned_control")
    orders = list(itertools.permutations(kinds))
    times: dict[str, list[float]] = {kind: [] for kind in kinds}
    session_ratios: dict[str, list[float]] = {"signed": [], "unsigned_control": []}
    clock = time.perf_counter
    with tempfile.TemporaryDirectory() as tmp:
        key_file = keygen(Path(tmp) / "lcm.key")
        key = read_key(key_file)
        for session in range(sessions):
            own: dict[str, list[float]] = {kind: [] for kind in kinds}
            with contextlib.ExitStack() as stack:
                plants = {}
                for kind in kinds:
                    url = free_udpm_url()
                    extra = ["--watchdog-timeout", "5"] + (["--key-file", str(key_file)] if kind == "signed" else [])
                    stack.enter_context(ControllerProcess(repo / "config" / "reference_controller.toml", url, extra))
                    link = stack.enter_context(LockstepLink(url, signer=Signer(key if kind == "signed" else None)))
                    plants[kind] = LockstepPlant(rig, link).run_enabled(10, 10)
                for kind in kinds:
                    plants[kind].run(warmup)  # every set-up warm before anything is timed
                for i in range(round_trips):
                    for kind in orders[(i + session) % len(orders)]:
                        plant = plants[kind]
                        start = clock()
                        plant.step()
                        own[kind].append(clock() - start)
                        if len(plant.link.statuses) > 1000:  # the link keeps every status; none is read here
                            del plant.link.statuses[:-10]
            for kind in kinds:
                times[kind] += own[kind]
            base = statistics.median(own["unsigned"])
            for kind in session_ratios:
                session_ratios[kind].append(statistics.median(own[kind]) / base)
            print(f"auth: session {session + 1}/{sessions}: signed {session_ratios['signed'][-1]:.3f}, "
                  f"control {session_ratios['unsigned_control'][-1]:.3f} of unsigned", file=sys.stderr, flush=True)
    medians = {kind: statistics.median(times[kind]) for kind in kinds}
    unsigned = statistics.median(times["unsigned"] + times["unsigned_control"])
    figures = {"auth_roundtrip_signed_us": medians["signed"] * 1e6,
               "auth_roundtrip_unsigned_us": unsigned * 1e6,
               "auth_roundtrip_ratio": medians["signed"] / unsigned,
               "auth_roundtrip_aa_ratio": medians["unsigned_control"] / medians["unsigned"]}
    print(f"auth: lockstep round trip, Python plant <-> amsmc-controller, three at once, {sessions} sessions of "
          f"{round_trips} turns, medians: signed {figures['auth_roundtrip_signed_us']:.1f} us, unsigned (both) "
          f"{figures['auth_roundtrip_unsigned_us']:.1f} us: {medians['unsigned'] * 1e6:.1f} and control "
          f"{medians['unsigned_control'] * 1e6:.1f} us; "
          f"per session, signed {min(session_ratios['signed']):.3f}-{max(session_ratios['signed']):.3f} and "
          f"control {min(session_ratios['unsigned_control']):.3f}-{max(session_ratios['unsigned_control']):.3f} "
          f"of unsigned")
    print(f"bench: auth_roundtrip_added_us {figures['auth_roundtrip_signed_us'] - figures['auth_roundtrip_unsigned_us']:.1f} us")
    print(f"bench: auth_roundtrip_ratio {figures['auth_roundtrip_ratio']:.3f} x")
    print(f"bench: auth_roundtrip_aa_ratio {figures['auth_roundtrip_aa_ratio']:.3f} x")
    return figures


def siso_bench(repeats: int = 5, steps: int = 20000) -> dict:
    """The SISO library's step through its Python API and its compiled closed loop.

    Prints ``bench: siso_step_us`` (median over ``repeats`` of the mean time of ``steps``
    calls of ``Amsmc(3).step`` on varying inputs, the Python call and its numpy conversions
    included) and ``bench: siso_closed_loop_realtime_factor`` (20 s of AMSMC on the Coulomb
    double integrator, simulated seconds per wall second). Returns both figures.
    """
    import smcsiso

    law = smcsiso.example_law("amsmc", smcsiso.electropneumatic_actuator())
    rng = np.random.default_rng(0)
    ys = 1e-3 * rng.normal(size=(steps, 3))
    y_d = np.zeros(4)
    per_step = []
    for _ in range(repeats):
        law.reset()
        start = time.perf_counter()
        for y in ys:
            law.step(y, y_d, 1.0, 80.0, 1e-3)
        per_step.append((time.perf_counter() - start) / steps)
    step_us = statistics.median(per_step) * 1e6
    print(f"siso: Amsmc(3).step through the Python API, {steps} steps x {repeats} runs "
          f"(fastest {min(per_step) * 1e6:.2f} us)")
    print(f"bench: siso_step_us {step_us:.2f} us")
    figures = {"siso_step_us": step_us}
    figures.update(_opensmc_step_ratio(repeats, steps // 4))

    plant = smcsiso.coulomb_double_integrator()
    loop_law = smcsiso.example_law("amsmc", plant)
    reference = smcsiso.example_reference(plant, 20.0)
    smcsiso.closed_loop(loop_law, plant, reference)  # warm-up: numba compiles the plant
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        smcsiso.closed_loop(loop_law, plant, reference)
        walls.append(time.perf_counter() - start)
    factor = 20.0 / statistics.median(walls)
    print(f"siso: 20 s of AMSMC on the Coulomb double integrator, 1 ms samples, 10 RK4 sub-steps, "
          f"median {statistics.median(walls) * 1e3:.1f} ms wall over {repeats} runs")
    print(f"bench: siso_closed_loop_realtime_factor {factor:.0f} x")
    figures["siso_closed_loop_realtime_factor"] = factor
    return figures


def _opensmc_step_ratio(repeats: int, steps: int) -> dict:
    """OpenSMC's classical SMC step over ours (ClassicSmc(2).step), timed in alternation on the
    same inputs: ``bench: siso_vs_opensmc_step_ratio`` (> 1: ours is faster). Skipped, with a
    line saying so, when opensmc (a dev dependency) is not installed."""
    try:
        from opensmc.controllers.classical import ClassicalSMC
    except ImportError:
        print("siso: opensmc is not installed (pip install -e '.[dev]'): no siso_vs_opensmc_step_ratio")
        return {}
    import smcsiso

    ours = smcsiso.ClassicSmc(2, c=[10.0], eta=1.1, u_max=1e6)
    theirs = ClassicalSMC(c=10.0, k=0.0, eta=1.1, J=2.0)
    xs = np.random.default_rng(1).normal(size=(steps, 2))
    ref, y_d = np.zeros(2), np.zeros(3)
    ratios, theirs_us, ours_us = [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        for x in xs:
            theirs.compute(0.0, x, ref)
        peer = (time.perf_counter() - start) / steps
        start = time.perf_counter()
        for x in xs:
            ours.step(x, y_d, 0.0, 0.5, 1e-3)
        mine = (time.perf_counter() - start) / steps
        ratios.append(peer / mine)
        theirs_us.append(peer * 1e6)
        ours_us.append(mine * 1e6)
    ratio = statistics.median(ratios)
    print(f"siso: classical SMC step, OpenSMC {statistics.median(theirs_us):.2f} us, "
          f"smcsiso {statistics.median(ours_us):.2f} us (medians of {repeats} alternating runs of {steps})")
    print(f"bench: siso_vs_opensmc_step_ratio {ratio:.2f} x")
    return {"siso_vs_opensmc_step_ratio": ratio}


def bench_main(args: argparse.Namespace) -> int:
    """``python -m pybench bench``: the plant real-time factor. Returns 0."""
    if getattr(args, "auth_only", False):
        auth_bench()
        return 0
    if getattr(args, "campaign_only", False):
        campaign_bench()
        return 0
    rig_path = Path(getattr(args, "rig", None) or _default_rig_path())
    repeats = max(1, int(getattr(args, "repeats", 5) or 5))
    rig = load_rig_config(rig_path)
    period = rig.sampling.period_s
    n = int(round((len(MOVES_M) * (MOVE_S + REST_S)) / period))
    u = paper_like_feedforward_v(rig, n, period)
    simulated_s = n * period

    print("plant: warm-up (numba compile or cache load)...", file=sys.stderr, flush=True)
    warm = RigSimulator(rig)
    start = time.perf_counter()
    for uk in u[:500].tolist():
        warm.advance(uk, period)
    warm.simulate(u[:10], period)
    print(f"plant: warm-up took {time.perf_counter() - start:.2f} s", file=sys.stderr, flush=True)

    sim = RigSimulator(rig)
    walls = []
    for i in range(repeats):
        wall = time_plant(sim, u, period)
        walls.append(wall)
        print(f"plant run {i + 1}/{repeats}: {wall * 1e3:.1f} ms wall, {simulated_s / wall:.0f}x real time",
              file=sys.stderr, flush=True)
    median = statistics.median(walls)
    s = sim.state
    print(f"plant: {n} advance() steps of {period * 1e3:g} ms, {sim.substeps_per_step} RK4 sub-steps each "
          f"(max_substep_s = {rig.simulator.max_substep_s:g} s), paper-like open-loop input, {rig_path.name}")
    print(f"plant: median {median * 1e6 / n:.2f} us per step over {repeats} runs "
          f"(fastest {min(walls) * 1e6 / n:.2f} us); final y = {s.y_m * 1e3:.1f} mm")
    plant_factor = simulated_s / median
    print(f"bench: plant_realtime_factor {plant_factor:.1f} x")
    # The plant alone in one compiled loop (simulate()): the floor of any engine that steps it.
    compiled = []
    for _ in range(repeats):
        sim.reset()
        start = time.perf_counter()
        sim.simulate(u, period)
        compiled.append(time.perf_counter() - start)
    compiled_factor = simulated_s / statistics.median(compiled)
    print(f"bench: plant_compiled_realtime_factor {compiled_factor:.1f} x")
    siso_bench(repeats)
    if not getattr(args, "plant_only", False):
        auth_bench()
        lockstep = lockstep_bench()
        inproc = inproc_bench(repeats)
        print(f"bench: inproc_vs_plant_ratio {inproc['inproc_realtime_factor'] / plant_factor:.2f} x")
        print(f"bench: inproc_vs_plant_compiled_ratio {inproc['inproc_realtime_factor'] / compiled_factor:.2f} x")
        print(f"bench: inproc_vs_lockstep_speedup "
              f"{inproc['inproc_realtime_factor'] / lockstep['lockstep_realtime_factor']:.1f} x")
        campaign_bench()
        from pybench.hil.hwio_chain import modbus_bench
        from pybench.hil.virtual_rig import modbus_transaction_bench

        modbus_bench()
        modbus_transaction_bench()
        chain_bench()
        ctl_move_bench()
    return 0


def ctl_move_bench(runs: int = 5, move_s: float = 0.5, distance_m: float = 0.05) -> dict[str, float]:
    """``pybench ctl move`` against the hardware chain on the wall clock (the virtual rig,
    amsmc-hwio, the controller, LCM): ``runs`` moves of ``distance_m`` in ``move_s``,
    back and forth, each its own process as an operator runs it. The median wall time
    of the whole command (start to exit) and of its part from sending the move to
    "done" (the last knot played on the sample clock: at least ``move_s``).
    ``tests/test_ctl.py`` asserts what the commands do, in lockstep, never their time."""
    import json
    import subprocess

    from pybench.ctl.client import ControllerClient
    from pybench.hil.hwio_chain import HwioProcess, VirtualRigProcess, free_tcp_port
    from pybench.hil.lcm_link import free_udpm_url
    from pybench.hil.processes import ControllerProcess

    repo = Path(__file__).resolve().parents[1]
    port, url = free_tcp_port(), free_udpm_url()
    ctl = [sys.executable, "-m", "pybench", "ctl"]
    whole, sent = [], []
    with VirtualRigProcess(port), \
            ControllerProcess(repo / "config" / "reference_controller.toml", url, ["--watchdog-timeout", "0.2"]), \
            HwioProcess(port, url), ControllerClient(url) as client:
        client.follow().wait_status(lambda st: st.sensor_seq > 200, 20)
        subprocess.run(ctl + ["enable", "--lcm-url", url], cwd=repo, check=True, capture_output=True, timeout=60)
        y0 = client.wait_status(lambda st: st.state == 1, 5).reference[0]
        step = distance_m if y0 < 0 else -distance_m
        for i in range(runs):
            to = y0 + (step if i % 2 == 0 else 0.0)
            start = time.perf_counter()
            done = subprocess.run(ctl + ["move", "--to", repr(to), "--in", repr(move_s), "--lcm-url", url, "--json"],
                                  cwd=repo, capture_output=True, text=True, timeout=120)
            whole.append(time.perf_counter() - start)
            out = json.loads(done.stdout.splitlines()[-1])
            if out["outcome"] != "done":
                raise RuntimeError(f"ctl move {i + 1}: {out['outcome']}: {out['reason']}")
            sent.append(out["wall_s"])
            print(f"ctl move {i + 1}/{runs}: {whole[-1]:.3f} s the whole command, {sent[-1]:.3f} s from sending "
                  f"to done, final error {1e3 * out['final_error_m']:.2f} mm", file=sys.stderr, flush=True)
    figures = {"ctl_move_wall_s": statistics.median(whole), "ctl_move_sent_to_done_s": statistics.median(sent)}
    print(f"bench: ctl_move_wall_median {figures['ctl_move_wall_s']:.3f} s "
          f"({distance_m * 1e3:g} mm in {move_s:g} s, the whole command)")
    print(f"bench: ctl_move_sent_to_done_median {figures['ctl_move_sent_to_done_s']:.3f} s "
          f"(the move itself: {move_s:g} s)")
    return figures


def chain_bench(runs: int = 3) -> dict[str, float]:
    """The paper-like scenario through the hardware chain (controller, LCM, amsmc-hwio,
    Modbus/TCP, the virtual rig, lcm-logger), on the wall clock and in lockstep, run
    alternately: the median dynamic error of each, the wall clock's stalls, and
    lockstep's speed. ``tests/test_hwio_chain.py`` asserts the lockstep chain only:
    on a shared VM the wall-clock chain's error depends on the machine's load."""
    import tempfile

    from pybench.commissioning.demo import track_on_chain
    from pybench.hil.hwio_chain import RIG_CONFIG

    controller = Path(__file__).resolve().parents[1] / "config" / "reference_controller.toml"
    results: dict[str, list[tuple[float, dict]]] = {"wall": [], "lockstep": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            for mode in results:
                error, m = track_on_chain(controller, RIG_CONFIG, Path(tmp) / f"{mode}{i}.lcmlog", seed=i + 1,
                                          lockstep=mode == "lockstep")
                results[mode].append((error, m))
                print(f"chain run {i + 1}/{runs} ({mode}): {error:.2f} mm dynamic, "
                      f"{m['mean_static_error_mm']:.2f} mm static, {m['stalls']} stalls, {m['wall_s']:.1f} s wall",
                      file=sys.stderr, flush=True)
    figures = {}
    for mode, rows in results.items():
        figures[f"chain_{mode}_dynamic_error_mm"] = statistics.median(e for e, _ in rows)
        print(f"bench: chain_{mode}_dynamic_error_median {figures[f'chain_{mode}_dynamic_error_mm']:.2f} mm "
              f"(worst {max(e for e, _ in rows):.2f} mm, stalls {[m['stalls'] for _, m in rows]})")
    simulated_s = statistics.median(m["simulated_s"] for _, m in results["lockstep"])
    figures["chain_lockstep_realtime_factor"] = simulated_s / statistics.median(m["wall_s"] for _, m in
                                                                                results["lockstep"])
    print(f"bench: chain_lockstep_realtime_factor {figures['chain_lockstep_realtime_factor']:.2f} x")
    return figures


def inproc_bench(repeats: int = 5) -> dict[str, float]:
    """The paper-like scenario (10 s, AMSMC) in process, ``repeats`` times after a warm-up.

    Two figures, medians: the whole :func:`pybench.campaign.inproc.run_inproc` call
    (building the loop and the rig, stepping, and turning the recording into
    the run's messages), and the stepping alone (``PlantRun.wall_s``).
    """
    from pybench.campaign.inproc import run_inproc
    from pybench.scenario import load_scenario, scaled_controller_text

    repo = Path(__file__).resolve().parents[1]
    scenario = load_scenario(repo / "scenarios" / "paper_like.toml").for_law("amsmc")
    text = scaled_controller_text(scenario.controller_path, scenario.law, scenario.phi_scale, scenario.psi_scale)
    run_inproc(scenario, text, str(scenario.controller_path))  # warm-up: numba compile or cache load
    whole, stepping = [], []
    for i in range(repeats):
        start = time.perf_counter()
        run = run_inproc(scenario, text, str(scenario.controller_path))
        whole.append(time.perf_counter() - start)
        stepping.append(run.plant.wall_s)
        print(f"inproc run {i + 1}/{repeats}: {whole[-1] * 1e3:.1f} ms wall, "
              f"{scenario.duration_s / whole[-1]:.0f}x real time", file=sys.stderr, flush=True)
    figures = {"inproc_realtime_factor": scenario.duration_s / statistics.median(whole),
               "inproc_stepping_realtime_factor": scenario.duration_s / statistics.median(stepping)}
    print(f"inproc: {scenario.samples} samples ({scenario.duration_s:g} s simulated) of {scenario.name}, AMSMC, "
          f"the bound ControlLoop stepped in process, median of {repeats}")
    print(f"bench: inproc_realtime_factor {figures['inproc_realtime_factor']:.1f} x")
    print(f"bench: inproc_stepping_realtime_factor {figures['inproc_stepping_realtime_factor']:.1f} x")
    return figures


def lockstep_bench(repeats: int = 3) -> dict[str, float]:
    """The lockstep closed loop of the 9 s paper-like scenario, beside its floor.

    The same plant loop (:func:`pybench.hil.plant_node.run_plant`) runs, in
    alternation, against ``amsmc-controller`` (the closed loop) and against a
    bare LCM echo (``amsmc-bench-loop --echo``: sensor_t in, command_t out, no
    control), ``repeats`` times each; the medians are compared. No logger
    runs, so the figure is the loop's own. Prints ``bench:`` lines and returns
    the figures.
    """
    import dataclasses

    from pybench.build_tree import build_dir
    from pybench.hil.lcm_link import free_udpm_url
    from pybench.hil.plant_node import run_plant
    from pybench.hil.processes import ControllerProcess, ManagedProcess
    from pybench.scenario import load_scenario

    repo = Path(__file__).resolve().parents[1]
    scenario = load_scenario(repo / "scenarios" / "paper_like.toml")
    scenario = dataclasses.replace(scenario, duration_s=scenario.trajectory_start_s + scenario.trajectory.duration_s)
    echo_binary = build_dir() / "cpp" / "amsmc-bench-loop"
    walls = {"controller": [], "echo": []}
    for i in range(repeats):
        for peer in ("controller", "echo"):
            url = free_udpm_url()
            if peer == "controller":
                proc = ControllerProcess(scenario.controller_path, url, ["--watchdog-timeout", "5"])
            else:
                proc = ManagedProcess([str(echo_binary), "--echo", url, "--rt-priority", "0"])
            with proc:
                proc.wait_for_line("ready")
                run = run_plant(scenario, url)
            walls[peer].append(run.wall_s)
            print(f"lockstep run {i + 1}/{repeats} against the {peer}: {run.wall_s:.3f} s wall, "
                  f"{scenario.duration_s / run.wall_s:.1f}x real time", file=sys.stderr, flush=True)
    loop, floor = statistics.median(walls["controller"]), statistics.median(walls["echo"])
    figures = {
        "lockstep_wall_s": loop,
        "lockstep_realtime_factor": scenario.duration_s / loop,
        "lockstep_echo_floor_realtime_factor": scenario.duration_s / floor,
        "lockstep_vs_echo_ratio": loop / floor,
    }
    print(f"lockstep: {scenario.samples} samples ({scenario.duration_s:g} s simulated) of {scenario.name}, "
          f"Python plant <-> amsmc-controller over udpm, median of {repeats}")
    print(f"bench: lockstep_wall_s {figures['lockstep_wall_s']:.3f} s")
    print(f"bench: lockstep_realtime_factor {figures['lockstep_realtime_factor']:.1f} x")
    print(f"bench: lockstep_echo_floor_realtime_factor {figures['lockstep_echo_floor_realtime_factor']:.1f} x")
    print(f"bench: lockstep_vs_echo_ratio {figures['lockstep_vs_echo_ratio']:.2f} x")
    return figures


def campaign_bench(workers=(1, 2), probes: int = 8, repeats: int = 3) -> dict[str, float]:
    """``campaigns/bench.toml`` (20 s runs, 2 laws) through the campaign engine on a local Ray
    with 1, then 2 workers.

    Each Ray session is warmed up first (a campaign of one draw per worker: imports,
    numba's cache, the bindings), then the whole campaign runs ``repeats`` times
    through :func:`pybench.campaign.campaigns.run_campaign` (its batches, its rows
    written to parquet, its summary), each into a directory of its own; the figure is
    runs per wall minute of the call, the median of the repeats.

    Before that, in this process, ``probes`` of the same runs, each timed three ways:
    the whole campaign run (:func:`pybench.campaign.campaigns.run_one`: the scenario of
    the draw, the in-process engine, the metrics), the engine's call alone
    (:func:`pybench.campaign.inproc.run_inproc`) and its stepping alone.
    ``campaign_fixed_cost_ms_per_run`` is the median whole run less the median
    stepping: what a run costs beyond simulating it. ``campaign_vs_inproc_ratio``
    is the 2-worker campaign's runs per core-second against the engine's call alone
    in this process.
    """
    import tempfile

    import ray

    from pybench.campaign.campaigns import load_campaign, run_campaign, run_one, start_local_ray
    from pybench.campaign.inproc import run_inproc
    from pybench.scenario import scaled_controller_text

    repo = Path(__file__).resolve().parents[1]
    campaign = load_campaign(repo / "campaigns" / "bench.toml")
    pairs = [(d, law) for d in range(campaign.draws) for law in campaign.laws]
    whole, engine, stepping = [], [], []
    for law in campaign.laws:
        run_one(campaign, 0, law)  # warm: numba's cache, the bindings, the files

    def time_whole(d: int, law: str) -> None:
        start = time.perf_counter()
        run_one(campaign, d, law)
        whole.append(time.perf_counter() - start)

    def time_engine(d: int, law: str) -> None:
        scenario = campaign.scenario(d, law)
        text = scaled_controller_text(scenario.controller_path, scenario.law, scenario.phi_scale, scenario.psi_scale)
        start = time.perf_counter()
        run = run_inproc(scenario, text, str(scenario.controller_path))
        engine.append(time.perf_counter() - start)
        stepping.append(run.plant.wall_s)

    for i, (d, law) in enumerate(pairs[:probes]):
        for timing in (time_whole, time_engine) if i % 2 == 0 else (time_engine, time_whole):  # neither always warm
            timing(d, law)
    fixed_ms = (statistics.median(whole) - statistics.median(stepping)) * 1e3
    print(f"campaign: one run of {campaign.duration_s:g} s in this process, median of {len(whole)}: "
          f"{statistics.median(whole) * 1e3:.1f} ms whole, {statistics.median(engine) * 1e3:.1f} ms the engine's "
          f"call, {statistics.median(stepping) * 1e3:.1f} ms its stepping", file=sys.stderr, flush=True)
    figures = {}
    with tempfile.TemporaryDirectory(prefix="amsmc-campaign-bench-") as tmp:
        for n in workers:
            start_local_ray(n)
            try:
                run_campaign(campaign, Path(tmp) / f"warm-{n}", runs=n, progress=False, figures=False)
                walls = []
                for i in range(repeats):
                    start = time.perf_counter()
                    summary = run_campaign(campaign, Path(tmp) / f"{n}-{i}", progress=False, figures=False)
                    walls.append(time.perf_counter() - start)
                    errors = sum(s["errors"] for s in summary["laws"].values())
                    print(f"campaign: {len(pairs)} runs of {campaign.duration_s:g} s with {n} worker(s) in "
                          f"{walls[-1]:.2f} s, {errors} errors", file=sys.stderr, flush=True)
            finally:
                ray.shutdown()
            figures[n] = len(pairs) / statistics.median(walls) * 60.0
    print(f"bench: campaign_fixed_cost_ms_per_run {fixed_ms:.1f} ms")
    if 2 in figures:
        per_core_second = figures[2] / 60.0 / 2
        print(f"bench: campaign_vs_inproc_ratio {per_core_second * statistics.median(engine):.2f} x")
    for n, rate in figures.items():
        print(f"bench: campaign_runs_per_minute_{n}_worker{'s' if n > 1 else ''} {rate:.0f} runs/min")
    if 1 in figures and 2 in figures:
        print(f"bench: campaign_scaling_2_workers {figures[2] / figures[1]:.2f} x")
    return figures
