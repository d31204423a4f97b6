"""The length estimate (controller/adaptation.py): it converges to the true length from
noise-free and from noisy samples, near the Cramér–Rao bound of a noisy record, carries
an honest uncertainty (a large one where the record says nothing), is not fooled by a
steady push nor dropped by a kick, and the controller applies it only once it is
trusted."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import AntiSwayController, adaptation
from controller.adaptation import WINDOW_TIME_CONSTANTS, LengthEstimator
from model import PlantParams
from model.sensors import Sensors
from sim import SimSettings, Simulator, WindSettings
from tests.helpers import config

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
    phase=0.0,
    first_frame_s=0.0,
):
    """The estimate of a pole swung by a horizontal force (3 N, 7 rad/s, from ``phase``
    rad; the inverted one kept up by a PD on its sway), from the rig's samples (the sway's
    from ``first_frame_s`` s on); released from a sway offset ``initial_sway`` m, the
    estimator told the rig starts at rest or not."""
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
        est.update([s for s in sim.measure() if s.channel != "sway" or s.t >= first_frame_s])
        x = sim.state
        push = 3.0 * math.sin(7.0 * k * DT + phase)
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
    """A quarter of g on the sphere leans it 14° and it swings to 27° about that: the
    push is a nuisance of the fit, and what is left (0.1 %) is the sway's third order."""
    est = _swing("hanging", 1.0, 1.0, Sensors(), wind=0.5)  # on 0.2 kg: a quarter of g
    assert est.length == pytest.approx(1.0, rel=2e-3)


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


def test_lost_sway_samples_cost_only_their_share():
    """A tenth of the camera's samples lost: the pendulum is simulated on the positions'
    times, so a gap in the sway's says nothing there and spoils nothing else."""
    from model.sensors import Channel

    camera = Sensors(preset="crane_camera", sway=Channel(dropout=0.1))
    est = _swing("hanging", 0.7, 1.0, camera, seconds=6.0)
    full = _swing("hanging", 0.7, 1.0, Sensors(preset="crane_camera"), seconds=6.0)
    assert est.windows == full.windows > 3
    assert abs(est.length - 0.7) < 3.0 * est.std < 0.1 * 0.7
    assert est.std < 1.3 * full.std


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


@pytest.mark.parametrize(
    ("conf", "l_true", "l_model"),
    [("inverted", 0.5, 0.5), ("inverted", 0.35, 0.5), ("hanging", 0.7, 1.0)],
)
def test_a_start_at_rest_holds_from_the_rest_not_from_the_first_frame(conf, l_true, l_model):
    """Pushed from the first instant and seen by a camera whose first frame comes 40 ms
    later, the pendulum of a window at rest starts still at the rest, not at that frame
    (started there, while the pole had been falling for 40 ms, the inverted pole read
    0.453 ± 0.2 % for 0.5 m, 47 of its deviations off)."""
    camera = Sensors(preset="crane_camera")
    est = _swing(
        conf,
        l_true,
        l_model,
        camera,
        1.0,
        initial_sway=0.0,
        at_rest=True,
        phase=0.5 * math.pi,
        first_frame_s=0.04,
    )
    assert abs(est.length - l_true) < 3.0 * est.std < 0.05 * l_true


@settings(max_examples=12, deadline=None)
@given(
    first_frame_s=st.floats(0.0, 0.08),
    phase=st.floats(0.0, 2.0 * math.pi),
    l_true=st.floats(0.35, 0.65),
)
def test_whenever_the_camera_s_first_frame_comes_a_rest_start_reads_the_length_honestly(
    first_frame_s, phase, l_true
):
    """The inverted pole pushed from rest at any phase, its camera's first frame up to two
    frames late: the estimate holds the truth within three of its deviations."""
    camera = Sensors(preset="crane_camera")
    est = _swing(
        "inverted", l_true, 0.5, camera, 1.0, initial_sway=0.0, at_rest=True, phase=phase,
        first_frame_s=first_frame_s,
    )  # fmt: skip
    assert est.length is not None
    assert abs(est.length - l_true) < 3.0 * est.std, (est.length, est.std)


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
def test_the_information_grows_and_each_window_counts_once(conf, monkeypatch):
    """More samples say more: over six seconds of swinging the information grows many
    times over, and never drops by much (between two refits of a window it may dip: the
    residuals say more of the noise as well). A window that closes hands its
    information from the open fit to the closed ones, counted once: the same as a
    deferred twin's, which fits each window once, at the end. (With no estimate ever
    precise enough to stop fitting: ``PRECISE`` 0.)"""
    monkeypatch.setattr(adaptation, "PRECISE", 0.0)
    truth = PlantParams(l=0.35 if conf == "inverted" else 1.3, configuration=conf)
    model = PlantParams(l=0.5 if conf == "inverted" else 1.0, configuration=conf)
    sim = Simulator(truth, SimSettings(initial_state=(0,) * 6 + (0.02, 0, 0, 0), seed=4),
                    DT, Sensors())  # fmt: skip
    est, twin = LengthEstimator(model), LengthEstimator(model, deferred=True)
    seen = []
    for k in range(round(6.0 / DT)):
        samples = sim.measure()
        est.update(samples)
        twin.update(samples)
        seen.append(est.information)
        x = sim.state
        hold = 60.0 * x[6] + 8.0 * x[8] if conf == "inverted" else 0.0
        sim.step([3.0 * math.sin(7.0 * k * DT) + hold, 0.0, truth.total_mass * truth.g])
    assert est.windows >= 2
    first = next(i for i in seen if i > 0.0)
    assert seen[-1] > 10.0 * first
    assert all(b >= 0.7 * a for a, b in itertools.pairwise(seen))
    twin.fit_pending()
    assert twin.windows == est.windows
    assert twin.information == pytest.approx(est.information, rel=0.05)


def _record(l_true: float, seconds: float):
    """A crane's move from rest, exact: the trolley's positions every 20 ms and the sway
    offsets every 40 ms (the camera's rate), as (t, position (3,)) and (t, offset (2,))."""
    truth = PlantParams(l=l_true, configuration="hanging")
    sim = Simulator(truth, SimSettings(seed=4), 0.02, Sensors())
    positions, offsets = [], []
    for k in range(round(seconds / 0.02) + 1):
        x = sim.state
        positions.append((sim.t, tuple(x[0:3])))
        if k % 2 == 0:
            offsets.append((sim.t, tuple(x[6:8])))
        push = 4.0 if sim.t < 0.3 else -4.0 if sim.t < 0.6 else 0.0
        sim.step([push, 0.5 * push, truth.total_mass * truth.g])
    return positions, offsets


def _cramer_rao(positions, offsets, l_true: float, sigma: float) -> float:
    """The Cramér–Rao bound of ln l for offsets of white noise σ m, a steady push per
    axis unknown (the fit's nuisances at rest): the linear pendulum
    ÿ = −(g/l)(y − p(t)) + f from its lean at rest, driven by the trolley's positions
    (straight between them), integrated by scipy (not the fit's own simulation)."""
    from scipy.integrate import solve_ivp

    tp = np.array([t for t, _ in positions])
    p = np.array([v for _, v in positions])
    ts = np.array([t for t, _ in offsets])

    def offsets_at(length, push, axis):
        def rate(t, z):
            return [z[1], -9.81 / length * (z[0] - np.interp(t, tp, p[:, axis])) + push]

        start = [p[0, axis] + push * length / 9.81, 0.0]
        y = solve_ivp(rate, (0.0, ts[-1]), start, t_eval=ts, max_step=0.002, rtol=1e-10,
                      atol=1e-12).y[0]  # fmt: skip
        return y - np.interp(ts, tp, p[:, axis])

    information = 0.0
    for axis in range(2):
        eps = 1e-3
        up, down = (
            offsets_at(l_true * (1 + eps), 0.0, axis),
            offsets_at(l_true * (1 - eps), 0.0, axis),
        )
        length = (up - down) / (2 * eps)  # ∂o/∂ln l
        push = (offsets_at(l_true, 0.01, axis) - offsets_at(l_true, 0.0, axis)) / 0.01  # ∂o/∂f
        information += length @ length - (length @ push) ** 2 / (push @ push)
    return sigma / math.sqrt(information)


def test_a_noisy_record_reads_the_length_near_the_cramer_rao_bound_and_says_so():
    """The camera's 0.1° of noise on a second of a crane's move from rest: over many
    draws of the noise the estimate's spread is within 30 % of the Cramér–Rao bound of
    the samples (no unbiased estimate does better), its bias a small share of it, and
    the deviation it reports is the spread it has."""
    from model.sensors import Sample

    l_true, seconds = 0.7, 1.0
    positions, offsets = _record(l_true, seconds)
    sigma = l_true * math.radians(0.1)
    bound = _cramer_rao(positions, offsets, l_true, sigma)
    rng = np.random.default_rng(7)
    errors, stds = [], []
    for _ in range(40):
        est = LengthEstimator(PlantParams(l=1.0, configuration="hanging"), math.radians(0.1))
        est.reset(at_rest=True)
        sway = iter(offsets)
        for t, p in positions:
            samples = [Sample("position", t, p)]
            if abs(t - offsets[0][0]) < 1e-9 or (len(offsets) and round(t / 0.02) % 2 == 0):
                o_t, o = next(sway)
                samples.append(Sample("sway", o_t, tuple(np.add(o, rng.normal(0.0, sigma, 2)))))
            est.update(samples)
        errors.append(math.log(est.length / l_true))
        stds.append(est.std / est.length)
    errors = np.array(errors)
    spread = float(np.sqrt(np.mean(errors**2)))
    assert bound < spread < 1.3 * bound, (spread, bound)
    assert abs(errors.mean()) < 0.5 * bound
    assert 0.7 * spread < float(np.median(stds)) < 1.5 * spread, (np.median(stds), spread)


def test_a_record_without_a_move_has_a_wide_deviation_or_no_estimate():
    """The crane at rest, its camera's noise not told (so the fit takes the noise for
    sway): the record holds nothing of the length, and the fit says so."""
    truth = PlantParams(l=1.0, configuration="hanging")
    sim = Simulator(truth, SimSettings(seed=4), 0.02, Sensors(preset="crane_camera"))
    est = LengthEstimator(truth)  # told no noise: the still pole's samples are fitted
    est.reset(at_rest=True)
    seen = []
    for _ in range(round(4.0 / 0.02)):
        est.update(sim.measure())
        sim.step([0.0, 0.0, truth.total_mass * truth.g])
        seen.append((est.length, est.std))
    assert any(length is not None for length, _ in seen)  # it was fitted
    for length, std in seen:
        assert length is None or std > 0.5 * length


def test_a_kick_on_the_sphere_is_a_nuisance_not_a_lost_window():
    """A push on the sphere mid-move (an impulse the state estimate sees as a jump): the
    window takes the sphere's velocity change there as a nuisance and keeps its start at
    rest; the estimate is right, and sharper than with the window dropped at the push
    (if less so than without the push, whose size and time the fit does not know)."""
    from sim.settings import Impulse

    def run(kick: str):
        truth = PlantParams(l=0.7, configuration="hanging")
        impulses = () if kick == "none" else (Impulse(0.5, (0.05, 0.0, 0.0)),)
        sim = Simulator(truth, SimSettings(seed=4, impulses=impulses), 0.02,
                        Sensors(preset="crane_camera"))  # fmt: skip
        est = LengthEstimator(PlantParams(l=1.0, configuration="hanging"), math.radians(0.1))
        est.reset(at_rest=True)
        for _ in range(round(1.2 / 0.02)):
            if abs(sim.t - 0.56) < 1e-9:  # the camera's sample of 0.52 s shows it
                est.push(0.52) if kick == "push" else est.reset() if kick == "reset" else None
            est.update(sim.measure())
            push = 4.0 if sim.t < 0.3 else -4.0 if sim.t < 0.6 else 0.0
            sim.step([push, 0.0, truth.total_mass * truth.g])
        return est

    kicked, dropped, calm = run("push"), run("reset"), run("none")
    assert abs(kicked.length - 0.7) < 3.0 * kicked.std
    assert kicked.std < 0.5 * dropped.std
    assert calm.std < kicked.std < 3.0 * calm.std


def test_a_much_surer_estimate_retunes_the_model_it_had_offered_by_less_than_the_threshold():
    """The first trusted estimate is applied early and a little off; once the estimate is
    three times surer and says the model in use is off by more than three of its
    deviations, it is offered again though the change is under plan.adapt_threshold
    (1 %). A model it did not offer keeps the threshold."""
    from controller.length_model import SHARPER, LengthModel
    from controller.settings import PlanSettings

    class Fit:  # the estimator's answer, set by hand
        length, std = 0.36, 0.01

        def fit_pending(self):
            pass

        def length_and_std(self):
            return self.length, self.std

    plant, plan = PlantParams(l=0.5), PlanSettings()
    lengths = LengthModel(plant, Sensors().channel("sway"), deferred=False)
    lengths._estimator = Fit()
    first = lengths.offer(plant, plan)
    assert first.l == 0.36
    Fit.length, Fit.std = 0.3585, 0.0004  # 0.4 % off, 25× surer, 3.75 deviations
    second = lengths.offer(first, plan)
    assert second.l == 0.3585
    Fit.length, Fit.std = 0.3575, 0.0004 / SHARPER * 2.0  # 3.75 deviations, not 3× surer
    assert lengths.offer(second, plan) is None
    assert lengths.offer(PlantParams(l=0.3565), plan) is None  # not its own: 1 % holds


def test_at_rest_a_refuted_model_is_replaced_one_deviation_off():
    """The crane's case: a first estimate 3 % off applied mid-move; a surer one (2.8 σ
    from the model in use, over the 1 % threshold) does not re-tune while the plan
    moves, and does once it is at rest; a model it did not offer needs three σ there
    too, and a change within one σ re-tunes nothing."""
    from controller.length_model import LengthModel
    from controller.settings import PlanSettings

    class Fit:  # the estimator's answer, set by hand
        length, std = 1.343, 0.06

        def fit_pending(self):
            pass

        def length_and_std(self):
            return self.length, self.std

    plant, plan = PlantParams(l=1.0, configuration="hanging"), PlanSettings()
    lengths = LengthModel(plant, Sensors().channel("sway"), deferred=False)
    lengths._estimator = Fit()
    first = lengths.offer(plant, plan)
    assert first.l == 1.343
    Fit.length, Fit.std = 1.335, 0.0134  # within one σ of the model it offered
    assert lengths.offer(first, plan, at_rest=True) is None
    Fit.length = 1.305  # 2.8 σ off, 4.5× surer
    assert lengths.offer(first, plan) is None
    assert lengths.offer(dataclasses.replace(first, l=1.33), plan, at_rest=True) is None
    again = lengths.offer(first, plan, at_rest=True)
    assert again is not None and again.l == 1.305


@pytest.mark.parametrize("deferred", [False, True])
def test_a_precise_estimate_stops_fitting_and_keeps_its_length(deferred, monkeypatch):
    """Once the closed windows' estimate is PRECISE, no window is fitted any more (the
    pole's length is fixed; a library loop's step fits inline), and the estimate stays:
    over six seconds of swinging, exact samples, no fit after the first closed window's,
    the length unchanged from then on, deferred or not."""
    fits, lengths = [], []
    real_fit = LengthEstimator._fit

    def counted(self, record, closed, at_rest):
        fits.append((closed, len(lengths)))
        return real_fit(self, record, closed, at_rest)

    monkeypatch.setattr(LengthEstimator, "_fit", counted)
    truth = PlantParams(l=1.3, configuration="hanging")
    model = PlantParams(l=1.0, configuration="hanging")
    sim = Simulator(truth, SimSettings(initial_state=(0,) * 6 + (0.02, 0, 0, 0), seed=4),
                    DT, Sensors())  # fmt: skip
    est = LengthEstimator(model, deferred=deferred)
    for k in range(round(6.0 / DT)):
        est.update(sim.measure())
        est.fit_pending()
        lengths.append(est.length)
        sim.step([3.0 * math.sin(7.0 * k * DT), 0.0, truth.total_mass * truth.g])
    closed = [step for was_closed, step in fits if was_closed]
    assert len(closed) == 1 and est.windows == 1  # 6 s is four windows of the 1 m model
    assert fits[-1] == (True, closed[0])  # nothing fitted after it
    assert len(fits) < 10
    assert len(set(lengths[closed[0] :])) == 1
    assert lengths[-1] == pytest.approx(1.3, rel=0.003)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_library_loop_reads_the_length_of_a_pole_seen_by_a_late_camera(seed):
    """In a library loop the inverted pole seen by the crane camera, at the model's own
    length, is read within its deviation and the model stays: the first window's
    pendulum starts still where the fit's samples begin (the first step's), not at the
    camera's first frame it kept (the frame of t = 0 comes before them and is dropped;
    the next is 40 ms into the move). Started still there, it read 0.471–0.472 ± 0.07 %
    for 0.5 m in four of five noise draws, and the model switched to it mid-move."""
    cfg = config("default.yaml", ["sensors.preset=crane_camera", f"sim.seed={seed}"])
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    sim = Simulator(cfg.truth, cfg.rig_sim, cfg.controller.dt, cfg.sim_sensors)
    ctl.set_target([0.5, 0.0, 0.0])
    for _ in range(round(1.0 / cfg.controller.dt)):
        sim.step(ctl.step(sim.t, sim.measure()))
    length, std = ctl.length_estimate()
    assert abs(length - cfg.truth.l) < 0.005 * cfg.truth.l
    assert std < 0.01 * cfg.truth.l
    assert abs(ctl.plant.l - cfg.truth.l) < 0.01 * cfg.truth.l
