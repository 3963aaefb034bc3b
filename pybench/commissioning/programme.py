"""The commissioning programme: what the bench commands, sample by sample.

During commissioning the bench is the valve's only command source: it answers
every ``sensor_t`` of the driver with a ``command_t`` (see
:mod:`pybench.commissioning.chain` for why not the controller). Each of the
three steps is a generator (:func:`flow_step`, :func:`friction_step`,
:func:`validation_step`) that receives a :class:`Sample` and yields the valve
voltage to apply; it is written as the sequence an engineer would follow by
hand. A :class:`StepRunner` drives a generator, checks every sample against the
limits first (:class:`AbortRun` on any breach, naming it), and records the
segments (:class:`Segment`) that the fit later reads from the log.

The same runner is driven by the real-time chain and, for unit tests and
development, by the simulated rig directly (:func:`run_on_simulator`).

The steps
    (a) ``flow``: at each end stop in turn (+y, then -y), the carriage is
        pressed into the stop (``hold``: u = +-hold_v until both pressures
        settle), then u steps to -+a and back to +-a for each magnitude a, and
        to 0 from below and from above (phi). The chamber at the stop has only
        its dead volume and fills in milliseconds; the other holds the whole
        stroke's volume. A step ends when both pressures settle, at
        ``step_max_s``, or before the force that holds the carriage against
        its stop falls below ``holding_force_margin_n`` (which would let it go).
    (b) ``friction``: trapezoidal moves over ``travel_m`` at each speed, both
        directions, under the bench's position loop; each constant-velocity
        stretch is a ``cruise`` segment.
    (c) ``validation``: the bench loop tracks a chirp (or PRBS) position
        reference; the fit never reads it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass, field

import numpy as np

from pybench.commissioning.config import CommissioningConfig

__all__ = [
    "AbortRun",
    "BenchPositionLoop",
    "Sample",
    "Segment",
    "StepRunner",
    "StepProgramme",
    "STEPS",
    "flow_step",
    "friction_step",
    "make_step",
    "run_on_simulator",
    "trapezoid",
    "validation_reference",
    "validation_step",
]

STEPS = ("flow", "friction", "validation")
SETTLE_WINDOW = 10  # samples averaged at each end of the settle test
SETTLE_SPAN = 50  # samples between the two averages
SETTLE_PA = 1000.0  # Pa: both averages within this: the pressure has settled (< 2e4 Pa/s at 1 kHz)
DWELL_S = 0.4  # s: rest between the friction moves
STOP_REACHED_SPEED_M_PER_S = 0.005  # m/s: the carriage rests when slower than this
VELOCITY_FILTER_TAU_S = 0.01  # s: the monitor's differentiator of position


class AbortRun(RuntimeError):
    """The run stops at once: a limit was exceeded, the link was lost, or the operator stopped it."""


@dataclass(frozen=True)
class Sample:
    """One reading from the driver: time (s, rig clock), sequence, position (m), pressures (Pa abs)."""

    t_s: float
    seq: int
    y_m: float
    p_p_pa: float
    p_n_pa: float


@dataclass(frozen=True)
class Segment:
    """A stretch of samples with one purpose (see ``commission_segment_t``)."""

    step: str
    kind: str
    first_seq: int
    last_seq: int
    first_t_s: float
    last_t_s: float
    u_v: float = math.nan
    end_stop: int = 0
    velocity_m_per_s: float = math.nan
    ended_by: str = ""


def trapezoid(y0: float, y1: float, speed: float, accel: float):
    """A trapezoidal velocity move from y0 to y1 (m) at ``speed`` (m/s), ``accel`` (m/s^2).

    Returns ``(duration_s, reference, (cruise_start_s, cruise_end_s))`` with
    ``reference(t) -> (y_m, v_m_per_s)``; a move too short to reach ``speed``
    is a triangle (an empty cruise).
    """
    d = y1 - y0
    sign = 1.0 if d >= 0 else -1.0
    dist = abs(d)
    t_acc = speed / accel
    if accel * t_acc * t_acc > dist:  # triangle
        t_acc = math.sqrt(dist / accel)
        speed = accel * t_acc
    t_cruise = (dist - accel * t_acc * t_acc) / speed if speed > 0 else 0.0
    total = 2 * t_acc + t_cruise

    def reference(t: float) -> tuple[float, float]:
        t = min(max(t, 0.0), total)
        if t < t_acc:
            return y0 + sign * 0.5 * accel * t * t, sign * accel * t
        if t < t_acc + t_cruise:
            return y0 + sign * (0.5 * accel * t_acc**2 + speed * (t - t_acc)), sign * speed
        r = total - t
        return y1 - sign * 0.5 * accel * r * r, sign * accel * r

    return total, reference, (t_acc, t_acc + t_cruise)


@dataclass
class BenchPositionLoop:
    """The bench's simple position loop for moves (no model needed).

    ``u = k_ff v_ref + k_p e + k_i integral(e) - k_f dF/dt``, clipped to the
    valve's range, with e = y_ref - y and F the pneumatic force from the
    measured pressures. Velocity feed-forward because a valve opening sets a
    flow, which sets a speed; the force-rate term damps the carriage on the
    air springs (their resonance is lightly damped, a few Hz); the integral
    removes the offset that friction leaves. Gains in V/(m/s), V/m, V/(m s),
    V/(N/s). Chosen on the simulated reference and other rigs (17 and 30 kg,
    80 and 63 mm bores): stiffer gains made the 0.2-0.3 m/s moves oscillate
    until the speed limit aborted them; at 10-20 mm/s the carriage still
    sticks and slips a little on a Stribeck peak, which the per-cruise
    average of the force balance rides through.
    """

    u_limit_v: float
    k_ff: float = 10.0
    k_p: float = 80.0
    k_i: float = 100.0
    k_f: float = 5.0e-4
    integral_limit_v: float = 3.0
    force_tau_s: float = 0.005
    _integral: float = 0.0
    _force: float = math.nan
    _force_rate: float = 0.0

    def reset(self) -> None:
        self._integral, self._force, self._force_rate = 0.0, math.nan, 0.0

    def command(self, y_m: float, force_n: float, y_ref: float, v_ref: float, dt_s: float) -> float:
        e = y_ref - y_m
        if math.isnan(self._force):
            self._force = force_n
        elif dt_s > 0:
            previous = self._force
            self._force += (force_n - self._force) * min(1.0, dt_s / self.force_tau_s)
            self._force_rate = (self._force - previous) / dt_s
        if dt_s > 0:
            self._integral = min(max(self._integral + self.k_i * e * dt_s, -self.integral_limit_v),
                                 self.integral_limit_v)
        u = self.k_ff * v_ref + self.k_p * e + self._integral - self.k_f * self._force_rate
        return min(max(u, -self.u_limit_v), self.u_limit_v)


@dataclass
class StepProgramme:
    """What a step generator shares with its runner: the config, the limits in force, the segments."""

    config: CommissioningConfig
    step: str
    on_segment: Callable[[Segment], None] | None = None
    segments: list[Segment] = field(default_factory=list)
    allowed_stroke_m: tuple[float, float] = (math.nan, math.nan)
    held_at_stop: int = 0  # +-1: the carriage must stay at that stop
    velocity_m_per_s: float = 0.0
    last: Sample | None = None
    _open: tuple | None = None

    def __post_init__(self) -> None:
        self.allowed_stroke_m = self.config.limits.soft_stroke_m

    def begin(self, kind: str, sample: Sample, u_v: float = math.nan, end_stop: int = 0,
              velocity_m_per_s: float = math.nan) -> None:
        self._open = (kind, sample.seq, sample.t_s, u_v, end_stop, velocity_m_per_s)

    def end(self, sample: Sample, ended_by: str) -> None:
        if self._open is None:
            return
        kind, seq0, t0, u, stop, v = self._open
        self._open = None
        seg = Segment(self.step, kind, seq0, sample.seq, t0, sample.t_s, u, stop, v, ended_by)
        self.segments.append(seg)
        if self.on_segment is not None:
            self.on_segment(seg)

    def abort(self, sample: Sample | None, reason: str) -> None:
        """Close the open segment as ended by ``reason`` and record an ``abort`` segment."""
        sample = sample or self.last
        if sample is None:
            return
        if self._open is not None:
            self.end(sample, f"abort: {reason}")
        self.begin("abort", sample)
        self.end(sample, reason)

    def stop_position_m(self, stop: int) -> float:
        return stop * self.config.geometry.half_stroke_m


Gen = Generator[float, Sample, Sample]


class _Settle:
    """Has a pressure settled? Compares the means of two windows SETTLE_SPAN samples apart."""

    def __init__(self) -> None:
        self.history: deque[float] = deque(maxlen=SETTLE_SPAN + SETTLE_WINDOW)

    def add(self, p: float) -> bool:
        self.history.append(p)
        if len(self.history) < self.history.maxlen:
            return False
        h = list(self.history)
        return abs(sum(h[-SETTLE_WINDOW:]) - sum(h[:SETTLE_WINDOW])) / SETTLE_WINDOW < SETTLE_PA


def _hold_command(prog: StepProgramme, s: Sample, stop: int, u: float, kind: str, max_s: float,
                  min_s: float = 0.2) -> Gen:
    """Apply a constant u at a stop until both pressures settle, ``max_s``, or the holding force margin."""
    geometry, margin = prog.config.geometry, prog.config.limits.holding_force_margin_n
    prog.begin(kind, s, u_v=u, end_stop=stop)
    t0 = s.t_s
    settle_p, settle_n = _Settle(), _Settle()
    while True:
        s = yield u
        settled = settle_p.add(s.p_p_pa) & settle_n.add(s.p_n_pa)
        # Only a command against the stop (stop * u <= 0) can let the carriage go; one into it
        # raises the holding force even when it starts below the margin.
        if stop * u <= 0 and stop * geometry.pneumatic_force_n(s.p_p_pa, s.p_n_pa) < margin:
            ended = "force margin"
            break
        if s.t_s - t0 >= max_s:
            ended = "duration"
            break
        if settled and s.t_s - t0 >= min_s:
            ended = "settled"
            break
    prog.end(s, ended)
    return s


def _move(prog: StepProgramme, s: Sample, loop: BenchPositionLoop, y1: float, speed: float, kind: str = "move",
          cruise_kind: str | None = None, settle_s: float = 0.3) -> Gen:
    """Move from the current position to ``y1`` on a trapezoid, then rest ``settle_s``."""
    accel = prog.config.friction.acceleration_m_per_s2
    duration, reference, (c0, c1) = trapezoid(s.y_m, y1, speed, accel)
    t0 = s.t_s
    t_prev = s.t_s
    phase = None
    while True:
        t = s.t_s - t0
        want = cruise_kind if (cruise_kind and c0 <= t < c1) else kind
        if want != phase:
            if phase is not None:
                prog.end(s, "profile")
            prog.begin(want, s, velocity_m_per_s=(math.copysign(speed, y1 - reference(0.0)[0])
                                                  if want == cruise_kind else math.nan))
            phase = want
        y_ref, v_ref = reference(t)
        force = prog.config.geometry.pneumatic_force_n(s.p_p_pa, s.p_n_pa)
        u = loop.command(s.y_m, force, y_ref, v_ref, s.t_s - t_prev)
        t_prev = s.t_s
        if t >= duration + settle_s:
            break
        s = yield u
    prog.end(s, "profile")
    return s


def _approach_stop(prog: StepProgramme, s: Sample, loop: BenchPositionLoop, stop: int) -> Gen:
    """Drive the carriage slowly into the stop under the loop, then press it there."""
    cfg = prog.config
    edge = prog.stop_position_m(stop)
    lo, hi = cfg.limits.soft_stroke_m
    tol = cfg.limits.end_stop_tolerance_m
    prog.allowed_stroke_m = (lo, edge + tol) if stop > 0 else (edge - tol, hi)
    speed = cfg.flow.approach_speed_m_per_s
    target = edge + stop * 0.01  # aim 10 mm into the stop: the loop presses once the carriage is there
    duration, reference, _ = trapezoid(s.y_m, target, speed, cfg.friction.acceleration_m_per_s2)
    prog.begin("approach", s, end_stop=stop, velocity_m_per_s=stop * speed)
    loop.reset()
    t0 = t_prev = s.t_s
    resting = 0
    while True:
        y_ref, v_ref = reference(s.t_s - t0)
        force = cfg.geometry.pneumatic_force_n(s.p_p_pa, s.p_n_pa)
        u = loop.command(s.y_m, force, y_ref, v_ref, s.t_s - t_prev)
        t_prev = s.t_s
        s = yield u
        at_stop = abs(s.y_m - edge) < 0.5 * tol
        resting = resting + 1 if at_stop and abs(prog.velocity_m_per_s) < STOP_REACHED_SPEED_M_PER_S else 0
        if resting >= 50:
            break
        if s.t_s - t0 > duration + 5.0:
            raise AbortRun(f"the carriage did not reach the {'+' if stop > 0 else '-'}y end stop "
                           f"({edge:+.4f} m) within {duration + 5.0:.1f} s: at {s.y_m:+.4f} m")
    prog.end(s, "at the stop")
    prog.held_at_stop = stop
    return s


def _leave_stop(prog: StepProgramme, s: Sample, loop: BenchPositionLoop, y1: float) -> Gen:
    """Back into the soft stroke, slowly, from a stop."""
    prog.held_at_stop = 0
    loop.reset()
    s = yield from _move(prog, s, loop, y1, prog.config.flow.approach_speed_m_per_s * 3, kind="leave")
    prog.allowed_stroke_m = prog.config.limits.soft_stroke_m
    return s


def flow_step(prog: StepProgramme) -> Gen:
    """Step (a): the flow characteristics at both end stops (see the module docstring)."""
    cfg = prog.config
    loop = BenchPositionLoop(cfg.geometry.valve_input_limit_v)
    hold, step_max = cfg.flow.hold_v, cfg.flow.step_max_s
    s = yield 0.0
    for stop in (+1, -1):
        s = yield from _approach_stop(prog, s, loop, stop)
        for a in cfg.flow.u_v:
            s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
            s = yield from _hold_command(prog, s, stop, -stop * a, "flow_step", step_max)
            s = yield from _hold_command(prog, s, stop, stop * a, "flow_step", step_max)
        # phi: u = 0 from the exhausted side of the chamber at the stop, then from the filled side
        s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
        s = yield from _hold_command(prog, s, stop, 0.0, "flow_step", step_max)
        s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
        s = yield from _hold_command(prog, s, stop, -stop * hold, "fill", step_max)
        s = yield from _hold_command(prog, s, stop, 0.0, "flow_step", step_max)
        s = yield from _hold_command(prog, s, stop, stop * hold, "hold", 1.5 * step_max)
        s = yield from _leave_stop(prog, s, loop, 0.5 * cfg.limits.soft_stroke_m[1 if stop > 0 else 0])
    return s


def friction_step(prog: StepProgramme) -> Gen:
    """Step (b): constant-velocity moves, both directions, every speed."""
    cfg = prog.config
    fr = cfg.friction
    loop = BenchPositionLoop(cfg.geometry.valve_input_limit_v)
    lo, hi = fr.travel_m
    s = yield 0.0
    s = yield from _move(prog, s, loop, lo, cfg.flow.approach_speed_m_per_s * 3, kind="move")
    for v in fr.speeds_m_per_s:
        distance = min(hi - lo, v * fr.cruise_max_s + v * v / fr.acceleration_m_per_s2)
        s = yield from _move(prog, s, loop, lo + distance, v, cruise_kind="cruise", settle_s=DWELL_S)
        s = yield from _move(prog, s, loop, lo, v, cruise_kind="cruise", settle_s=DWELL_S)
    return s


def validation_reference(cfg: CommissioningConfig):
    """The validation excitation as ``reference(t) -> (y_ref, v_ref)`` and its duration, s.

    chirp: ``c + A w(t) sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T)))`` with a
    raised-cosine fade ``w`` over the first and last second (no jump in the
    reference speed). prbs: levels c +- A switched at random (seeded) every
    1/f1 s, smoothed by a critically damped second-order filter at 2 pi f0 * 5.
    """
    val = cfg.validation
    centre = 0.5 * sum(cfg.friction.travel_m)
    a, (f0, f1), big_t = val.amplitude_m, val.frequency_hz, val.duration_s
    fade = min(1.0, 0.25 * big_t)
    if val.kind == "chirp":
        def reference(t: float) -> tuple[float, float]:
            t = min(max(t, 0.0), big_t)
            w, dw = 1.0, 0.0
            for edge, direction in ((t, 1.0), (big_t - t, -1.0)):
                if edge < fade:
                    w = 0.5 - 0.5 * math.cos(math.pi * edge / fade)
                    dw = direction * 0.5 * math.pi / fade * math.sin(math.pi * edge / fade)
            phase = 2 * math.pi * (f0 * t + (f1 - f0) * t * t / (2 * big_t))
            omega = 2 * math.pi * (f0 + (f1 - f0) * t / big_t)
            return centre + a * w * math.sin(phase), a * (dw * math.sin(phase) + w * omega * math.cos(phase))
        return reference, big_t
    rng = np.random.default_rng(val.seed)
    n = int(math.ceil(big_t * f1))
    levels = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    levels[0] = levels[-1] = 0.0
    dt = 1e-3
    omega = 2 * math.pi * f0 * 5
    times = np.arange(0.0, big_t + dt, dt)
    y = np.full_like(times, centre)
    v = np.zeros_like(times)
    for i in range(1, times.size):  # the filter, integrated once (semi-implicit Euler, 1 ms)
        target = centre + a * levels[min(int(times[i] * f1), n - 1)]
        v[i] = v[i - 1] + (omega * omega * (target - y[i - 1]) - 2 * omega * v[i - 1]) * dt
        y[i] = y[i - 1] + v[i] * dt

    def reference(t: float) -> tuple[float, float]:
        i = min(max(int(round(t / dt)), 0), times.size - 1)
        return float(y[i]), float(v[i])
    return reference, big_t


def validation_step(prog: StepProgramme) -> Gen:
    """Step (c): the bench loop tracks the validation reference."""
    cfg = prog.config
    loop = BenchPositionLoop(cfg.geometry.valve_input_limit_v)
    reference, duration = validation_reference(cfg)
    s = yield 0.0
    s = yield from _move(prog, s, loop, reference(0.0)[0], cfg.flow.approach_speed_m_per_s * 3, kind="move")
    prog.begin("excitation", s)
    t0 = t_prev = s.t_s
    while s.t_s - t0 < duration:
        y_ref, v_ref = reference(s.t_s - t0)
        force = cfg.geometry.pneumatic_force_n(s.p_p_pa, s.p_n_pa)
        u = loop.command(s.y_m, force, y_ref, v_ref, s.t_s - t_prev)
        t_prev = s.t_s
        s = yield u
    prog.end(s, "duration")
    return s


_STEP_FUNCTIONS = {"flow": flow_step, "friction": friction_step, "validation": validation_step}


def make_step(config: CommissioningConfig, step: str,
              on_segment: Callable[[Segment], None] | None = None) -> tuple[StepProgramme, Gen]:
    """The shared state and the generator of one step (``"flow"``, ``"friction"`` or ``"validation"``)."""
    if step not in _STEP_FUNCTIONS:
        raise ValueError(f"step must be one of {list(STEPS)}, got {step!r}")
    prog = StepProgramme(config, step, on_segment)
    return prog, _STEP_FUNCTIONS[step](prog)


class StepRunner:
    """Drives one step sample by sample: limits first, then the programme's command.

    :meth:`on_sample` returns the voltage to send, or raises :class:`AbortRun`
    (after recording an ``abort`` segment) on a breach of the limits; the
    caller then writes the safe voltage. :attr:`done` turns true when the
    programme has finished; its command is then the safe voltage.
    """

    def __init__(self, config: CommissioningConfig, step: str,
                 on_segment: Callable[[Segment], None] | None = None, safe_voltage_v: float = 0.0) -> None:
        self.config = config
        self.prog, self._gen = make_step(config, step, on_segment)
        self.safe_voltage_v = safe_voltage_v
        self.done = False
        next(self._gen)  # to the programme's first yield: it waits for the first sample
        self._y_filtered = math.nan
        self._t_prev = math.nan

    def _check(self, s: Sample) -> None:
        lim, prog = self.config.limits, self.prog
        values = (s.y_m, s.p_p_pa, s.p_n_pa)
        if not all(math.isfinite(v) for v in values):
            raise AbortRun(f"a non-finite reading at sample {s.seq}: y {s.y_m}, p_P {s.p_p_pa}, p_N {s.p_n_pa}")
        if math.isfinite(self._t_prev) and s.t_s > self._t_prev:
            dt = s.t_s - self._t_prev
            y_prev = self._y_filtered
            self._y_filtered += (s.y_m - self._y_filtered) * min(1.0, dt / VELOCITY_FILTER_TAU_S)
            prog.velocity_m_per_s = (self._y_filtered - y_prev) / dt
        elif not math.isfinite(self._t_prev):
            self._y_filtered = s.y_m
        self._t_prev = s.t_s
        lo, hi = prog.allowed_stroke_m
        if not lo <= s.y_m <= hi:
            raise AbortRun(f"position {s.y_m:+.4f} m outside the allowed stroke [{lo:+.4f}, {hi:+.4f}] m "
                           f"(limits.soft_stroke_m, or the end stop being approached)")
        if prog.held_at_stop and abs(s.y_m - prog.stop_position_m(prog.held_at_stop)) > lim.end_stop_tolerance_m:
            raise AbortRun(f"the carriage left the {'+' if prog.held_at_stop > 0 else '-'}y end stop: at "
                           f"{s.y_m:+.4f} m, more than limits.end_stop_tolerance_m = {lim.end_stop_tolerance_m} m "
                           "from it")
        if abs(prog.velocity_m_per_s) > lim.max_speed_m_per_s:
            raise AbortRun(f"speed {prog.velocity_m_per_s:+.3f} m/s above limits.max_speed_m_per_s = "
                           f"{lim.max_speed_m_per_s}")
        plo, phi = lim.pressure_range_pa
        for name, p in (("p_P", s.p_p_pa), ("p_N", s.p_n_pa)):
            if not plo <= p <= phi:
                raise AbortRun(f"{name} = {p:.6g} Pa outside limits.pressure_range_pa = [{plo:.6g}, {phi:.6g}] Pa")

    def on_sample(self, s: Sample) -> float:
        if self.done:
            return self.safe_voltage_v
        try:
            self._check(s)
            self.prog.last = s
            u = self._gen.send(s)
        except StopIteration:
            self.done = True
            return self.safe_voltage_v
        except AbortRun as error:
            self.prog.abort(s, str(error))
            self.done = True
            raise
        return u

    def abort(self, reason: str) -> None:
        """Stop from outside (Ctrl-C, a lost link): records the ``abort`` segment."""
        if not self.done:
            self.prog.abort(None, reason)
            self.done = True


def run_on_simulator(config: CommissioningConfig, step: str, simulator, max_s: float = 600.0,
                     delay_samples: int = 1):
    """Drive one step against a :class:`~pybench.rig.simulator.RigSimulator` directly, no transport.

    The command answering sample k is applied from sample k + ``delay_samples``
    on (the chain's transport delay). Returns ``(samples, commands, segments,
    abort_reason)`` with samples and commands as arrays (t, seq, y, p_P, p_N)
    and (seq, u).
    """
    from collections import deque as _deque

    runner = StepRunner(config, step)
    dt = simulator.rig.sampling.period_s
    pending = _deque([0.0] * delay_samples)
    rows, cmds = [], []
    reading = simulator.sample
    seq, reason = 0, ""
    while seq * dt < max_s:
        seq += 1
        sample = Sample(reading.t_s, seq, reading.position_m, reading.pressure_p_pa, reading.pressure_n_pa)
        rows.append((sample.t_s, seq, sample.y_m, sample.p_p_pa, sample.p_n_pa))
        try:
            u = runner.on_sample(sample)
        except AbortRun as error:
            reason = str(error)
            u = runner.safe_voltage_v
        cmds.append((seq, u))
        if runner.done:
            break
        pending.append(u)
        _, reading = simulator.advance(pending.popleft(), dt)
    return np.array(rows), np.array(cmds), runner.prog.segments, reason
