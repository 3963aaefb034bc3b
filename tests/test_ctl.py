"""``python -m pybench ctl``, the operator's console, through the real chain:
amsmc-controller <-> LCM <-> amsmc-hwio <-> Modbus/TCP <-> the virtual rig, each
a real process on its own ports, in lockstep (the rig integrates one period
per read, so the chain runs on simulation time and a loaded machine only slows
it down). Every ctl command runs as its own process, as an operator runs it,
and the test checks what it printed against what the controller itself
reports in its status_t, read here by a client of its own.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from pybench.hil.lcm_link import free_udpm_url
from pybench.trajectories import TrajectoryLimits

LIMITS = TrajectoryLimits.from_controller_config(
    os.path.join(os.path.dirname(__file__), "..", "config", "reference_controller.toml"))


# How long a ctl command waits for the controller's status (its --timeout, 2 s by default):
# long enough here for a loaded shared machine, where the chain can stall for seconds.
ANSWER = ["--timeout", "30"]


def ctl(url, repo_dir, *args, timeout=120):
    """Run ``pybench ctl ARGS --json``; (exit code, the JSON outcome, stderr)."""
    answer = [] if "--timeout" in args else ANSWER
    cmd = [sys.executable, "-m", "pybench", "ctl", *args, "--lcm-url", url, "--json", *answer]
    done = subprocess.run(cmd, cwd=repo_dir, capture_output=True, text=True, timeout=timeout)
    lines = [line for line in done.stdout.splitlines() if line.strip()]
    assert lines, f"pybench ctl {' '.join(args)} printed no outcome (exit {done.returncode}): {done.stderr}"
    return done.returncode, (json.loads(lines[-1]) if lines else None), done.stderr, lines


def fresh(client):
    """The controller's status after everything sent so far (a status that arrives from now on)."""
    client.drain()
    return client.wait_status(timeout_s=5, after=client.statuses_seen)


def test_status_enable_move_hold_disable_and_the_refusals_before_anything_is_sent(chain):
    url, client, repo = chain
    code, out, err, _ = ctl(url, repo, "status")
    assert code == 0, err
    s = fresh(client)
    assert out["state"] == "IDLE" == {0: "IDLE"}[s.state]
    assert out["status"]["instance_id"] == f"{s.instance_id & 0xFFFFFFFFFFFFFFFF:016x}"
    assert out["status"]["config_sha256"] == s.config_sha256
    assert out["status"]["law"] == s.law == "amsmc"
    assert out["driver"]["connected"] == 1  # the driver's hwio_status_t is heard and its link is up

    # The readout an operator reads: the same status, as text.
    text = subprocess.run([sys.executable, "-m", "pybench", "ctl", "status", "--lcm-url", url, *ANSWER], cwd=repo,
                          capture_output=True, text=True, timeout=60)
    assert text.returncode == 0, text.stderr
    assert f"controller {out['instance_id']}  law amsmc" in text.stdout
    assert "state      IDLE  fault none (0)" in text.stdout and "driver     link up" in text.stdout, text.stdout
    watch = subprocess.run([sys.executable, "-m", "pybench", "ctl", "status", "--watch", "--count", "2",
                            "--lcm-url", url, *ANSWER], cwd=repo, capture_output=True, text=True, timeout=120)
    assert watch.returncode == 0 and watch.stdout.count("state      IDLE") == 2, watch.stdout + watch.stderr

    # The watch view: one JSON line per refresh, each a live status (its seq moves on).
    code, out, err, lines = ctl(url, repo, "status", "--watch", "--count", "3", "--interval", "0.05")
    assert code == 0, err
    seqs = [json.loads(line)["status"]["seq"] for line in lines]
    assert len(seqs) == 3 and seqs == sorted(seqs) and seqs[0] < seqs[-1]

    # A move while IDLE reaches the controller, which refuses it and says why.
    y0 = client.sensor.position_m
    target = y0 + (0.05 if y0 < 0 else -0.05)
    rejected = fresh(client).rejected_trajectories
    code, out, err, _ = ctl(url, repo, "move", "--to", repr(target), "--in", "1")
    assert code == 1 and out["outcome"] == "refused", (out, err)
    assert "controller is IDLE; enable first" in out["reason"]
    assert fresh(client).rejected_trajectories == rejected + 1

    code, out, err, _ = ctl(url, repo, "enable")
    assert (code, out["outcome"], out["state"]) == (0, "accepted", "RUNNING"), (out, err)
    s = fresh(client)
    assert s.state == 1 and s.trajectory_seq == -1

    # Beyond the soft stroke, or too fast: refused by ctl, nothing sent (the controller's
    # counters and its active trajectory do not move).
    code, out, err, _ = ctl(url, repo, "move", "--to", "0.3")
    assert code == 2 and out["outcome"] == "not sent"
    assert "--to 0.3 m is beyond the soft stroke [-0.24, 0.24] m" in out["reason"]
    code, out, err, _ = ctl(url, repo, "move", "--to", repr(target), "--in", "0.01")
    # The smoothstep's peak acceleration (7.5 D / T^2) breaks 20 m/s^2 before its speed breaks 1 m/s.
    assert code == 2 and "|acceleration|" in out["reason"] and "exceeds the limit 20 m/s^2" in out["reason"], out
    assert out["reason"].endswith("give a longer --in or a lower --speed"), out
    code, out, err, _ = ctl(url, repo, "move", "--to", repr(target), "--speed", "2")
    assert code == 2 and "--speed must be in (0, 1] m/s" in out["reason"], out
    s = fresh(client)
    assert s.rejected_trajectories == rejected + 1 and s.trajectory_seq == -1

    # The move: done when its last knot has played on the sample clock.
    held = fresh(client)
    y_held = held.reference[0] + held.error[0]  # y = y_d + e: the carriage, held since the enable
    t0 = time.monotonic()
    code, out, err, _ = ctl(url, repo, "move", "--to", repr(target), "--in", "1")
    wall = time.monotonic() - t0
    assert (code, out["outcome"]) == (0, "done"), (out, err)
    s = fresh(client)
    assert s.trajectory_seq == out["trajectory_seq"] and s.state == 1
    # After its last knot the controller holds the final point exactly, at rest; the time it
    # reports on the trajectory is past the last knot's, as ctl read it.
    assert s.reference[0] == target and s.reference[1] == 0.0
    assert s.trajectory_time_s >= 1.0
    # The chain holds a rest to well under 1 mm (test_hwio_chain: < 1 mm static on the
    # paper-like scenario); 3 mm, a fifth of the 50 mm move, only says it arrived.
    assert abs(s.error[0]) < 3e-3, s.error[0]
    assert abs(out["final_error_m"]) < 3e-3
    # It started from the measured position: the held carriage moves by much less than the
    # controller's start tolerance (5 mm) between two reads.
    assert out["from_m"] == pytest.approx(y_held, abs=LIMITS.start_tolerance_m)
    print(f"ctl move of 50 mm in 1 s: {out['wall_s']:.3f} s from sending to done in ctl, "
          f"{out['command_wall_s']:.3f} s from its start, {wall:.3f} s for the whole process")

    # Hold at rest: a trajectory that holds where the reference is.
    code, out, err, _ = ctl(url, repo, "hold")
    assert (code, out["outcome"]) == (0, "done"), (out, err)
    s = fresh(client)
    assert s.trajectory_seq == out["trajectory_seq"] and s.reference[0] == target and s.reference[1] == 0.0

    code, out, err, _ = ctl(url, repo, "disable")
    assert (code, out["outcome"], out["state"]) == (0, "accepted", "IDLE"), (out, err)
    assert fresh(client).state == 0


def test_estop_faults_enable_is_refused_until_reset(chain):
    url, client, repo = chain
    assert ctl(url, repo, "enable")[0] == 0
    code, out, err, _ = ctl(url, repo, "estop")
    assert (code, out["outcome"], out["state"]) == (0, "accepted", "FAULT"), (out, err)
    s = fresh(client)
    assert s.state == 2 and s.fault_code == 6 and f"request seq {out['request_seq']}" in s.reason
    code, out, err, _ = ctl(url, repo, "enable")
    assert (code, out["outcome"]) == (1, "refused"), (out, err)
    assert out["reason"] == "enable refused: in FAULT (e-stop); reset first"
    assert fresh(client).state == 2
    code, out, err, _ = ctl(url, repo, "reset")
    assert (code, out["state"]) == (0, "IDLE"), (out, err)
    s = fresh(client)
    assert s.state == 0 and s.fault_code == 0
    assert ctl(url, repo, "enable")[1]["state"] == "RUNNING"


def test_play_a_csv_and_a_toml_file_and_refuse_what_the_controller_would(chain, tmp_path):
    url, client, repo = chain
    assert ctl(url, repo, "enable")[0] == 0
    y0 = fresh(client).reference[0]  # the hold point: where the carriage was when enabled
    step = 0.04 if y0 < 0 else -0.04
    # t, y rows: a smoothstep-shaped 40 mm move over 2 s, 41 rows.
    rows = []
    for i in range(41):
        t = 0.05 * i
        s = t / 2.0
        rows.append((t, y0 + step * (35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7)))
    path = tmp_path / "move.csv"
    path.write_text("t_s,y_m\n" + "".join(f"{t!r},{y!r}\n" for t, y in rows))
    code, out, err, _ = ctl(url, repo, "play", str(path))
    assert (code, out["outcome"], out["knot_count"]) == (0, "done", 41), (out, err)
    s = fresh(client)
    assert s.trajectory_seq == out["trajectory_seq"] and s.reference[0] == rows[-1][1]
    assert abs(s.error[0]) < 3e-3, s.error[0]  # as for the move: arrived, well inside the stroke
    out_seq, rejected = s.trajectory_seq, s.rejected_trajectories

    # More knots than one trajectory_t holds: streamed, in two segments (256 + 45 knots).
    long_path = tmp_path / "long.csv"
    long_path.write_text("".join(f"{0.01 * i!r},{rows[-1][1]!r}\n" for i in range(300)))
    code, out, err, _ = ctl(url, repo, "play", str(long_path))
    assert (code, out["outcome"], out["segments"], out["knot_count"]) == (0, "done", 2, 300), (out, err)
    s = fresh(client)
    assert s.trajectory_seq == out["trajectory_seq"] + 1 and s.rejected_trajectories == rejected
    # A file whose first knot is not where the carriage is: ctl says where to move first.
    far = rows[-1][1] - 2 * step
    far_path = tmp_path / "far.toml"
    far_path.write_text(f"knots = [[0.0, {far!r}, 0.0, 0.0, 0.0], [1.0, {far!r}, 0.0, 0.0, 0.0]]\n")
    code, out, err, _ = ctl(url, repo, "play", str(far_path))
    assert code == 2 and f"move there first: pybench ctl move --to {far:.6g}" in out["reason"], out
    # A malformed row names its line.
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0\n0.1,zero\n")
    code, out, err, _ = ctl(url, repo, "play", str(bad))
    assert code == 2 and "bad.csv:2:" in out["reason"], out
    s = fresh(client)
    assert s.rejected_trajectories == rejected  # none of those reached it

    # The checklist's first move: to the start of the shipped paper-like file, then the file.
    assert ctl(url, repo, "move", "--to", "0", "--in", "1")[0] == 0
    code, out, err, _ = ctl(url, repo, "play", str(repo / "config" / "trajectories" / "paper_like.toml"))
    assert (code, out["outcome"], out["knot_count"], out["duration_s"]) == (0, "done", 7, 9.0), (out, err)
    s = fresh(client)
    assert s.trajectory_seq == out["trajectory_seq"] and s.reference[0] == 0.0 and s.state == 1
    assert abs(s.error[0]) < 3e-3, s.error[0]


def _start_move(url, repo, client, duration_s):
    y0 = fresh(client).reference[0]
    target = y0 + (0.1 if y0 < 0 else -0.1)
    proc = subprocess.Popen([sys.executable, "-m", "pybench", "ctl", "move", "--to", repr(target), "--in",
                             repr(duration_s), "--lcm-url", url, *ANSWER], cwd=repo, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()  # "move: accepted as trajectory N; ..."
    assert "accepted as trajectory" in line, line + proc.stderr.read()
    seq = int(line.split("accepted as trajectory ")[1].split(";")[0])
    client.wait_status(lambda s: s.trajectory_seq == seq and abs(s.reference[1]) > 1e-3, 30)  # moving
    return proc, y0, target, seq


def test_play_streams_a_long_programme_and_the_queue_refuses_and_runs_dry_by_name(chain, tmp_path):
    """A 20 s sinusoid of 1001 knots streamed through the chain in four segments: every one
    taken, no underrun, tracked. Then, by hand: an appended segment whose velocity jumps is
    refused naming the velocity, and the segment it should have followed ends mid-move, so
    the queue runs dry: counted, and the controller stops the reference smoothly."""
    from pybench.trajectories import segments, sinusoid

    url, client, repo = chain
    assert ctl(url, repo, "enable")[0] == 0
    y0 = fresh(client).reference[0]
    centre = y0 + (0.03 if y0 < 0 else -0.03)
    assert ctl(url, repo, "move", "--to", repr(centre), "--in", "1")[0] == 0
    programme = sinusoid(0.03, 0.5, 20.0, center_m=centre, knots_per_period=100)
    assert len(programme) == 1001 and len(segments(programme)) == 4
    path = tmp_path / "sine.toml"
    path.write_text("knots = [\n" + "".join(f"  [{', '.join(repr(float(x)) for x in k)}],\n"
                                            for k in programme.knots) + "]\n")
    code, out, err, _ = ctl(url, repo, "play", str(path), timeout=300)
    assert (code, out["outcome"], out["segments"]) == (0, "done", 4), (out, err)
    s = fresh(client)
    assert s.trajectory_seq == out["trajectory_seq"] + 3 and s.trajectory_tail_seq == s.trajectory_seq
    assert s.rejected_trajectories == 0 and s.trajectory_underruns == 0
    # 60 mm peak to peak at 0.5 Hz (94 mm/s): AMSMC ends it within a few mm of the reference.
    assert abs(s.error[0]) < 3e-3, s.error[0]

    moving = [(0.0, centre, 0.0, 0.0, 0.0), (1.0, centre + 0.005, 0.01, 0.0, 0.0)]  # ends at 10 mm/s
    first = client.send_trajectory(moving)
    client.wait_status(lambda s: s.trajectory_seq == first, 30)
    jump = [(0.0, centre + 0.005, 0.02, 0.0, 0.0), (1.0, centre + 0.02, 0.0, 0.0, 0.0)]
    client.send_trajectory(jump, mode=client.types.trajectory_t.MODE_APPEND)
    s = client.wait_status(lambda s: s.rejected_trajectories == 1, 30)
    assert "first knot does not continue the queued segment's final knot: velocity differs by 0.01 m/s" \
        in s.reason, s.reason
    s = client.wait_status(lambda s: s.trajectory_underruns == 1, 30)
    assert f"trajectory {first}: the queue ran dry" in s.reason and "stopping at" in s.reason, s.reason
    s = client.wait_status(lambda s: s.reference[1] == 0.0, 30)
    assert s.reference[0] == pytest.approx(centre + 0.005 + 0.01 * 0.1 / 2, abs=1e-12)  # v0 T / 2, T = 0.1 s
    assert s.state == 1  # an underrun is no fault


def test_ctrl_c_stops_and_holds_a_second_one_e_stops(chain):
    url, client, repo = chain
    assert ctl(url, repo, "enable")[0] == 0
    proc, y0, target, seq = _start_move(url, repo, client, 5.0)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 5 and "move: stopped; the controller is RUNNING (interrupted: holding)" in err, err
    s = fresh(client)
    # The stop replaced the move and holds at rest, short of the target, past the start.
    assert s.state == 1 and s.trajectory_seq != seq and s.reference[1] == 0.0
    assert min(y0, target) < s.reference[0] < max(y0, target)
    held = s.reference[0]
    assert fresh(client).reference[0] == held

    proc, y0, target, seq = _start_move(url, repo, client, 5.0)
    proc.send_signal(signal.SIGINT)
    line = proc.stderr.readline()
    assert "interrupted: stopping and holding" in line, line
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 5 and "move: e-stopped; the controller is FAULT" in err, err
    s = fresh(client)
    assert s.state == 2 and s.fault_code == 6


def test_help_lists_every_command_and_each_documents_its_exit_codes(repo_dir):
    run = [sys.executable, "-m", "pybench", "ctl"]
    top = subprocess.run(run + ["--help"], cwd=repo_dir, capture_output=True, text=True, timeout=60)
    assert top.returncode == 0
    for name in ("status", "enable", "disable", "estop", "reset", "hold", "move", "play", "set"):
        assert f"    {name} " in top.stdout, name
    for name in ("status", "enable", "disable", "estop", "reset", "hold", "move", "play"):
        text = " ".join(subprocess.run(run + [name, "--help"], cwd=repo_dir, capture_output=True, text=True,
                                       timeout=60).stdout.split())
        assert "Exit codes: 0 accepted" in text and "3 no status from the controller in time" in text, name
    estop = " ".join(subprocess.run(run + ["estop", "--help"], cwd=repo_dir, capture_output=True, text=True,
                                    timeout=60).stdout.split())
    assert "relies on the controller's stop latch" in estop and "no later request can crowd it out" in estop


def test_no_controller_is_no_answer_exit_3(repo_dir, build_dir):
    url = free_udpm_url()  # nobody publishes here
    code, out, err, _ = ctl(url, repo_dir, "enable", "--timeout", "0.3", timeout=60)
    assert (code, out["outcome"], out["state"]) == (3, "no answer", None)
    assert "no controller status on AMSMC_STATUS within 0.3 s" in out["reason"]
