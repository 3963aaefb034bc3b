"""A commissioning run through the real chain: bench -> LCM -> amsmc-hwio -> Modbus/TCP -> rig.

**The bench drives the valve itself** (``command_t`` straight to the driver),
rather than through an open-loop mode of ``amsmc-controller``:

* the controller cannot start without the ``[model]`` block that this run is
  there to identify, and its state machine, trajectory checks and soft-stroke
  fault are built for tracking a trajectory with a known model, not for
  pressing the carriage into an end stop;
* the programme reacts to every sample (a step ends when the pressures
  settle, or before the force that holds the carriage against its stop gets
  too small; the friction moves close a loop on position), which is Python
  code beside the fit that reads it, not a new mode of the real-time core;
* to the driver the bench is one more command source: it latches to the
  bench's ``instance_id`` like to a controller's, so its one-source rule, its
  command watchdog (no ``command_t`` for ``command_timeout_periods``: the
  safe voltage) and its safe voltage on exit all stay in force. If the bench
  dies, stalls or loses the link, the driver writes the safe voltage by
  itself.

The bench answers each ``sensor_t`` with one ``command_t`` echoing its
``seq``, and enforces the limits of the commissioning file on every sample
(:class:`~pybench.commissioning.programme.StepRunner`). Any breach, Ctrl-C
(SIGINT or SIGTERM), a lost link (no sample for ``link_timeout_s``, or the
driver reporting its Modbus link down or a foreign source) aborts the run: the
bench sends the safe voltage until the driver confirms it (or for half a
second), records an ``abort`` segment, stops the logger cleanly and keeps
every log written so far.

Each step is recorded by its own logger process into ``DIR/<step>.lcmlog``,
with a ``commission_setup_t`` (the commissioning file) at its start and a
``commission_segment_t`` at the end of each segment, so that ``pybench
identify --from-log`` needs nothing else. The logger is ``amsmc-logger`` by
default (lcm-logger's file format and event numbering, with a deep
subscription queue) and lcm-logger with ``--logger lcm-logger``: at the
run's 2 kHz (sensor_t and command_t at 1 kHz each) lcm-logger kept every
message in some runs and lost bursts of 40-50 messages in others on the
shared 2-core machine (its queue of 30 is 15 ms here), which the fit rides
through (it resamples and masks gaps) but a complete log cannot. Each log's
completeness is checked and reported. The logger is started with a
parent-death signal: if the bench is killed outright, the logger gets SIGINT,
its clean stop, and the log is closed whole.
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import random
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import lcm

from pybench.commissioning.config import CommissioningConfig
from pybench.commissioning.programme import STEPS, AbortRun, Sample, Segment, StepRunner
from pybench.hil.auth import Signer
from pybench.hil.lcm_link import Channels, import_lcmtypes
from pybench.hil.processes import ManagedProcess
from pybench.hil.runner import LOGGED_CHANNELS, RECV_BUF, wait_for_logger, lcm_logger_binary, logger_binary

__all__ = ["SEGMENT_CHANNEL", "SETUP_CHANNEL", "CommissioningResult", "StepOutcome", "run_commissioning"]

SETUP_CHANNEL = "AMSMC_COMMISSION_SETUP"
SEGMENT_CHANNEL = "AMSMC_COMMISSION_SEGMENT"
HWIO_STATUS_CHANNEL = "AMSMC_HWIO_STATUS"
SAFE_CONFIRM_S = 0.5  # s: at most this long the bench sends the safe voltage after an abort
FOREIGN_LISTEN_S = 0.3  # s: before starting, listen for another command source on the channel
FIRST_SAMPLE_S = 5.0  # s: then wait at most this long for the driver's samples to flow steadily
STEADY_SAMPLES = 200  # samples since the driver last reported its link down
# s: a step's first sample may come this late (the driver's answer wait, then its watchdog trip,
# when the sample the driver awaits an answer to never reached the bench); after it, link_timeout_s
FIRST_STEP_SAMPLE_S = 2.0
PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class StepOutcome:
    """One step of a run: its log, how it ended, and what the log holds."""

    step: str
    log: str
    completed: bool
    abort_reason: str
    samples: int
    segments: int
    log_complete: bool | None = None
    log_missing: str = ""


@dataclass(frozen=True)
class CommissioningResult:
    """What :func:`run_commissioning` did; ``aborted`` with the reason if a step did not finish."""

    out_dir: str
    steps: tuple[StepOutcome, ...]
    aborted: bool
    abort_reason: str = ""
    logs: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict:
        return asdict(self)


def _parent_death_signal(signum: int):
    """preexec_fn: the child gets ``signum`` when the bench dies (Linux prctl)."""
    libc = ctypes.CDLL(None, use_errno=True)

    def apply() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0)

    return apply


def _start_logger(kind: str, url: str, log_path: Path) -> ManagedProcess:
    log_path.unlink(missing_ok=True)
    if kind == "lcm-logger":
        args = [str(lcm_logger_binary()), f"--lcm-url={url}", f"--channel={LOGGED_CHANNELS}", "--quiet",
                str(log_path)]
    elif kind == "amsmc-logger":
        args = [str(logger_binary()), "--lcm-url", url, "--channel", LOGGED_CHANNELS, "--quiet",
                "--flush-interval", "50", str(log_path)]
    else:
        raise ValueError(f"logger must be 'lcm-logger' or 'amsmc-logger', got {kind!r}")
    logger = ManagedProcess(args, fifo_priority=10)
    # ManagedProcess has no hook for a second preexec function, so start it here the same way.
    import subprocess
    import threading

    logger.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                   text=True, start_new_session=True,
                                   preexec_fn=_parent_death_signal(signal.SIGINT))
    for stream, sink in ((logger.proc.stdout, logger.stdout_lines), (logger.proc.stderr, logger.stderr_lines)):
        threading.Thread(target=logger._collect, args=(stream, sink), daemon=True).start()
    wait_for_logger(logger, url, log_path)
    return logger


def _stop_logger(logger: ManagedProcess) -> None:
    if logger.proc is not None and logger.proc.poll() is None:
        time.sleep(0.1)  # the last messages reach it
        os.killpg(logger.proc.pid, signal.SIGINT)  # its clean stop: drain, flush, close
    logger.stop()


class _HoldSafe:
    """Between two steps (the logger stopped and started, the log checked): a thread answers
    every sample with the safe voltage, so that the driver's watchdog never trips, no backlog
    builds up, and in lockstep the rig goes on at the safe voltage as it would on the wall clock."""

    def __init__(self, link: _Link, safe_voltage_v: float) -> None:
        self.link, self.safe_voltage_v = link, safe_voltage_v
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="commission-hold-safe", daemon=True)
        self.error: AbortRun | None = None

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                self.link.handle(20)
            except AbortRun as error:  # LCM failed: reported by the next step's own handling
                self.error = error
                return

    def __enter__(self) -> _HoldSafe:
        link, v = self.link, self.safe_voltage_v
        link.on_sample = lambda s, utime: link.command(v, s.seq, utime)
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join()
        self.link.on_sample = None


class _Link:
    """The bench's end of LCM: samples in, commands and commissioning records out.

    With a key (``signer``), everything it publishes is signed and a sample is used
    only when validly signed (the others are counted in ``refused_samples``), as the
    controller does; without one, unsigned, on this host only."""

    def __init__(self, url: str, channels: Channels, signer: Signer | None = None) -> None:
        self.types = import_lcmtypes()
        self.lc = lcm.LCM(url)
        self.channels = channels
        self.signer = signer if signer is not None else Signer(None)
        self.refused_samples = 0
        self.instance_id = 0
        while self.instance_id == 0:
            self.instance_id = random.SystemRandom().getrandbits(63)
        self.sample_count = 0  # a count, not a list: a growing list of objects makes the garbage collector pause
        self.hwio = None
        self.foreign: set[int] = set()
        self.on_sample = None
        self._command_seq = 0
        self._segment_seq = 0
        subs = [self.lc.subscribe(channels.sensor, self._sensor),
                self.lc.subscribe(channels.prefix + HWIO_STATUS_CHANNEL, self._hwio),
                self.lc.subscribe(channels.command, self._command)]
        for sub in subs:
            sub.set_queue_capacity(1_000_000)
        self._subs = subs

    def handle(self, timeout_ms: int) -> int:
        """``lc.handle_timeout``, where a signal that interrupts the wait is no error (it set the stop flag)."""
        try:
            return self.lc.handle_timeout(timeout_ms)
        except OSError:  # select() interrupted by a signal (EINTR), or LCM failed: once more to tell
            time.sleep(0.001)  # the signal's Python handler runs (it sets the stop flag)
            try:
                return self.lc.handle_timeout(timeout_ms)
            except OSError as error:
                if _STOP.reason:
                    return 0
                raise AbortRun(f"LCM failed: {error}") from None

    def close(self) -> None:
        for sub in self._subs:
            self.lc.unsubscribe(sub)
        self._subs = []

    def _sensor(self, channel: str, data: bytes) -> None:
        if self.signer.enabled and self.signer.verify(channel, data) != "valid":
            self.refused_samples += 1
            return
        m = self.types.sensor_t.decode(data)
        s = Sample(m.utime * 1e-6, m.seq, m.position_m, m.pressure_p_pa, m.pressure_n_pa)
        self.sample_count += 1
        if self.on_sample is not None:
            self.on_sample(s, m.utime)

    def _hwio(self, _channel: str, data: bytes) -> None:
        try:
            self.hwio = self.types.hwio_status_t.decode(data)
        except ValueError:
            pass

    def _command(self, _channel: str, data: bytes) -> None:
        try:
            m = self.types.command_t.decode(data)
        except ValueError:
            self.foreign.add(0)
            return
        if m.instance_id != self.instance_id:
            self.foreign.add(m.instance_id)

    def command(self, u_v: float, sample_seq: int, sample_utime: int) -> None:
        m = self.types.command_t()
        self._command_seq += 1
        m.utime, m.seq, m.instance_id = sample_utime, self._command_seq, self.instance_id
        m.sensor_seq, m.sensor_utime, m.u_v, m.state = sample_seq, sample_utime, float(u_v), 1
        self._publish(self.channels.command, m)

    def _publish(self, channel: str, message) -> None:
        self.lc.publish(channel, self.signer.sign(channel, message.encode()))

    def setup(self, step: str, config: CommissioningConfig, seq: int) -> None:
        m = self.types.commission_setup_t()
        m.utime, m.seq, m.step = int(time.time() * 1e6), seq, step
        m.commissioning_toml, m.source_path = config.text, config.source
        self._publish(self.channels.prefix + SETUP_CHANNEL, m)

    def segment(self, seg: Segment, utimes: dict[int, int]) -> None:
        m = self.types.commission_segment_t()
        self._segment_seq += 1
        m.utime, m.seq, m.step, m.kind = int(time.time() * 1e6), self._segment_seq, seg.step, seg.kind
        m.first_sensor_seq, m.last_sensor_seq = seg.first_seq, seg.last_seq
        m.first_sensor_utime = int(round(seg.first_t_s * 1e6))
        m.last_sensor_utime = int(round(seg.last_t_s * 1e6))
        m.u_v, m.end_stop, m.velocity_m_s, m.ended_by = seg.u_v, seg.end_stop, seg.velocity_m_per_s, seg.ended_by
        m.detail = seg.detail
        self._publish(self.channels.prefix + SEGMENT_CHANNEL, m)


class _StopFlag:
    """SIGINT and SIGTERM set a flag that the loop reads between messages: an exception
    raised at an arbitrary point (inside the programme's generator, or inside LCM's
    callback) could leave the step without its abort record."""

    def __init__(self) -> None:
        self.reason = ""

    def __call__(self, signum, _frame) -> None:
        self.reason = self.reason or f"stopped by {signal.Signals(signum).name}" + (
            " (the operator)" if signum == signal.SIGINT else "")


_STOP = _StopFlag()


def _run_step(link: _Link, config: CommissioningConfig, step: str, setup_seq: int, link_timeout_s: float,
              safe_voltage_v: float, step_timeout_s: float, caution: float = 1.0) -> tuple[bool, str, int, int]:
    """Drive one step to its end or an abort; returns (completed, reason, samples, segments)."""
    runner = StepRunner(config, step, on_segment=lambda seg: link.segment(seg, {}),
                        safe_voltage_v=safe_voltage_v, caution=caution)
    # Samples queued since the hold stopped are old: the newest is answered with the safe voltage
    # and the programme starts on fresh ones (a backlog would run the loop on stale positions, and
    # an answer to each old sample is a write the driver makes for nothing).
    queued: list[tuple[Sample, int]] = []
    link.on_sample = lambda s, utime: queued.append((s, utime))
    while link.handle(0) > 0:
        pass
    if queued:
        link.command(safe_voltage_v, queued[-1][0].seq, queued[-1][1])
    link.setup(step, config, setup_seq)
    failure: list[str] = []
    count = [0]

    def on_sample(s: Sample, utime: int) -> None:
        count[0] += 1
        if failure:
            link.command(safe_voltage_v, s.seq, utime)
            return
        try:
            u = runner.on_sample(s)
        except AbortRun as error:
            failure.append(str(error))
            u = safe_voltage_v
        link.command(u, s.seq, utime)

    link.on_sample = on_sample
    reason = ""
    started = time.monotonic()
    last_count, last_progress = 0, time.monotonic()
    try:
        while not runner.done and not failure:
            link.handle(20)
            now = time.monotonic()
            if count[0] != last_count:
                last_count, last_progress = count[0], now
            elif now - last_progress > (link_timeout_s if count[0] else FIRST_STEP_SAMPLE_S):
                raise AbortRun(f"lost link: no sample from the driver for "
                               f"{link_timeout_s if count[0] else FIRST_STEP_SAMPLE_S} s")
            if link.hwio is not None and link.hwio.connected == 0:
                raise AbortRun(f"lost link: the driver reports its I/O link down ({link.hwio.last_error!r})")
            if link.hwio is not None and link.hwio.foreign_fault:
                raise AbortRun(f"the driver holds the safe voltage: another command source "
                               f"({link.hwio.foreign_source_id}) is on the channel")
            if link.foreign:
                raise AbortRun(f"another command source on {link.channels.command}: {sorted(link.foreign)}")
            if now - started > step_timeout_s:
                raise AbortRun(f"step {step!r} did not finish within {step_timeout_s:.0f} s")
            if _STOP.reason:
                raise AbortRun(_STOP.reason)
        if failure:
            reason = failure[0]
    except AbortRun as error:
        reason = str(error)
    if reason:
        runner.abort(reason)
        _send_safe(link, safe_voltage_v)
    link.on_sample = None
    # a few more samples answered with the safe voltage so that the last command is on the log
    return not reason, reason, count[0], len(runner.prog.segments)


def _send_safe(link: _Link, safe_voltage_v: float) -> None:
    """Answer samples with the safe voltage until the driver reports it written (or SAFE_CONFIRM_S)."""
    link.on_sample = lambda s, utime: link.command(safe_voltage_v, s.seq, utime)
    deadline = time.monotonic() + SAFE_CONFIRM_S
    while time.monotonic() < deadline:
        link.handle(20)
        if link.hwio is not None and link.hwio.last_u_v == safe_voltage_v and link.hwio.connected:
            break


def run_commissioning(config: CommissioningConfig, out_dir: str | Path, url: str, channel_prefix: str = "",
                      steps: tuple[str, ...] = STEPS, logger: str = "amsmc-logger", link_timeout_s: float = 0.2,
                      safe_voltage_v: float = 0.0, step_timeout_s: float = 900.0,
                      rt_priority: int = 0, caution: float = 1.0,
                      signer: Signer | None = None) -> CommissioningResult:
    """Run the programme's steps through the chain on ``url``, one log per step in ``out_dir``.

    The driver (``amsmc-hwio``) must be running on ``url``; nothing else may
    command the valve. Returns when every step has finished or one aborted;
    the logs of every step run so far are kept either way. ``caution`` (<= 1)
    scales the programme's speeds and loop down (a retry after a limit abort).
    ``signer``: with the driver's key, every command and record is signed and
    only signed samples are used (a URL off the host needs one).
    """
    from pybench.hil.logs import check_complete, read_log

    for step in steps:
        if step not in STEPS:
            raise ValueError(f"steps must be among {list(STEPS)}, got {step!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    url = url if "recv_buf_size" in url else f"{url}{'&' if '?' in url else '?'}recv_buf_size={RECV_BUF}"
    if rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        except (PermissionError, OSError) as error:
            print(f"commission: warning: SCHED_FIFO {rt_priority} refused ({error}); running at normal priority",
                  file=sys.stderr)
    _STOP.reason = ""
    previous = {signum: signal.signal(signum, _STOP) for signum in (signal.SIGINT, signal.SIGTERM)}
    link = _Link(url, Channels(channel_prefix), signer)
    outcomes: list[StepOutcome] = []
    reason = ""
    try:
        deadline = time.monotonic() + FOREIGN_LISTEN_S
        while time.monotonic() < deadline:
            link.handle(20)
        if link.foreign:
            raise AbortRun(f"another command source is on {link.channels.command} ({sorted(link.foreign)}): "
                           "stop the controller before commissioning")
        # The link must be up and samples flowing steadily before anything moves (a driver that
        # has just started may still be reconnecting); from the first step on, a loss aborts.
        deadline = time.monotonic() + FIRST_SAMPLE_S
        steady_from = 0
        while time.monotonic() < deadline and not _STOP.reason:
            link.handle(20)
            if link.hwio is not None and not link.hwio.connected:
                steady_from = link.sample_count
            if link.sample_count - steady_from >= STEADY_SAMPLES and link.hwio is not None:
                break
        if _STOP.reason:
            raise AbortRun(_STOP.reason)
        if link.sample_count - steady_from < STEADY_SAMPLES:
            unsigned = (f"; {link.refused_samples} samples refused as not signed with the key: does the driver "
                        "have it (--key-file)?" if link.refused_samples else "")
            raise AbortRun(f"no steady samples from the driver on {url} within {FOREIGN_LISTEN_S + FIRST_SAMPLE_S:.1f} "
                           f"s ({link.sample_count} samples): is amsmc-hwio running and connected to the I/O module?"
                           + unsigned)
        for i, step in enumerate(steps, start=1):
            log_path = out / f"{step}.lcmlog"
            with _HoldSafe(link, safe_voltage_v):
                proc = _start_logger(logger, url, log_path)
                # A full collection of the garbage collector stalls the loop for tens of ms (the
                # driver's command watchdog trips at 20): collect now, then only by reference counts.
                gc.collect()
            gc.disable()
            try:
                completed, reason, n, nseg = _run_step(link, config, step, i, link_timeout_s, safe_voltage_v,
                                                       step_timeout_s, caution)
            finally:
                gc.enable()
                with _HoldSafe(link, safe_voltage_v):
                    _stop_logger(proc)
            complete, missing = None, ""
            with _HoldSafe(link, safe_voltage_v):
                try:
                    contents = read_log(log_path)
                    check = check_complete(contents, channel_prefix)
                    # Commands answering samples from before the log (the safe answers while the
                    # logger started) are expected; every seq in between must be there.
                    complete = check.sensor.complete and check.command.complete
                    missing = "; ".join(c.describe() for c in (check.sensor, check.command) if not c.complete)
                except Exception as error:  # noqa: BLE001 - reported, the log is kept
                    missing = f"could not check the log: {error}"
            outcomes.append(StepOutcome(step, str(log_path), completed, reason, n, nseg, complete, missing))
            print(f"commission: {step}: {'done' if completed else 'ABORTED: ' + reason}, {n} samples, "
                  f"{nseg} segments, log {log_path}" + (f" (incomplete: {missing})" if missing else ""),
                  flush=True)
            if not completed:
                break
            if _STOP.reason:  # between two steps
                reason = _STOP.reason
                break
    except AbortRun as error:
        reason = str(error)
        print(f"commission: ABORTED before the first step: {reason}", file=sys.stderr, flush=True)
    finally:
        link.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    aborted = bool(reason) or len(outcomes) < len(steps)
    result = CommissioningResult(str(out), tuple(outcomes), aborted, reason, tuple(o.log for o in outcomes))
    (out / "commission.json").write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    return result

