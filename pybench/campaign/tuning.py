"""``python -m pybench tune``: every law tuned by the same optimizer, with the same budget.

Each law gets its own Optuna study: a seeded TPE sampler (multivariate), the
same number of trials (``--trials``, 200 by default), and all of its gains free
within wide log-scaled ranges (:data:`SPACES`): classic SMC's η and its surface
included. Every law's first trial is its currently shipped gain set (the same
warm start for all), so the tuner's choice can only be better on the set.

**The robustness set.** A trial is scored over the nominal scenario (the one
given on the command line, at its own duration) plus ``--set-size`` (48) draws
of ``campaigns/robustness.toml`` (mass, Coulomb and Stribeck friction, spool
lag, sensor delay 0-3 samples, valve-model error, supply, noise, trajectory),
the draws ``SET_FIRST_DRAW`` (1000) on: the same distributions as the
campaign's 1000 draws, but not the same draws, so a campaign run afterwards
checks the choice on runs the tuner never saw. Every run is a Ray task of the
in-process engine (:func:`pybench.campaign.campaigns.run_member`).

**The hard draws** (``--hard-draws K``, 0 by default): K more members, the draws
of ``HARD_POOL`` (1500-1999) with the largest delay load (:func:`delay_load_s`:
the rig's dead time, sensor delay plus spool lag, times the model's mass over
the rig's). A random set of 48 holds one or two rigs from the top few percent of
that load, and they are where validated finalists lose the loop: of the 18
validation draws that AMSMC's challengers lost in two studies, 13 are in the
top 5 % of the 1000 by that load (6.3-13 ms, against a median of 2.0 ms) and 16
in the top 7 %. The load is computed from the rig and the model alone, so the
hard draws are the same for every law.

**Disqualified:** a trial with any loss of loop (the campaign's outcome rule:
a FAULT, a dynamic error above 10 mm, or more than 5 % of the steps saturated)
or any run error in the set. The set runs in its fixed order, ``CHUNK`` runs at
a time, and a trial stops after the first chunk that lost the loop (the rest
are ``skipped``): most losing trials cost a chunk, not the set, and the order
is fixed, so the score does not depend on timing. TPE is still told: such a trial scores
``DISQUALIFIED + 10 · (losses + errors) + median dynamic error (mm, capped at 100)
of the runs made / 10``,
so the sampler learns where the loop is lost, and how badly.

**The cost** of a qualified trial, over the runs of the set:

    J = p95(max dynamic error, mm) + 2 · p95(mean static error, mm) + 2 mm/V · p95(HF RMS of u, V)

p95 and not the mean: a gain set is judged by the bad rigs it holds, not by the
average one (with 49 runs, p95 sits between the fourth and the third worst).
The static error is weighted 2 because it is an order of magnitude smaller than
the dynamic error; the HF chattering enters at 2 mm per volt so that a law
cannot win by tracking with a buzzing valve (1 V of HF RMS is about what a
classic SMC makes, and costs as much as 2 mm of error). The same cost for every
law; it is the one of the grid tuning before, with p95 over the set in place of
a single run, and the delay margin is now a part of the set (about a quarter
of its draws are 3 samples late).

**The finalists' validation.** Forty-nine runs cannot see a loss rate of 1-2 %,
and that is the rate a campaign of 1000 draws counts (the first retune with
both estimators chose a trial that held its 49 runs and lost 17 of 1000). So
after a law's study, its ``--finalists`` (5) best qualified trials by J each run
``--validation-draws`` (1000) further draws of the same campaign, the draws
``VALIDATION_FIRST_DRAW`` (2000) on: neither the set's nor the campaign's own
0-999, so a campaign afterwards is still a held-out check. A finalist with any
loss of loop or error there is out (it stops at the first losing chunk of
``VALIDATION_CHUNK`` runs). The chosen trial is the held finalist with the
lowest J over its validation runs: the same J, on a thousand runs instead of 49.
When none of a round's finalists holds, the next ``--finalists`` by set J run,
up to ``--finalist-rounds`` (8) rounds, so a losing finalist costs only the
draws up to its first loss. Trial 0 (the shipped gains) also runs in the first
round, wherever it ranks on the set: a retune replaces the shipped gains only
with a trial that holds the same draws at a lower validation J. (AMSMC's retune
with the disturbance observer: its 40 best trials by set J all lost 1-3 of the
validation draws, on light rigs 2-3 samples late; the shipped gains held all
1000.) If no finalist of any round holds, the law keeps the one with the
fewest validation losses (then the lowest set J), and ``tuning.json`` and the
printout say it is not validated. ``--finalists 0`` switches the stage
off (the choice is then the lowest set J, as before).

Outputs in ``DIR``: ``trials.jsonl`` (one line per trial as it finishes),
``tuning.json`` (every trial: its parameters, the controller values, the set's
figures, qualified or not, the cost; the best per law), ``pareto.json`` and
``pareto.png`` (per law, the qualified trials' front of p95 dynamic error
against p95 HF chattering), ``<law>.toml`` (each law's best as a full controller
file) and ``tuned_controller.toml`` (the base file with every law's best).
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from pybench.scenario import LAWS, Scenario

__all__ = ["DISQUALIFIED", "DIRECT_KEYS", "apply_values", "check_spaces", "SPACES", "RobustnessSet", "choose", "cost", "delay_load_s", "finalists",
           "hardest_draws", "pareto_front", "set_values", "shipped_params", "suggest", "tune", "tuning_record",
           "validation_rounds", "values_of"]

DISQUALIFIED = 1.0e3  # the score TPE gets for a trial that lost the loop somewhere in the set
SET_FIRST_DRAW = 1000  # the set's draws: past the robustness campaign's own 1000
VALIDATION_FIRST_DRAW = 2000  # the finalists' validation draws: past the set's
HARD_POOL = range(1500, 2000)  # the draws the set's --hard-draws are picked from: past the set, before validation
VALIDATION_CHUNK = 40  # validation runs dispatched together (a finalist stops after a losing chunk)
TABLES = {"smc": "smc", "smc-boundary": "smc_boundary", "super-twisting": "super_twisting", "amsmc": "amsmc",
          "amsmc-paper": "amsmc_paper", "backstepping": "backstepping", "passivity": "passivity"}


def set_values(text: str, table: str, values: dict) -> str:
    """``text`` (a controller TOML) with ``key = value`` lines of ``[table]`` set.

    Keys that the table lacks are appended to it; comments after values are kept.
    Strings are written quoted, booleans as ``true``/``false``, integers as integers,
    other numbers (and the entries of arrays) as floats.
    """
    header = f"[{table}]\n"
    start = text.index(header)
    end = text.find("\n[", start + len(header))
    end = len(text) if end < 0 else end
    block = text[start:end]
    for key, value in values.items():
        rendered = _render(value)
        block, n = re.subn(rf"^{re.escape(key)} = [^#\n]*?(\s*#|$)", lambda m: f"{key} = {rendered}{m.group(1)}",
                           block, count=1, flags=re.MULTILINE)
        if n == 0:
            block = block.rstrip("\n") + f"\n{key} = {rendered}\n"
    return text[:start] + block + text[end:]


def apply_values(text: str, values: Mapping[str, Mapping]) -> str:
    """``text`` with every ``{table: {key: value}}`` of ``values`` set (:func:`set_values`)."""
    for table, table_values in values.items():
        text = set_values(text, table, dict(table_values))
    return text


def _render(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(repr(float(v)) for v in value) + "]"
    return repr(float(value))


# -- the search spaces ---------------------------------------------------------------------
#
# Each law's space: name -> (low, high, log). A surface is its double-root-like pair
# (omega, zeta): c = [omega^2, 2 zeta omega], so every candidate surface is Hurwitz.

SURFACE = {"omega": (3.0, 200.0, True), "zeta": (0.5, 3.0, False)}


def _schema() -> dict[str, dict]:
    """The controller file's schema by key name (``amsmc_loop.schema()``: the table the loader reads)."""
    from pybench.campaign.inproc import load_bindings

    return {k["name"]: k for k in load_bindings().schema()}


#: A choice of the space is every valid value of its key: the schema's choices.
SATURATED = tuple(_schema()["amsmc.saturated_adaptation"]["choices"])
SPACES: dict[str, dict[str, tuple]] = {
    "smc": {**SURFACE, "eta": (1.0, 2.0e4, True)},
    "smc-boundary": {**SURFACE, "eta": (1.0, 2.0e4, True), "boundary_width": (0.01, 100.0, True)},
    "super-twisting": {**SURFACE, "lambda": (0.1, 2.0e3, True), "alpha": (1.0, 1.0e5, True)},
    # AMSMC with its robust adaptation (docs/design/robust-extensions.md): c_hat(0) as
    # (omega, zeta), the box c_hat is kept in as ratios to it per component, eq. 17's and
    # eq. 18's gains and bounds; the leakages, normalisations, the saturated rule and the
    # disturbance observer are free too.
    "amsmc": {
        "omega": (20.0, 200.0, True),                # sqrt(c_hat_1(0)), rad/s
        "zeta": (0.3, 3.0, False),                   # c_hat_2(0) = 2 zeta omega
        "c1_low": (0.03, 0.9, True),                 # c_min[0] = c_hat_1(0) x this
        "c2_low": (0.01, 0.9, True),                 # c_min[1] = c_hat_2(0) x this
        "c1_high": (1.1, 30.0, True),                # c_max[0] = c_hat_1(0) x this
        "c2_high": (1.1, 10.0, True),                # c_max[1] = c_hat_2(0) x this
        "gamma_c1": (1.0, 1.0e5, True),
        "gamma_c2": (1.0e-2, 1.0e3, True),
        "kp0": (1.0, 300.0, True),
        "kp_max_ratio": (1.0, 20.0, True),           # k_p max = kp0 x this
        "gamma_kp": (0.1, 3.0e3, True),
        "kd_max": (1.0e-3, 1.0, True),
        "gamma_kd": (1.0e-7, 1.0e-1, True),
        "leakage_c": (1.0e-3, 10.0, True),           # 1/s
        "leakage_theta": (1.0e-3, 10.0, True),       # 1/s
        "theta_normalisation": (0.1, 1.0e3, True),   # units of Psi
        "c_normalisation": (1.0e-2, 1.0e2, True),    # units of (e', e'')
        "saturated_adaptation": ("choice", SATURATED),
        "observer_rad_s": (5.0, 300.0, True),        # the disturbance observer's bandwidth
        "observer_limit": (0.3, 20.0, True),         # its bound on |d_hat|, m/s^2
    },
    # The paper's AMSMC over its own keys only ([amsmc_paper]): c_hat(0) as (omega, zeta),
    # the Hurwitz box as ratios to it per component, eq. 17's and eq. 18's gains, k_p(0)
    # (k_d(0) = 0), M_theta as a ratio to k_p(0) and the S' filter. The paper publishes
    # no AMSMC gains; every range holds the shipped [amsmc_paper] point (shipped_params).
    "amsmc-paper": {
        "omega": (10.0, 200.0, True),                # sqrt(c_hat_1(0)), rad/s
        "zeta": (0.3, 3.0, False),                   # c_hat_2(0) = 2 zeta omega
        "c1_low": (1.0e-3, 1.0, True),               # c_min[0] = c_hat_1(0) x this
        "c2_low": (1.0e-3, 1.0, True),               # c_min[1] = c_hat_2(0) x this
        "c1_high": (1.05, 1.0e3, True),              # c_bound[0] (M_c_1) = c_hat_1(0) x this
        "c2_high": (1.05, 1.0e3, True),              # c_bound[1] (M_c_2) = c_hat_2(0) x this
        "gamma_c1": (1.0e-2, 1.0e5, True),
        "gamma_c2": (1.0e-4, 1.0e3, True),
        "kp0": (1.0, 300.0, True),
        "gamma_k": (1.0e-7, 1.0e4, True),
        "theta_bound_ratio": (1.0, 50.0, True),      # M_theta = kp0 x this
        "s_dot_tau_s": (5.0e-4, 0.02, True),         # the S' filter's time constant
    },
    "backstepping": {"k1": (10.0, 300.0, True), "k2": (10.0, 300.0, True), "k3": (10.0, 300.0, True),
                     "rho": (1.0, 1.0e3, True), "epsilon": (0.05, 20.0, True)},
    "passivity": {"lambda": (10.0, 300.0, True), "k_s": (10.0, 300.0, True), "k_z": (10.0, 300.0, True),
                  "gamma": (1.0, 1.0e4, True)},
}


#: The parameters of a space that are a key of the controller file (an array's element by
#: its index): their search ranges must lie in the key's valid range (:func:`check_spaces`).
#: The others are built into keys by :func:`values_of`, whose results the loader checks,
#: cross-key conditions included.
DIRECT_KEYS: dict[str, dict[str, tuple[str, int]]] = {
    "smc": {"eta": ("smc.eta", 0)},
    "smc-boundary": {"eta": ("smc_boundary.eta", 0), "boundary_width": ("smc_boundary.boundary_width", 0)},
    "super-twisting": {"lambda": ("super_twisting.lambda", 0), "alpha": ("super_twisting.alpha", 0)},
    "amsmc": {"gamma_c1": ("amsmc.gamma_c", 0), "gamma_c2": ("amsmc.gamma_c", 1),
              "kp0": ("amsmc.theta_initial", 0), "gamma_kp": ("amsmc.gamma_theta", 0),
              "kd_max": ("amsmc.theta_max", 1), "gamma_kd": ("amsmc.gamma_theta", 1),
              "leakage_c": ("amsmc.leakage_c", 0),
              "leakage_theta": ("amsmc.leakage_theta", 0), "theta_normalisation": ("amsmc.theta_normalisation", 0),
              "c_normalisation": ("amsmc.c_normalisation", 0),
              "saturated_adaptation": ("amsmc.saturated_adaptation", 0),
              "observer_rad_s": ("amsmc.disturbance_observer_rad_s", 0),
              "observer_limit": ("amsmc.disturbance_observer_limit", 0)},
    "amsmc-paper": {"gamma_c1": ("amsmc_paper.gamma_c", 0), "gamma_c2": ("amsmc_paper.gamma_c", 1),
                    "kp0": ("amsmc_paper.theta_initial", 0), "gamma_k": ("amsmc_paper.gamma_k", 0),
                    "s_dot_tau_s": ("amsmc_paper.s_dot_filter_tau_s", 0)},
    "backstepping": {"k1": ("backstepping.k", 0), "k2": ("backstepping.k", 1), "k3": ("backstepping.k", 2),
                     "rho": ("backstepping.rho", 0), "epsilon": ("backstepping.epsilon", 0)},
    "passivity": {k: (f"passivity.{k}", 0) for k in ("lambda", "k_s", "k_z", "gamma")},
}


def _inside(key: dict, value: float) -> bool:
    low = value > key["low"] if key["low_open"] else value >= key["low"]
    high = value < key["high"] if key["high_open"] else value <= key["high"]
    return low and high


def check_spaces(spaces: Mapping[str, Mapping[str, tuple]] | None = None) -> None:
    """Every search range of a parameter that is a key lies in the key's valid range, and
    every choice is among the key's choices; ValueError naming the law, the parameter and
    the key otherwise. ``tune`` checks before it starts."""
    schema = _schema()
    for law, direct in DIRECT_KEYS.items():
        space = (spaces or SPACES)[law]
        for name, (key_name, _) in direct.items():
            key, spec = schema[key_name], space[name]
            if spec[0] == "choice":
                bad = [c for c in spec[1] if c not in key["choices"]]
                if bad:
                    raise ValueError(f"{law}: {name} offers {bad}, not valid for {key_name} ({key['choices']})")
            elif not (_inside(key, spec[0]) and _inside(key, spec[1])):
                raise ValueError(f"{law}: the search range [{spec[0]}, {spec[1]}] of {name} leaves {key_name}'s "
                                 f"valid range ({key['low']}, {key['high']})")


def _surface(omega: float, zeta: float) -> list[float]:
    return [omega * omega, 2.0 * zeta * omega]


def values_of(law: str, p: Mapping[str, Any]) -> dict[str, dict]:
    """The controller tables a point of ``law``'s space sets: {table: {key: value}}."""
    if law == "smc":
        return {"smc": {"c": _surface(p["omega"], p["zeta"]), "eta": p["eta"]}}
    if law == "smc-boundary":
        return {"smc_boundary": {"c": _surface(p["omega"], p["zeta"]), "eta": p["eta"],
                                 "boundary_width": p["boundary_width"]}}
    if law == "super-twisting":
        return {"super_twisting": {"c": _surface(p["omega"], p["zeta"]), "lambda": p["lambda"], "alpha": p["alpha"]}}
    if law == "amsmc":
        c_initial = _surface(p["omega"], p["zeta"])
        c_min = [c_initial[0] * p["c1_low"], c_initial[1] * p["c2_low"]]
        c_max = [c_initial[0] * p["c1_high"], c_initial[1] * p["c2_high"]]
        kp_max = p["kp0"] * p["kp_max_ratio"]
        return {"amsmc": {"c_initial": c_initial, "c_min": c_min, "c_max": c_max,
                          "c_bound": [2.0 * c_max[0], 2.0 * c_max[1]], "gamma_c": [p["gamma_c1"], p["gamma_c2"]],
                          "theta_initial": [p["kp0"], 0.0], "theta_min": [0.0, 0.0], "theta_max": [kp_max, p["kd_max"]],
                          "theta_bound": 2.0 * math.hypot(kp_max, p["kd_max"]),
                          "gamma_theta": [p["gamma_kp"], p["gamma_kd"]],
                          "leakage_c": p["leakage_c"], "leakage_theta": p["leakage_theta"],
                          "theta_normalisation": p["theta_normalisation"], "c_normalisation": p["c_normalisation"],
                          "saturated_adaptation": p["saturated_adaptation"],
                          "disturbance_observer_rad_s": p["observer_rad_s"],
                          "disturbance_observer_limit": p["observer_limit"]}}
    if law == "amsmc-paper":
        c = _surface(p["omega"], p["zeta"])
        return {"amsmc_paper": {"c_initial": c, "c_min": [c[0] * p["c1_low"], c[1] * p["c2_low"]],
                                "c_bound": [c[0] * p["c1_high"], c[1] * p["c2_high"]],
                                "gamma_c": [p["gamma_c1"], p["gamma_c2"]], "theta_initial": [p["kp0"], 0.0],
                                "gamma_k": p["gamma_k"], "theta_bound": p["kp0"] * p["theta_bound_ratio"],
                                "s_dot_filter_tau_s": p["s_dot_tau_s"]}}
    if law == "backstepping":
        return {"backstepping": {"k": [p["k1"], p["k2"], p["k3"]], "rho": p["rho"], "epsilon": p["epsilon"]}}
    if law == "passivity":
        return {"passivity": {k: p[k] for k in ("lambda", "k_s", "k_z", "gamma")}}
    raise ValueError(f"no search space for law {law!r}")


def suggest(trial, law: str) -> dict[str, Any]:
    """Draw a point of ``law``'s space through an Optuna trial."""
    point: dict[str, Any] = {}
    for name, spec in SPACES[law].items():
        if spec[0] == "choice":
            point[name] = trial.suggest_categorical(name, list(spec[1]))
        else:
            lo, hi, log = spec
            point[name] = trial.suggest_float(name, lo, hi, log=log)
    return point


def shipped_params(law: str, text: str) -> dict[str, Any] | None:
    """The point of ``law``'s space nearest the shipped controller file's gains (the warm
    start), clipped into the space; None when the file lacks a table."""
    import tomllib

    config = tomllib.loads(text)
    t = config.get(TABLES[law])
    if t is None:
        return None
    p: dict[str, Any] = {}
    if law == "backstepping":
        p.update({"k1": t["k"][0], "k2": t["k"][1], "k3": t["k"][2], "rho": t["rho"], "epsilon": t["epsilon"]})
    elif law == "passivity":
        p.update({k: t[k] for k in ("lambda", "k_s", "k_z", "gamma")})
    else:
        c = t.get("c", config.get("surface", {}).get("c")) if law not in ("amsmc", "amsmc-paper") else t["c_initial"]
        omega = math.sqrt(c[0])
        p.update({"omega": omega, "zeta": c[1] / (2.0 * omega)})
    if law in ("smc", "smc-boundary"):
        p["eta"] = t["eta"]
    if law == "smc-boundary":
        p["boundary_width"] = t["boundary_width"]
    if law == "super-twisting":
        p.update({"lambda": t["lambda"], "alpha": t["alpha"]})
    if law == "amsmc":
        c, kp0 = t["c_initial"], max(t["theta_initial"][0], 1e-9)
        p.update({"c1_low": t["c_min"][0] / c[0], "c2_low": t["c_min"][1] / c[1],
                  "c1_high": t["c_max"][0] / c[0], "c2_high": t["c_max"][1] / c[1],
                  "gamma_c1": t["gamma_c"][0], "gamma_c2": t["gamma_c"][1], "kp0": kp0,
                  "kp_max_ratio": t["theta_max"][0] / kp0, "gamma_kp": t["gamma_theta"][0],
                  "kd_max": t["theta_max"][1], "gamma_kd": t["gamma_theta"][1],
                  "leakage_c": t.get("leakage_c", 0.0), "leakage_theta": t.get("leakage_theta", 0.0),
                  # 0 (off) is the weakest normalisation: the space's largest m
                  "theta_normalisation": t.get("theta_normalisation", 0.0) or math.inf,
                  "c_normalisation": t.get("c_normalisation", 0.0) or math.inf,
                  "saturated_adaptation": t.get("saturated_adaptation", "freeze"),
                  # 0 (off) is the weakest observer: the space's floor
                  "observer_rad_s": t.get("disturbance_observer_rad_s", 0.0),
                  "observer_limit": t.get("disturbance_observer_limit", 20.0)})
    if law == "amsmc-paper":
        c, kp0 = t["c_initial"], max(t["theta_initial"][0], 1e-9)
        p.update({"c1_low": t["c_min"][0] / c[0], "c2_low": t["c_min"][1] / c[1],
                  "c1_high": t["c_bound"][0] / c[0], "c2_high": t["c_bound"][1] / c[1],
                  "gamma_c1": t["gamma_c"][0], "gamma_c2": t["gamma_c"][1], "kp0": kp0, "gamma_k": t["gamma_k"],
                  "theta_bound_ratio": t["theta_bound"] / kp0, "s_dot_tau_s": t["s_dot_filter_tau_s"]})
    space = SPACES[law]
    return {k: v if space[k][0] == "choice" else float(min(max(v, space[k][0]), space[k][1])) for k, v in p.items()}


# -- the robustness set and the cost ---------------------------------------------------------

@dataclass(frozen=True)
class Member:
    """One run of the set: a label and how to make its scenario for a law."""

    label: str
    draw_id: int | None  # None: the nominal scenario


def delay_load_s(scenario: Scenario) -> float:
    """How hard a rig is on a loop's delay margin, in seconds: its dead time, the sensor
    delay (the later of position and pressure, in sample periods) plus the spool lag,
    times ``m_model / m``, how much lighter the rig is than the controller's model.

    A loop designed on the model crosses over at a frequency that scales with
    ``m_model / m`` on the rig (the valve's force makes that much more acceleration),
    and a dead time T costs ``w T`` of phase at crossover: the product is the phase
    the rig takes, up to the design's own crossover. The reference rig scores 0."""
    import tomllib

    rig = scenario.rig
    delay = max(rig.sensors.position.delay_samples, rig.sensors.pressure.delay_samples)
    lag = rig.valve.spool_lag_s if rig.valve.spool_lag_enabled else 0.0
    model_mass = tomllib.loads(scenario.controller_path.read_text())["model"]["mass_kg"]
    return (delay * rig.sampling.period_s + lag) * model_mass / rig.mechanics.mass_kg


def hardest_draws(campaign, k: int, law: str = "amsmc", pool: range = HARD_POOL) -> list[int]:
    """The ``k`` draws of ``pool`` with the largest :func:`delay_load_s` (ties by draw id).

    The score is a rig's, not a law's (``law`` only names the controller file's law;
    the rig and the model are the same for every law), so every law gets the same
    hard draws."""
    if k <= 0:
        return []
    if k > len(pool):
        raise ValueError(f"--hard-draws {k}: the pool {pool.start}-{pool.stop - 1} has only {len(pool)} draws")
    scored = sorted(((-delay_load_s(campaign.scenario(d, law)), d) for d in pool))
    return sorted(d for _, d in scored[:k])


@dataclass(frozen=True)
class RobustnessSet:
    """The nominal scenario, ``size`` draws of a campaign from ``SET_FIRST_DRAW`` on, and
    the ``hard`` draws (:func:`hardest_draws` of ``HARD_POOL``, given as their ids)."""

    nominal: Scenario
    campaign: Any  # pybench.campaign.campaigns.Campaign
    size: int
    hard: tuple[int, ...] = ()

    @property
    def members(self) -> list[Member]:
        return [Member("nominal", None)] + [Member(f"draw {d}", d)
                                            for d in range(SET_FIRST_DRAW, SET_FIRST_DRAW + self.size)] + \
            [Member(f"hard draw {d}", d) for d in self.hard]

    def scenario(self, member: Member, law: str) -> Scenario:
        return self.nominal.for_law(law) if member.draw_id is None else self.campaign.scenario(member.draw_id, law)

    def describe(self) -> list[dict]:
        return [{"label": m.label, **({} if m.draw_id is None else self.campaign.draw(m.draw_id)),
                 "delay_load_ms": 1e3 * delay_load_s(self.scenario(m, "amsmc"))} for m in self.members]


def cost(runs: list[Mapping]) -> dict[str, Any]:
    """The set's figures and the trial's score: ``qualified``, ``losses``, ``errors``, the p95s, ``cost``.

    The p95s are given for every trial (a run without a figure counts as infinite);
    ``cost`` is J for a qualified trial, else the disqualified score.
    """
    losses = sum(r["outcome"] == "loss_of_loop" for r in runs)
    errors = sum(r["outcome"] == "error" for r in runs)

    def figures(key):
        return [r[key] if r.get(key) is not None and math.isfinite(r[key]) else math.inf for r in runs]

    dyn, static, hf = (_p95(figures(k)) for k in ("max_dynamic_error_mm", "mean_static_error_mm", "chatter_hf_rms_v"))
    skipped = sum(r["outcome"] == "skipped" for r in runs)
    out: dict[str, Any] = {"losses": losses, "errors": errors, "skipped": skipped,
                           "qualified": losses == 0 and errors == 0 and skipped == 0,
                           "p95_dynamic_mm": dyn, "p95_static_mm": static, "p95_hf_v": hf}
    if out["qualified"]:
        out["cost"] = dyn + 2.0 * static + 2.0 * hf
    else:
        # 10 per loss, and the median dynamic error (capped at 100 mm) of the runs made,
        # / 10, so that TPE still sees which of two losing trials is nearer holding the loop.
        made = [min(d, 100.0) for d, r in zip(figures("max_dynamic_error_mm"), runs) if r["outcome"] != "skipped"]
        out["cost"] = DISQUALIFIED + 10.0 * (losses + errors) + (float(np.median(made)) / 10.0 if made else 10.0)
    return out


def _p95(values) -> float:
    values = np.asarray(list(values), dtype=float)
    if np.isinf(values).sum() > 0.05 * values.size:  # more than 5 % without a figure: no p95 either
        return math.inf
    return float(np.percentile(values, 95))


def front_basis(rows: list[dict]) -> tuple[list[dict], str]:
    """The trials a law's front is drawn from: the qualified ones, or, when none qualified,
    those with the fewest losses of loop (said so) among the trials with finite p95s.
    A raced trial that stopped early has skipped runs, hence infinite p95s, so the
    fall-back only ever holds trials that lost in their last chunk."""
    qualified = [r for r in rows if r["qualified"]]
    if qualified:
        return qualified, "qualified trials"
    finite = [r for r in rows if math.isfinite(r["p95_dynamic_mm"]) and math.isfinite(r["p95_hf_v"])]
    if not finite:
        return [], "no trial with figures"
    fewest = min(r["losses"] + r["errors"] for r in finite)
    return [r for r in finite if r["losses"] + r["errors"] == fewest], \
        f"no qualified trial: the {sum(r['losses'] + r['errors'] == fewest for r in finite)} trials with the " \
        f"fewest losses of loop ({fewest} of {len(rows[0]['runs'])} runs)"


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated points (both coordinates minimised), by the first coordinate."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


# -- the study ---------------------------------------------------------------------------------

def _run_member_task(scenario: Scenario, outcome: Mapping[str, float], text: str) -> dict[str, Any]:
    from pybench.campaign.campaigns import run_member

    try:
        return run_member(scenario, outcome, text)
    except Exception as error:  # noqa: BLE001 - recorded, the trial is disqualified
        return {"outcome": "error", "error": f"{type(error).__name__}: {error}"}


CHUNK = 8  # runs of the set dispatched together; a trial stops after a chunk that lost the loop


def _race(ray, task, scenarios: list, outcome: Mapping[str, float], text: str, chunk: int = CHUNK,
          on_chunk: Callable[[int], None] | None = None) -> list[dict]:
    """The set's runs in its fixed order, a chunk at a time; after a chunk with a loss of
    loop or an error the rest are ``skipped`` (the trial is disqualified already). The
    order is fixed, so which runs a trial ran, and its score, do not depend on timing."""
    from ray.exceptions import RayError

    def result(ref) -> dict:
        try:
            return ray.get(ref)
        except RayError as error:  # its worker died on every retry: an error run, not the end of the study
            return {"outcome": "error", "error": f"{type(error).__name__}: {str(error).strip()[:200]}"}

    runs: list[dict] = []
    for i in range(0, len(scenarios), chunk):
        runs += [result(ref) for ref in [task.remote(s, outcome, text) for s in scenarios[i:i + chunk]]]
        if on_chunk is not None:
            on_chunk(len(scenarios[i:i + chunk]))
        if any(r["outcome"] in ("loss_of_loop", "error") for r in runs):
            runs += [{"outcome": "skipped"} for _ in scenarios[len(runs):]]
            break
    return runs


KEPT = ("max_dynamic_error_mm", "mean_static_error_mm", "chatter_hf_rms_v", "chatter_tv_v_per_s", "faults",
        "saturated_fraction", "outcome", "reasons", "error")


def finalists(rows: list[dict], k: int) -> list[dict]:
    """A law's ``k`` best qualified trials by the set's J (ties by trial number)."""
    return sorted((r for r in rows if r["qualified"]), key=lambda r: (r["cost"], r["trial"]))[:max(k, 0)]


def choose(rows: list[dict]) -> tuple[dict | None, bool | None]:
    """A law's chosen trial and whether it is validated.

    Without a validation stage (no row has ``validation``): the lowest set J among
    the qualified trials, and ``None``. With it: the held finalist with the lowest
    validation J (``True``); when no finalist held, the one with the fewest
    validation losses and errors, then the lowest set J (``False``)."""
    validated = [r for r in rows if "validation" in r]
    if not validated:
        best = finalists(rows, 1)
        return (best[0] if best else None), None
    held = [r for r in validated if r["validation"]["qualified"]]
    if held:
        return min(held, key=lambda r: (r["validation"]["cost"], r["trial"])), True
    return min(validated, key=lambda r: (r["validation"]["losses"] + r["validation"]["errors"], r["cost"],
                                         r["trial"])), False


def _jsonl(path: Path) -> list[dict]:
    """The rows of a JSON-lines file (none when it does not exist)."""
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def _replayed(path: Path) -> dict[str, dict[int, dict]]:
    """``--resume``: the finished trials of ``trials.jsonl`` and ``validation.jsonl``, by law and trial."""
    done: dict[str, dict[int, dict]] = {}
    for row in _jsonl(path / "trials.jsonl"):
        done.setdefault(row["law"], {})[row["trial"]] = row
    for row in _jsonl(path / "validation.jsonl"):
        if row["trial"] in done.get(row["law"], {}):
            done[row["law"]][row["trial"]]["validation"] = row["validation"]
    return done


def tune(scenario: Scenario, out_dir: str | Path, laws=LAWS, trials: int = 200, set_size: int = 48,
         robustness: str | Path | None = None, seed: int = 2026, workers: int | None = None,
         address: str | None = None, progress: bool = True,
         on_trial: Callable[[dict], None] | None = None, finalists_k: int = 5, validation_draws: int = 1000,
         resume: bool = False, rounds: int = 8, hard_draws: int = 0) -> dict:
    """Tune every law of ``laws`` over the robustness set, validate each law's finalists, and
    return the choice per law (also written to DIR).

    ``resume``: the trials already in ``DIR/trials.jsonl`` (and finalists in
    ``validation.jsonl``) are not run again; the sampler is asked for them in the same
    order and told their recorded cost, so the study goes on exactly as if it had not
    stopped (a recorded trial whose parameters or set differ from the sampler's is an error).

    ``hard_draws``: that many more members, the draws of ``HARD_POOL`` hardest on the
    delay margin (:func:`hardest_draws`), the same for every law."""
    import optuna
    from tqdm import tqdm

    from pybench.campaign.campaigns import CampaignError, load_campaign, ray_session

    check_spaces()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robustness = Path(robustness) if robustness else Path(__file__).resolve().parents[2] / "campaigns" / "robustness.toml"
    campaign = load_campaign(robustness)
    if campaign.sampling == "grid":
        raise CampaignError(f"{campaign.path}: the robustness set needs random draws, not a grid")
    if finalists_k > 0 and set_size > VALIDATION_FIRST_DRAW - SET_FIRST_DRAW:
        raise CampaignError(f"--set-size {set_size} would reach the validation draws "
                            f"(from {VALIDATION_FIRST_DRAW}): at most {VALIDATION_FIRST_DRAW - SET_FIRST_DRAW}")
    if finalists_k > 0 and validation_draws < 1:
        raise CampaignError(f"--validation-draws must be >= 1 with finalists, got {validation_draws}")
    if finalists_k > 0 and rounds < 1:
        raise CampaignError(f"--finalist-rounds must be >= 1 with finalists, got {rounds}")
    if hard_draws > 0 and SET_FIRST_DRAW + set_size > HARD_POOL.start:
        raise CampaignError(f"--set-size {set_size} would reach the hard draws' pool (from {HARD_POOL.start}): "
                            f"at most {HARD_POOL.start - SET_FIRST_DRAW} with --hard-draws")
    try:
        hard = tuple(hardest_draws(campaign, int(hard_draws)))
    except ValueError as error:
        raise CampaignError(str(error)) from error
    rset = RobustnessSet(scenario, campaign, int(set_size), hard)
    base = scenario.controller_path.read_text()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    outcome = dict(rset.campaign.outcome)
    done = _replayed(out) if resume else {}
    results: dict[str, list] = {law: [] for law in laws}
    mode = "a" if resume else "w"
    with ray_session(workers, address) as ray, (out / "trials.jsonl").open(mode) as log, \
            (out / "validation.jsonl").open(mode) as vlog:
        task = ray.remote(max_retries=3)(_run_member_task)
        scenarios = {law: [ray.put(rset.scenario(m, law)) for m in rset.members] for law in laws}
        labels = [m.label for m in rset.members]  # what a resumed trial must have run over
        for law in laws:
            study = optuna.create_study(direction="minimize", study_name=law,
                                        sampler=optuna.samplers.TPESampler(seed=seed, multivariate=True))
            warm = shipped_params(law, base)
            if warm is not None:
                study.enqueue_trial(warm)
            bar = tqdm(total=trials, desc=f"tune {law}", unit="trial", disable=not progress, file=sys.stderr)
            for _ in range(trials):
                trial = study.ask()
                point = suggest(trial, law)
                recorded = done.get(law, {}).get(trial.number)
                if recorded is not None:
                    if [r["member"] for r in recorded["runs"]] != labels:
                        raise CampaignError(f"{out / 'trials.jsonl'}: {law} trial {trial.number} was run over "
                                            f"{len(recorded['runs'])} members, not this set's {len(labels)} "
                                            f"(another --set-size or --hard-draws?): the study cannot be resumed")
                    if json.dumps(recorded["params"], default=float) != json.dumps(point, default=float):
                        raise CampaignError(f"{out / 'trials.jsonl'}: {law} trial {trial.number} was recorded with "
                                            f"{recorded['params']}, but the sampler now asks {point}: the study "
                                            f"cannot be resumed (another seed, code or base file?)")
                    study.tell(trial, recorded["cost"])
                    results[law].append(recorded)
                else:
                    values = values_of(law, point)
                    text = apply_values(base, values)
                    start = time.perf_counter()
                    runs = _race(ray, task, scenarios[law], outcome, text)
                    score = cost(runs)
                    study.tell(trial, score["cost"])
                    row = {"law": law, "trial": trial.number, "params": point, "values": values, **score,
                           "wall_s": time.perf_counter() - start,
                           "runs": [{"member": m.label, **{k: r.get(k) for k in KEPT}}
                                    for m, r in zip(rset.members, runs)]}
                    results[law].append(row)
                    log.write(json.dumps(row, default=float) + "\n")
                    log.flush()  # a killed study keeps every finished trial
                if on_trial is not None:
                    on_trial(results[law][-1])
                bar.update(1)
                bar.set_postfix(best=f"{study.best_value:.3f}", qualified=sum(r["qualified"] for r in results[law]))
            bar.close()
            validation_rounds(results[law], finalists_k, rounds,
                              lambda batch: _validate(ray, task, law, batch, rset, validation_draws, outcome, base,
                                                      vlog, progress))
    return write_results(out, base, rset, results, seed, trials,
                         validation={"finalists": finalists_k, "rounds": rounds, "draws": validation_draws,
                                     "first_draw": VALIDATION_FIRST_DRAW} if finalists_k > 0 else None)


def validation_rounds(rows: list[dict], k: int, rounds: int, validate: Callable[[list[dict]], None],
                      incumbent: int | None = 0) -> int:
    """Validate a law's finalists ``k`` at a time, in the order of the set's J, until a
    round has a finalist that held or ``rounds`` rounds are done; returns the rounds run.

    The ``incumbent`` trial (trial 0, the shipped gains), when qualified, also runs in the
    first round wherever it ranks: a retune can only replace the shipped gains with a
    trial that holds the same draws. Being there outside the ranking, it does not end
    the rounds when it holds. ``validate`` gives each row of its batch a ``validation``
    (rows that have one already, replayed by ``--resume``, are kept as they are)."""
    if k <= 0:
        return 0
    ranked = finalists(rows, len(rows))
    extra = [r for r in ranked[k:] if r["trial"] == incumbent]  # ranked[:k] has it already otherwise
    for n in range(rounds):
        batch = ranked[k * n:k * (n + 1)]
        if not batch:
            return n
        validate(batch + (extra if n == 0 else []))
        if any(r["validation"]["qualified"] for r in batch):
            return n + 1
    return rounds


def _validate(ray, task, law: str, rows: list[dict], rset: RobustnessSet, draws: int, outcome: Mapping[str, float],
              base: str, vlog, progress: bool) -> None:
    """Each finalist's ``validation`` (the cost of its runs over the validation draws), in place."""
    from tqdm import tqdm

    todo = [r for r in rows if "validation" not in r]
    if not todo:
        return
    ids = list(range(VALIDATION_FIRST_DRAW, VALIDATION_FIRST_DRAW + draws))
    scenarios = [ray.put(rset.campaign.scenario(d, law)) for d in ids]
    bar = tqdm(total=len(todo) * draws, desc=f"validate {law}", unit="run", disable=not progress, file=sys.stderr)
    for row in todo:
        start = time.perf_counter()
        runs = _race(ray, task, scenarios, outcome, apply_values(base, row["values"]), chunk=VALIDATION_CHUNK,
                     on_chunk=bar.update)
        bar.update(sum(r["outcome"] == "skipped" for r in runs))
        score = cost(runs)
        row["validation"] = {**score, "first_draw": ids[0], "draws": draws, "wall_s": time.perf_counter() - start,
                             "runs": [{"member": f"draw {d}", **{k: r.get(k) for k in KEPT if k in r}}
                                      for d, r in zip(ids, runs)]}
        vlog.write(json.dumps({"law": law, "trial": row["trial"], "validation": row["validation"]}, default=float)
                   + "\n")
        vlog.flush()
        bar.set_postfix(trial=row["trial"], held=score["qualified"], losses=score["losses"])
    bar.close()


def write_results(out: Path, base: str, rset: RobustnessSet, results: dict[str, list], seed: int, trials: int,
                  validation: Mapping[str, int] | None = None) -> dict:
    """tuning.json, pareto.json and its figure, each law's chosen controller file, and the tuned file."""
    best: dict[str, dict] = {}
    validated: dict[str, bool | None] = {}
    fronts: dict[str, list] = {}
    bases: dict[str, str] = {}
    bases_rows: dict[str, list] = {}
    tuned = base
    for law, rows in results.items():
        chosen, validated[law] = choose(rows)
        if chosen is not None:
            best[law] = chosen
            (out / f"{law}.toml").write_text(apply_values(base, best[law]["values"]))
            tuned = apply_values(tuned, best[law]["values"])
        basis, how = front_basis(rows)
        bases_rows[law] = basis
        points = [(r["p95_dynamic_mm"], r["p95_hf_v"]) for r in basis]
        fronts[law] = [{"trial": basis[i]["trial"], "p95_dynamic_mm": points[i][0], "p95_hf_v": points[i][1],
                        "cost": basis[i]["cost"], "losses": basis[i]["losses"], "values": basis[i]["values"]}
                       for i in pareto_front(points)]
        bases[law] = how
    (out / "tuned_controller.toml").write_text(tuned)
    summary = {
        "cost": "J = p95 dyn mm + 2 p95 static mm + 2 mm/V p95 HF V over the set; any loss of loop disqualifies "
                f"(scored {DISQUALIFIED:g} + 10 per loss + median dyn mm / 10)",
        "sampler": f"optuna TPE (multivariate), seed {seed}, {trials} trials per law, trial 0 = the shipped gains",
        "set": rset.describe(), "outcome": dict(rset.campaign.outcome),
        "validation": None if validation is None else {
            **validation, "rule": "each law's finalists (best qualified set J) run the validation draws, "
                                  "`finalists` at a time, until a round has one that held (at most `rounds` "
                                  "rounds), trial 0 (the shipped gains) in the first round; the chosen trial is "
                                  "the held finalist with the lowest validation J"},
        "best": {law: {**{k: r[k] for k in ("trial", "cost", "p95_dynamic_mm", "p95_static_mm", "p95_hf_v", "params",
                                            "values")},
                       "validated": validated[law],
                       **({"validation": {k: v for k, v in r["validation"].items() if k != "runs"}}
                          if "validation" in r else {})} for law, r in best.items()},
        "qualified": {law: sum(r["qualified"] for r in rows) for law, rows in results.items()},
        "all": results,
    }
    (out / "tuning.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    (out / "pareto.json").write_text(json.dumps({"axes": ["p95_dynamic_mm", "p95_hf_v"], "drawn_from": bases,
                                                 "fronts": fronts},
                                                indent=1, default=float) + "\n")
    from pybench.analysis.figures import plot_pareto

    plot_pareto(bases_rows, fronts, out / "pareto.png")
    print("\nchosen (" + ("lowest J among the qualified trials" if validation is None else
                         f"lowest validation J among the finalists that held {validation['draws']} validation "
                         f"draws; {validation['finalists']} a round, at most {validation['rounds']} rounds") + "):")
    for law in results:
        r = best.get(law)
        if r is None:
            print(f"  {law:<15} no qualified trial in {len(results[law])}: every one lost the loop somewhere in the set")
            continue
        print(f"  {law:<15} trial {r['trial']:3d}  J={r['cost']:.3f}  p95 dyn {r['p95_dynamic_mm']:.3f} mm  "
              f"p95 static {r['p95_static_mm']:.3f} mm  p95 HF {r['p95_hf_v']:.3f} V  "
              f"({summary['qualified'][law]} of {len(results[law])} qualified)")
        if "validation" in r:
            v = r["validation"]
            held = [x for x in results[law] if "validation" in x]
            print(f"  {'':<15} validation: J={v['cost']:.3f}  p95 dyn {v['p95_dynamic_mm']:.3f} mm  "
                  f"p95 static {v['p95_static_mm']:.3f} mm  p95 HF {v['p95_hf_v']:.3f} V  "
                  f"{v['losses']} losses in {v['draws']} draws; "
                  f"{sum(x['validation']['qualified'] for x in held)} of {len(held)} finalists held"
                  + ("" if validated[law] else "  ** NOT VALIDATED: no finalist held the loop on every draw **"))
    return summary


def tuning_record(summary: dict, command: str) -> dict:
    """What the documentation's tuning figures come from (``pybench tune --results``): the cost,
    the sampler and the set, and per law its trials, how many qualified, the chosen trial and
    trial 0 (the shipped gains the study started from: its set figures, its nominal run, its
    values and its validation's) and how its finalists fared; no wall-clock figure and no
    per-run row, so that a replay (``--resume``) writes the same record."""
    def trial_figures(row: dict | None) -> dict | None:
        if row is None:
            return None
        nominal = next((r for r in row.get("runs", ()) if r["member"] == "nominal"), None)
        out = {k: row[k] for k in ("trial", "cost", "p95_dynamic_mm", "p95_static_mm", "p95_hf_v", "values")}
        if nominal is not None:
            out["nominal"] = {k: nominal[k] for k in ("max_dynamic_error_mm", "mean_static_error_mm",
                                                      "chatter_hf_rms_v")}
        if "validation" in row:
            out["validation"] = {k: v for k, v in row["validation"].items() if k not in ("wall_s", "runs")}
        return out

    laws = {}
    for law, rows in summary["all"].items():
        validated = [r for r in rows if "validation" in r]
        chosen = summary["best"].get(law)
        by_trial = {r["trial"]: r for r in rows}
        laws[law] = {"trials": len(rows), "qualified": summary["qualified"][law],
                     "finalists_validated": len(validated),
                     "finalists_held": sum(bool(r["validation"]["qualified"]) for r in validated),
                     "validated": None if chosen is None else chosen["validated"],
                     "chosen": trial_figures(None if chosen is None else by_trial[chosen["trial"]]),
                     "incumbent": trial_figures(by_trial.get(0))}
    return {"command": command, "cost": summary["cost"], "sampler": summary["sampler"],
            "set_runs": len(summary["set"]), "validation": summary["validation"], "laws": laws}
