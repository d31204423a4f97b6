"""The model the pole length estimate offers, and when it is to be trusted.

The length estimate (controller/adaptation.py) fits the sensors' samples; this part
feeds it, tells it of a push (a jump of the state is not the pendulum's own motion),
and offers the model with the estimated length once the estimate is trusted
and differs from the model in use. The controller re-tunes with what it offers
(in its step, or off the loop: :meth:`controller.mpc.AntiSwayController.plant_estimate`).
"""

from __future__ import annotations

import dataclasses

from controller.adaptation import LengthEstimator
from controller.settings import ControllerSettings, PlanSettings
from model import PlantParams
from model.sensors import Channel, Sample

#: A model this offered is offered again, by a change under plan.adapt_threshold, once
#: the estimate's standard deviation is under this fraction of the one it came from
#: (:meth:`LengthModel.offer`); so each re-tune is at least this much surer.
SHARPER = 3.0
#: At rest, a model the estimate refutes (:data:`SHARPER`) is replaced once it is this
#: many of the estimate's standard deviations off (three while the plan moves).
REFUTED_AT_REST = 1.0


class LengthModel:
    """The pole length the samples show, offered as a model.

    Args:
        plant: the configured model: its length is the prior the estimate is held to.
        sway: the sway sensor's datasheet (its noise and quantisation tell the fit which
            windows move enough to say something).
        deferred: a window due for a fit waits for :meth:`offer` to fit it (a fit is
            a few milliseconds: a realtime loop offers off its control thread); else
            :meth:`update` fits it at once.
    """

    def __init__(
        self, plant: PlantParams, sway: Channel, deferred: bool, from_velocity: bool = False
    ):
        self._estimator = LengthEstimator(plant, sway.std, sway.quantum, deferred=deferred)
        self._prior_length = plant.l
        self._offered: tuple[float, float] | None = None  # the last offer's length and std, m
        self._jumps = 0  # the state estimate's jumps the sway showed, seen
        self._from_velocity = from_velocity
        self._last_velocity: Sample | None = None  # integrated up to it
        self._position = (0.0, 0.0, 0.0)  # the integral at it, m

    @classmethod
    def for_rig(
        cls,
        plant: PlantParams,
        settings: ControllerSettings,
        measured: dict[str, Channel],
        deferred: bool,
    ) -> LengthModel | None:
        """The length model of a controller with these settings on a rig that measures
        ``measured`` (``Sensors.measured()``); None without ``plan.payload`` and
        ``plan.adapt_length``, or without a sway channel and a position or velocity
        channel (the fit takes positions; a rig that measures only the velocity gives
        them as its integral: the fit's windows have their own start position)."""
        plan = settings.plan
        moves = "position" in measured or "velocity" in measured
        if plan.payload and plan.adapt_length and "sway" in measured and moves:
            return cls(plant, measured["sway"], deferred, "position" not in measured)
        return None

    def update(self, samples: tuple[Sample, ...], jumps: int) -> None:
        """Take a step's samples; ``jumps`` counts the state estimate's jumps the sway
        samples showed so far (a push on the pole: a new one is a push at the newest
        sway sample's time, which the fit takes as a nuisance,
        :meth:`controller.adaptation.LengthEstimator.push`; a jump of the end-effector
        alone, such as a delay nobody told, does not touch the fit, which takes the
        positions as they come)."""
        if jumps != self._jumps:
            self._jumps = jumps
            times = [sample.t for sample in samples if sample.channel == "sway"]
            if times:
                self._estimator.push(max(times))
            else:
                self._estimator.reset()
        if self._from_velocity:
            samples = tuple(self._integrated(samples))
        self._estimator.update(samples)

    def _integrated(self, samples: tuple[Sample, ...]):
        """The samples, each velocity one followed by a position sample: the velocity's
        trapezoidal integral since the first (a gap of lost samples bridged straight)."""
        for sample in samples:
            yield sample
            if sample.channel != "velocity":
                continue
            last = self._last_velocity
            if last is not None and sample.t > last.t:
                h = 0.5 * (sample.t - last.t)
                self._position = tuple(
                    p + h * (v0 + v1)
                    for p, v0, v1 in zip(self._position, last.values, sample.values, strict=True)
                )
            if last is None or sample.t > last.t:
                self._last_velocity = sample
                yield Sample("position", sample.t, self._position)

    def reset(self, at_rest: bool) -> None:
        """Drop the window under way (a restart: the samples before it do not continue);
        ``at_rest``: the rig is still as the next window starts (a first step's
        assumption, :meth:`controller.adaptation.LengthEstimator.reset`)."""
        self._estimator.reset(at_rest)

    def estimate(self) -> tuple[float, float] | None:
        """The length and its standard deviation, m (None before the fit has any)."""
        return self._estimator.length_and_std()

    def offer(
        self, plant: PlantParams, plan: PlanSettings, at_rest: bool = False
    ) -> PlantParams | None:
        """``plant`` with the estimated length, once it is trusted and differs from
        ``plant``'s; None otherwise. Trusted: its standard deviation is below
        plan.adapt_std of it; differs: by more than three standard deviations and by more
        than plan.adapt_threshold, or, if ``plant``'s length is the one this offered
        last, by less but with a standard deviation under a third of that one's
        (:data:`SHARPER`: the model in use is refuted by an estimate much surer than the
        one it came from: the inverted pole with its pivot encoder, its first estimate
        0.6 % off and applied, settled its 0.5 m move at 1.53× where at 1.14× with the
        sharper one applied). ``at_rest`` (the plan has reached its target): a refuted
        model is replaced once it is :data:`REFUTED_AT_REST` standard deviations off, not
        three (no plan is bent then; the crane's camera, its rope 30 % long and a first
        estimate 3 % off applied mid-move, kept it at 2.8 σ of a surer one and swung
        0.107° after its short move, settling at 1.70×: 1.04× with it replaced, at the
        move's end). The length is held within [0.5, 2]× the prior. Fits the windows
        completed since the last call first."""
        self._estimator.fit_pending()
        estimate = self.estimate()
        if estimate is None:
            return None
        length, std = estimate
        if std > plan.adapt_std * length:
            return None
        low, high = 0.5 * self._prior_length, 2.0 * self._prior_length
        length = low if length < low else high if length > high else length  # min(max(·)), inline
        change = abs(length - plant.l)
        last = self._offered
        refuted = last is not None and last[0] == plant.l and std <= last[1] / SHARPER
        if change < (REFUTED_AT_REST if refuted and at_rest else 3.0) * std:
            return None
        if change < plan.adapt_threshold * plant.l and not refuted:
            return None
        self._offered = (length, std)
        return dataclasses.replace(plant, l=length)
