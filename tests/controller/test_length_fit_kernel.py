"""The length fit's C kernel (controller/length_fit.c, controller/length_fit_kernel.py)
against the numpy code it replaces in controller/adaptation.py: the record's terms, the
simulated offsets and bases, the residual sums and the fits agree, on the windows of real
closed loops (both configurations, every sensor preset, windows at rest and free, with
kicks) and on random records; and without a C compiler the fit runs the numpy code.

The residual sums are the offsets' sum of squares less what the nuisances explain (as
numpy's ``_explained``), so either path knows them to rounding of that sum, not of the
residual: on a perfect sensor's window the residual is 1e-10 of it, and the numpy path
fed the kernel's simulation (the same to 1e-15) moves its estimate by 1e-5. The
tolerances below are of that rounding: 1e-9 relative, widened by the window's
conditioning (the residual's share of the sum of squares).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antisway.closed_loop import run_loop
from controller import adaptation, length_fit_kernel
from controller.adaptation import LengthEstimator, _Pendulum, _Record
from model import PlantParams, native
from tests.helpers import config

pytestmark = pytest.mark.skipif(
    length_fit_kernel.load() is None, reason="no C compiler: the kernel is not built"
)

#: The closed loops whose windows are compared: (config, overrides, target, seconds).
LOOPS = {
    "inverted perfect, kicked": (
        "default.yaml",
        ["sensors.preset=perfect", "sim.plant.l=0.6",
         "sim.impulses=[{t: 0.25, impulse: [0.01, 0.005, 0]}]"],
        (0.5, 0.0, 0.0),
        1.5,
    ),
    "inverted pivot encoder": (
        "default.yaml", ["sensors.preset=pivot_encoder", "sim.plant.l=0.35"], (0.5, 0, 0), 1.5
    ),
    "inverted camera, kicked": (
        "default.yaml",
        ["sensors.preset=crane_camera", "sim.plant.l=0.45",
         "sim.impulses=[{t: 0.3, impulse: [0.01, 0, 0]}]"],
        (0.5, 0.2, 0.0),
        2.0,
    ),
    "hanging camera": (
        "hanging.yaml", ["sensors.preset=crane_camera", "sim.plant.l=1.3"], (0.8, 0, 0), 3.0
    ),
    "hanging perfect": ("hanging.yaml", ["sensors.preset=perfect", "sim.plant.l=0.8"],
                        (0.8, 0.3, 0.0), 3.0),
    "hanging pivot encoder, kicked": (
        "hanging.yaml",
        ["sensors.preset=pivot_encoder",
         "sim.impulses=[{t: 0.4, impulse: [0.08, 0, 0]}, {t: 0.9, impulse: [0, 0.08, 0]}]"],
        (0.8, 0.0, 0.0),
        2.5,
    ),
}  # fmt: skip


def _fresh(record: _Record, pushes=None) -> _Record:
    """A copy of ``record`` with nothing worked out yet (and other pushes, if given)."""
    pushes = record.pushes if pushes is None else pushes
    return _Record(record.times, record.offsets, record.knots, record.positions, pushes)


@pytest.fixture(scope="module")
def windows():
    """Every fit of the loops: (loop, the estimator, the record, closed, at rest, the
    estimator's fit state before it), the estimator's state kept as it was then."""
    found, loop = [], [""]  # the fits, and the loop running
    fit = LengthEstimator._fit

    def keep(self, record, closed, at_rest):
        state = (self._open_own, self._open, self._closed)
        found.append((loop[0], self, _fresh(record), closed, at_rest, state))
        fit(self, record, closed, at_rest)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(LengthEstimator, "_fit", keep)
        for name, (conf, overrides, target, seconds) in LOOPS.items():
            loop[0] = name
            run_loop(config(conf, overrides), target, seconds)
    return found


def test_the_loops_give_windows_at_rest_and_free_with_kicks(windows):
    assert {loop for loop, *_ in windows} == set(LOOPS)
    assert {at_rest for *_, at_rest, _ in windows} == {True, False}
    assert any(record.pushes.size for _, _, record, *_ in windows)


def _params(estimator: LengthEstimator) -> PlantParams:
    return estimator._pendulum._params


def _pendulums(estimator: LengthEstimator) -> tuple[_Pendulum, _Pendulum]:
    params = _params(estimator)
    return _Pendulum(params, "numpy"), _Pendulum(params, "compiled")


def _agree_terms(record: _Record, pendulum: _Pendulum):
    """The kernel's terms are _Record.terms' (the rates to rounding of the differences
    they are read from)."""
    terms = _fresh(record).terms(pendulum.smoothing_s)
    kernel = pendulum.kernel_record(_fresh(record)).terms()
    step = float(np.min(terms.h))
    r2 = float(np.max(np.sum(record.offsets**2, axis=1)))
    z = float(np.max(np.abs(record.positions[:, 2])))
    rounding = {"r2_dot": r2 / step, "r2_ddot": r2 / step**2, "lift": z / step**2}
    for name, value in kernel.items():
        expected = np.asarray(getattr(terms, name)).reshape(value.shape)
        scale = max(float(np.max(np.abs(expected), initial=0.0)), rounding.get(name, 0.0))
        assert np.max(np.abs(value - expected), initial=0.0) <= 1e-12 * scale, name


def _agree_simulation(record: _Record, numpy_pendulum, kernel_pendulum, lengths):
    """Forced offsets and bases agree to 1e-10 of each column's largest."""
    expected = numpy_pendulum.simulate(lengths, _fresh(record))
    got = kernel_pendulum.kernel.simulate(
        kernel_pendulum.kernel_record(_fresh(record)), lengths, *kernel_pendulum.constants
    )
    for e, g in zip(expected, got, strict=True):
        assert g.shape == e.shape
        scale = np.maximum(np.max(np.abs(e), axis=0), 1e-300)
        assert np.all(np.abs(g - e) <= 1e-10 * scale)


def _sums_of_squares(record, pendulum, lengths) -> np.ndarray:
    """The offsets' sum of squares (n_l,) m² left by the forced motion: what the residual
    sums are taken from."""
    forced, _ = pendulum.simulate(lengths, _fresh(record))
    y = record.offsets[:, None, :] - forced
    return np.einsum("sla,sla->l", y, y)


def _residual_sums(estimator, pendulum, record, grid, starts):
    estimator._pendulum = pendulum
    return np.array(estimator._residuals(record, grid, starts))


def _agree_residuals(estimator, record, grid) -> float:
    """The residual sums (both starts) agree to 1e-9 relative or 1e-10 of the sum of
    squares they are taken from; returns the window's conditioning (its least residual
    over that sum)."""
    numpy_pendulum, kernel_pendulum = _pendulums(estimator)
    saved = estimator._pendulum
    try:
        starts = (True, False)
        expected = _residual_sums(estimator, numpy_pendulum, _fresh(record), grid, starts)
        got = _residual_sums(estimator, kernel_pendulum, _fresh(record), grid, starts)
    finally:
        estimator._pendulum = saved
    total = _sums_of_squares(record, numpy_pendulum, np.exp(grid))
    assert got.shape == expected.shape
    assert np.all(np.abs(got - expected) <= 1e-9 * expected + 1e-10 * total)
    return float(np.min(expected / total))


def test_the_kernel_works_out_the_records_terms_and_simulates_as_numpy(windows):
    for _, estimator, record, *_ in windows:
        numpy_pendulum, kernel_pendulum = _pendulums(estimator)
        _agree_terms(record, kernel_pendulum)
        lengths = np.exp(estimator._coarse)
        _agree_simulation(record, numpy_pendulum, kernel_pendulum, lengths)


def test_the_kernel_gives_numpys_residual_sums_with_and_without_kicks(windows):
    for _, estimator, record, *_ in windows:
        _agree_residuals(estimator, record, estimator._coarse)
        # kicks at the window's samples (one a repeat, one past its end)
        times = record.times
        pushes = [times[len(times) // 3], times[len(times) // 3], times[-1] + 1.0]
        _agree_residuals(estimator, _fresh(record, pushes), estimator._coarse)


def _fitted(estimator, pendulum, record, closed, at_rest, state):
    """The estimator's fit state after fitting ``record`` from ``state`` with
    ``pendulum``."""
    estimator._pendulum = pendulum
    estimator._open_own, estimator._open, estimator._closed = state
    estimator._summary = (None, None, None)
    estimator._fit(_fresh(record), closed, at_rest)
    return estimator._open_own, estimator._open, estimator._closed


def test_the_kernel_gives_numpys_fit_on_every_window(windows):
    """The same decisions (a fit or none), and the same estimate and information to
    1e-9, widened for a window whose residual is a small share of its sum of squares
    (the rounding of that sum, in either path: see the module docstring)."""
    for loop, estimator, record, closed, at_rest, state in windows:
        saved = estimator._pendulum
        numpy_pendulum, kernel_pendulum = _pendulums(estimator)
        try:
            expected = _fitted(estimator, numpy_pendulum, record, closed, at_rest, state)
            got = _fitted(estimator, kernel_pendulum, record, closed, at_rest, state)
        finally:
            estimator._pendulum = saved
            estimator._open_own, estimator._open, estimator._closed = state
        conditioning = _agree_residuals(estimator, record, estimator._coarse)
        tolerance = 1e-9 + 1e-11 / conditioning
        for e, g in zip(expected, got, strict=True):
            assert (e is None) == (g is None), loop
            if e is not None:
                assert g == pytest.approx(e, rel=tolerance, abs=1e-300), loop


def test_a_closed_loop_applies_the_same_forces_with_the_kernel_as_with_numpy(monkeypatch):
    cfg = config("hanging.yaml", ["sensors.preset=crane_camera", "sim.plant.l=1.3"])
    forces = {}
    for backend in ("numpy", "compiled"):
        monkeypatch.setattr(adaptation, "FIT_BACKEND", backend)
        forces[backend] = run_loop(cfg, (0.8, 0.0, 0.0), 3.0).u
    np.testing.assert_allclose(forces["compiled"], forces["numpy"], rtol=0, atol=1e-6)


@st.composite
def _records(draw):
    """A random window: a prior length and configuration, knots spanning up to four sway
    time constants at an uneven spacing, a smooth path, sway samples between the knots
    (some lost, some between knots), pushes within it, and lengths about the prior."""
    configuration = draw(st.sampled_from(["inverted", "hanging"]))
    prior = draw(st.floats(0.3, 1.5))
    params = PlantParams(l=prior, configuration=configuration)
    n_k = draw(st.integers(3, 80))
    span = draw(st.floats(0.2, 4.0)) * math.sqrt(prior / params.g)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    spacing = rng.uniform(0.5, 1.5, n_k - 1)
    knots = 1.0 + np.concatenate([[0.0], np.cumsum(spacing)]) * span / spacing.sum()
    accelerations = rng.normal(0.0, 2.0, (n_k, 3))
    positions = np.cumsum(np.cumsum(accelerations, axis=0), axis=0) * (span / n_k) ** 2
    n_s = draw(st.integers(2, 2 * n_k))
    times = np.sort(rng.uniform(knots[0], knots[-1], n_s))
    if draw(st.booleans()):  # on the knots
        times = np.sort(rng.choice(knots, min(n_s, n_k), replace=False))
    swing = draw(st.floats(1e-4, 0.2)) * prior
    phase = rng.uniform(0, 2 * math.pi, 2)
    rate = math.sqrt(params.g / prior)
    offsets = swing * np.sin(rate * times[:, None] + phase) + rng.normal(
        0.0, draw(st.sampled_from([0.0, 1e-4, 1e-2])) * swing, (times.size, 2)
    )
    pushes = rng.uniform(knots[0], knots[-1] + 0.01, draw(st.integers(0, 4)))
    lengths = prior * np.exp(rng.uniform(math.log(0.45), math.log(2.2), draw(st.integers(1, 41))))
    return params, _Record(times, offsets, knots, positions, pushes), lengths


@settings(max_examples=80, deadline=None)
@given(_records(), st.sampled_from([(True,), (False,), (True, False)]))
def test_on_random_records_the_kernel_and_numpy_agree(case, starts):
    params, record, lengths = case
    estimator = LengthEstimator(params)
    numpy_pendulum, kernel_pendulum = _pendulums(estimator)
    _agree_terms(record, kernel_pendulum)
    _agree_simulation(record, numpy_pendulum, kernel_pendulum, lengths)
    grid = np.log(lengths)
    expected = _residual_sums(estimator, numpy_pendulum, _fresh(record), grid, starts)
    got = _residual_sums(estimator, kernel_pendulum, _fresh(record), grid, starts)
    total = _sums_of_squares(record, numpy_pendulum, lengths)
    assert np.all(np.abs(got - expected) <= 1e-9 * expected + 1e-10 * total)
    for at_rest in set(starts):  # the correlation's widening, of residuals not rounding
        x = float(grid[0])
        estimator._pendulum = numpy_pendulum
        power, _ = estimator._correlation_sums_numpy(_fresh(record), x, at_rest)
        if power < 1e-8 * total[0]:
            continue
        e = estimator._correlation(_fresh(record), x, at_rest)
        estimator._pendulum = kernel_pendulum
        g = estimator._correlation(_fresh(record), x, at_rest)
        assert g == pytest.approx(e, rel=1e-6, abs=1e-9)


@settings(max_examples=80, deadline=None)
@given(
    st.floats(-2.0, 2.0),
    st.floats(1e-3, 1.0),
    st.integers(3, 41),
    st.floats(1e-2, 1e6),
    st.integers(0, 2**32 - 1),
)
def test_the_kernels_parabola_is_polyfits(centre, width, n, curvature, seed):
    """The fit's parabola through a grid's costs (adaptation._parabola): the same
    quadratic as numpy's polyfit, to rounding of the costs it is read from."""
    kernel = length_fit_kernel.load()
    rng = np.random.default_rng(seed)
    x = centre + np.linspace(-width, width, n)
    cost = curvature * (x - centre - rng.uniform(-width, width)) ** 2 + rng.uniform(0, 100)
    cost = cost + rng.normal(0.0, 1e-3 * curvature * width**2 + 1e-9, n)
    shifted = x - x.mean()
    expected = np.polyfit(shifted, cost, 2)[:2]
    got = kernel.quadratic(shifted, cost)
    scale = np.array([curvature, curvature * width]) + np.max(np.abs(cost)) / [width**2, width]
    assert np.all(np.abs(np.array(got) - expected) <= 1e-12 * scale)


def _fit_of(params, record, at_rest):
    estimator = LengthEstimator(params)
    estimator._fit(_fresh(record), closed=True, at_rest=at_rest)
    return estimator._closed, estimator._pendulum.kernel


@pytest.mark.parametrize("missing", ["no compiler found", "CC not on PATH"])
def test_without_a_c_compiler_the_fit_runs_numpy_with_the_same_results(
    windows, monkeypatch, missing
):
    _, estimator, record, _, at_rest, _ = next(w for w in windows if w[0] == "hanging camera")
    params = _params(estimator)
    compiled, kernel = _fit_of(params, record, at_rest)
    assert kernel is not None
    monkeypatch.setattr(adaptation, "FIT_BACKEND", "numpy")
    reference, none = _fit_of(params, record, at_rest)
    assert none is None
    monkeypatch.setattr(adaptation, "FIT_BACKEND", "compiled")
    if missing == "no compiler found":
        monkeypatch.setattr(native, "find_compiler", lambda: None)
    else:
        monkeypatch.setenv("CC", "antisway-no-such-compiler")
    assert length_fit_kernel.load() is None
    fallback, none = _fit_of(params, record, at_rest)
    assert none is None
    assert fallback == reference  # the numpy code itself
    assert compiled == pytest.approx(reference, rel=1e-9)


def test_a_failed_build_warns_and_falls_back_to_numpy(monkeypatch, tmp_path):
    monkeypatch.setenv("ANTISWAY_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a compiler that fails
    with pytest.warns(UserWarning, match="length fit runs in numpy"):
        assert length_fit_kernel.load() is None
    assert _Pendulum(PlantParams()).kernel is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # reported once per process
        assert length_fit_kernel.load() is None


def test_the_cached_library_is_named_by_its_source(tmp_path):
    source = length_fit_kernel.SOURCE.read_text(encoding="utf-8")
    path = native.library_path(tmp_path, "length_fit", source)
    assert path.parent == tmp_path and path.name.startswith("length_fit-")
    assert native.library_path(tmp_path, "length_fit", source + "\n") != path


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="unknown fit backend"):
        _Pendulum(PlantParams(), "fortran")
