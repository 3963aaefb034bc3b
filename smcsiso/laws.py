"""The control laws, bound from the C++ control core.

Every law is the core's (``cpp/core/include/amsmc/core``), instantiated for the
relative degree n = 1, 2, 3 or 4 of a plant of the paper's eq. 1,

    y^(n) = f(x) + g(x) U + d(t),

and shares the form of eqs. 9 and 16,

    U = g^-1 [ -f + y_d^(n) - sum_i c_i e^(i) - U_dis ],   e^(i) = y^(i) - y_d^(i),

saturated to ``|U| <= u_max``; only the robust term ``U_dis`` differs. The surface is
``S = c_1 e + c_2 e' + ... + c_{n-1} e^(n-2) + e^(n-1)`` (eq. 3; ``S = e`` for n = 1).

Units, for an output y of any unit (written ``y``): ``c_i`` in 1/s^(n-i); ``S`` in
y/s^(n-1); ``f`` and the switching gains in y/s^n; ``g`` in y/s^n per unit of U.

A law is built from keyword parameters or from a TOML table of the controller file's
form (``config/reference_controller.toml``: ``[smc]``, ``[amsmc]``, ...). Both go
through the C++ configuration layer, so a bad value is refused as amsmc-controller
refuses it: a :class:`ValueError` naming the source, the key and the value, e.g.
``<keywords>: smc.eta must be > 0 y/s^3, got -5``. ``python -m smcsiso
--print-schema markdown`` lists every key of every law with its unit, range and
default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from smcsiso._native import core

__all__ = ["LAWS", "Amsmc", "Backstepping", "BoundaryLayerSmc", "ClassicSmc", "ConfigError", "Law", "PaperAmsmc",
           "StepResult", "SuperTwisting", "law_keys"]

ConfigError = core.ConfigError
StepResult = core.StepResult
ORDERS = (1, 2, 3, 4)
_NATIVE = {1: core.Law1, 2: core.Law2, 3: core.Law3, 4: core.Law4}


def _native_class(order: int):
    if isinstance(order, bool) or order not in _NATIVE:
        raise ValueError(f"order must be the relative degree n, one of {ORDERS}, got {order!r}")
    return _NATIVE[order]


def law_keys(order: int, table: str) -> list[dict]:
    """The keys of a law's table for relative degree ``order``.

    Returns
    -------
    list of dict
        One per key: ``name``, ``unit``, ``valid`` (range or choices), ``description``
        and ``default`` (``"required"`` for a key without one).
    """
    _native_class(order)
    rows = getattr(core, f"law_keys{order}")(table)
    return [dict(zip(("name", "unit", "valid", "description", "default"), row)) for row in rows]


class Law:
    """A control law of relative degree ``order`` (the base of every law here).

    Parameters
    ----------
    order : int
        The plant's relative degree n (1 to 4).
    u_max : float, optional
        Saturation of the command, ``|U| <= u_max`` (units of U). Default 10.
    g_min : float, optional
        ``|g|`` below this is degenerate: the step returns U = 0 with status
        ``"degenerate-gain"`` (y/s^n per unit of U). Default 1e-9.
    **parameters
        The keys of the law's table (see the subclass, or :func:`law_keys`);
        arrays as sequences of floats.

    Raises
    ------
    ValueError
        A parameter out of its range, an unknown key or a missing required key,
        naming the key and the value (``ConfigError``, a ValueError).
    """

    table = ""
    _extra: tuple[str, ...] = ()

    def __init__(self, order: int, *, u_max: float | None = None, g_min: float | None = None, **parameters):
        controller = {k: v for k, v in (("u_max_v", u_max), ("g_min", g_min)) if v is not None}
        options = {name: parameters.pop(name) for name in self._extra if name in parameters}
        self._law = _native_class(order).from_keywords(self.table, parameters, controller, **options)
        self.order = order

    @classmethod
    def from_toml(cls, toml: str | Path, order: int = 3, source: str | None = None, **options) -> "Law":
        """The law from its table in a TOML document of the controller file's form.

        Parameters
        ----------
        toml : str or Path
            A path to a TOML file, or TOML text. The law's own table (``[smc]``,
            ``[amsmc]``, ...) is read, and ``u_max_v`` and ``g_min`` of
            ``[controller]`` when it has them; every other table is ignored, so a
            whole controller file may be given.
        order : int, optional
            The relative degree n (1 to 4). Default 3 (the controller file's order:
            its slope arrays hold n - 1 = 2 numbers).
        source : str, optional
            The name in error messages. Default: the path, or ``"<toml>"``.

        Raises
        ------
        ValueError
            As the controller does: ``<source>:<line>:<column>: <key> must be ..., got ...``.
        """
        if isinstance(toml, Path) or (isinstance(toml, str) and "\n" not in toml and toml.endswith(".toml")):
            path = Path(toml)
            text, name = path.read_text(), str(path)
        else:
            text, name = str(toml), "<toml>"
        law = cls.__new__(cls)
        law._law = _native_class(order).from_toml(cls.table, text, source or name, **options)
        law.order = order
        return law

    def step(self, y: Sequence[float], y_d: Sequence[float], f: float, g: float, dt: float,
             g_negative: float | None = None) -> StepResult:
        """One control step of the core law.

        Parameters
        ----------
        y : array_like, shape (n,)
            The output and its derivatives y, y', ..., y^(n-1) (y, y/s, ...).
        y_d : array_like, shape (n + 1,)
            The reference and its derivatives y_d, ..., y_d^(n).
        f : float
            f(x) at the current state (y/s^n).
        g : float
            g(x) for U > 0 (y/s^n per unit of U), and for U < 0 too unless
            ``g_negative`` is given.
        dt : float
            The time since the previous step (s): the adaptive laws and the
            super-twisting integral are integrated over it.
        g_negative : float, optional
            g(x) for U < 0, for a plant whose g depends on the sign of U (the
            electropneumatic valve). The law picks the branch by the sign of the
            bracket of eq. 16.

        Returns
        -------
        StepResult
            ``u`` (saturated), ``u_unsaturated``, ``s`` (S, y/s^(n-1)), ``s_dot``
            (filtered S' for the AMSMC laws, else NaN), ``g`` (the branch used),
            ``saturated``, ``status`` (``"ok"``, ``"degenerate-gain"`` or
            ``"non-finite"``; U = 0 unless ok), and the law's state after the step:
            ``slopes`` (c, or c_hat), ``gains`` ([k_p, k_d] of the AMSMC laws, else
            NaN) and ``integral`` (super-twisting's w, else NaN).
        """
        return self._law.step(np.asarray(y, dtype=float), np.asarray(y_d, dtype=float), f, g,
                              np.nan if g_negative is None else g_negative, dt)

    def to_toml(self) -> str:
        """The law's settings as TOML: its table with every key at its effective value (given
        or default), and ``[controller]`` with ``u_max_v`` and ``g_min``.

        For n = 3 the law's table is the controller file's: put it in place of the file's
        table of the same name (and ``u_max_v``, ``g_min`` into its ``[controller]``) to run the
        law in ``amsmc-controller``. ``from_toml`` of this text builds the same law again.
        """
        return self._law.effective_toml

    def reset(self) -> None:
        """Back to the initial state (estimates, integrators, filters)."""
        self._law.reset()

    @property
    def state(self) -> StepResult:
        """The law's state now: ``slopes``, ``gains`` and ``integral`` (the other fields are 0)."""
        return self._law.state

    @property
    def name(self) -> str:
        """The law's configuration name (``status_t.law`` of the controller)."""
        return self._law.name

    @property
    def native(self):
        """The bound C++ law (for :func:`smcsiso.closed_loop`)."""
        return self._law

    def __repr__(self) -> str:
        return f"{type(self).__name__}(order={self.order}, slopes={list(self.state.slopes)})"


class ClassicSmc(Law):
    """Classic sliding mode control, ``U_dis = eta sign(S)`` (the paper's eqs. 8-9).

    Parameters
    ----------
    order : int
        Relative degree n (1 to 4).
    c : sequence of float, length n - 1
        The surface's slopes [c_1, ..., c_{n-1}] (1/s^(n-1), ..., 1/s); the surface
        polynomial p^(n-1) + c_{n-1} p^(n-2) + ... + c_1 must be Hurwitz. Empty (or
        absent) for n = 1.
    eta : float
        Switching gain (y/s^n), > 0. With |d| <= D and eta > D, V = S^2/2 decreases
        at least as fast as (eta - D)|S| (eq. 12).
    u_max, g_min : float, optional
        See :class:`Law`.
    """

    table = "smc"


class BoundaryLayerSmc(Law):
    """Boundary-layer sliding mode control, ``U_dis = eta sat(S / phi)``.

    Parameters
    ----------
    order : int
        Relative degree n (1 to 4).
    c : sequence of float, length n - 1
        The surface's slopes (1/s^(n-1), ..., 1/s), Hurwitz.
    eta : float
        Switching gain (y/s^n), > 0.
    boundary_width : float
        phi, the layer |S| < phi where the switch is linear (y/s^(n-1)), > 0.
    u_max, g_min : float, optional
        See :class:`Law`.
    """

    table = "smc_boundary"


class SuperTwisting(Law):
    """The super-twisting algorithm on S (a second-order sliding mode).

    ``U_dis = lambda |S|^(1/2) sign(S) + w``, ``w' = alpha sign(S)``, with no
    integration while the command saturates.

    Parameters
    ----------
    order : int
        Relative degree n (1 to 4).
    c : sequence of float, length n - 1
        The surface's slopes (1/s^(n-1), ..., 1/s), Hurwitz.
    lambda : float
        Gain on |S|^(1/2) ((y/s^n)/(y/s^(n-1))^(1/2)), > 0. A Python keyword, so pass
        it as ``**{"lambda": value}`` or use ``lambda_``.
    alpha : float
        Gain of the integral term (y/s^(n+1)), > 0.
    u_max, g_min : float, optional
        See :class:`Law`.
    """

    table = "super_twisting"

    def __init__(self, order: int, **parameters):
        if "lambda_" in parameters:
            parameters["lambda"] = parameters.pop("lambda_")
        super().__init__(order, **parameters)


class PaperAmsmc(Law):
    """The paper's AMSMC as published: eqs. 13-18 with the projection of eqs. 28-30.

    ``U_PD = k_p S + k_d S'`` replaces the switch; the surface moves,
    ``c_hat_i' = gamma_c_i S e^(i)`` (eq. 17), and ``theta_hat' = gamma_k S Psi``
    with ``Psi = [S, S']`` (eq. 18). c_hat stays in the Hurwitz box
    [c_min, c_bound] and ``||theta_hat|| <= theta_bound`` (eqs. 28-30 and the
    retraction after each Euler step over dt).

    Parameters
    ----------
    order : int
        Relative degree n (1 to 4).
    c_initial, c_min, c_bound : sequence of float, length n - 1
        c_hat(0) and the box it is kept in (1/s^(n-1), ..., 1/s); the whole box must
        be Hurwitz (Kharitonov).
    gamma_c : sequence of float, length n - 1
        Adaptation gains of eq. 17, > 0.
    theta_initial : sequence of 2 floats
        [k_p (1/s), k_d (-)] at the start, >= 0.
    gamma_k : float
        Adaptation gain of eq. 18, > 0.
    theta_bound : float
        M_theta of eq. 28, >= ||theta_initial||.
    s_dot_filter_tau_s : float
        Time constant of the filtered S' in Psi (s), > 0.
    s_dot_filter_order : int, optional
        1 or 2. Default 1.
    projection : bool, optional
        False integrates eqs. 17-18 without projection or retraction, so the
        estimates may leave their sets (not a controller-file key: it exists to show
        that the set checks can fail). Default True.
    u_max, g_min : float, optional
        See :class:`Law`.
    """

    table = "amsmc_paper"
    _extra = ("projection",)


class Amsmc(Law):
    """The project's robust AMSMC (``AdaptiveMovingSmc``): the paper's law with freezing
    while saturated, per-component Gamma_k, and optional leakage, normalisation and a
    disturbance observer (n = 3).

    Parameters
    ----------
    order : int
        Relative degree n (1 to 4).
    c_initial, c_min, c_max, c_bound : sequence of float, length n - 1
        c_hat(0), the Hurwitz box [c_min, c_max] and M_c of eq. 29 (1/s^(n-1), ..., 1/s).
    gamma_c : sequence of float, length n - 1
        Adaptation gains of eq. 17, >= 0.
    theta_initial, theta_min, theta_max : sequence of 2 floats
        [k_p (1/s), k_d (-)] at the start and their bounds.
    gamma_theta : sequence of 2 floats
        Gamma_k of eq. 18 per component, >= 0.
    theta_bound : float
        M_theta of eq. 28.
    s_dot_filter_tau_s : float
        Time constant of the filtered S' (s), > 0.
    **options
        The robust options of the ``[amsmc]`` table (``leakage_c``, ``leakage_theta``,
        ``theta_normalisation``, ``c_normalisation``, ``saturated_adaptation``,
        ``disturbance_observer_rad_s``, ``disturbance_observer_limit``):
        ``python -m smcsiso --print-schema markdown`` lists them with their units.
    u_max, g_min : float, optional
        See :class:`Law`.
    """

    table = "amsmc"


class Backstepping(Law):
    """Backstepping on the order-n model (the recursion of the core's ``Backstepping<N>``).

    z_1 = e, z_{i+1} = z_i' + z_{i-1} + k_i z_i; the last step makes
    ``z_n' = -z_{n-1} - k_n z_n - rho tanh(z_n / epsilon)``. ``StepResult.s`` is z_n.

    Parameters
    ----------
    order : int
        Relative degree n (1 to 4).
    k : sequence of float, length n
        [k_1, ..., k_n] (1/s), each > 0.
    rho : float, optional
        Gain of the smooth robust term (y/s^n), >= 0. Default 0 (none).
    epsilon : float, optional
        Its width (y/s^(n-1)), > 0. Default 1.
    u_max, g_min : float, optional
        See :class:`Law`.
    """

    table = "backstepping"


LAWS = {cls.table: cls for cls in (ClassicSmc, BoundaryLayerSmc, SuperTwisting, PaperAmsmc, Amsmc, Backstepping)}
"""The laws by their table name in the controller file."""
