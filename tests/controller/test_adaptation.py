"""The length estimate (controller/adaptation.py): it converges to the true length from
noise-free and from noisy samples, carries an honest uncertainty, is not fooled by a
steady push, and the controller applies it only once it is trusted."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from controller.adaptation import WINDOW_TIME_CONSTANTS, LengthEstimator
from model import PlantParams
from model.sensors import Sensors
from sim import SimSettings, Simulator, WindSettings

DT = 0.005


def _swing(
    conf: str,
    l_true: float,
    l_model: float,
    sensors: Sensors,
    seconds=2.0,
    wind=0.0,
    deferred=False,
    initial_sway=0.02,
    at_rest=False,
):
    """The estimate of a pole swung by a horizontal force (an open-loop chirp; the
    inverted one kept up by a PD on its sway), from the rig's samples; released from a
    sway offset ``initial_sway`` m, the estimator told the rig starts at rest or not."""
    truth = PlantParams(l=l_true, configuration=conf)
    settings = SimSettings(
        initial_state=(0, 0, 0, 0, 0, 0, initial_sway, 0.0, 0, 0),
        wind=WindSettings(force=(wind, 0.0, 0.0)),
        seed=4,
    )
    sim = Simulator(truth, settings, DT, sensors)
    est = LengthEstimator(PlantParams(l=l_model, configuration=conf), deferred=deferred)
    est.reset(at_rest=at_rest)
    for k in range(round(seconds / DT)):
        est.update(sim.measure())
        x = sim.state
        push = 3.0 * math.sin(7.0 * k * DT)
        hold = 60.0 * x[6] + 8.0 * x[8] if conf == "inverted" else 0.0
        sim.step([push + hold, 0.0, truth.total_mass * truth.g])
        assert sim.fault is None
    return est


@pytest.mark.parametrize(("conf", "l_true"), [("inverted", 0.35), ("hanging", 1.3)])
def test_from_noise_free_samples_it_finds_the_true_length(conf, l_true):
    est = _swing(conf, l_true, l_model=1.0 if conf == "hanging" else 0.5, sensors=Sensors())
    assert est.length == pytest.approx(l_true, rel=1e-3)
    assert est.std < 1e-3 * l_true


def test_from_noisy_late_samples_it_is_right_within_its_own_uncertainty():
    camera = Sensors(preset="crane_camera")
    est = _swing("hanging", 0.7, 1.0, camera, seconds=6.0)
    clean = _swing("hanging", 0.7, 1.0, Sensors(), seconds=6.0)
    assert abs(est.length - 0.7) < 3.0 * est.std  # honest: the truth within 3σ
    assert est.std > 10 * clean.std  # and it says the camera's noise costs precision
    assert est.std < 0.3 * 0.7  # yet six seconds of swinging say something


def test_a_steady_wind_leans_the_pole_but_does_not_read_as_a_length():
    est = _swing("hanging", 1.0, 1.0, Sensors(), wind=0.5)  # on 0.2 kg: a quarter of g
    assert est.length == pytest.approx(1.0, rel=1e-3)


def test_a_deferred_fit_waits_for_its_call_and_then_gives_the_same_estimate():
    """A realtime loop gathers the windows on its control thread and fits them off it."""
    at_once = _swing("inverted", 0.35, 0.5, Sensors())
    deferred = _swing("inverted", 0.35, 0.5, Sensors(), deferred=True)
    assert deferred.length is None and deferred.windows == 0
    deferred.fit_pending()
    assert deferred.windows == at_once.windows > 0
    # the same within the refit's tolerance (0.1 %): a deferred fit skips the growing
    # window's earlier refits, whose estimates the terms at the estimate start from
    assert deferred.length == pytest.approx(at_once.length, rel=1e-3)
    assert max(deferred.std, at_once.std) < 1e-3 * 0.35


def test_a_sway_sample_from_before_the_first_position_does_not_lose_the_first_window():
    """The controller's first step starts its filter and hands the length none of its
    samples; the camera's sample measured then arrives a period later, before any
    position: the window starts at the next one instead of being dropped whole."""
    truth = PlantParams(l=0.7, configuration="hanging")
    sim = Simulator(truth, SimSettings(seed=4), 0.02, Sensors(preset="crane_camera"))
    est = LengthEstimator(PlantParams(l=1.0, configuration="hanging"))
    window_s = WINDOW_TIME_CONSTANTS * math.sqrt(1.0 / truth.g)
    for k in range(round((window_s + 0.2) / 0.02)):  # one window, its latency, a margin
        samples = sim.measure()
        if k:
            est.update(samples)
        sim.step([3.0 * math.sin(7.0 * k * 0.02), 0.0, truth.total_mass * truth.g])
    assert est.windows == 1


def test_before_any_window_there_is_no_estimate():
    est = LengthEstimator(PlantParams(l=1.0, configuration="hanging"))
    assert est.length is None and est.std is None and est.information == 0.0


def test_the_controller_offers_only_a_trusted_estimate():
    from antisway.closed_loop import new_controller, run_loop
    from tests.helpers import config

    seen = []
    cfg = config("hanging.yaml", ["sim.plant.l=0.7"])  # the crane camera, 0.1° of noise
    ctl = new_controller(cfg)
    run_loop(cfg, [0.8, 0, 0], 3.0, controller=ctl, after_step=lambda k, t, c: seen.append(
        (c.length_estimate(), c.plant.l)))  # fmt: skip
    for estimate, model_l in seen:
        if model_l != cfg.plant.l:  # applied: it was trusted
            assert (
                estimate is not None and estimate[1] <= cfg.controller.plan.adapt_std * estimate[0]
            )
    # with a perfect sensor the same move's estimate is trusted and applied
    cfg = config("hanging.yaml", ["sim.plant.l=0.7", "sensors.preset=perfect"])
    ctl = new_controller(cfg)
    run_loop(cfg, [0.8, 0, 0], 3.0, controller=ctl)
    assert ctl.plant.l == pytest.approx(0.7, rel=0.01)
    np.testing.assert_allclose(ctl.length_estimate()[0], 0.7, rtol=1e-2)


def test_a_window_gives_its_estimate_while_it_grows():
    """The first move needs the length early: a window is fitted from half a time
    constant on and refitted as it grows, long before it closes."""
    seconds = 0.75 * WINDOW_TIME_CONSTANTS * math.sqrt(1.0 / 9.81)
    est = _swing("hanging", 1.3, 1.0, Sensors(preset="pivot_encoder"), seconds=seconds)
    assert est.windows == 0
    assert est.length == pytest.approx(1.3, rel=0.01)
    assert abs(est.length - 1.3) < 3.0 * est.std


def test_lost_sway_samples_close_a_window_and_the_fit_goes_on():
    """A tenth of the camera's samples lost: a gap of two or more closes the window
    before it (an integral across it would be coarse) instead of spoiling it whole."""
    from model.sensors import Channel

    camera = Sensors(preset="crane_camera", sway=Channel(dropout=0.1))
    est = _swing("hanging", 0.7, 1.0, camera, seconds=6.0)
    assert est.windows > 3
    assert abs(est.length - 0.7) < 3.0 * est.std < 0.1 * 0.7


def test_a_start_at_rest_gives_an_earlier_estimate_and_a_swinging_one_refutes_it():
    """At rest, the first window's sphere starts still and its first sway sample is the
    steady push's lean (a controller's first step assumes so): the estimate is sharper
    early. Told so of a pole released swinging, the data refute it and the estimate
    stays honest."""
    camera = Sensors(preset="crane_camera")
    free = _swing("hanging", 0.7, 1.0, camera, seconds=1.2, initial_sway=0.0)
    rest = _swing("hanging", 0.7, 1.0, camera, seconds=1.2, initial_sway=0.0, at_rest=True)
    assert rest.std < 0.5 * free.std
    assert abs(rest.length - 0.7) < 3.0 * rest.std < 0.05 * 0.7
    # taken at its word it read 0.80 ± 0.02 m here, 4.8 of its deviations off
    swinging = _swing("hanging", 0.7, 1.0, camera, seconds=1.5, initial_sway=0.05, at_rest=True)
    assert abs(swinging.length - 0.7) < 3.0 * swinging.std < 0.05 * 0.7


@pytest.mark.parametrize("preset", ["pivot_encoder", "perfect"])
def test_a_pole_held_still_says_nothing_of_its_length(preset):
    """A rig idling before its first move: the pivot encoder's steps dither the held pole
    by a step or two, an error that does not average out (fitted, it read 0.78 ± 0.11 m
    for 0.5 m); an exact sensor's still pole says nothing either, and its tight fit would
    deflate the residual variance the move's uncertainty is read from. Neither is
    fitted; the move then is."""
    from antisway.closed_loop import new_controller
    from tests.helpers import config

    cfg = config("default.yaml", [f"sensors.preset={preset}"])
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = new_controller(cfg)
    for _ in range(round(2.0 / cfg.controller.dt)):
        sim.step(ctl.step(sim.t, sim.measure()))
    assert ctl.length_estimate() is None
    ctl.set_target([0.3, 0.0, 0.0])
    for _ in range(round(2.0 / cfg.controller.dt)):
        sim.step(ctl.step(sim.t, sim.measure()))
    length, std = ctl.length_estimate()
    assert abs(length - 0.5) < max(3.0 * std, 1e-4) and abs(length - 0.5) < 0.005


@pytest.mark.parametrize("preset", ["perfect", "crane_camera"])
def test_a_rig_without_position_encoders_has_its_length_estimated_from_the_velocity(preset):
    """The drives' speed alone (no axis encoders): the fit takes its integral as the
    positions, and the crane's model comes to the true length."""
    from antisway.closed_loop import new_controller, run_loop
    from tests.helpers import config

    overrides = ["sim.plant.l=1.3", f"sensors.preset={preset}", "sensors.position.measured=false"]
    cfg = config("hanging.yaml", overrides)
    ctl = new_controller(cfg)
    run_loop(cfg, [0.6, 0, 0], 4.0, controller=ctl)
    assert ctl.plant.l == pytest.approx(1.3, rel=0.03)
    length, std = ctl.length_estimate()
    assert abs(length - 1.3) < 3.0 * std + 1e-3


def test_a_swing_far_past_the_sway_limit_after_a_dropped_window_gives_no_confident_length():
    """The inverted pole 30 % shorter than the model, pushed by 8 N until it swings to
    50°, its window dropped every 0.3 s (as pushes drop it): the windows after a drop
    took their terms (l/h, z̈_B) at the prior, and once read 0.126 ± 0.0007 m for
    0.35 m; windows past 30° are not fitted now, and no trusted estimate (std under 5 %)
    is more than a few of its deviations off."""
    truth = PlantParams(l=0.35, configuration="inverted")
    settings = SimSettings(initial_state=(0, 0, 0, 0, 0, 0, 0.02, 0, 0, 0), seed=4)
    sim = Simulator(truth, settings, DT, Sensors())
    est = LengthEstimator(PlantParams(l=0.5, configuration="inverted"))
    trusted = []
    for k in range(round(1.5 / DT)):
        if k % 60 == 30:
            est.reset()
        est.update(sim.measure())
        x = sim.state
        push = 8.0 * math.sin(7.0 * k * DT)
        sim.step([push + 60.0 * x[6] + 8.0 * x[8], 0.0, truth.total_mass * truth.g])
        if est.length is not None and est.std < 0.05 * est.length:
            trusted.append((est.length, est.std))
    assert trusted  # the early windows, before the swing grows, say something
    assert max(abs(length - 0.35) / std for length, std in trusted) < 5.0


@pytest.mark.parametrize("conf", ["inverted", "hanging"])
def test_the_information_only_grows_while_the_pole_swings(conf):
    """More samples say more: a window that closes is counted once (not again as the
    open window's until the next is fitted), so Σ Φ̃² never drops step to step."""
    truth = PlantParams(l=0.35 if conf == "inverted" else 1.3, configuration=conf)
    sim = Simulator(truth, SimSettings(initial_state=(0,) * 6 + (0.02, 0, 0, 0), seed=4),
                    DT, Sensors())  # fmt: skip
    est = LengthEstimator(PlantParams(l=0.5 if conf == "inverted" else 1.0, configuration=conf))
    seen = []
    for k in range(round(6.0 / DT)):
        est.update(sim.measure())
        seen.append(est.information)
        x = sim.state
        hold = 60.0 * x[6] + 8.0 * x[8] if conf == "inverted" else 0.0
        sim.step([3.0 * math.sin(7.0 * k * DT) + hold, 0.0, truth.total_mass * truth.g])
    assert est.windows >= 2
    drops = [(k, a, b) for k, (a, b) in enumerate(itertools.pairwise(seen)) if b < 0.99 * a]
    assert not drops
