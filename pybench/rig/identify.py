"""Identification of the control model's valve polynomials (paper eq. 37).

The controller does not know the ISO 6358 valve of the simulated rig. Like
the paper's reference [21] on the real valves, it uses the affine model::

    q_m(u, p) ~= phi(p) + psi(p, sgn u) u                                (37)

with phi, psi(., +) and psi(., -) polynomials of degree 5 in the pressure. This
module measures the static flow characteristics of the simulated valve as one
measures a real one with a blocked chamber (the mass flow into the chamber
against the chamber pressure, for a grid of constant inputs u), fits the three
polynomials by least squares and writes them into the controller's TOML file.

Measurement
    u over ``{-u_lim, ..., -0.5, 0, 0.5, ..., u_lim}`` V (0.5 V steps) and p
    over the working range in 5 kPa steps, through the simulator's own valve
    function (:meth:`pybench.rig.valve.ServoValve.mass_flow`). Optional Gaussian
    measurement noise (seeded); the committed file comes from a noise-free
    measurement so that it is reproducible.

Fit
    phi from the u = 0 points; psi(., +) from the u > 0 points and psi(., -)
    from the u < 0 points, each minimising sum (q - phi(p) - psi(p) u)^2 with
    phi fixed. Both psi are positive by the physics (for u < 0 the flow is
    negative). The least squares run in a Chebyshev basis on the working range
    (well conditioned) and the result is converted to the plain power basis.

Convention (the C++ side reads exactly this)
    polynomials in the scaled pressure ``x = p / pressure_unit_pa`` with
    ``pressure_unit_pa = 1.0e5``, coefficients in ascending powers x^0..x^5;
    phi in kg/s, psi in kg/(s V). The controller clamps p into
    ``working_range_pa`` before evaluating them.

Working range
    ``[P_E + 5 kPa, P_S - 5 kPa]`` by default ([1.05e5, 6.95e5] Pa for the
    reference rig): the flow has a square-root singularity of slope at p -> P_S
    (supply path) and p -> P_E (exhaust path) that no polynomial follows.

Relative fit error (the paper: under 10 %)
    For each measured input u: ``|fit(u, p) - measured(u, p)| / max_p' |measured(u, p')|``,
    the error relative to the full-scale flow of that opening over the working
    range (a point-wise relative error would blow up where the flow crosses
    zero). Reported as the maximum over the working range for the u = 0 points
    (phi), the u > 0 points (psi_pos), the u < 0 points (psi_neg) and overall.

A fit whose psi is not positive over the whole working range is refused
(:class:`ValueError` naming the polynomial, the pressure and the value): the
controller divides by g, which is a positive combination of the psi.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.polynomial import Chebyshev, Polynomial
from numpy.polynomial import chebyshev as cheb

from pybench.rig.rig_config import RigConfig, load_rig_config
from pybench.rig.valve import ServoValve

__all__ = [
    "MARKER_BEGIN",
    "MARKER_END",
    "POLYNOMIAL_DEGREE",
    "PRESSURE_UNIT_PA",
    "FitErrors",
    "IdentifiedValveModel",
    "StaticCharacteristics",
    "check_psi_positive",
    "default_input_grid_v",
    "default_pressure_grid_pa",
    "default_working_range_pa",
    "extract_model_block",
    "fit_control_model",
    "fit_weighted_polynomial",
    "identify_main",
    "identify_rig",
    "input_grid_v",
    "measure_static_characteristics",
    "plot_fit",
    "render_model_block",
    "splice_model_block",
    "write_model_block",
]

PRESSURE_UNIT_PA = 1.0e5
POLYNOMIAL_DEGREE = 5
WORKING_RANGE_MARGIN_PA = 5.0e3
INPUT_STEP_V = 0.5
PRESSURE_STEP_PA = 5.0e3
PSI_CHECK_POINTS = 2001
MARKER_BEGIN = "# >>> identified model (written by `python -m pybench identify`)"
MARKER_END = "# <<< identified model"

FlowFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class StaticCharacteristics:
    """Measured static flow characteristics of a valve feeding a blocked chamber.

    Attributes
    ----------
    u_v : ndarray, shape (n_u,)
        Constant valve inputs, V.
    p_pa : ndarray, shape (n_p,)
        Chamber pressures, Pa abs.
    q_kg_per_s : ndarray, shape (n_u, n_p)
        Measured net mass flow into the chamber, kg/s.
    noise_sigma_kg_per_s : float
        Standard deviation of the measurement noise that was added, kg/s (0: none).
    """

    u_v: np.ndarray
    p_pa: np.ndarray
    q_kg_per_s: np.ndarray
    noise_sigma_kg_per_s: float = 0.0


@dataclass(frozen=True)
class FitErrors:
    """Maximum relative fit errors (see the module docstring for the definition)."""

    phi: float
    psi_pos: float
    psi_neg: float

    @property
    def overall(self) -> float:
        """The largest of the three."""
        return max(self.phi, self.psi_pos, self.psi_neg)


@dataclass(frozen=True)
class IdentifiedValveModel:
    """The control model's valve polynomials (eq. 37) and their fit errors.

    Attributes
    ----------
    pressure_unit_pa : float
        Scale of the polynomial variable ``x = p / pressure_unit_pa``, Pa.
    working_range_pa : tuple of float
        Pressure range of the fit, Pa abs; evaluate with p clamped into it.
    phi_kg_per_s : tuple of float
        phi coefficients, ascending powers of x, kg/s.
    psi_pos_kg_per_s_per_v, psi_neg_kg_per_s_per_v : tuple of float
        psi(., +) and psi(., -) coefficients, ascending powers of x, kg/(s V).
    errors : FitErrors
        Relative fit errors on the measured points.
    """

    pressure_unit_pa: float
    working_range_pa: tuple[float, float]
    phi_kg_per_s: tuple[float, ...]
    psi_pos_kg_per_s_per_v: tuple[float, ...]
    psi_neg_kg_per_s_per_v: tuple[float, ...]
    errors: FitErrors

    def _eval(self, coefficients: Sequence[float], p_pa) -> np.ndarray:
        p = np.clip(np.asarray(p_pa, dtype=float), *self.working_range_pa)
        return Polynomial(coefficients)(p / self.pressure_unit_pa)

    def phi(self, p_pa) -> np.ndarray:
        """phi(p), kg/s (p clamped into the working range)."""
        return self._eval(self.phi_kg_per_s, p_pa)

    def psi(self, p_pa, positive: bool) -> np.ndarray:
        """psi(p, +) if ``positive`` else psi(p, -), kg/(s V) (p clamped)."""
        return self._eval(self.psi_pos_kg_per_s_per_v if positive else self.psi_neg_kg_per_s_per_v, p_pa)

    def mass_flow(self, u_v, p_pa) -> np.ndarray:
        """The control model's q_m(u, p) = phi(p) + psi(p, sgn u) u, kg/s (broadcast)."""
        u, p = np.broadcast_arrays(np.asarray(u_v, dtype=float), np.asarray(p_pa, dtype=float))
        return self.phi(p) + np.where(u >= 0, self.psi(p, True), self.psi(p, False)) * u


# ---------------------------------------------------------------------------
# Measurement
# ---------------------------------------------------------------------------
def default_working_range_pa(rig: RigConfig) -> tuple[float, float]:
    """``[P_E + 5 kPa, P_S - 5 kPa]``: the fit range, Pa abs."""
    return (rig.gas.exhaust_pressure_pa + WORKING_RANGE_MARGIN_PA,
            rig.gas.supply_pressure_pa - WORKING_RANGE_MARGIN_PA)


def input_grid_v(input_limit_v: float) -> np.ndarray:
    """Inputs ``-u_lim, ..., 0, ..., u_lim`` in 0.5 V steps, V (0 exactly included)."""
    n = int(round(input_limit_v / INPUT_STEP_V))
    return np.arange(-n, n + 1) * (input_limit_v / n)


def default_input_grid_v(rig: RigConfig) -> np.ndarray:
    """:func:`input_grid_v` of the rig's valve."""
    return input_grid_v(rig.valve.input_limit_v)


def default_pressure_grid_pa(working_range_pa: tuple[float, float]) -> np.ndarray:
    """Pressures over the working range, ends included, about 5 kPa apart, Pa."""
    lo, hi = working_range_pa
    return np.linspace(lo, hi, max(int(round((hi - lo) / PRESSURE_STEP_PA)), POLYNOMIAL_DEGREE) + 1)


def measure_static_characteristics(
    flow: FlowFunction,
    u_v: Sequence[float] | np.ndarray,
    p_pa: Sequence[float] | np.ndarray,
    noise_sigma_kg_per_s: float = 0.0,
    seed: int = 0,
) -> StaticCharacteristics:
    """Measure the mass flow into a blocked chamber held at each pressure, for each input.

    Parameters
    ----------
    flow : callable
        ``flow(u_v, p_pa) -> q_kg_per_s`` on broadcast arrays (e.g.
        :meth:`ServoValve.mass_flow`).
    u_v : array_like, shape (n_u,)
        Inputs, V.
    p_pa : array_like, shape (n_p,)
        Chamber pressures, Pa abs.
    noise_sigma_kg_per_s : float
        Standard deviation of additive Gaussian flow-meter noise, kg/s (0: none).
    seed : int
        Seed of the noise generator.

    Returns
    -------
    StaticCharacteristics
    """
    if noise_sigma_kg_per_s < 0:
        raise ValueError(f"noise_sigma_kg_per_s must be >= 0, got {noise_sigma_kg_per_s!r}")
    u = np.asarray(u_v, dtype=float)
    p = np.asarray(p_pa, dtype=float)
    q = np.asarray(flow(u[:, None], p[None, :]), dtype=float)
    if noise_sigma_kg_per_s > 0:
        q = q + np.random.default_rng(seed).normal(0.0, noise_sigma_kg_per_s, q.shape)
    return StaticCharacteristics(u_v=u, p_pa=p, q_kg_per_s=q, noise_sigma_kg_per_s=float(noise_sigma_kg_per_s))


# ---------------------------------------------------------------------------
# Fit
# ---------------------------------------------------------------------------
def _fit_rows(x, weights, target, domain, degree) -> tuple[float, ...]:
    """Least squares of ``target ~= weights * poly(x)``; power-basis coefficients in x."""
    t = (2.0 * x - (domain[0] + domain[1])) / (domain[1] - domain[0])
    design = cheb.chebvander(t, degree) * weights[:, None]
    scale = np.max(np.abs(target)) or 1.0  # lstsq is scale-free; this only keeps rcond meaningful
    coef, *_ = np.linalg.lstsq(design, target / scale, rcond=None)
    power = Chebyshev(coef * scale, domain=list(domain)).convert(kind=Polynomial)
    out = np.zeros(degree + 1)
    out[: power.coef.size] = power.coef
    return tuple(float(c) for c in out)


#: Least squares of ``target ~= weights * poly(x)`` in the fit's Chebyshev basis, power-basis result
#: (what :func:`fit_control_model` uses; the commissioning fit uses it on scattered points).
fit_weighted_polynomial = _fit_rows


def check_psi_positive(model: IdentifiedValveModel, points: int = PSI_CHECK_POINTS) -> None:
    """Refuse a model whose psi is not positive over the whole working range.

    Raises
    ------
    ValueError
        Naming the polynomial, the pressure (Pa) and the value (kg/(s V)) of the
        first non-positive point found.
    """
    p = np.linspace(*model.working_range_pa, points)
    for name, positive in (("psi_pos", True), ("psi_neg", False)):
        values = model.psi(p, positive)
        bad = np.flatnonzero(~(values > 0))
        if bad.size:
            i = bad[np.argmin(values[bad])] if np.all(np.isfinite(values[bad])) else bad[0]
            raise ValueError(
                f"identified {name} is not positive over the working range "
                f"[{model.working_range_pa[0]:.6g}, {model.working_range_pa[1]:.6g}] Pa: "
                f"{name}(p = {p[i]:.6g} Pa) = {values[i]:.6g} kg/(s V)"
            )


def fit_control_model(
    measured: StaticCharacteristics,
    working_range_pa: tuple[float, float],
    degree: int = POLYNOMIAL_DEGREE,
    pressure_unit_pa: float = PRESSURE_UNIT_PA,
) -> IdentifiedValveModel:
    """Fit phi, psi(., +) and psi(., -) to measured static characteristics.

    Parameters
    ----------
    measured : StaticCharacteristics
        Must contain u = 0 and inputs of both signs; only the points with p in
        ``working_range_pa`` are used.
    working_range_pa : tuple of float
        Fit range ``(lo, hi)``, Pa abs.
    degree : int
        Polynomial degree (5 in the paper).
    pressure_unit_pa : float
        Scale of the polynomial variable, Pa.

    Returns
    -------
    IdentifiedValveModel

    Raises
    ------
    ValueError
        On a bad range or grid, or when a fitted psi is not positive over the
        working range (see :func:`check_psi_positive`).
    """
    lo, hi = (float(v) for v in working_range_pa)
    if not 0 < lo < hi:
        raise ValueError(f"working_range_pa must satisfy 0 < lo < hi, got {working_range_pa!r}")
    u = measured.u_v
    inside = (measured.p_pa >= lo) & (measured.p_pa <= hi)
    p = measured.p_pa[inside]
    q = measured.q_kg_per_s[:, inside]
    if p.size < degree + 1:
        raise ValueError(f"need at least {degree + 1} pressures inside the working range, got {p.size}")
    for name, rows in (("u = 0", u == 0), ("u > 0", u > 0), ("u < 0", u < 0)):
        if not rows.any():
            raise ValueError(f"the measurement has no {name} points, got u = {u.tolist()!r}")
    x = p / pressure_unit_pa
    domain = (lo / pressure_unit_pa, hi / pressure_unit_pa)

    zero = u == 0
    phi = _fit_rows(x, np.ones_like(x), q[zero].mean(axis=0), domain, degree)
    phi_at_p = Polynomial(phi)(x)
    psi = {}
    for positive, rows in ((True, u > 0), (False, u < 0)):
        uu = np.repeat(u[rows], p.size)
        psi[positive] = _fit_rows(np.tile(x, rows.sum()), uu, (q[rows] - phi_at_p).ravel(), domain, degree)

    provisional = IdentifiedValveModel(pressure_unit_pa, (lo, hi), phi, psi[True], psi[False],
                                       FitErrors(math.nan, math.nan, math.nan))
    fitted = provisional.mass_flow(u[:, None], p[None, :])
    full_scale = np.max(np.abs(q), axis=1, keepdims=True)
    relative = np.abs(fitted - q) / np.where(full_scale > 0, full_scale, 1.0)
    errors = FitErrors(
        phi=float(relative[zero].max()),
        psi_pos=float(relative[u > 0].max()),
        psi_neg=float(relative[u < 0].max()),
    )
    model = IdentifiedValveModel(pressure_unit_pa, (lo, hi), phi, psi[True], psi[False], errors)
    check_psi_positive(model)
    return model


def identify_rig(
    rig: RigConfig,
    working_range_pa: tuple[float, float] | None = None,
    noise_sigma_kg_per_s: float = 0.0,
    seed: int = 0,
) -> tuple[IdentifiedValveModel, StaticCharacteristics]:
    """Measure the rig's simulated valve and fit the control model.

    Parameters
    ----------
    rig : RigConfig
        The simulated rig.
    working_range_pa : tuple of float, optional
        Fit range, Pa abs; default :func:`default_working_range_pa`.
    noise_sigma_kg_per_s, seed
        Optional measurement noise, see :func:`measure_static_characteristics`.
    """
    working_range = working_range_pa or default_working_range_pa(rig)
    valve = ServoValve.from_rig(rig)
    measured = measure_static_characteristics(
        valve.mass_flow, default_input_grid_v(rig), default_pressure_grid_pa(working_range),
        noise_sigma_kg_per_s, seed)
    return fit_control_model(measured, working_range), measured


# ---------------------------------------------------------------------------
# Output: the TOML block and the splice into the controller file
# ---------------------------------------------------------------------------
def _toml_float(value: float) -> str:
    """Shortest round-trip repr of a float (at most 17 significant digits), valid TOML."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"cannot write a non-finite value to TOML, got {value!r}")
    return repr(value)


def _toml_array(values: Sequence[float]) -> str:
    return "[" + ", ".join(_toml_float(v) for v in values) + "]"


def render_model_block(rig: RigConfig, model: IdentifiedValveModel, measured: StaticCharacteristics,
                       provenance: str | None = None) -> str:
    """The TOML text between the markers: ``[model]`` and ``[model.valve]``.

    The rig values are copied from ``rig``; floats are written as their
    shortest round-trip repr so the file reads back to the same doubles.
    ``provenance`` (a comment line) replaces the line that says the
    characteristics were measured on the simulated valve.
    """
    m, g = rig.mechanics, rig.gas
    e = model.errors
    sigma = measured.noise_sigma_kg_per_s
    noise = "noise-free" if sigma == 0 else f"with {sigma:g} kg/s of Gaussian measurement noise"
    lines = [
        "[model]",
        f"mass_kg = {_toml_float(m.mass_kg)}",
        f"stroke_m = {_toml_float(m.stroke_m)}",
        f"piston_area_p_m2 = {_toml_float(m.piston_area_p_m2)}",
        f"piston_area_n_m2 = {_toml_float(m.piston_area_n_m2)}",
        f"dead_volume_p_m3 = {_toml_float(m.dead_volume_p_m3)}",
        f"dead_volume_n_m3 = {_toml_float(m.dead_volume_n_m3)}",
        f"viscous_friction_n_s_per_m = {_toml_float(m.viscous_friction_n_s_per_m)}",
        f"polytropic_k = {_toml_float(g.polytropic_k)}",
        f"gas_constant_j_per_kg_k = {_toml_float(g.gas_constant_j_per_kg_k)}",
        f"temperature_k = {_toml_float(g.temperature_k)}",
        f"supply_pressure_pa = {_toml_float(g.supply_pressure_pa)}",
        f"exhaust_pressure_pa = {_toml_float(g.exhaust_pressure_pa)}",
        "",
        "[model.valve]",
        "# Eq. 37: q_m(u, p) = phi(p) + psi(p, sgn u) u, kg/s, with p clamped into working_range_pa.",
        "# Polynomials in x = p / pressure_unit_pa, coefficients in ascending powers x^0..x^5;",
        "# phi in kg/s, psi in kg/(s V). Fitted by least squares to the static characteristics of",
        provenance or (f"# the simulated valve ({noise}; u from {measured.u_v.min():g} to {measured.u_v.max():g} V"
                       f" in {len(measured.u_v)} steps, {len(measured.p_pa)} pressures over the working range)."),
        "# max_relative_fit_error: max over the working range of |fit - measured| / (max over p of",
        "# |measured flow| at the same u), i.e. relative to the full-scale flow of that opening, the",
        "# largest of phi's and both psi's (a record of the fit; the controller does not use it).",
        f"pressure_unit_pa = {_toml_float(model.pressure_unit_pa)}",
        f"working_range_pa = {_toml_array(model.working_range_pa)}",
        f"phi_kg_per_s = {_toml_array(model.phi_kg_per_s)}",
        f"psi_pos_kg_per_s_per_v = {_toml_array(model.psi_pos_kg_per_s_per_v)}",
        f"psi_neg_kg_per_s_per_v = {_toml_array(model.psi_neg_kg_per_s_per_v)}",
        f"max_relative_fit_error = {_toml_float(e.overall)}",
    ]
    return "\n".join(lines) + "\n"


def _marker_lines(text: str) -> tuple[list[str], int, int]:
    lines = text.splitlines(keepends=True)
    begins = [i for i, line in enumerate(lines) if line.rstrip("\r\n") == MARKER_BEGIN]
    ends = [i for i, line in enumerate(lines) if line.rstrip("\r\n") == MARKER_END]
    if len(begins) != 1 or len(ends) != 1 or ends[0] < begins[0]:
        raise ValueError(
            "the controller file must contain exactly one line\n"
            f"  {MARKER_BEGIN}\nfollowed later by exactly one line\n  {MARKER_END}\n"
            f"found {len(begins)} begin and {len(ends)} end marker(s)"
            + (" in the wrong order" if begins and ends and ends[0] < begins[0] else "")
        )
    return lines, begins[0], ends[0]


def extract_model_block(text: str) -> str:
    """The text between the markers of a controller file (raises ValueError without them)."""
    lines, begin, end = _marker_lines(text)
    return "".join(lines[begin + 1 : end])


def splice_model_block(text: str, block: str) -> str:
    """Replace the text between the marker lines of ``text`` by ``block``.

    Everything outside the markers, the marker lines included, is kept byte for
    byte.

    Raises
    ------
    ValueError
        If ``text`` does not have exactly one begin marker line followed by
        exactly one end marker line.
    """
    lines, begin, end = _marker_lines(text)
    if block and not block.endswith("\n"):
        block += "\n"
    return "".join(lines[: begin + 1]) + block + "".join(lines[end:])


def write_model_block(path: str | Path, block: str) -> None:
    """Splice ``block`` into the controller file ``path`` (created if absent), atomically.

    Raises
    ------
    ValueError
        If the file exists but lacks the markers (it is then left untouched).
    """
    path = Path(path)
    if path.exists():
        with open(path, encoding="utf-8", newline="") as f:
            text = splice_model_block(f.read(), block)
    else:
        text = splice_model_block(f"{MARKER_BEGIN}\n{MARKER_END}\n", block)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        if path.exists():
            os.chmod(tmp, path.stat().st_mode & 0o777)
        else:
            os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------------------
# Plot and CLI
# ---------------------------------------------------------------------------
def plot_fit(model: IdentifiedValveModel, measured: StaticCharacteristics, path: str | Path) -> None:
    """Measured (dots) against fitted (lines) flow for a few inputs, to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_q, ax_e) = plt.subplots(1, 2, figsize=(12, 5))
    p_dense = np.linspace(*model.working_range_pa, 400)
    picks = [u for u in measured.u_v if abs(u) in (0.0, 1.0, 2.0, 5.0, 10.0)]
    for u in picks:
        i = int(np.flatnonzero(measured.u_v == u)[0])
        (line,) = ax_q.plot(p_dense / 1e5, model.mass_flow(u, p_dense) * 1e3, label=f"u = {u:g} V")
        ax_q.plot(measured.p_pa / 1e5, measured.q_kg_per_s[i] * 1e3, ".", color=line.get_color(), ms=3)
        full = np.max(np.abs(measured.q_kg_per_s[i]))
        err = (model.mass_flow(u, measured.p_pa) - measured.q_kg_per_s[i]) / full
        ax_e.plot(measured.p_pa / 1e5, 100 * err, color=line.get_color(), label=f"u = {u:g} V")
    ax_q.set(xlabel="chamber pressure (bar abs)", ylabel="mass flow into the chamber (g/s)",
             title="static characteristics: measured (dots), eq. 37 fit (lines)")
    ax_e.set(xlabel="chamber pressure (bar abs)", ylabel="error / full-scale flow of that u (%)",
             title=f"relative fit error (max {100 * model.errors.overall:.2f} %)")
    for ax in (ax_q, ax_e):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def identify_main(args: argparse.Namespace) -> int:
    """``python -m pybench identify``: fit the model and splice it into ``--out``.

    Returns 0 on success; on a refused fit or a bad file, prints the reason to
    stderr and returns 1 (the out file is then left untouched).
    """
    try:
        rig = load_rig_config(args.rig)
        working_range = tuple(args.working_range) if getattr(args, "working_range", None) else None
        model, measured = identify_rig(rig, working_range, getattr(args, "noise_sigma", 0.0),
                                       getattr(args, "seed", 0))
        write_model_block(args.out, render_model_block(rig, model, measured))
    except (ValueError, OSError) as exc:
        print(f"identify: error: {exc}", file=sys.stderr)
        return 1
    e = model.errors
    lo, hi = model.working_range_pa
    print(f"identify: working range [{lo:.6g}, {hi:.6g}] Pa, {len(measured.u_v)} inputs x "
          f"{len(measured.p_pa)} pressures")
    print("identify: max relative fit error (vs full-scale flow of each u): "
          f"phi {100 * e.phi:.2f} %, psi_pos {100 * e.psi_pos:.2f} %, psi_neg {100 * e.psi_neg:.2f} %, "
          f"overall {100 * e.overall:.2f} %")
    print(f"identify: wrote the model block into {args.out}")
    plot = getattr(args, "plot", None)
    if plot:
        plot_fit(model, measured, plot)
        print(f"identify: plot in {plot}")
    return 0
