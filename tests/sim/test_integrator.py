"""The plant's step (sim/integrator.py): the compiled and the CasADi forms give the same
bits (both drive modes, and the compiled ``fmin``/``fmax`` on their corner cases), both are
RK4 of the derived dynamics, the cache, and the fallback without a compiler."""

from __future__ import annotations

import itertools
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import model
from model import NX, SWAY, Plant, PlantParams
from sim import SimSettings, Simulator, integrator
from sim.integrator import (
    CompileError,
    casadi_step,
    compiled_function,
    compiled_step,
    find_compiler,
)
from sim.speed_drive import drive_vector
from tests.model.rk4 import rk4_step

SUBSTEPS = 10
#: Each configuration's shipped plant (config/default.yaml, config/hanging.yaml) and a
#: third with other numbers: the parameters are inputs of one library per configuration.
PLANTS = [
    PlantParams(),
    PlantParams(m_e=10.0, m_s=5.0, l=1.0, configuration="hanging"),
    PlantParams(m_e=1.3, m_s=0.45, l=0.8, g=9.7, configuration="inverted"),
    PlantParams(m_e=3.0, m_s=0.7, l=0.3, g=9.81, configuration="hanging"),
]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """One cache for the module: a library per configuration, built once."""
    return tmp_path_factory.mktemp("cache")


def needs_compiler() -> tuple[str, ...]:
    compiler = find_compiler()
    if compiler is None:
        pytest.skip("no C compiler on this machine: only the CasADi form runs")
    return tuple(compiler)


def random_inputs(rng: np.random.Generator, p: PlantParams, dt: float):
    """A state with the pole up to 50° off vertical and moving, forces of tens of N."""
    x = np.zeros(NX)
    x[model.POS] = rng.uniform(-1, 1, 3)
    x[model.VEL] = rng.uniform(-2, 2, 3)
    angle, direction = rng.uniform(0, np.radians(50)), rng.uniform(0, 2 * np.pi)
    x[SWAY] = p.l * np.sin(angle) * np.array([np.cos(direction), np.sin(direction)])
    x[model.SWAY_RATE] = rng.uniform(-1, 1, 2)
    u = np.array([0.0, 0.0, p.total_mass * p.g]) + rng.uniform(-40, 40, 3)
    f_s = rng.uniform(-2, 2, 3)
    return x, u, f_s, np.array(p.as_vector()), np.array([dt])


def evaluate(function, args) -> np.ndarray:
    return np.array(function(*args)).reshape(-1)


@pytest.mark.parametrize("p", PLANTS, ids=lambda p: f"{p.configuration}-{p.m_e}")
def test_the_compiled_step_gives_the_bits_of_casadis(p, cache):
    """Same IEEE operations in the same order (no fused multiply-add): equal bits, which is
    stronger than the 1e-12 a run's reproducibility needs."""
    compiled = compiled_step(p.configuration, SUBSTEPS, needs_compiler(), cache)
    reference = casadi_step(p.configuration, SUBSTEPS)
    rng = np.random.default_rng(20)
    for _ in range(300):
        args = random_inputs(rng, p, rng.choice([0.001, 0.005, 0.02]))
        a, b = evaluate(compiled, args), evaluate(reference, args)
        assert np.all(np.isfinite(a))
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kind", ["inverted", "hanging"])
def test_the_compiled_speed_step_gives_the_bits_of_casadis(kind, cache):
    """Speed mode's step (the drives' clipped speed loops inside it), with setpoints that
    saturate the acceleration and the force limits and ones that do not."""
    p = PLANTS[0] if kind == "inverted" else PLANTS[1]
    compiled = compiled_step(kind, SUBSTEPS, needs_compiler(), cache, "speed")
    reference = casadi_step(kind, SUBSTEPS, "speed")
    drive = drive_vector(SimSettings().actuator)
    rng = np.random.default_rng(23)
    for _ in range(200):
        x, _, f_s, params, dt = random_inputs(rng, p, rng.choice([0.005, 0.02]))
        z = np.concatenate([x, np.zeros(3)])
        v_sp, noise = rng.uniform(-3, 3, 3) * rng.choice([0.01, 1.0]), rng.uniform(-1, 1, 3)
        args = (z, v_sp, noise, f_s, params, drive, dt)
        for a, b in zip(compiled(*args), reference(*args), strict=True):
            a, b = np.array(a).reshape(-1), np.array(b).reshape(-1)
            assert np.all(np.isfinite(a))
            np.testing.assert_array_equal(a, b)


def test_the_compiled_fmin_and_fmax_are_the_virtual_machines(cache):
    """The C's inline ``fmin``/``fmax`` (sim/integrator.py's prelude) against CasADi's
    virtual machine on NaNs, infinities and signed zeros, sign bits compared."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    function = ca.Function("minmax", [x, y], [ca.fmin(x, y), ca.fmax(x, y)])
    compiled = compiled_function(function, needs_compiler(), cache)
    special = [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan]
    for a, b in itertools.product(special, repeat=2):
        got = [float(v) for v in compiled(a, b)]
        want = [float(v) for v in function(a, b)]
        assert np.array(got).tobytes() == np.array(want).tobytes(), (a, b, got, want)


@pytest.mark.parametrize("p", PLANTS[:2], ids=lambda p: p.configuration)
def test_the_step_is_rk4_of_the_derived_dynamics(p):
    """Against RK4 written here with model.Plant's dynamics, substep by substep."""
    plant = Plant(p)
    rng = np.random.default_rng(21)
    step, _ = integrator.step_function(p.configuration, SUBSTEPS)
    for _ in range(20):
        x, u, f_s, params, dt = random_inputs(rng, p, 0.005)
        h, xi = dt[0] / SUBSTEPS, x.copy()
        for _ in range(SUBSTEPS):
            xi = rk4_step(lambda z: plant.dynamics(z, u, f_s), xi, h)  # noqa: B023
        np.testing.assert_allclose(evaluate(step, (x, u, f_s, params, dt)), xi, rtol=0, atol=1e-12)


def test_a_cached_library_is_loaded_without_a_compiler(tmp_path):
    compiler = needs_compiler()
    built = compiled_step("hanging", 3, compiler, tmp_path)
    (library,) = tmp_path.glob("*.so")
    stamp = library.stat().st_mtime_ns
    loaded = compiled_step("hanging", 3, ("false",), tmp_path)  # `false` compiles nothing
    assert library.stat().st_mtime_ns == stamp and list(tmp_path.iterdir()) == [library]
    args = random_inputs(np.random.default_rng(22), PLANTS[1], 0.02)
    np.testing.assert_array_equal(evaluate(loaded, args), evaluate(built, args))


def test_a_failing_compiler_raises_with_its_reason(tmp_path):
    with pytest.raises(CompileError, match="false"):
        compiled_step("inverted", 2, ("false",), tmp_path)
    assert not list(tmp_path.iterdir())  # no half-written library left behind


def test_without_a_compiler_the_simulator_steps_in_casadi_with_the_same_bits(monkeypatch, tmp_path):
    needs_compiler()
    p = PLANTS[0]
    x0 = np.zeros(NX)
    x0[SWAY] = p.l * np.sin(np.radians(5.0)), 0.0  # 5° off vertical, falling
    x0[model.VEL] = 0.2, -0.1, 0.0
    settings = SimSettings(initial_state=tuple(x0))
    compiled = Simulator(p, settings, 0.005)
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    assert find_compiler() is None
    fallback = Simulator(p, settings, 0.005)
    assert (compiled.integrator, fallback.integrator) == ("compiled", "casadi")
    u = [3.0, -2.0, p.total_mass * p.g]
    for _ in range(20):
        compiled.step(u)
        fallback.step(u)
    np.testing.assert_array_equal(compiled.state, fallback.state)
    assert compiled.fault is None and not np.array_equal(compiled.state, x0)


def test_a_broken_compiler_falls_back_with_a_warning(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "false")
    monkeypatch.setenv("ANTISWAY_CACHE", str(tmp_path))  # nothing cached there
    with pytest.warns(UserWarning, match="steps in CasADi instead"):
        function, backend = integrator.step_function("hanging", 4)
    assert backend == "casadi" and function.name() == "sim_step_hanging_4"
