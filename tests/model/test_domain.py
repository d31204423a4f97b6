"""Bad input to the model: a clear error naming what is wrong, never a NaN result."""

from __future__ import annotations

import numpy as np
import pytest

import model

PARAMS = model.PlantParams()
L = PARAMS.l


@pytest.fixture(scope="module", params=["inverted", "hanging"])
def plant(request):
    return model.Plant(model.PlantParams(configuration=request.param))


def state_with_offset(x_ab, y_ab):
    x = np.zeros(model.N_STATES)
    x[model.VEL] = 0.2, 0.0, 0.0
    x[model.SWAY] = x_ab, y_ab
    x[model.SWAY_RATE] = -0.1, 0.0
    return x


def q_with_offset(x_ab, y_ab):
    return np.array([0.0, 0.0, 0.0, x_ab, y_ab])


# Every public entry point of Plant, called with a state, or q, built from one sphere offset.
CALLS = {
    "dynamics": lambda p, o: p.dynamics(state_with_offset(*o), [0, 0, 10]),
    "energy": lambda p, o: p.energy(state_with_offset(*o)),
    "sphere_position": lambda p, o: p.sphere_position(state_with_offset(*o)),
    "sway_angle": lambda p, o: p.sway_angle(state_with_offset(*o)),
    "linearize": lambda p, o: p.linearize(state_with_offset(*o), [0, 0, 10]),
    "sphere_force_matrix": lambda p, o: p.sphere_force_matrix(state_with_offset(*o)),
    "discretize": lambda p, o: p.discretize(0.02, state_with_offset(*o)),
    "mass_matrix": lambda p, o: p.mass_matrix(q_with_offset(*o)),
    "bias": lambda p, o: p.bias(q_with_offset(*o), np.ones(5)),
}
# Offsets at the horizontal pole, beyond it, and on the boundary along a diagonal.
OUTSIDE = [(L, 0.0), (0.0, -L), (1.5 * L, 0.2), (L / np.sqrt(2), L / np.sqrt(2))]


@pytest.mark.parametrize("call", CALLS, ids=str)
@pytest.mark.parametrize("offset", OUTSIDE, ids=str)
def test_offset_at_or_beyond_the_pole_length_is_a_domain_error(plant, call, offset):
    with pytest.raises(model.DomainError, match=r"sqrt\(x_AB²\+y_AB²\) = .* pole length l = 0\.5"):
        CALLS[call](plant, offset)


@pytest.mark.parametrize("call", CALLS, ids=str)
def test_offset_just_inside_the_domain_gives_finite_results(plant, call):
    result = CALLS[call](plant, (0.999 * L, 0.0))
    for part in result if isinstance(result, tuple) else (result,):
        assert np.all(np.isfinite(part))


def test_domain_error_is_a_value_error():
    assert issubclass(model.DomainError, ValueError)


NON_FINITE = [np.nan, np.inf, -np.inf]
GOOD_X = state_with_offset(0.1, -0.05)
GOOD_Q = q_with_offset(0.1, -0.05)


def with_entry(v, i, value):
    v = np.array(v, dtype=float)
    v[i] = value
    return v


# name in the error message -> (call with the bad vector, a good vector of the right length)
VECTOR_ARGS = {
    "state": (lambda p, v: p.dynamics(v, [0, 0, 0]), GOOD_X),
    "u": (lambda p, v: p.dynamics(GOOD_X, v), np.zeros(3)),
    "f_sphere": (lambda p, v: p.dynamics(GOOD_X, [0, 0, 0], v), np.zeros(3)),
    "u_op": (lambda p, v: p.linearize(GOOD_X, v), np.zeros(3)),
    "q": (lambda p, v: p.mass_matrix(v), GOOD_Q),
    "qdot": (lambda p, v: p.bias(GOOD_Q, v), np.zeros(5)),
}


@pytest.mark.parametrize("name", VECTOR_ARGS)
@pytest.mark.parametrize("bad", NON_FINITE, ids=str)
def test_non_finite_input_is_a_value_error_naming_it(plant, name, bad):
    call, good = VECTOR_ARGS[name]
    for i in range(len(good)):
        with pytest.raises(ValueError, match=rf"^{name} has a non-finite entry") as info:
            call(plant, with_entry(good, i, bad))
        assert not isinstance(info.value, model.DomainError)


@pytest.mark.parametrize("name", VECTOR_ARGS)
def test_wrong_length_is_a_value_error_naming_it(plant, name):
    call, good = VECTOR_ARGS[name]
    n = len(good)
    for wrong in (good[:-1], np.append(good, 0.0), np.zeros((2, n)), []):
        with pytest.raises(ValueError, match=rf"^{name} must have {n} entries \(got \d+\)"):
            call(plant, wrong)


@pytest.mark.parametrize("method", ["energy", "sphere_position", "sway_angle"])
def test_state_checks_are_shared_by_every_state_method(plant, method):
    with pytest.raises(ValueError, match="state has a non-finite entry"):
        getattr(plant, method)(with_entry(GOOD_X, 9, np.nan))
    with pytest.raises(ValueError, match="state must have 10 entries"):
        getattr(plant, method)(GOOD_X[:9])


@pytest.mark.parametrize("dt", [0.0, -0.02, np.nan, np.inf, "0.02", None])
def test_discretize_rejects_a_bad_step(plant, dt):
    with pytest.raises(ValueError, match="dt must be a finite number of seconds > 0"):
        plant.discretize(dt)


@pytest.mark.parametrize("name", ["m_e", "m_s", "l", "g"])
@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf, "1.0"], ids=str)
def test_bad_parameters_are_rejected(name, bad):
    with pytest.raises(
        model.SettingsError, match=rf"^{name} = .*: must be a finite number > 0"
    ) as e:
        model.PlantParams(**{name: bad})
    assert e.value.field == name
    assert e.value.reason == "must be a finite number > 0"


@pytest.mark.parametrize("bad", ["Inverted", "upright", ""])
def test_unknown_configuration_is_rejected(bad):
    with pytest.raises(model.SettingsError, match=r"configuration = .*: must be 'inverted' or 'h"):
        model.PlantParams(configuration=bad)
    with pytest.raises(ValueError, match="configuration must be 'inverted' or 'hanging'"):
        model.casadi_functions(bad)
