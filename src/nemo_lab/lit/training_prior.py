"""What conditions the box stream in training (``BoxTask.decode_loss``): the ego stream's own
forecast, a fitted one's, or the true future by the prior schedule, one prior per scene."""

from __future__ import annotations

from dataclasses import replace

import torch

from nemo_lab.data.batch import Batch
from nemo_lab.models.nemo import PriorSource, Scenes, fitted_prior, fixed_prior, with_spread


class TrainingPriors:
    """``BoxTask``'s training priors, kept apart from its forecasting and scoring. Reads the
    task's ``ego``, ``ego_aleatoric``, ``own_prior``, ``detach_prior``, ``fitted_draws``,
    ``prior_spread``, ``prior_schedule`` and ``scheduled``."""

    def _training_prior(
        self, batch: Batch, prob: float | None, validating: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The ego stream decoded once per scene of the batch: its loss (over scenes) and the
        prior of every row (B, T, D), normalised, with that decode's spread beside it (B, T, 2D)
        for a box net with ``prior_spread`` (detached with it, by ``detach_prior``)."""
        scenes = Scenes.of(batch.scene, len(batch), batch.box_past.device)
        past, future = scenes.pasts(batch.ego_past), batch.ego_future[scenes.first]
        drawn = not validating and self.own_prior == "draw"
        noisy = self.ego_aleatoric and drawn
        if prob is None or not self.ego_aleatoric:
            ego_out = loss_out = self.ego(past, sample=noisy)
            if noisy and self.ego.decoder.sampler == "per_step":
                # Its draws are fed back, so that rollout is not the one the ego stage
                # trained on (the mean fed back): the ego loss stays on the mean rollout.
                loss_out = self.ego(past)
        else:
            teacher = self.ego.norm(future)
            ego_out = loss_out = self.ego(past, sample=True, teacher=teacher, teacher_prob=prob)
            if self.own_prior == "mean":
                ego_out = replace(ego_out, values=ego_out.means)
        prior = self.ego.one_future(ego_out, draw=drawn)
        prior = with_spread(prior, ego_out) if self.prior_spread else prior
        prior = prior.detach() if self.detach_prior else prior
        prior = self._truth_by_schedule(prior, future, scenes, validating)
        return scenes.spread(prior, 1), self.ego.loss(loss_out, future)

    def _fitted_training_prior(self, batch: Batch, validating: bool) -> torch.Tensor:
        """A fitted ego stream's forecast of every row (B, T, D), normalised (with
        ``fitted_prior=draws``, in training, one draw of its residual Gaussian per scene), or,
        with the probability ``prior_schedule`` gives this epoch, the true future (per scene)."""
        scenes = Scenes.of(batch.scene, len(batch), batch.box_past.device)
        if self.fitted_draws and not validating:  # draw 1 of each scene's (0 is the mean)
            prior = fitted_prior(self.ego, batch.ego_past, 2, scenes)[1::2]
        else:
            prior = fixed_prior(self.ego, PriorSource.model, batch.ego_past, None)
        return self._truth_by_schedule(prior, batch.ego_future, scenes, validating, per_row=True)

    def _truth_by_schedule(
        self,
        prior: torch.Tensor,
        future: torch.Tensor,
        scenes: Scenes,
        validating: bool,
        per_row: bool = False,
    ) -> torch.Tensor:
        """``prior`` (one per scene, or per row with ``per_row``), normalised, with the true
        ``future`` in its place for each scene drawn with this epoch's ``prior_schedule``
        probability (one draw per scene: the rows of a frame share their prior)."""
        true_prob = self.scheduled(self.prior_schedule, validating)
        if not true_prob:
            return prior
        use_true = torch.rand(len(scenes), device=prior.device) < true_prob
        if per_row:
            use_true = use_true[scenes.of_row]
        truth = self.ego.norm(future)
        truth = with_spread(truth, None) if self.prior_spread else truth
        return torch.where(use_true[:, None, None], truth, prior)
