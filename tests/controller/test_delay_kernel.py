"""The delay identification's C kernel (controller/delay.c, controller/delay_kernel.py)
against the numpy code it stands in for (controller/delay.py's DelayIdentifier): fed the
same velocities, estimates and forces (with unmeasured periods, skipped ones and told
delays between), both name the same delay at every period and keep the same
correlations to rounding; a copy goes on as the original; and without a C compiler the
loop runs the numpy code. (Closed loops: tests/controller/test_lean_step.py.)
"""

from __future__ import annotations

import collections
import copy
import functools
import pickle
import warnings

import numpy as np
import pytest

from controller import AntiSwayController, delay_kernel
from controller.command_delay import CommandDelay
from controller.delay import DelayIdentifier
from controller.delay_kernel import CompiledIdentifier
from model import VEL, native
from tests.helpers import config

pytestmark = pytest.mark.skipif(
    delay_kernel.load() is None, reason="no C compiler: the kernel is not built"
)

#: The largest delay considered, control periods (the default 0.1 s at 5 ms), and one
#: beyond the buffers' spare rows (delay.SPARE_ROWS: their moves back overlap).
MAX_STEPS = 20
LONGEST = 100


@functools.cache
def _matrices() -> tuple[np.ndarray, np.ndarray, float]:
    """The default rig's A (10, 10), B (10, 3) and dt s."""
    cfg = config("default.yaml")
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    return (*ctl.estimator.plant_matrices(), cfg.controller.dt)


def _feed(identifiers, delay_steps: int, periods: int, seed: int, events: bool, longest=MAX_STEPS):
    """Feed ``identifiers`` the same periods of a plant whose velocity answers the force
    sent ``delay_steps`` periods before (and the estimate's pull, and noise); with
    ``events``, some periods unmeasured, some skipped, a delay told now and then (up to
    ``longest``). Returns the delays each named, per period (periods, len(identifiers))."""
    A, B, _ = _matrices()
    rng = np.random.default_rng(seed)
    sent = collections.deque([np.zeros(3) for _ in range(longest + 80)], maxlen=longest + 80)
    v = np.zeros(3)
    named = []
    for _ in range(periods):
        x_hat = rng.normal(0.0, 0.01, 10)
        x_hat[VEL] = v
        if events and rng.random() < 0.02:
            for identifier in identifiers:
                identifier.skipped()
            sent.appendleft(sent[0].copy())
        if events and rng.random() < 0.01:
            told = int(rng.integers(0, longest + 1))
            for identifier in identifiers:
                identifier.steps = told
        measured = not (events and rng.random() < 0.03)
        velocity = tuple(v.tolist()) if measured else None
        named.append([i.update(velocity, x_hat, sent) for i in identifiers])
        sent.appendleft(rng.normal(0.0, 5.0, 3) if rng.random() < 0.3 else sent[0].copy())
        v = v + ((A - np.eye(10)) @ x_hat)[VEL] + B[VEL] @ sent[delay_steps]
        v += rng.normal(0.0, 1e-4, 3)
    return np.array(named)


@pytest.mark.parametrize("longest", [MAX_STEPS, LONGEST])
@pytest.mark.parametrize("events", [False, True], ids=["steady", "with events"])
@pytest.mark.parametrize("delay_steps", [0, 3, 11])
def test_the_kernel_names_numpys_delays_with_its_correlations(delay_steps, events, longest):
    A, B, dt = _matrices()
    numpy_one = DelayIdentifier(A, B, dt, longest, 0)
    compiled = CompiledIdentifier(delay_kernel.load(), A, B, dt, longest, 0)
    named = _feed([numpy_one, compiled], delay_steps, 1500, delay_steps, events, longest)
    np.testing.assert_array_equal(named[:, 1], named[:, 0])
    assert named[-1, 0] == delay_steps  # found (the told ones are overruled)
    np.testing.assert_allclose(compiled.correlations, numpy_one.correlations, rtol=0, atol=1e-12)


def test_a_copy_of_the_kernels_identifier_goes_on_as_the_original():
    A, B, dt = _matrices()
    original = CompiledIdentifier(delay_kernel.load(), A, B, dt, MAX_STEPS, 0)
    _feed([original], 4, 300, 1, events=True)
    copies = [copy.deepcopy(original), pickle.loads(pickle.dumps(original))]
    named = _feed([original, *copies], 4, 300, 2, events=True)
    for i in (1, 2):
        np.testing.assert_array_equal(named[:, i], named[:, 0])
        np.testing.assert_array_equal(copies[i - 1].correlations, original.correlations)


def _identifier_of_the_default_rig():
    cfg = config("default.yaml")
    A, B, _ = _matrices()
    return CommandDelay(cfg.controller, cfg.sensors.measured(), A, B, np.zeros(3))._identifier


@pytest.mark.parametrize("missing", ["no compiler found", "CC not on PATH"])
def test_without_a_c_compiler_the_loop_identifies_in_numpy(monkeypatch, missing):
    assert isinstance(_identifier_of_the_default_rig(), CompiledIdentifier)
    if missing == "no compiler found":
        monkeypatch.setattr(native, "find_compiler", lambda: None)
    else:
        monkeypatch.setenv("CC", "antisway-no-such-compiler")
    assert delay_kernel.load() is None
    assert type(_identifier_of_the_default_rig()) is DelayIdentifier


def test_a_failed_build_warns_and_falls_back_to_numpy(monkeypatch, tmp_path):
    _matrices()  # (a controller, built before: its length fit builds its own kernel)
    monkeypatch.setenv("ANTISWAY_CACHE", str(tmp_path))  # nothing built there
    monkeypatch.setenv("CC", "false")  # a compiler that fails
    with pytest.warns(UserWarning, match="identification runs in numpy"):
        assert delay_kernel.load() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # reported once per process
        assert type(_identifier_of_the_default_rig()) is DelayIdentifier
