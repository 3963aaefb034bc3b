"""Campaigns: many in-process runs over a rig's spread, on Ray, streamed to disk.

``python -m pybench campaign CAMPAIGN.toml --out DIR [--workers N] [--address ADDR]
[--runs N] [--resume] [--replay-worst K]``

A campaign file (``campaigns/*.toml``)::

    name = "smoke"
    scenario = "../scenarios/paper_like.toml"   # the base scenario, relative to this file
    laws = ["amsmc", "smc-boundary"]
    draws = 8                                    # random draws (or every point of the grid)
    seed = 1                                     # draws and noise seeds follow from it and the draw id
    sampling = "random"                          # random | grid
    duration_s = 4.0                             # optional: the runs' duration

    [parameters]                                 # key path = distribution
    "rig.mechanics.mass_kg" = { uniform = [10.0, 60.0] }
    "rig.mechanics.coulomb_friction_n" = { loguniform = [1.0, 120.0] }
    "controller.psi_scale" = { normal = [1.0, 0.03], bounds = [0.95, 1.05] }
    "sensors.delay_samples" = { choice = [0, 1, 2, 3] }
    "rig.valve.spool_lag_enabled" = { fixed = true }
    # grid: { grid = [v1, v2, ...] } on every parameter, and sampling = "grid"

    [outcome]                                    # loss of loop when any bound is exceeded
    faults = 0                                   # (these three are the defaults)
    max_dynamic_error_mm = 10.0
    saturated_fraction = 0.05

Key paths: ``rig.<table>.<key>`` (any key of the rig file, nested tables such
as ``rig.sensors.position.noise_sigma_m`` included), ``controller.phi_scale``
and ``controller.psi_scale`` (the controller's valve model off by that
factor), two that set several rig keys at once: ``sensors.delay_samples``
(every sensor that many samples late) and ``sensors.noise_scale`` (every
sensor's noise sigma times that), and ``trajectory``, whose values are
scenario ``[trajectory]`` tables (``{ choice = [{ kind = "paper_like" },
{ kind = "sinusoid", amplitude_m = 0.05, ... }] }``; rows hold them as JSON). The whole file, and every draw's scenario,
is validated before anything runs; a bad key or value is named, with the file.

Each (draw, law) is one run of :func:`pybench.campaign.inproc.run_inproc`, on Ray
(local by default with one worker per core, or a cluster with ``--address``), in
batches: a Ray task runs several pairs one after another and yields each row as it
finishes, so a run costs no Ray task of its own, the campaign is sent once a batch,
and the worker keeps from run to run what every run shares (the bindings, the
compiled kernels, the controller files read). A run's parameters and its
noise seed come from the campaign seed and the draw id alone, so any worker, any
time, computes the same run. A run that raises is recorded with its error (outcome
``error``), never dropped; a worker that dies costs the pair it was running one
attempt, and its batch goes on from that pair, up to ``MAX_RETRIES`` more attempts
a pair: a row's ``attempt`` says which attempt gave it, the summary counts
``retries`` per law, and a run whose every attempt lost its worker is an ``error``
row. Rows go to ``DIR/runs/part-*.parquet`` as runs finish (a part every half
second at most), so an interrupted campaign loses at most the runs in flight and the
last half second's, and ``--resume``
runs only the (draw, law) pairs that have no row yet. ``DIR/summary.json`` and
the printed table give, per law, the losses of loop with a 95 % Wilson
interval, the p50/p95/max of the errors and the HF chattering, and the worst
runs with their parameters. ``--replay-worst K`` runs the K worst draws of each
law again through the lcm engine (real processes, logged) and checks that their
metrics equal the in-process ones (:func:`replay_worst`).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from pybench.build_tree import REPO
from pybench.scenario import LAWS, Scenario, ScenarioError, load_scenario, read_toml

__all__ = ["Campaign", "CampaignError", "Parameter", "campaign_main", "campaign_record", "load_campaign", "read_runs", "replay_worst",
           "row_schema", "run_campaign", "run_one", "start_local_ray", "summarize", "wilson_interval"]

DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice", "fixed", "grid")
VIRTUAL_KEYS = ("controller.phi_scale", "controller.psi_scale", "sensors.delay_samples", "sensors.noise_scale",
                "trajectory")
TOP_KEYS = {"name", "description", "scenario", "laws", "draws", "seed", "sampling", "duration_s", "parameters",
            "outcome"}
DEFAULT_OUTCOME = {"faults": 0.0, "max_dynamic_error_mm": 10.0, "saturated_fraction": 0.05}
NOISE_CHANNELS = {"position": "noise_sigma_m", "pressure": "noise_sigma_pa", "velocity": "noise_sigma_m_per_s"}


class CampaignError(ValueError):
    """A campaign that cannot run; the message names the file, the key and the value."""


@dataclass(frozen=True)
class Parameter:
    """One campaign parameter: a key path and its distribution (see the module docstring)."""

    path: str
    kind: str
    args: tuple
    bounds: tuple[float, float] | None = None

    def draw(self, rng: np.random.Generator):
        if self.kind == "uniform":
            return float(rng.uniform(*self.args))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(self.args[0]), math.log(self.args[1]))))
        if self.kind == "normal":
            lo, hi = self.bounds if self.bounds else (-math.inf, math.inf)
            for _ in range(1000):  # truncated normal by rejection
                value = float(rng.normal(*self.args))
                if lo <= value <= hi:
                    return value
            return float(min(max(self.args[0], lo), hi))
        if self.kind == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        return self.args[0]  # fixed


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file."""

    name: str
    path: Path
    scenario_path: Path
    laws: tuple[str, ...]
    draws: int
    seed: int
    sampling: str
    duration_s: float | None
    parameters: tuple[Parameter, ...]
    outcome: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_OUTCOME))

    def draw(self, draw_id: int) -> dict[str, Any]:
        """The parameter values of draw ``draw_id``: from the seed and the id alone."""
        if self.sampling == "grid":
            axes = [p.args for p in self.parameters]
            point = list(product(*axes))[draw_id]
            return {p.path: v for p, v in zip(self.parameters, point)}
        rng = np.random.default_rng([self.seed, draw_id])
        return {p.path: p.draw(rng) for p in self.parameters}

    def noise_seed(self, draw_id: int) -> int:
        """The sensor-noise seed of a draw (the same for every law: a fair comparison)."""
        return int(np.random.default_rng([self.seed, draw_id, 7]).integers(0, 2**31 - 1))

    def scenario(self, draw_id: int, law: str) -> Scenario:
        """The scenario of one run; ScenarioError names the key and the value."""
        return scenario_for(self.scenario_path, self.draw(draw_id), law, self.noise_seed(draw_id), self.duration_s)


def _fail(source: str, key: str, message: str):
    raise CampaignError(f"{source}: {key} {message}")


def _number(source: str, key: str, value, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(source, key, f"must be a finite number, got {value!r}")
    if integer and (not isinstance(value, int)):
        _fail(source, key, f"must be an integer, got {value!r}")
    return value


def _parameter(source: str, path: str, spec) -> Parameter:
    key = f"parameters.\"{path}\""
    if not (path.startswith("rig.") or path in VIRTUAL_KEYS):
        _fail(source, key, f"is not a parameter path: use rig.<table>.<key> or one of {', '.join(VIRTUAL_KEYS)}")
    if not isinstance(spec, Mapping):
        _fail(source, key, f"must be a table such as {{ uniform = [lo, hi] }}, got {spec!r}")
    kinds = [k for k in spec if k in DISTRIBUTIONS]
    unknown = [k for k in spec if k not in DISTRIBUTIONS and k != "bounds"]
    if unknown or len(kinds) != 1:
        _fail(source, key, f"must name one distribution of {', '.join(DISTRIBUTIONS)} (and bounds for normal), "
                           f"got {sorted(spec)}")
    kind = kinds[0]
    value = spec[kind]
    bounds = None
    if kind in ("uniform", "loguniform", "normal"):
        if not isinstance(value, list) or len(value) != 2:
            _fail(source, f"{key}.{kind}", f"must be [a, b], got {value!r}")
        a, b = (_number(source, f"{key}.{kind}", v) for v in value)
        if kind != "normal" and not a < b:
            _fail(source, f"{key}.{kind}", f"must have lo < hi, got {value!r}")
        if kind == "loguniform" and not a > 0:
            _fail(source, f"{key}.{kind}", f"must be > 0 at both ends, got {value!r}")
        if kind == "normal" and not b > 0:
            _fail(source, f"{key}.{kind}", f"must be [mean, sigma > 0], got {value!r}")
        if "bounds" in spec:
            if kind != "normal":
                _fail(source, f"{key}.bounds", "is for normal only")
            lo_hi = spec["bounds"]
            if not isinstance(lo_hi, list) or len(lo_hi) != 2 or not _number(source, f"{key}.bounds", lo_hi[0]) < \
                    _number(source, f"{key}.bounds", lo_hi[1]):
                _fail(source, f"{key}.bounds", f"must be [lo, hi] with lo < hi, got {lo_hi!r}")
            if not lo_hi[0] <= a <= lo_hi[1]:
                _fail(source, f"{key}.bounds", f"must contain the mean {a!r}, got {lo_hi!r}")
            bounds = (float(lo_hi[0]), float(lo_hi[1]))
        return Parameter(path, kind, (float(a), float(b)), bounds)
    if "bounds" in spec:
        _fail(source, f"{key}.bounds", "is for normal only")
    values = list(value) if kind in ("choice", "grid") else [value]
    if kind in ("choice", "grid") and (not isinstance(value, list) or not value):
        _fail(source, f"{key}.{kind}", f"must be a non-empty list, got {value!r}")
    if (path == "trajectory") != all(isinstance(v, Mapping) for v in values):
        _fail(source, f"{key}.{kind}", "must hold trajectory tables ({ kind = ..., ... }) for \"trajectory\", "
                                       f"and only there, got {value!r}")
    return Parameter(path, kind, tuple(values))


def _set_path(tree: dict, parts: list[str], value) -> None:
    for part in parts[:-1]:
        tree = tree.setdefault(part, {})
    tree[parts[-1]] = value


def _merged(base: Mapping, extra: Mapping) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merged(out.get(k, {}), v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


@functools.lru_cache(maxsize=8)
def _base_scenario(path: Path) -> Scenario:
    """A campaign's base scenario, read once per process (every run of a draw starts from it)."""
    return load_scenario(path)


def start_local_ray(workers: int | None = None) -> None:
    """A local Ray for campaigns: ``workers`` CPUs (default: every core), no dashboard, a small object store.

    A new instance of this process's own, never a cluster another process started on this host."""
    import ray

    ray.init(address="local", num_cpus=workers or os.cpu_count(), include_dashboard=False,
             object_store_memory=128 * 1024 * 1024, log_to_driver=False)


@contextlib.contextmanager
def ray_session(workers: int | None = None, address: str | None = None):
    """Ray for the duration of a ``with``: the one already running in this process, else
    the cluster at ``address``, else a local one (:func:`start_local_ray`), shut down after."""
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            start_local_ray(workers)
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()


def scenario_for(base_path: Path, values: Mapping[str, Any], law: str, noise_seed: int,
                 duration_s: float | None) -> Scenario:
    """The base scenario with one draw's values, the law and the noise seed.

    Raises
    ------
    ScenarioError
        A value the rig, the controller or the scenario refuses (named).
    """
    base = _base_scenario(Path(base_path))
    overrides: dict = {}
    controller = {"file": str(base.controller_path), "law": law, "phi_scale": base.phi_scale,
                  "psi_scale": base.psi_scale}
    delay = None
    for path, value in values.items():
        if path.startswith("rig."):
            _set_path(overrides, path.split(".")[1:], value)
        elif path == "controller.phi_scale":
            controller["phi_scale"] = value
        elif path == "controller.psi_scale":
            controller["psi_scale"] = value
        elif path == "sensors.delay_samples":
            delay = value
        elif path == "trajectory":
            pass  # below: a scenario key of its own
        elif path == "sensors.noise_scale":
            for channel, key in NOISE_CHANNELS.items():
                sigma = getattr(getattr(base.rig.sensors, channel), key)
                _set_path(overrides, ["sensors", channel, key], sigma * float(value))
    changes: dict[str, Any] = {
        "rig": {"file": str(base.rig_path), "overrides": _merged(dict(base.rig_overrides), overrides)},
        "controller": controller, "seed": int(noise_seed)}
    if duration_s is not None:
        changes["duration_s"] = duration_s
    if "trajectory" in values:
        changes["trajectory"] = dict(values["trajectory"])
    scenario = load_scenario(base_path, **changes)
    if delay is not None:
        scenario = scenario.with_sensor_delay(int(delay))
    return scenario.for_law(law)


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file, and every draw's first-law scenario.

    Raises
    ------
    CampaignError
        Naming the file, the key and the value.
    """
    path = Path(path).resolve()
    source = str(path)
    raw = read_toml(path, CampaignError, "campaign")
    for key in raw:
        if key not in TOP_KEYS:
            _fail(source, key, f"is not a known key (known: {', '.join(sorted(TOP_KEYS))})")
    if "scenario" not in raw:
        _fail(source, "scenario", "is required (the base scenario file)")
    scenario_path = (path.parent / raw["scenario"]).resolve()
    try:
        base = load_scenario(scenario_path)
    except ScenarioError as error:
        _fail(source, "scenario", f"is refused: {error}")
    if base.mode != "lockstep":
        _fail(source, "scenario", f"must be a lockstep scenario (campaigns run in process), got mode {base.mode!r}")
    laws = raw.get("laws", [base.law])
    if not isinstance(laws, list) or not laws or any(law not in LAWS for law in laws) or len(set(laws)) != len(laws):
        _fail(source, "laws", f"must be a non-empty list of distinct laws of {', '.join(LAWS)}, got {laws!r}")
    seed = raw.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        _fail(source, "seed", f"must be a non-negative integer, got {seed!r}")
    sampling = raw.get("sampling", "random")
    if sampling not in ("random", "grid"):
        _fail(source, "sampling", f"must be random or grid, got {sampling!r}")
    spec = raw.get("parameters", {})
    if not isinstance(spec, Mapping):
        _fail(source, "parameters", f"must be a table, got {spec!r}")
    parameters = tuple(_parameter(source, p, s) for p, s in spec.items())
    if sampling == "grid":
        not_grid = [p.path for p in parameters if p.kind not in ("grid", "fixed")]
        if not_grid:
            _fail(source, "sampling", f"= grid needs grid (or fixed) parameters, got random ones: {not_grid}")
        draws = int(np.prod([len(p.args) for p in parameters])) if parameters else 1
        if "draws" in raw and raw["draws"] != draws:
            _fail(source, "draws", f"must be the grid's size {draws} (or absent), got {raw['draws']!r}")
    else:
        if any(p.kind == "grid" for p in parameters):
            _fail(source, "sampling", "must be grid for grid parameters, got random")
        draws = raw.get("draws", 1)
        if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
            _fail(source, "draws", f"must be an integer >= 1, got {draws!r}")
    duration = raw.get("duration_s")
    if duration is not None and not (_number(source, "duration_s", duration) > 0):
        _fail(source, "duration_s", f"must be > 0, got {duration!r}")
    outcome = dict(DEFAULT_OUTCOME)
    spec = raw.get("outcome", {})
    for key, value in spec.items():
        if key not in DEFAULT_OUTCOME:
            _fail(source, f"outcome.{key}", f"is not an outcome bound (known: {', '.join(DEFAULT_OUTCOME)})")
        outcome[key] = float(_number(source, f"outcome.{key}", value))
    campaign = Campaign(str(raw.get("name", path.stem)), path, scenario_path, tuple(laws), draws, seed, sampling,
                        None if duration is None else float(duration), parameters, outcome)
    # Every draw must make a valid scenario: refuse now, not after an hour of runs.
    for draw_id in range(draws):
        try:
            campaign.scenario(draw_id, laws[0])
        except (ScenarioError, ValueError) as error:
            _fail(source, "parameters", f"give draw {draw_id} ({campaign.draw(draw_id)}) a scenario that is "
                                        f"refused: {error}")
    return campaign


# -- one run ---------------------------------------------------------------------------


def saturated_fraction(statuses: np.ndarray) -> float:
    """Share of the RUNNING steps whose command was clipped (u before saturation beyond u)."""
    running = statuses["state"] == 1  # the columns, not the rows: a status row holds strings
    if not running.any():
        return math.nan
    return float(np.mean(np.abs(statuses["u_unsaturated_v"][running]) > np.abs(statuses["u_v"][running]) + 1e-12))


def evaluate_outcome(metrics: Mapping[str, Any], bounds: Mapping[str, float]) -> tuple[str, list[str]]:
    """``("ok", [])`` or ``("loss_of_loop", reasons)`` by the campaign's bounds."""
    reasons = []
    for key, bound in bounds.items():
        value = metrics.get(key)
        if value is None or (isinstance(value, float) and math.isnan(value)) or value > bound:
            reasons.append(f"{key} = {value} > {bound:g}")
    return ("loss_of_loop" if reasons else "ok"), reasons


def _cell(value):
    """A parameter value as a row stores it: a trajectory table as its JSON."""
    return json.dumps(value, sort_keys=True) if isinstance(value, Mapping) else value


def _ray_node() -> str:
    """The Ray node this runs on ("" outside a Ray worker)."""
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""
    except Exception:  # noqa: BLE001 - only a label
        return ""


def controller_file_text(path: Path) -> str:
    """A controller file's text, read once per process while the file keeps its size and time stamp."""
    stat = Path(path).stat()
    return _file_text(Path(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=16)
def _file_text(path: Path, mtime_ns: int, size: int) -> str:
    return path.read_text()


def run_member(scenario: Scenario, outcome: Mapping[str, float], controller_text: str | None = None) -> dict[str, Any]:
    """One in-process run of ``scenario``: its metrics, ``saturated_fraction``, ``config_sha256``, ``outcome``
    and ``reasons``.

    ``controller_text`` replaces the contents of the scenario's controller file
    (a tuning candidate); the scenario's law and valve-model scales apply to it.
    Raises what the run raises.
    """
    from pybench.analysis.metrics import config_provenance, count_faults, metrics_from_log
    from pybench.campaign.inproc import run_inproc
    from pybench.hil.schedule import EventSchedule
    from pybench.scenario import scaled_controller_text

    if controller_text is None:
        controller_text = controller_file_text(scenario.controller_path)
    text = scaled_controller_text(scenario.controller_path, scenario.law, scenario.phi_scale, scenario.psi_scale,
                                  text=controller_text)
    run = run_inproc(scenario, text, str(scenario.controller_path))
    statuses = run.contents.of_kind("status")
    try:
        metrics = metrics_from_log(run.contents, scenario.trajectory,
                                   trajectory_start_utime=EventSchedule(scenario).trajectory_start_utime).to_dict()
    except ValueError:
        if not count_faults(statuses["state"]):
            raise
        metrics = {"faults": count_faults(statuses["state"])}  # faulted before it tracked: a loss of loop
    metrics["saturated_fraction"] = saturated_fraction(statuses)
    metrics["config_sha256"] = config_provenance(run.contents)["config_sha256"]  # the configuration that ran
    verdict, reasons = evaluate_outcome(metrics, outcome)
    metrics.update(outcome=verdict, reasons="; ".join(reasons))
    return metrics


def run_one(campaign: Campaign, draw_id: int, law: str, controller_text: str | None = None) -> dict[str, Any]:
    """One (draw, law): its row, whatever happens (an error is recorded, never raised).

    ``controller_text``: a controller file's contents to run instead of the base
    scenario's controller file (a tuning candidate).
    """
    start = time.perf_counter()
    row: dict[str, Any] = {"run_id": int(draw_id), "law": law, "host": socket.gethostname(), "pid": os.getpid(),
                           "node": _ray_node()}
    row.update({f"p.{k}": _cell(v) for k, v in campaign.draw(draw_id).items()})
    try:
        row.update(run_member(campaign.scenario(draw_id, law), campaign.outcome, controller_text))
        row["error"] = ""
    except Exception as error:  # noqa: BLE001 - a run that raises is a finding: recorded with its error
        row.update(outcome="error", reasons="", error=f"{type(error).__name__}: {error}")
    row["wall_s"] = time.perf_counter() - start
    return row


# -- the campaign on Ray -----------------------------------------------------------------


def row_schema(campaign: Campaign):
    """The columns of every row, whatever the run gave: the same schema in every part
    (a run that raised or faulted early leaves its metrics null)."""
    import pyarrow as pa

    from pybench.analysis.metrics import RunMetrics

    fields = [("run_id", pa.int64()), ("law", pa.string()), ("host", pa.string()), ("pid", pa.int64()),
              ("node", pa.string())]
    for p in campaign.parameters:
        values = [_cell(v) for v in p.args] if p.kind in ("choice", "grid", "fixed") else [0.0]
        fields.append((f"p.{p.path}", pa.array(values).type))
    fields += [(name, pa.float64()) for name in RunMetrics.__dataclass_fields__]
    fields += [("saturated_fraction", pa.float64()), ("config_sha256", pa.string()), ("outcome", pa.string()),
               ("reasons", pa.string()),
               ("error", pa.string()), ("wall_s", pa.float64()), ("attempt", pa.int64())]
    return pa.schema(fields)


def _done_pairs(runs_dir: Path, schema) -> set[tuple[int, str]]:
    if not runs_dir.exists() or not any(runs_dir.glob("part-*.parquet")):
        return set()
    table = read_runs(runs_dir.parent, schema)
    return set(zip(table.column("run_id").to_pylist(), table.column("law").to_pylist()))


def _write_part(runs_dir: Path, rows: list[dict], schema) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    runs_dir.mkdir(parents=True, exist_ok=True)
    index = len(list(runs_dir.glob("part-*.parquet")))
    tmp = runs_dir / f".part-{index:06d}.tmp"
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), tmp)
    tmp.replace(runs_dir / f"part-{index:06d}.parquet")  # a reader never sees half a file


def read_runs(out_dir: str | Path, schema=None):
    """Every row written so far (a pyarrow.Table; ``.to_pylist()`` gives dicts)."""
    import pyarrow.dataset as ds

    return ds.dataset(str(Path(out_dir) / "runs"), format="parquet", schema=schema).to_table()


MAX_RETRIES = 3  # a run whose worker died is run again this many times
PART_SECONDS = 0.5  # rows go to a new part at most this often


def _batch_task(run: Callable, campaign: Campaign, pairs: list[tuple[int, str]]):
    """The Ray task of a batch of (draw, law) pairs: their rows, yielded one by one as they finish.

    The worker keeps its process from batch to batch, and with it what every run
    shares (the bindings, the compiled kernels, the files read): only a run's own
    set-up is paid per run. The task is a streaming generator held to one row
    not yet taken by the driver, so the driver has every row before the worker
    starts the next run: when the worker dies, the first pair without a row is
    the one that was running (:func:`_dispatch`).
    """
    for draw_id, law in pairs:
        yield run(campaign, draw_id, law)


def _batches(pairs: list, workers: int, largest: int = 64) -> list[list]:
    """``pairs`` in batches that shrink as they go (each about the remainder over twice the workers):
    few tasks, and workers that finish together."""
    batches, i = [], 0
    while i < len(pairs):
        size = max(1, min(largest, math.ceil((len(pairs) - i) / (2 * workers))))
        batches.append(pairs[i:i + size])
        i += size
    return batches


def _error_row(campaign: Campaign, pair: tuple[int, str], attempts: int, error: Exception) -> dict[str, Any]:
    """The row of a pair whose every attempt lost its worker: recorded, never dropped."""
    draw_id, law = pair
    first = str(error).strip().splitlines()[0] if str(error).strip() else ""
    row: dict[str, Any] = {"run_id": int(draw_id), "law": law, "host": "", "pid": None, "node": "",
                           "outcome": "error", "reasons": "", "attempt": attempts, "wall_s": None,
                           "error": f"{type(error).__name__} after {attempts} attempts: {first}"}
    row.update({f"p.{k}": _cell(v) for k, v in campaign.draw(draw_id).items()})
    return row


def _dispatch(campaign: Campaign, todo: list[tuple[int, str]], run: Callable, workers: int):
    """Run ``todo`` on Ray in batches (:func:`_batch_task`); yields each pair's row, ``attempt`` set, as it
    comes, and None after half a second without one.

    A batch whose worker dies is submitted again from the pair that was
    running, which counts one more attempt; the pairs after it had not
    started and count none. A pair whose ``MAX_RETRIES + 1`` attempts all
    lost their worker gets an ``error`` row and the batch goes on without it.
    A run that raises inside the task (a ``run`` other than :func:`run_one`,
    which records its errors) is an ``error`` row at once.
    """
    import ray
    from ray.exceptions import RayError, RayTaskError

    task = ray.remote(max_retries=0, _generator_backpressure_num_objects=1)(_batch_task)
    campaign_ref = ray.put(campaign)
    lost: dict[tuple[int, str], int] = {}  # attempts that lost their worker, per pair
    active: dict = {}  # generator -> the pairs of its batch without a row yet, in order

    def submit(pairs: list) -> None:
        if pairs:
            active[task.remote(run, campaign_ref, pairs)] = list(pairs)

    for batch in _batches(todo, workers):
        submit(batch)
    try:
        while active:
            ready, _ = ray.wait(list(active), num_returns=1, timeout=PART_SECONDS)
            if not ready:
                yield None
                continue
            ready, _ = ray.wait(list(active), num_returns=len(active), timeout=0)
            for gen in ready:
                waiting = active[gen]
                try:
                    ref = next(gen)
                except StopIteration:
                    del active[gen]
                    continue
                pair = waiting[0]
                try:
                    row = ray.get(ref)
                except RayTaskError as error:  # the run raised: its row, and the rest of the batch goes on
                    del active[gen]
                    yield _error_row(campaign, pair, lost.get(pair, 0) + 1, error)
                    submit(waiting[1:])
                    continue
                except RayError as error:  # the worker died while it ran this pair
                    del active[gen]
                    lost[pair] = lost.get(pair, 0) + 1
                    if lost[pair] > MAX_RETRIES:
                        yield _error_row(campaign, pair, lost[pair], error)
                        submit(waiting[1:])
                    else:
                        submit(waiting)
                    continue
                waiting.pop(0)
                row["attempt"] = lost.get(pair, 0) + 1
                yield row
    finally:
        for gen in active:
            with contextlib.suppress(Exception):
                ray.cancel(gen, force=True)


def _workers_of_ray(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def run_campaign(campaign: Campaign, out_dir: str | Path, workers: int | None = None, address: str | None = None,
                 runs: int | None = None, resume: bool = False, progress: bool = True, figures: bool = True,
                 run: Callable | None = None) -> dict:
    """Run the campaign's (draw, law) pairs on Ray; returns the summary (also in ``DIR/summary.json``).

    Parameters
    ----------
    workers : int, optional
        Local Ray: CPUs to give it (default: this machine's cores). Ignored with ``address``.
    address : str, optional
        An existing Ray cluster (``ray start --head`` prints it).
    runs : int, optional
        Only the first ``runs`` draws.
    resume : bool
        Skip the pairs ``DIR/runs`` already has; without it, ``DIR/runs`` must be empty.
    figures : bool
        Draw ``DIR/figures/`` (:func:`pybench.analysis.figures.plot_campaign`).
    run : callable, optional
        ``run(campaign, draw_id, law) -> row``; :func:`run_one` by default.
    """
    from tqdm import tqdm

    out = Path(out_dir)
    runs_dir = out / "runs"
    schema = row_schema(campaign)
    done = _done_pairs(runs_dir, schema)
    if done and not resume:
        raise CampaignError(f"{runs_dir} already holds {len(done)} runs: pass --resume to continue, or another --out")
    run = run_one if run is None else run
    draws = campaign.draws if runs is None else min(campaign.draws, int(runs))
    todo = [(d, law) for d in range(draws) for law in campaign.laws if (d, law) not in done]
    out.mkdir(parents=True, exist_ok=True)
    with ray_session(workers, address) as ray:
        bar = tqdm(total=len(todo), desc=campaign.name, unit="run", disable=not progress, file=sys.stderr)
        losses = errors = retried = 0
        rows: list[dict] = []
        written = time.monotonic()
        try:
            for row in _dispatch(campaign, todo, run, _workers_of_ray(ray)):
                if row is not None:
                    rows.append(row)
                    losses += row["outcome"] == "loss_of_loop"
                    errors += row["outcome"] == "error"
                    retried += row["attempt"] > 1
                    bar.update(1)
                    bar.set_postfix(losses=losses, errors=errors, retried=retried, refresh=False)
                if rows and time.monotonic() - written >= PART_SECONDS:
                    _write_part(runs_dir, rows, schema)  # as they finish: a kill loses only the runs in flight
                    rows, written = [], time.monotonic()
        finally:
            if rows:
                _write_part(runs_dir, rows, schema)
            bar.close()
    rows = read_runs(out, schema).to_pylist()
    summary = summarize(campaign, rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    if figures:
        from pybench.analysis.figures import plot_campaign

        plot_campaign(rows, campaign.laws, [p.path for p in campaign.parameters], out / "figures", campaign.name,
                      campaign.outcome.get("max_dynamic_error_mm"), grid=campaign.sampling == "grid")
    return summary


# -- the worst runs through HIL ----------------------------------------------------------

REPLAY_METRICS = ("max_dynamic_error_mm", "mean_static_error_mm", "max_error_mm", "chatter_tv_v_per_s",
                  "chatter_hf_rms_v", "pressure_hf_rms_pa", "faults", "sequence_gaps", "rejected_samples")


def _badness(row: Mapping) -> float:
    """A row's dynamic error for ranking; no figure (faulted before tracking) ranks worst."""
    value = row.get("max_dynamic_error_mm")
    return math.inf if value is None or not math.isfinite(value) else value


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a == b or (math.isnan(a) and math.isnan(b))


def replay_worst(campaign: Campaign, out_dir: str | Path, k: int) -> list[dict]:
    """Run the ``k`` worst draws of each law again through the lcm engine (the real
    processes, logged), and check that their metrics equal the in-process row's.

    Each replay keeps its directory (log, metrics.json, truth.npz, figures) under
    ``DIR/replay/<law>-<run_id>`` for lcm-spy and lcm-logplayer; ``DIR/replay.json``
    lists them with any difference.
    """
    from pybench.hil.runner import run_scenario

    out = Path(out_dir)
    rows = read_runs(out, row_schema(campaign)).to_pylist()
    replays = []
    for law in campaign.laws:
        ranked = sorted((r for r in rows if r["law"] == law and r["outcome"] != "error"), key=_badness, reverse=True)
        for row in ranked[:k]:
            scenario = campaign.scenario(row["run_id"], law)
            where = out / "replay" / f"{law}-{row['run_id']:06d}"
            result = run_scenario(scenario, where, progress=False, verbose=False, engine="lcm")
            differences = {key: {"inproc": row.get(key), "lcm": result.metrics.get(key)} for key in REPLAY_METRICS
                           if not _same(row.get(key), result.metrics.get(key))}
            replays.append({"run_id": row["run_id"], "law": law, "dir": str(where), "log": str(where / "run.lcmlog"),
                            "log_complete": result.complete, "equal": not differences, "differences": differences})
    (out / "replay.json").write_text(json.dumps(replays, indent=2, default=float) + "\n")
    return replays


# -- the summary -------------------------------------------------------------------------


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate k / n (0, 1 when n = 0).

    At k = 0 the lower bound is 0 exactly, and at k = n the upper bound 1 (the formula's
    centre and half-width cancel there, which floating point leaves as a few 1e-19)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def _quantiles(values) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def summarize(campaign: Campaign, rows: list[dict], worst: int = 5) -> dict:
    """Per law: runs, losses of loop (count, rate, Wilson 95 %), errors, quantiles, the worst runs."""
    laws = {}
    for law in campaign.laws:
        mine = [r for r in rows if r["law"] == law]
        n = len(mine)
        losses = sum(r["outcome"] == "loss_of_loop" for r in mine)
        lo, hi = wilson_interval(losses, n)
        ranked = sorted((r for r in mine if r["outcome"] != "error"), key=_badness, reverse=True)
        laws[law] = {
            "runs": n, "loss_of_loop_count": losses, "loss_of_loop_rate": losses / n if n else None,
            "loss_of_loop_rate_ci95": [lo, hi], "errors": sum(r["outcome"] == "error" for r in mine),
            "max_dynamic_error_mm": _quantiles(r.get("max_dynamic_error_mm") for r in mine),
            "mean_static_error_mm": _quantiles(r.get("mean_static_error_mm") for r in mine),
            "chatter_hf_rms_v": _quantiles(r.get("chatter_hf_rms_v") for r in mine),
            "retried_runs": sum((r.get("attempt") or 1) > 1 for r in mine),
            "retries": sum(max((r.get("attempt") or 1) - 1, 0) for r in mine),
            "worst": [{"run_id": r["run_id"], "max_dynamic_error_mm": r.get("max_dynamic_error_mm"),
                       "outcome": r["outcome"], "parameters": {k[2:]: r[k] for k in r if k.startswith("p.")}}
                      for r in ranked[:worst]],
        }
    return {"campaign": campaign.name, "file": str(campaign.path), "draws": campaign.draws, "seed": campaign.seed,
            "outcome_bounds": dict(campaign.outcome), "laws": laws}


def print_summary(summary: dict) -> None:
    print(f"campaign {summary['campaign']}: loss of loop = any of "
          + ", ".join(f"{k} > {v:g}" for k, v in summary["outcome_bounds"].items()))
    print(f"{'law':<16} {'runs':>5} {'losses':>7} {'rate (95 % CI)':>22} {'err':>4} "
          f"{'dyn mm p50/p95/max':>22} {'static mm p95':>14} {'HF V p95':>9}")

    def f(x, d=2):
        return "-" if x is None else f"{x:.{d}f}"

    retries = sum(s["retries"] for s in summary["laws"].values())
    retried = sum(s["retried_runs"] for s in summary["laws"].values())
    print(f"Ray retried {retried} runs whose worker died ({retries} retries)")
    for law, s in summary["laws"].items():
        d, st, hf = s["max_dynamic_error_mm"], s["mean_static_error_mm"], s["chatter_hf_rms_v"]
        lo, hi = s["loss_of_loop_rate_ci95"]
        rate = "-" if s["loss_of_loop_rate"] is None else f"{s['loss_of_loop_rate']:.3f} ({lo:.3f}-{hi:.3f})"
        print(f"{law:<16} {s['runs']:>5} {s['loss_of_loop_count']:>7} {rate:>22} {s['errors']:>4} "
              f"{f(d['p50']) + '/' + f(d['p95']) + '/' + f(d['max']):>22} {f(st['p95'], 3):>14} "
              f"{f(hf['p95'], 3):>9}")
        for w in s["worst"][:3]:
            print(f"    worst run {w['run_id']}: {f(w['max_dynamic_error_mm'])} mm, {w['outcome']}, {w['parameters']}")


def campaign_record(summary: dict, command: str) -> dict:
    """What ``--results`` commits of a campaign's summary: the command line, the campaign file
    relative to the repository, and per law everything but the retries (which depend on the
    machine's workers, not on the laws): the same campaign writes the same record."""
    record = {"command": command, **{k: v for k, v in summary.items() if k != "laws"}}
    path = Path(summary["file"]).resolve()
    record["file"] = str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)
    record["laws"] = {law: {k: v for k, v in s.items() if k not in ("retried_runs", "retries")}
                      for law, s in summary["laws"].items()}
    return record


def campaign_main(args: argparse.Namespace, command: str = "") -> int:
    """``python -m pybench campaign``; with ``args.results``, also the record of
    :func:`campaign_record` (``command``: the command line it names)."""
    try:
        campaign = load_campaign(args.campaign)
    except CampaignError as error:
        print(f"pybench campaign: {error}", file=sys.stderr)
        return 2
    if getattr(args, "results", None) and args.runs is not None and args.runs < campaign.draws:
        print(f"pybench campaign: --results records the whole campaign ({campaign.draws} draws); "
              f"--runs {args.runs} would record a part of it under the campaign's name", file=sys.stderr)
        return 2
    try:
        summary = run_campaign(campaign, args.out, workers=args.workers, address=args.address, runs=args.runs,
                               resume=args.resume, progress=not args.no_progress)
    except CampaignError as error:
        print(f"pybench campaign: {error}", file=sys.stderr)
        return 2
    print_summary(summary)
    print(f"rows in {Path(args.out) / 'runs'}, summary in {Path(args.out) / 'summary.json'}")
    if getattr(args, "results", None):
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps(campaign_record(summary, command), indent=2, default=float) + "\n")
        print(f"the results record in {args.results} (the documentation's campaign table)")
    if args.replay_worst:
        replays = replay_worst(campaign, args.out, args.replay_worst)
        for r in replays:
            verdict = "the same metrics as in process" if r["equal"] else f"DIFFERENT: {r['differences']}"
            print(f"replayed {r['law']} run {r['run_id']} through the lcm engine: {verdict}; log {r['log']}")
        if not all(r["equal"] for r in replays):
            return 1
    return 0
