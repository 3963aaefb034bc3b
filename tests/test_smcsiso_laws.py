"""smcsiso's laws through the bindings: each step against the law's closed form, for
every order, the parameters refused with the controller's messages, and the plants'
simulation against independent references.

The closed forms are written here from the equations (sliding_mode_laws.hpp's and the
paper's), not read from the code under test; tolerances are a few ulps of the values
compared (1e-12 relative: the same arithmetic in another order).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import smcsiso
from smcsiso._native import core

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "config" / "reference_controller.toml"
RNG = np.random.default_rng(31)
CLOSE = dict(rel=1e-12, abs=1e-12)


def surface(c, e):
    """S = sum c_i e^(i-1) + e^(n-1) and the slope term sum c_i e^(i) of eqs. 3-4."""
    n = len(e)
    return sum(c[i] * e[i] for i in range(n - 1)) + e[n - 1], sum(c[i] * e[i + 1] for i in range(n - 1))


def hurwitz_slopes(n):
    """Slopes of (p + 3)^(n-1): c_i = binom(n-1, i-1) 3^(n-i)."""
    return [math.comb(n - 1, i) * 3.0 ** (n - 1 - i) for i in range(n - 1)]


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_classic_boundary_and_super_twisting_match_their_closed_forms(n):
    c = hurwitz_slopes(n)
    smc = smcsiso.ClassicSmc(n, c=c, eta=2.5, u_max=1e6)
    layer = smcsiso.BoundaryLayerSmc(n, c=c, eta=2.5, boundary_width=0.4, u_max=1e6)
    st = smcsiso.SuperTwisting(n, c=c, lambda_=1.5, alpha=4.0, u_max=1e6)
    w, dt = 0.0, 1e-3
    for _ in range(5):
        y, y_d = RNG.normal(size=n), RNG.normal(size=n + 1)
        f, g = RNG.normal(), 0.5 + RNG.random()
        s, slope = surface(c, y - y_d[:n])
        equivalent = -f + y_d[n] - slope
        r = smc.step(y, y_d, f, g, dt)
        assert r.s == pytest.approx(s, rel=1e-12, abs=1e-12)
        assert r.u == pytest.approx((equivalent - 2.5 * np.sign(s)) / g, **CLOSE)
        assert layer.step(y, y_d, f, g, dt).u == pytest.approx((equivalent - 2.5 * np.clip(s / 0.4, -1, 1)) / g,
                                                               **CLOSE)
        r = st.step(y, y_d, f, g, dt)
        assert r.u == pytest.approx((equivalent - 1.5 * math.sqrt(abs(s)) * np.sign(s) - w) / g, **CLOSE)
        w += 4.0 * np.sign(s) * dt  # integrated after the command, over dt
        assert r.integral == pytest.approx(w, **CLOSE)
        assert list(r.slopes) == pytest.approx(c)


def test_the_branch_follows_the_sign_of_the_bracket_and_the_command_saturates():
    law = smcsiso.ClassicSmc(3, c=[4.0, 4.0], eta=1.0, u_max=2.0)
    # e = 0, f = 0, y_d''' = -3: bracket -3 - eta sign(0) = -3 < 0, so g_negative (= 3) is used.
    r = law.step([0, 0, 0], [0, 0, 0, -3.0], 0.0, 1.0, 1e-3, g_negative=3.0)
    assert (r.g, r.u, r.saturated) == (3.0, -1.0, False)
    r = law.step([0, 0, 0], [0, 0, 0, 30.0], 0.0, 1.0, 1e-3, g_negative=3.0)
    assert (r.g, r.u, r.u_unsaturated, r.saturated) == (1.0, 2.0, 30.0, True)
    r = law.step([0, 0, 0], [0, 0, 0, 1.0], 0.0, 1e-12, 1e-3)
    assert (r.status, r.u) == ("degenerate-gain", 0.0)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_paper_amsmc_adapts_by_eqs_17_and_18(n):
    c = hurwitz_slopes(n)
    law = smcsiso.PaperAmsmc(n, c_initial=c, c_min=[v / 2 for v in c], c_bound=[2 * v for v in c],
                             gamma_c=[0.5] * (n - 1), theta_initial=[5.0, 0.1], gamma_k=0.3, theta_bound=100.0,
                             s_dot_filter_tau_s=0.01, u_max=1e6)
    y, y_d = 0.01 * RNG.normal(size=n), 0.01 * RNG.normal(size=n + 1)
    f, g, dt = 0.3, 2.0, 1e-3
    e = y - y_d[:n]
    s, slope = surface(c, e)
    r = law.step(y, y_d, f, g, dt)
    # eq. 16 with the estimates before the step, and eq. 15's Psi = [S, S'] (S' the law's filtered one).
    assert r.u == pytest.approx((-f + y_d[n] - slope - 5.0 * s - 0.1 * r.s_dot) / g, **CLOSE)
    # eqs. 17-18, one Euler step over dt (inside the box and the ball: no projection acts).
    assert list(r.slopes) == pytest.approx([c[i] + dt * 0.5 * s * e[i + 1] for i in range(n - 1)], rel=1e-12)
    assert list(r.gains) == pytest.approx([5.0 + dt * 0.3 * s * s, 0.1 + dt * 0.3 * s * r.s_dot], rel=1e-12)


def test_backstepping_of_order_two_is_its_recursion():
    law = smcsiso.Backstepping(2, k=[3.0, 5.0], u_max=1e6)
    y, y_d, f, g = np.array([0.2, -0.1]), np.array([0.0, 0.3, 0.5]), 1.5, 2.0
    e = y - y_d[:2]
    # z1 = e, z2 = e' + k1 e; z2' = -z1 - k2 z2  =>  g u = -f + y_d'' - (k1 e' + z1 + k2 z2)
    z2 = e[1] + 3.0 * e[0]
    r = law.step(y, y_d, f, g, 1e-3)
    assert r.s == pytest.approx(z2, **CLOSE)
    assert r.u == pytest.approx((-f + y_d[2] - 3.0 * e[1] - e[0] - 5.0 * z2) / g, **CLOSE)


def test_a_bad_keyword_is_refused_naming_the_key_and_the_value():
    with pytest.raises(ValueError, match=re.escape("<keywords>: smc.eta must be > 0 y/s^3, got -5")):
        smcsiso.ClassicSmc(3, c=[1.0, 2.0], eta=-5)
    with pytest.raises(ValueError, match=re.escape("unknown key amsmc.gama_c = [ 1.0, 2.0 ] in the law "
                                                   "table of order 3; did you mean `amsmc.gamma_c`?")):
        smcsiso.Amsmc(3, gama_c=[1.0, 2.0])
    with pytest.raises(ValueError, match=re.escape("smc.c must be an array of 1 numbers")):
        smcsiso.ClassicSmc(2, c=[1.0, 2.0], eta=1.0)
    with pytest.raises(ValueError, match=re.escape("missing key smc.eta")):
        smcsiso.ClassicSmc(2, c=[1.0])
    # A condition across keys, from the law's constructor: p^3 + p^2 + p + 10 is not Hurwitz (1 * 1 < 10).
    with pytest.raises(ValueError, match=re.escape("<keywords>: smc.c must make h(p)")):
        smcsiso.ClassicSmc(4, c=[10.0, 1.0, 1.0], eta=1.0)
    with pytest.raises(ValueError, match=re.escape("controller.u_max_v must be > 0 units of U, got 0")):
        smcsiso.ClassicSmc(2, c=[1.0], eta=1.0, u_max=0)
    with pytest.raises(ValueError, match="order must be the relative degree n, one of"):
        smcsiso.ClassicSmc(5, c=[1.0] * 4, eta=1.0)


def test_the_controller_file_gives_every_law_of_order_three_and_its_errors_have_the_line():
    for cls in smcsiso.LAWS.values():
        assert cls.from_toml(REFERENCE).order == 3
    shipped = smcsiso.Amsmc.from_toml(REFERENCE)
    assert list(shipped.state.slopes) == pytest.approx(_toml_array(REFERENCE.read_text(), "amsmc", "c_initial"))
    # A bad value: the message is amsmc-controller's (file:line:column: key must be ..., got ...).
    text = REFERENCE.read_text()
    line = next(i for i, l in enumerate(text.splitlines(), 1) if l.startswith("gamma_k") and _in_table(text, i, "amsmc_paper"))
    bad = "\n".join(("gamma_k = -1.0" if i == line else l) for i, l in enumerate(text.splitlines(), 1))
    with pytest.raises(ValueError) as refused:
        smcsiso.PaperAmsmc.from_toml(bad, source="bad.toml")
    assert str(refused.value) == f"bad.toml:{line}:11: amsmc_paper.gamma_k must be > 0, got -1.0"
    # Order 2 takes one slope: the file's two are refused at their line.
    with pytest.raises(ValueError, match=r"reference_controller.toml:\d+:\d+: smc.c must be an array of 1 numbers"):
        smcsiso.ClassicSmc.from_toml(REFERENCE, order=2)


def _in_table(text, line, table):
    above = [l for l in text.splitlines()[:line] if l.startswith("[")]
    return above[-1] == f"[{table}]"


def _toml_array(text, table, key):
    import tomllib
    return tomllib.loads(text)[table][key]


def test_the_python_pneumatic_plant_is_the_cpp_model():
    """eqs. 31-41 written again for numba against the project's PneumaticControlModel, at
    random states inside the stroke and the valve's working range (so no clamp is met).
    1e-12 relative: the same formulas in another order of operations."""
    plant = smcsiso.electropneumatic_actuator()
    model = core.PneumaticModel.from_controller_file(str(REFERENCE))
    for _ in range(20):
        x = np.array([RNG.uniform(-0.2, 0.2), RNG.uniform(-0.5, 0.5), RNG.uniform(1.2e5, 6.8e5), RNG.uniform(1.2e5, 6.8e5)])
        u = RNG.uniform(-10, 10)
        y, f, gp, gn = plant.terms(x)
        expected = model.evaluate(x)
        np.testing.assert_allclose([*y, f, gp, gn], expected, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(plant.derivative(x, u), model.derivative(x, u), rtol=1e-12, atol=1e-6)


def test_the_dc_motor_loop_matches_the_exact_zero_order_hold_solution():
    """The plant is linear: x_{k+1} = A_d x_k + B_d u_k with A_d = exp(A dt) is exact under a
    held input. The loop's RK4 (10 steps of 0.1 ms, |lambda h| <= 1e-3) errs by about
    (lambda h)^5 / 120 per step, so 1e-10 relative to the state's size is ample."""
    plant = smcsiso.dc_motor_servo()
    J, b, K, R, L = plant.params
    A = np.array([[0, 1, 0], [0, -b / J, K / J], [0, -K / L, -R / L]])
    B = np.array([0, 0, 1 / L])
    dt = 1e-3
    M = expm(np.block([[A, B[:, None]], [np.zeros((1, 4))]]) * dt)
    Ad, Bd = M[:3, :3], M[:3, 3]
    reference = smcsiso.sine_reference(np.arange(2001) * dt, 3, 0.5, 0.25, ramp_s=1.0)
    run = smcsiso.closed_loop(smcsiso.example_law("smc_boundary", plant), plant, reference, dt=dt,
                              disturbance=0.5)
    x = run.x[0]
    scale = np.abs(run.x).max(axis=0)
    for k in range(len(run.t) - 1):
        x = Ad @ x + Bd * (run.u[k] + 0.5)
        np.testing.assert_allclose(run.x[k + 1] / scale, x / scale, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ["magnetic_levitation", "electropneumatic_actuator"])
def test_the_nonlinear_loops_match_solve_ivp(name):
    """The recorded command replayed through an independent right-hand side (the maglev's
    equations written again here; the pneumatic one from the C++ model), one DOP853
    solve per held sample at rtol 1e-12. RK4 with h = 0.1 ms on modes up to a few
    hundred rad/s errs by about (lambda h)^5 per step; over 0.3 s (the maglev's open-loop
    instability grows an error by about e^(14 * 0.3) ~ 70) 1e-8 relative bounds it."""
    plant = smcsiso.PLANTS[name]()
    if name == "magnetic_levitation":
        m, damping, g0, a, L0, L1, R = plant.params

        def rhs(t, x, u):
            y, v, i = x
            inductance = L1 + L0 * a / (a + y)
            force = -L0 * a * i**2 / (2 * (a + y) ** 2)
            return [v, g0 - damping / m * v + force / m, (u - R * i + L0 * a * i * v / (a + y) ** 2) / inductance]
    else:
        model = core.PneumaticModel.from_controller_file(str(REFERENCE))

        def rhs(t, x, u):
            return model.derivative(np.asarray(x), u)
    dt = 1e-3
    reference = smcsiso.example_reference(plant, 0.3, dt)
    run = smcsiso.closed_loop(smcsiso.example_law("amsmc", plant), plant, reference, dt=dt)
    x = run.x[0]
    scale = np.abs(run.x).max(axis=0)
    for k in range(len(run.t) - 1):
        x = solve_ivp(rhs, (0, dt), x, method="DOP853", rtol=1e-12, atol=1e-14 * scale, args=(run.u[k],)).y[:, -1]
        np.testing.assert_allclose(run.x[k + 1] / scale, x / scale, rtol=0, atol=1e-8)


def test_a_custom_plant_of_order_one_runs_in_the_compiled_loop():
    """y' = -y^3 + (2 + sin y) u under classic SMC: on the surface S = e the law cancels f and
    y_d' exactly, so after the reaching phase |e| is one step of the switch, eta dt."""
    def f(t, x, p):
        return -x[0] ** 3

    def g(t, x, p, branch):
        return 2.0 + math.sin(x[0])

    def dynamics(t, x, u, p, dx):
        dx[0] = -x[0] ** 3 + (2.0 + math.sin(x[0])) * u

    plant = smcsiso.custom_plant("cubic", 1, 1, f, g, dynamics, x0=[0.5])
    reference = smcsiso.sine_reference(np.arange(3001) * 1e-3, 1, 0.2, 0.5)
    run = smcsiso.closed_loop(smcsiso.ClassicSmc(1, eta=0.5), plant, reference)
    assert abs(run.error[0]) == pytest.approx(0.5)
    # Reaching at rate eta = 0.5: |e| from 0.5 to within eta dt by t = 1.0 s (plus one step's ZOH slack).
    assert np.max(np.abs(run.error[1001:])) <= 0.5 * 1e-3 * 1.05


def test_a_law_of_another_order_than_the_plant_is_refused():
    with pytest.raises(ValueError, match="order 2 and the plant 'DC motor position servo' of order 3"):
        smcsiso.closed_loop(smcsiso.ClassicSmc(2, c=[1.0], eta=1.0), smcsiso.dc_motor_servo(), np.zeros((10, 4)))


def test_help_lists_the_laws_and_the_plants():
    text = smcsiso.__doc__
    for name in ("ClassicSmc", "BoundaryLayerSmc", "SuperTwisting", "PaperAmsmc", "Amsmc", "Backstepping",
                 "coulomb_double_integrator", "dc_motor_servo", "magnetic_levitation", "electropneumatic_actuator",
                 "custom_plant"):
        assert name in text and hasattr(smcsiso, name)


def test_numpy_scalars_and_arrays_are_taken_as_keywords():
    law = smcsiso.ClassicSmc(3, c=np.array([400.0, 40.0]), eta=np.float32(50.0), u_max=np.int64(10))
    assert list(law.state.slopes) == [400.0, 40.0]
    assert law.step([1.0, 0, 0], [0, 0, 0, 0], 0.0, 1.0, 1e-3).u == -10.0  # saturated at u_max = 10


def test_the_schema_page_lists_every_law_of_every_order_with_its_units():
    from smcsiso.__main__ import schema_markdown

    page = schema_markdown()
    assert page.count("\n## [") == len(smcsiso.LAWS) * 4
    assert "| `smc.c` | 1/s^3, 1/s^2, 1/s | > 0 | required |" in page  # n = 4
    assert "| `amsmc.disturbance_observer_limit` | y/s | > 0 |" in page  # n = 2: units of S = y'


def _controller_keys(table):
    """The keys of ``[table]`` on the controller's reference page (the schema's own output)."""
    page = (REPO / "docs" / "reference" / "configuration.md").read_text()
    section = page.split(f"## `[{table}]`", 1)[1].split("\n## ", 1)[0]
    return {m.group(1) for m in re.finditer(r"^\| `([a-z_0-9]+)` \|", section, re.M)}


@pytest.mark.parametrize("table", list(smcsiso.LAWS))
def test_a_law_tuned_in_python_writes_a_whole_controller_table(table):
    """to_toml at n = 3 holds exactly the controller's keys of the law's table (a complete
    table for amsmc-controller's file), and reads back to the same law."""
    import tomllib

    law = smcsiso.example_law(table, smcsiso.electropneumatic_actuator())
    text = law.to_toml()
    written = tomllib.loads(text)
    assert set(written[table]) == _controller_keys(table)
    assert set(written["controller"]) == {"u_max_v", "g_min"}
    again = smcsiso.LAWS[table].from_toml(text, order=3)
    for _ in range(50):
        y, y_d = 0.01 * RNG.normal(size=3), 0.01 * RNG.normal(size=4)
        a, b = law.step(y, y_d, -3.0, 80.0, 1e-3, 70.0), again.step(y, y_d, -3.0, 80.0, 1e-3, 70.0)
        # Bit for bit (NaN gains equal NaN: the laws without them).
        np.testing.assert_array_equal([a.u, a.s, *a.slopes, *a.gains], [b.u, b.s, *b.slopes, *b.gains])


@pytest.mark.parametrize("kind", ["sine", "moves"])
def test_the_references_columns_are_each_others_derivatives(kind):
    """Column k + 1 against the central difference of column k on a 0.1 ms grid: the
    difference errs by h^2/6 |y^(k+3)|, below 1e-4 of the column's scale here. The degree-7
    polynomial's fourth derivative jumps at the ends of a move (and of the sine's ramp), where
    the difference of columns 2 and 3 errs by about h times the jump: the samples next to those
    instants are left out of their comparison."""
    h = 1e-4
    t = np.arange(0, 12.0, h)
    if kind == "sine":
        reference = smcsiso.sine_reference(t, 4, 0.3, 0.5, offset=0.1, ramp_s=1.0)
        knots = [1.0]
    else:
        reference, static = smcsiso.move_reference(t, 4, [0.0, 0.2, -0.1, 0.0], 1.5, 1.0)
        assert static[t >= 7.5].all() and not static[(t > 0.1) & (t < 1.4)].any()
        assert reference[-1, 0] == pytest.approx(0.0, abs=1e-15)
        knots = [0.0, 1.5, 2.5, 4.0, 5.0, 6.5]
    away = np.all([np.abs(t[1:-1] - knot) > 2 * h for knot in knots], axis=0)
    for k in range(4):
        central = (reference[2:, k] - reference[:-2, k]) / (2 * h)
        keep = away if k >= 2 else np.ones_like(away)
        np.testing.assert_allclose(central[keep], reference[1:-1, k + 1][keep], rtol=0,
                                   atol=1e-4 * np.abs(reference[:, k + 1]).max())


def _table_lines(text, table):
    """The ``key = value`` lines of ``[table]`` in a TOML listing, comments cut."""
    section = text.split(f"[{table}]\n", 1)[1].split("\n[", 1)[0]
    return [line.split("#", 1)[0].strip() for line in section.splitlines() if line.strip() and "=" in line]


def test_amsmc_controller_takes_a_law_tuned_in_python(build_dir, tmp_path):
    """The way to the process: to_toml's [amsmc] in place of the reference file's is accepted by
    amsmc-controller --check-config, which lists every key at the value the Python law has."""
    import subprocess

    law = smcsiso.example_law("amsmc", smcsiso.electropneumatic_actuator(), leakage_theta=0.01, leakage_c=0.5)
    table = _table_lines(law.to_toml(), "amsmc")
    reference = REFERENCE.read_text()
    start = reference.index("\n[amsmc]\n")
    end = reference.index("\n[", start + 1)
    tuned = tmp_path / "tuned.toml"
    tuned.write_text(reference[:start] + "\n[amsmc]\n" + "\n".join(table) + "\n" + reference[end:])
    listing = subprocess.run([str(build_dir / "cpp" / "amsmc-controller"), "--check-config", str(tuned)],
                             capture_output=True, text=True, timeout=60)
    assert listing.returncode == 0, listing.stderr
    assert _table_lines(listing.stdout, "amsmc") == table
    assert "leakage_theta = 0.01" in table and "leakage_c = 0.5" in table


def test_a_state_of_the_wrong_size_is_refused_before_the_compiled_code_reads_it():
    plant = smcsiso.dc_motor_servo()
    for method, args in (("outputs", ()), ("terms", ()), ("derivative", (0.0,))):
        with pytest.raises(ValueError, match=r"must hold state_size = 3 values, got shape \(2,\)"):
            getattr(plant, method)(np.zeros(2), *args)


@pytest.mark.parametrize("first", ["smcsiso", "amsmc_loop"])
def test_each_module_raises_its_own_config_error_whichever_is_imported_first(first, build_dir):
    """amsmc_loop and smcsiso's compiled module both translate the C++ configuration error; each
    must raise its own class in one process (a fresh interpreter: the import order is the point)."""
    import subprocess
    import sys

    script = f"""
import importlib, sys
sys.path.insert(0, {str(build_dir / 'python')!r})
order = [{first!r}] + [m for m in ("smcsiso", "amsmc_loop") if m != {first!r}]
mods = {{name: importlib.import_module(name) for name in order}}
loop, siso = mods["amsmc_loop"], mods["smcsiso"]
try:
    loop.ControlLoop.from_toml("[controller]\\nu_max_v = -1.0\\n", source="bad.toml")
except Exception as error:
    print("loop", type(error).__module__, type(error).__name__)
try:
    siso.ClassicSmc(order=2, c=[1.0], eta=-1.0)
except Exception as error:
    print("siso", type(error).__module__, type(error).__name__)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["loop amsmc_loop ConfigError", "siso _smcsiso ConfigError"], out.stdout


def test_a_law_running_a_closed_loop_refuses_every_other_call_until_it_returns():
    """closed_loop runs the law with the GIL released: another thread's step, reset or state would
    race it, so each is refused while it runs (RuntimeError naming the call), and taken after."""
    import threading

    plant = smcsiso.coulomb_double_integrator()
    law = smcsiso.example_law("amsmc", plant)
    t = np.arange(1_000_000) * 1e-3  # 1000 s of plant, about a second: long enough to find it running
    reference = smcsiso.sine_reference(t, plant.order, 0.01, 0.5)
    # On a loaded 2-core machine this thread can be off the CPU for the whole run; each attempt
    # that never saw the loop running is repeated (the claim is about a run that is seen).
    for _ in range(5):
        runner = threading.Thread(target=smcsiso.closed_loop, args=(law, plant, reference))
        runner.start()
        try:
            seen = False
            while runner.is_alive() and not seen:  # the native flag, set with the GIL held before the loop
                seen = law._law.busy
            if seen:
                for call in (lambda: law.step([0.0, 0.0], [0.0, 0.0, 0.0], 0.0, 1.0, 1e-3), law.reset,
                             lambda: law.state):
                    with pytest.raises(RuntimeError, match=r"(step|reset|state): this law is running a closed loop"):
                        call()
        finally:
            runner.join()
        if seen:
            break
    assert seen, "in 5 runs the closed loop always ended before this thread saw it running"
    assert not law._law.busy
    assert law.step([0.0, 0.0], [0.0, 0.0, 0.0], 0.0, 1.0, 1e-3).status == "ok"
