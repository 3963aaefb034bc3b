"""Run metrics: the paper's Table 1 and more, each defined once, here.

Inputs are samples k = 0..n-1 at times t_k (s) of one run: measured position
y_k and reference y_ref,k (m), valve input u_k (V), optionally the chamber
pressures p_P,k and p_N,k (Pa) and the controller's status messages. Only the
*window* counts: the samples with t_k >= t_0 + skip_s (skip_s drops a start-up
transient). The stage split comes from the trajectory
(:meth:`pybench.trajectories.Trajectory.stages`): *static* = the rests (and the
hold after the last knot), *dynamic* = the moves.

Definitions (n = samples in the window, T = t_last - t_first of the window):

- ``e_k = y_k - y_ref,k``: the **measured** position minus the reference, as a
  real rig can compute it (from a log: ``sensor_t.position_m`` minus
  ``status_t.reference[0]`` of the step that used that sample). Pass the true
  position as ``y_m`` instead to measure true error.
- ``max_dynamic_error_mm``: max |e_k| over dynamic samples, in mm (Table 1,
  column 1). NaN when the window has no dynamic sample.
- ``mean_static_error_mm``: mean |e_k| over static samples, in mm (Table 1,
  column 2). NaN when there is no static sample.
- ``max_error_mm``: max |e_k| over the whole window, in mm.
- ``chatter_tv_v_per_s``: total variation of u per second,
  ``sum_k |u_{k+1} - u_k| / T`` (V/s). A square wave of amplitude a and
  frequency f gives 4 a f.
- ``chatter_hf_rms_v``: RMS of the high-frequency part of u (V): u filtered by
  a 4th-order Butterworth high-pass at ``cutoff_hz`` (default 20 Hz;
  ``scipy.signal.butter(4, cutoff_hz, "highpass", fs=fs, output="sos")``,
  fs = 1 / median(t_{k+1} - t_k)), run forward and backward
  (``scipy.signal.sosfiltfilt``: zero phase, magnitude |H(f)|^2, about
  1 / (1 + (f_c/f)^8), exactly -6 dB at f_c; odd padding of E samples), then the RMS
  over the samples more than E = ceil(3 fs / cutoff_hz) samples (3 / f_c
  seconds) from either end of the window, where the filter's edge transient
  has died out. A sine of amplitude a well above f_c gives a / sqrt(2); a sine
  well below gives about 0. NaN when the window has no more than 2 E + 1
  samples. Samples are taken as equally spaced (a lost sample shifts the rest
  by one period).
- ``pressure_hf_rms_pa``: the same measure on p_P and on p_N, the larger of
  the two (Pa). None when the pressures are not given.
- ``max_abs_u_v``: max |u_k| (V).
- ``faults``: transitions into FAULT in the statuses' ``state`` sequence (all
  statuses given, not only the window); a first status already in FAULT
  counts as one.
- ``sequence_gaps``, ``missed_deadlines``, ``stale_samples``,
  ``rejected_samples``, ``decode_failures``, ``rejected_trajectories``,
  ``trajectory_underruns``: the controller's own counters in the **last**
  status (cumulative since the controller started).
- ``latency_median_us``, ``latency_p99_us``: median and 99th percentile of
  ``status_t.latency_us`` (sensor receipt to command publish, µs);
  ``compute_median_us``, ``compute_p99_us``: the same of
  ``compute_time_us``. Percentiles are numpy's default (linear interpolation
  between order statistics, "type 7"); non-finite values are ignored.
- ``samples``: n; ``duration_s``: T; ``cutoff_hz`` and ``skip_s``: the
  parameters used.

Status-derived values are None when no statuses are given. From a log
(:func:`metrics_from_log`), the samples are the RUNNING steps with the
trajectory active, and the statuses all the logged ones.

:data:`PAPER_TABLE_1` holds the paper's published values (their only copy in
the code).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, fields
from typing import Mapping

import numpy as np

__all__ = [
    "PAPER_TABLE_1",
    "PAPER_TABLE_1_SOURCE",
    "PaperResult",
    "RunArrays",
    "RunMetrics",
    "compute_metrics",
    "count_faults",
    "hf_rms",
    "metrics_from_arrays",
    "metrics_from_log",
    "run_arrays_from_log",
]

FAULT = 2  # status_t.FAULT
RUNNING = 1  # status_t.RUNNING


@dataclass(frozen=True)
class PaperResult:
    """One row of the paper's Table 1 (experiment on the real rig)."""

    controller: str
    max_dynamic_error_mm: float
    mean_static_error_mm: float
    chattering: str  # the paper's mark: "++" very satisfied, "+" satisfied, "-" dissatisfied


PAPER_TABLE_1_SOURCE = ("the paper (\"Adaptive Moving Sliding Mode Control for SISO Systems: Application to an "
                        "Electropneumatic System\"), section 6, Table 1 \"Comparative study of "
                        "different control strategy\": maximum position error in dynamic stage (mm), mean "
                        "position error in static stage (mm), chattering (+/-), measured on the authors' rig")

#: The paper's Table 1, in the paper's order, keyed by the paper's controller names.
PAPER_TABLE_1: dict[str, PaperResult] = {
    row.controller: row
    for row in (
        PaperResult("Backstepping", 1.62, 0.13, "++"),
        PaperResult("Passivity", 1.27, 0.11, "+"),
        PaperResult("SMC", 1.2, 0.4, "-"),
        PaperResult("High-order SMC", 1.9, 0.11, "+"),
        PaperResult("AMSMC", 1.3, 0.16, "++"),
    )
}


def _vector(name: str, value, n: int | None = None, dtype=float) -> np.ndarray:
    array = np.asarray(value, dtype=dtype)
    if array.ndim != 1 or (n is not None and array.shape[0] != n):
        want = f"({n},)" if n is not None else "(n,)"
        raise ValueError(f"{name} must have shape {want}, got shape {array.shape}")
    return array


@dataclass(frozen=True, eq=False)
class RunArrays:
    """The signals of one run, ready for metrics and figures.

    Parameters
    ----------
    t_s : array, shape (n,)
        Time (s): on the trajectory's axis when built from a log with a trajectory.
    y_m, y_ref_m : array, shape (n,)
        Measured position and reference (m).
    u_v : array, shape (n,)
        Valve input sent (V).
    p_p_pa, p_n_pa : array, shape (n,), optional
        Measured chamber pressures (Pa absolute); NaN when not given.
    c_hat : array, shape (n, 2), optional
        Surface slopes ĉ1 (1/s^2), ĉ2 (1/s); NaN when not given.
    theta_hat : array, shape (n, 2), optional
        Adaptive gains k_p (1/s), k_d (no unit); NaN when not given or not an adaptive law.
    s : array, shape (n,), optional
        Sliding variable S (m/s^2 for the third-order plant); NaN when not given.
    static_mask : bool array, shape (n,), optional
        True in the static stage (rests); None when unknown.
    tracking_mask : bool array, shape (n,), optional
        True where the controller was RUNNING the trajectory of interest (the
        samples metrics use); None means all.
    state : int array, shape (n,), optional
        ``status_t.state`` per sample.
    inertia_ratio : array, shape (n,), optional
        ``status_t.inertia_ratio``: the control model's mass over its configured
        mass (the inertia estimator; 1 without it); NaN when not given.
    dead_time_s : array, shape (n,), optional
        ``status_t.dead_time_s``: the loop's dead time, which gates the oscillation
        backoff (the dead-time estimator; 0 without it or before it is trusted); NaN
        when not given.
    disturbance_m_s2 : array, shape (n,), optional
        ``status_t.disturbance_m_s2``: AMSMC's disturbance observer's d_hat, the
        acceleration the control model does not explain; NaN without one.
    name : str
        A label (law or run name) for figures.
    """

    t_s: np.ndarray
    y_m: np.ndarray
    y_ref_m: np.ndarray
    u_v: np.ndarray
    p_p_pa: np.ndarray | None = None
    p_n_pa: np.ndarray | None = None
    c_hat: np.ndarray | None = None
    theta_hat: np.ndarray | None = None
    s: np.ndarray | None = None
    static_mask: np.ndarray | None = None
    tracking_mask: np.ndarray | None = None
    state: np.ndarray | None = None
    inertia_ratio: np.ndarray | None = None
    dead_time_s: np.ndarray | None = None
    disturbance_m_s2: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        t = _vector("t_s", self.t_s)
        n = t.shape[0]
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen
        set_("t_s", t)
        for key in ("y_m", "y_ref_m", "u_v"):
            set_(key, _vector(key, getattr(self, key), n))
        for key in ("p_p_pa", "p_n_pa", "s", "inertia_ratio", "dead_time_s", "disturbance_m_s2"):
            value = getattr(self, key)
            set_(key, np.full(n, np.nan) if value is None else _vector(key, value, n))
        for key in ("c_hat", "theta_hat"):
            value = getattr(self, key)
            array = np.full((n, 2), np.nan) if value is None else np.asarray(value, dtype=float)
            if array.shape != (n, 2):
                raise ValueError(f"{key} must have shape ({n}, 2), got shape {array.shape}")
            set_(key, array)
        for key in ("static_mask", "tracking_mask"):
            value = getattr(self, key)
            if value is not None:
                set_(key, _vector(key, value, n, dtype=bool))
        if self.state is not None:
            set_("state", _vector("state", self.state, n, dtype=np.int64))

    def __len__(self) -> int:
        return self.t_s.shape[0]

    def select(self, mask: np.ndarray) -> "RunArrays":
        """The samples where ``mask`` is True."""
        mask = _vector("mask", mask, len(self), dtype=bool)
        values = {}
        for f in fields(self):
            v = getattr(self, f.name)
            values[f.name] = v[mask] if isinstance(v, np.ndarray) else v
        return RunArrays(**values)


@dataclass(frozen=True)
class RunMetrics:
    """The metrics of one run; see the module docstring for each definition."""

    samples: int
    duration_s: float
    max_dynamic_error_mm: float
    mean_static_error_mm: float
    max_error_mm: float
    chatter_tv_v_per_s: float
    chatter_hf_rms_v: float
    pressure_hf_rms_pa: float | None
    max_abs_u_v: float
    faults: int | None
    sequence_gaps: int | None
    missed_deadlines: int | None
    stale_samples: int | None
    rejected_samples: int | None
    decode_failures: int | None
    rejected_trajectories: int | None
    trajectory_underruns: int | None
    latency_median_us: float | None
    latency_p99_us: float | None
    compute_median_us: float | None
    compute_p99_us: float | None
    cutoff_hz: float
    skip_s: float

    def to_dict(self) -> dict[str, float | int | None]:
        """Every metric by name (plain Python numbers, None where unknown)."""
        return {k: (None if v is None else (int(v) if isinstance(v, (int, np.integer)) else float(v)))
                for k, v in asdict(self).items()}


def hf_rms(x: np.ndarray, fs_hz: float, cutoff_hz: float = 20.0) -> float:
    """RMS of the part of ``x`` above ``cutoff_hz`` (same unit as x).

    Zero-phase 4th-order Butterworth high-pass (``sosfiltfilt``, odd padding),
    RMS over the samples more than ``ceil(3 fs / cutoff)`` from either end (see
    the module docstring). NaN when ``x`` is too short for that.

    Raises
    ------
    ValueError
        ``cutoff_hz`` not in (0, fs/2), or x not finite.
    """
    from scipy import signal

    x = _vector("x", x)
    if not (math.isfinite(fs_hz) and fs_hz > 0):
        raise ValueError(f"fs_hz must be finite and > 0, got {fs_hz!r}")
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < fs_hz / 2):
        raise ValueError(f"cutoff_hz must be in (0, fs/2 = {fs_hz / 2:.6g}) Hz, got {cutoff_hz!r}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x must be finite, got {float(x[~np.isfinite(x)][0])!r} at index "
                         f"{int(np.flatnonzero(~np.isfinite(x))[0])}")
    edge = math.ceil(3.0 * fs_hz / cutoff_hz)
    if x.size <= 2 * edge + 1:
        return math.nan
    high = signal.sosfiltfilt(_highpass_sos(cutoff_hz, fs_hz), x, padtype="odd", padlen=edge)
    return float(np.sqrt(np.mean(high[edge:-edge] ** 2)))


def _highpass_sos(cutoff_hz: float, fs_hz: float) -> np.ndarray:
    """hf_rms's filter, designed once per (cutoff, rate): a campaign asks for the same few.
    A copy each time: scipy's filter wants a writable array."""
    return _designed_highpass(cutoff_hz, fs_hz).copy()


@functools.lru_cache(maxsize=16)
def _designed_highpass(cutoff_hz: float, fs_hz: float) -> np.ndarray:
    from scipy import signal

    return signal.butter(4, cutoff_hz, btype="highpass", fs=fs_hz, output="sos")


def in_utime_order(messages: np.ndarray) -> np.ndarray:
    """``messages`` in ``utime`` order (a stable sort); the array itself when it already is,
    as every run's statuses are: copying a status_t array's rows is most of a metric's cost.
    What is computed from it may then be views of the log's arrays: read them, never write."""
    utime = messages["utime"]
    if utime.size < 2 or bool(np.all(utime[1:] >= utime[:-1])):
        return messages
    return messages[np.argsort(utime, kind="stable")]


def count_faults(states: np.ndarray) -> int:
    """Transitions into FAULT (``status_t.FAULT`` = 2) in a state sequence; a leading FAULT counts one."""
    faulted = np.asarray(states) == FAULT
    if faulted.size == 0:
        return 0
    return int(faulted[0]) + int(np.count_nonzero(faulted[1:] & ~faulted[:-1]))


def _finite_percentile(values, q: float) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else None


def compute_metrics(t_s, y_m, y_ref_m, u_v, static_mask, p_p_pa=None, p_n_pa=None,
                    statuses: Mapping[str, np.ndarray] | np.ndarray | None = None, cutoff_hz: float = 20.0,
                    skip_s: float = 0.0) -> RunMetrics:
    """The metrics of one run from plain arrays (definitions: module docstring).

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Sample times (s), strictly increasing.
    y_m, y_ref_m : array_like, shape (n,)
        Position (measured, or true) and reference (m), finite.
    u_v : array_like, shape (n,)
        Valve input (V), finite.
    static_mask : array_like of bool, shape (n,)
        True in the static stage.
    p_p_pa, p_n_pa : array_like, shape (n,), optional
        Chamber pressures (Pa), finite; both or neither.
    statuses : structured array or mapping of arrays, optional
        ``status_t`` fields ``state``, ``sequence_gaps``, ``missed_deadlines``,
        ``stale_samples``, ``rejected_samples``, ``decode_failures``,
        ``latency_us``, ``compute_time_us``, and when present
        ``rejected_trajectories``, ``trajectory_underruns`` (e.g. ``LogContents.of_kind("status")``),
        in time order.
    cutoff_hz : float
        High-pass cut-off of the HF RMS measures (Hz).
    skip_s : float
        Leading time excluded from the signal metrics (s), >= 0.

    Raises
    ------
    ValueError
        Shapes, non-finite samples, times not increasing, fewer than 2 samples
        in the window, a bad cut-off or skip, one pressure without the other.
    """
    t = _vector("t_s", t_s)
    n = t.shape[0]
    y, ref, u = _vector("y_m", y_m, n), _vector("y_ref_m", y_ref_m, n), _vector("u_v", u_v, n)
    static = _vector("static_mask", static_mask, n, dtype=bool)
    if (p_p_pa is None) != (p_n_pa is None):
        raise ValueError("give both p_p_pa and p_n_pa or neither")
    pressures = None if p_p_pa is None else (_vector("p_p_pa", p_p_pa, n), _vector("p_n_pa", p_n_pa, n))
    for name, values in [("t_s", t), ("y_m", y), ("y_ref_m", ref), ("u_v", u)] + (
            [("p_p_pa", pressures[0]), ("p_n_pa", pressures[1])] if pressures else []):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ValueError(f"{name} must be finite, got {float(values[bad[0]])!r} at index {int(bad[0])}")
    if n and np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ValueError(f"t_s must increase strictly, got t_s[{k}] = {float(t[k])!r} after {float(t[k - 1])!r}")
    if not (math.isfinite(skip_s) and skip_s >= 0):
        raise ValueError(f"skip_s must be finite and >= 0, got {skip_s!r}")
    window = t >= (t[0] + skip_s if n else 0.0)
    if np.count_nonzero(window) < 2:
        raise ValueError(f"the window after skip_s = {skip_s!r} s holds {np.count_nonzero(window)} samples, "
                         "need at least 2")
    t, y, ref, u, static = t[window], y[window], ref[window], u[window], static[window]
    fs = 1.0 / float(np.median(np.diff(t)))
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < fs / 2):
        raise ValueError(f"cutoff_hz must be in (0, fs/2 = {fs / 2:.6g}) Hz, got {cutoff_hz!r}")

    abs_e_mm = 1e3 * np.abs(y - ref)
    duration = float(t[-1] - t[0])
    pressure_hf = None
    if pressures is not None:
        pressure_hf = max(hf_rms(pressures[0][window], fs, cutoff_hz), hf_rms(pressures[1][window], fs, cutoff_hz))

    counters: dict[str, int | float | None] = dict.fromkeys(
        ("faults", "sequence_gaps", "missed_deadlines", "stale_samples", "rejected_samples", "decode_failures",
         "rejected_trajectories", "trajectory_underruns", "latency_median_us", "latency_p99_us", "compute_median_us", "compute_p99_us"))
    if statuses is not None and len(statuses["state"]):
        counters["faults"] = count_faults(statuses["state"])
        for key in ("sequence_gaps", "missed_deadlines", "stale_samples", "rejected_samples", "decode_failures",
                    "rejected_trajectories", "trajectory_underruns"):
            present = key in (statuses.dtype.names or ()) if hasattr(statuses, "dtype") else key in statuses
            if present:
                counters[key] = int(np.asarray(statuses[key])[-1])
        counters["latency_median_us"] = _finite_percentile(statuses["latency_us"], 50)
        counters["latency_p99_us"] = _finite_percentile(statuses["latency_us"], 99)
        counters["compute_median_us"] = _finite_percentile(statuses["compute_time_us"], 50)
        counters["compute_p99_us"] = _finite_percentile(statuses["compute_time_us"], 99)

    return RunMetrics(
        samples=int(t.size),
        duration_s=duration,
        max_dynamic_error_mm=float(abs_e_mm[~static].max()) if np.any(~static) else math.nan,
        mean_static_error_mm=float(abs_e_mm[static].mean()) if np.any(static) else math.nan,
        max_error_mm=float(abs_e_mm.max()),
        chatter_tv_v_per_s=float(np.sum(np.abs(np.diff(u))) / duration),
        chatter_hf_rms_v=hf_rms(u, fs, cutoff_hz),
        pressure_hf_rms_pa=pressure_hf,
        max_abs_u_v=float(np.abs(u).max()),
        cutoff_hz=float(cutoff_hz),
        skip_s=float(skip_s),
        **counters,  # type: ignore[arg-type]
    )


def metrics_from_arrays(arrays: RunArrays, statuses=None, cutoff_hz: float = 20.0,
                        skip_s: float = 0.0) -> RunMetrics:
    """:func:`compute_metrics` on the tracking samples of a :class:`RunArrays`.

    Raises
    ------
    ValueError
        ``arrays.static_mask`` is None (the stage split needs the trajectory).
    """
    if arrays.static_mask is None:
        raise ValueError("arrays.static_mask is None: build the arrays with the run's trajectory")
    mask = arrays.tracking_mask

    def tracked(values: np.ndarray) -> np.ndarray:  # the signals the metrics read, not every field (select)
        return values if mask is None else values[mask]

    p_p, p_n = tracked(arrays.p_p_pa), tracked(arrays.p_n_pa)
    pressures_known = bool(np.all(np.isfinite(p_p)) and np.all(np.isfinite(p_n)))
    return compute_metrics(tracked(arrays.t_s), tracked(arrays.y_m), tracked(arrays.y_ref_m), tracked(arrays.u_v),
                           tracked(arrays.static_mask), p_p if pressures_known else None,
                           p_n if pressures_known else None, statuses=statuses, cutoff_hz=cutoff_hz, skip_s=skip_s)


def _lookup(keys: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Index into ``keys`` of each ``wanted`` value (its first occurrence), -1 where absent."""
    if keys.size == 0:
        return np.full(wanted.shape, -1)
    if _leads(keys, wanted):  # a whole run: every step with its sample and its command, in order
        return np.arange(wanted.size)
    order = np.argsort(keys, kind="stable")
    pos = np.clip(np.searchsorted(keys[order], wanted, side="left"), 0, keys.size - 1)
    return np.where(keys[order][pos] == wanted, order[pos], -1)


def _leads(keys: np.ndarray, wanted: np.ndarray) -> bool:
    """True when ``keys`` starts with ``wanted`` and rises strictly there: each wanted value's
    first occurrence is then its own position."""
    n = wanted.size
    return (n <= keys.size and bool(np.array_equal(keys[:n], wanted))
            and (n < 2 or bool(np.all(keys[1:n] > keys[:n - 1]))))


def _rows(messages: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``messages[index]``; the leading rows themselves (a view) when ``index`` is 0, 1, 2, ...
    (read them, never write)."""
    if index.size == 0 or (index[0] == 0 and index[-1] == index.size - 1 and bool(np.all(np.diff(index) == 1))):
        return messages[:index.size]
    return messages[index]


def run_arrays_from_log(contents, trajectory=None, prefix: str | None = None, trajectory_seq=None,
                        trajectory_start_utime: int | None = None, name: str | None = None) -> RunArrays:
    """The signals of a logged run, one sample per control step.

    Each status is joined with the sample it used (``status.sensor_seq`` =
    ``sensor.seq``) and the command computed in the same step
    (``status.seq`` = ``command.seq``); steps missing either are dropped (see
    :func:`pybench.hil.logs.check_complete`). Position and pressures come from the
    sample (measured), the reference ``reference[0]``, ĉ, θ̂ and S from the
    status, u from the command. Rows are in controller time order.

    Parameters
    ----------
    contents : pybench.hil.logs.LogContents
        From :func:`pybench.hil.logs.read_log`.
    trajectory : pybench.trajectories.Trajectory, optional
        The trajectory the run tracked. With it, ``t_s`` is on the
        trajectory's time axis, ``static_mask`` is its stage split and
        ``tracking_mask`` marks the RUNNING steps with that trajectory active.
        Without it, ``t_s`` starts at 0 at the first step and both masks are None.
    prefix : str, optional
        Channel prefix (see :meth:`pybench.hil.logs.LogContents.of_kind`).
    trajectory_seq : int or sequence of int, optional
        Which trajectory (``status_t.trajectory_seq``), or the seqs of the
        segments of one programme (a replacing trajectory and the segments
        appended to it); default: the seqs the statuses show, when they are one
        trajectory, or one programme: the logged trajectory_t of every seq but
        the first is ``MODE_APPEND``.
    trajectory_start_utime : int, optional
        Sensor time (µs) of the trajectory's t = 0. Default: the logged
        ``trajectory_t.start_utime`` when > 0, else the controller's rule for
        "start on receipt": the time of the sample of the last step before the
        trajectory became active (when that step is not in the log, the 50
        samples before are tried). The origin must reproduce the logged
        reference, and the trajectory time each status reports
        (``status_t.trajectory_time_s``) must be the sample's time less the
        origin, less the pauses of the counted gaps in sample time
        (``time_gaps``): the trajectory's stages are taken at that time.
    name : str, optional
        Label; default: the law in the statuses.

    Raises
    ------
    ValueError
        No status; several trajectories (not one programme) and no
        ``trajectory_seq``; or no
        logged reference other than the trajectory's at the reported trajectory
        times (tolerance 1e-9 m: the wrong trajectory); or no time origin
        under which the reported trajectory time follows the sample clock but
        for the pauses of counted gaps (tolerance 1e-9 s): pass
        ``trajectory_start_utime``.
    """
    sensors = contents.of_kind("sensor", prefix)
    commands = contents.of_kind("command", prefix)
    statuses = contents.of_kind("status", prefix)
    if statuses.size == 0:
        raise ValueError("the log has no status_t: the reference and the adaptive terms come from it")
    statuses = in_utime_order(statuses)
    i_sensor = _lookup(sensors["seq"], statuses["sensor_seq"])
    i_command = _lookup(commands["seq"], statuses["seq"])
    joined = (i_sensor >= 0) & (i_command >= 0)
    st = statuses if joined.all() else statuses[joined]
    se, co = _rows(sensors, i_sensor[joined]), _rows(commands, i_command[joined])
    if st.size == 0:
        raise ValueError("no status could be joined with its sample and its command")
    if name is None:
        laws = [law for law in dict.fromkeys(st["law"]) if law]
        name = "+".join(laws)

    t_origin = int(st["utime"][0])
    static_mask = tracking = None
    if trajectory is not None:
        if trajectory_seq is None:
            seqs = sorted(int(s) for s in np.unique(st["trajectory_seq"]) if s >= 0)
            if len(seqs) != 1 and not _one_programme(contents, prefix, seqs):
                raise ValueError(f"the statuses show trajectories {seqs}: pass trajectory_seq")
        else:
            seqs = sorted({int(trajectory_seq)} if np.isscalar(trajectory_seq) else {int(q) for q in trajectory_seq})
        active = np.isin(st["trajectory_seq"], seqs) & (st["state"] == RUNNING)
        if not np.any(active):
            raise ValueError(f"no RUNNING step has trajectory {seqs[0] if len(seqs) == 1 else seqs} active")
        trajectory_seq = seqs[0]  # the programme's first segment: its arrival starts the clock
        # The controller evaluates the trajectory at the time it reports, the sample's
        # time less the origin; a counted gap in sample time (time_gaps) pauses it.
        t_said = st["trajectory_time_s"][active]
        gaps = st["time_gaps"][active]
        said_error = float(np.max(np.abs(trajectory.evaluate(t_said)[:, 0] - st["reference"][active, 0])))
        if not said_error <= 1e-9:  # the same interpolation in C++ and numpy: rounding only
            raise ValueError(f"the logged reference differs from trajectory {trajectory.name!r} by up to "
                             f"{said_error:.3g} m at the trajectory times the controller reported: the wrong "
                             "trajectory")

        def clock_error(origin: int) -> float:
            lag = (se["utime"][active] - origin) * 1e-6 - t_said  # 0 exactly while no gap has paused it
            step = np.diff(lag)
            # A lag only from a counted gap, and only ever a pause (the clock never runs ahead).
            unexplained = np.abs(step[np.diff(gaps) == 0])
            ahead = np.maximum(-step, 0.0)
            return max(abs(float(lag[0])), float(unexplained.max(initial=0.0)), float(ahead.max(initial=0.0)))

        if trajectory_start_utime is not None:
            candidates = [int(trajectory_start_utime)]
        else:
            candidates = _origin_candidates(contents, prefix, statuses, sensors, trajectory_seq)
        worst = math.inf
        for t_origin in candidates:
            worst = clock_error(t_origin)
            if worst <= 1e-9:  # integer microseconds scaled alike in C++ and numpy: rounding only
                break
        else:
            raise ValueError(f"the trajectory time the controller reported departs from the sample clock by up to "
                             f"{worst:.3g} s (beyond the pauses of counted gaps) for every start time tried "
                             f"({len(candidates)}, last utime {candidates[-1] if candidates else None} us): the "
                             "wrong origin, pass trajectory_start_utime")
        t_reference = (se["utime"] - t_origin) * 1e-6
        t_reference[active] = t_said
        static_mask = trajectory.stages(t_reference)
        tracking = active
    return RunArrays(
        t_s=(st["utime"] - t_origin) * 1e-6,
        y_m=se["position_m"],
        y_ref_m=st["reference"][:, 0],
        u_v=co["u_v"],
        p_p_pa=se["pressure_p_pa"],
        p_n_pa=se["pressure_n_pa"],
        c_hat=st["c_hat"][:, :2],
        theta_hat=st["theta_hat"],
        s=st["sliding_surface"],
        inertia_ratio=st["inertia_ratio"] if "inertia_ratio" in (st.dtype.names or ()) else None,
        dead_time_s=st["dead_time_s"] if "dead_time_s" in (st.dtype.names or ()) else None,
        disturbance_m_s2=st["disturbance_m_s2"] if "disturbance_m_s2" in (st.dtype.names or ()) else None,
        static_mask=static_mask,
        tracking_mask=tracking,
        state=st["state"],
        name=name,
    )


def _one_programme(contents, prefix, seqs: list[int]) -> bool:
    """True when every seq after the first is a logged trajectory_t appended to the queue
    (``MODE_APPEND``): the segments of one programme."""
    logged = contents.of_kind("trajectory", prefix)
    if not seqs or logged.size == 0 or "mode" not in (logged.dtype.names or ()):
        return False
    appended = {int(q) for q in logged["seq"][logged["mode"] == 1]}
    return all(q in appended for q in seqs[1:])


def _origin_candidates(contents, prefix, statuses: np.ndarray, sensors: np.ndarray,
                       trajectory_seq: int) -> list[int]:
    """Possible t = 0 of a trajectory in sensor time (µs), the controller's rule first.

    A logged ``trajectory_t.start_utime`` > 0 is the only candidate. Otherwise
    the controller starts the trajectory at the time of the last sample it had
    processed when the trajectory arrived: the sample of the step before the
    first step with the trajectory active. Since that step may be missing from
    a lossy log, the times of the 50 samples before are tried next.
    """
    logged = contents.of_kind("trajectory", prefix)
    match = logged[logged["seq"] == trajectory_seq] if logged.size else logged
    if match.size and int(match["start_utime"][-1]) > 0:
        return [int(match["start_utime"][-1])]
    first = int(np.flatnonzero(statuses["trajectory_seq"] == trajectory_seq)[0])
    candidates = []
    if first > 0:
        used = _lookup(sensors["seq"], statuses["sensor_seq"][first - 1:first])[0]
        candidates.append(int(sensors["utime"][used]) if used >= 0 else int(statuses["utime"][first - 1]))
    first_sample = _lookup(sensors["seq"], statuses["sensor_seq"][first:first + 1])[0]
    limit = int(sensors["utime"][first_sample]) if first_sample >= 0 else int(statuses["utime"][first])
    earlier = np.unique(sensors["utime"][sensors["utime"] < limit])[::-1][:50]
    candidates += [int(u) for u in earlier if int(u) not in candidates]
    if not candidates:
        raise ValueError(f"trajectory {trajectory_seq} is active from the first logged step: its start time "
                         "is not in the log, pass trajectory_start_utime")
    return candidates


def metrics_from_log(contents, trajectory, prefix: str | None = None, trajectory_seq=None,
                     trajectory_start_utime: int | None = None, cutoff_hz: float = 20.0,
                     skip_s: float = 0.0) -> RunMetrics:
    """The metrics of a logged run (see :func:`run_arrays_from_log` for the join).

    The signal metrics use the RUNNING steps with the trajectory active; the
    status-derived ones all the logged statuses (faults over the whole log,
    counters from the last status).
    """
    arrays = run_arrays_from_log(contents, trajectory, prefix, trajectory_seq, trajectory_start_utime)
    statuses = contents.of_kind("status", prefix)
    statuses = in_utime_order(statuses)
    return metrics_from_arrays(arrays, statuses=statuses, cutoff_hz=cutoff_hz, skip_s=skip_s)


def config_provenance(contents, prefix: str | None = None) -> dict:
    """Which configuration a logged run ran with.

    Every status_t carries the SHA-256 of the controller's effective configuration,
    and the controller publishes that configuration (config_t: its text and hash)
    at start and after each accepted live change. Returns ``config_sha256`` (the
    first step's), ``config_sha256_final`` (the last step's), ``config_changes``
    (how often the hash changed from one step to the next) and ``config_published``
    (every hash the statuses carry is a config_t of the log whose text hashes to
    it; False when the log has none, as an in-process run without ``--log`` has).
    None for the hashes when the log has no status.
    """
    import hashlib

    hashes = contents.of_kind("status", prefix)["config_sha256"]
    changed = np.flatnonzero(hashes[1:] != hashes[:-1]) + 1 if hashes.size > 1 else np.zeros(0, dtype=int)
    distinct = [str(hashes[i]) for i in ([0] if hashes.size else []) + changed.tolist()]
    published = {str(c["sha256"]) for c in contents.of_kind("config", prefix)
                 if hashlib.sha256(str(c["text"]).encode()).hexdigest() == c["sha256"]}
    return {"config_sha256": distinct[0] if distinct else None,
            "config_sha256_final": distinct[-1] if distinct else None,
            "config_changes": max(len(distinct) - 1, 0),
            "config_published": bool(distinct) and set(distinct) <= published}

