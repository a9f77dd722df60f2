"""The autoregressive GRU decoder both streams share (one decode step, written once).

Each step embeds what is fed back (and, for the box stream, the step's ego prior), runs the GRU
cell, applies the mode's dropout mask and the head. The head is a point (``dim`` numbers, MSE)
or ``pairs`` bivariate Gaussians (5 raw numbers each, NLL). ``base`` (N, dim) is added to the
head's means (residual heads: the head predicts a change from it; zero weights give ``base``).
``spread_gradient`` in [0, 1]: the share of the gradient of a Gaussian head's spreads that
reaches the state they read (0: the network below the head learns from the means' loss alone,
as a point head's does; 1: the full gradient). ``spread_hidden`` > 0: the spreads come from
their own small MLP on the state (one hidden ReLU layer of that width), not from the means' head.

How a Gaussian head's K modes are drawn, ``sampler`` (docs/SAMPLERS.md has the maths):
- ``per_mode``: one standard-normal draw eps per mode and pair, shared by every step:
  x_t = mu_t + L_t eps, L_t the Cholesky factor of Sigma_t; the mean is fed back, as in
  training, so each step's marginal is exactly N(mu_t, Sigma_t) and a mode is one coherent
  trajectory (its draws are not fed back, so they are taken once, after the loop, from the
  stacked parameters). ``mean_first``: in evaluation, mode 0 of every agent takes eps = 0, the
  distribution's own mode (the mean path), and the other K - 1 modes are draws.
- ``per_step``: a fresh draw every step, fed back (the paper's description); training feeds the
  mean, so at test the decoder sees inputs it never saw (kept for comparison).
- ``scheduled``: as ``per_step`` at test, and trained for it: each training step feeds the
  truth with probability ``teacher_prob`` and else the model's own (detached) draw, so sigma is
  the one-step conditional noise that chained draws at test assume.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from nemo_lab.core.gaussian import RAW_SIZE, Bivariate, mean_outputs
from nemo_lab.models.forecast import StreamOutput
from nemo_lab.models.layers import ModeDropout, PartlyBiasedLinear

SAMPLERS = ("per_step", "per_mode", "scheduled")


class Decoder(nn.Module):
    def __init__(
        self,
        feedback_embed: nn.Module,
        input_dim: int,
        hidden_dim: int,
        dim: int,
        pairs: int,
        dropout: float,
        mc_dropout: bool,
        prior_embed: nn.Module | None = None,
        sampler: str = "per_mode",
        sampled_pairs: int | None = None,
        mean_first: bool = False,
        bias: bool = True,
        spread_gradient: float = 1.0,
        spread_hidden: int = 0,
    ):
        """``bias=False``: no bias on the path to the head's means (the GRU cell, the means'
        rows of the head; the embeddings passed in must match), so a zero state fed zeros
        decodes zero means at every step; a Gaussian head's spreads keep their bias."""
        super().__init__()
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        self.feedback_embed = feedback_embed  # the ego stream shares it with its encoder
        self.prior_embed = prior_embed
        self.cell = nn.GRUCell(input_dim, hidden_dim, bias=bias)
        self.dropout = ModeDropout(dropout, mc_dropout)
        self.pairs = pairs
        outputs = RAW_SIZE * pairs if pairs else dim
        if bias:
            self.head = nn.Linear(hidden_dim, outputs)
        elif pairs:
            self.head = PartlyBiasedLinear(hidden_dim, outputs, mean_outputs(pairs))
        else:
            self.head = nn.Linear(hidden_dim, outputs, bias=False)
        self.sampler = sampler
        self.mean_first = mean_first
        if not 0.0 <= spread_gradient <= 1.0:
            raise ValueError(f"spread_gradient must be in [0, 1], got {spread_gradient}")
        self.spread_gradient = spread_gradient
        self.spread_head = None
        if pairs and spread_hidden:
            self.spread_head = nn.Sequential(
                nn.Linear(hidden_dim, spread_hidden), nn.ReLU(), nn.Linear(spread_hidden, outputs)
            )
        # Not saved with a checkpoint (a constant of the configuration): old checkpoints load.
        apart = pairs and (spread_gradient < 1.0 or self.spread_head is not None)
        self.register_buffer("mean_rows", mean_outputs(pairs) if apart else None, persistent=False)
        # Pairs beyond this are not drawn (their mean is the mode's value): e.g. the box size.
        self.sampled_pairs = pairs if sampled_pairs is None else sampled_pairs

    def forward(
        self,
        h: torch.Tensor,
        prev: torch.Tensor,
        steps: int,
        modes: int,
        sample: bool = False,
        teacher: torch.Tensor | None = None,
        prior: torch.Tensor | None = None,
        base: torch.Tensor | None = None,
        teacher_prob: float = 1.0,
        shared: bool = False,
    ) -> StreamOutput:
        """Decode ``steps`` steps from hidden state ``h`` (N, H) and first input ``prev`` (N, D).

        ``prior`` (N, steps, P): the per-step ego prior. ``teacher`` (N, steps, D): the truth,
        fed back instead of the own output with probability ``teacher_prob`` (1: teacher
        forcing). ``sample``: Gaussian heads draw their modes as ``self.sampler`` says.
        ``shared``: ``h``, ``prev``, ``prior`` and ``base`` hold one row per agent, not per
        mode, because its modes differ by their per-mode draws only (no dropout mask, the mean
        fed back, one prior): the mean path is decoded once and the K draws are taken from it,
        the same numbers as decoding it K times (``can_share``).
        """
        rows = h.shape[0] * modes if shared else h.shape[0]
        if shared and not self.can_share(sample, teacher):
            raise ValueError("a shared decode needs modes that differ by per-mode draws only")
        mask = self.dropout.mask(h, 1 if shared else modes)
        noise = None
        if sample and self.pairs and self.sampler == "per_mode":
            noise = [
                torch.randn(rows, 2, dtype=h.dtype, device=h.device) for _ in range(self.pairs)
            ]
            if self.mean_first and not self.training:  # K = 1 too: its one mode the mean
                first = torch.arange(rows, device=h.device) % modes == 0
                noise = [torch.where(first[:, None], 0.0, eps) for eps in noise]
        per_step_draws = bool(sample and self.pairs) and noise is None  # drawn, fed back
        if self.prior_embed is not None:
            prior = self.prior_embed(prior)
        values, means, raws = [], [], []
        for t in range(steps):
            inp = self.feedback_embed(prev)
            if self.prior_embed is not None:
                inp = torch.cat([inp, prior[:, t]], -1)
            h = self.cell(inp, h)
            raw = self._head(self.dropout(h, mask))
            if self.pairs:
                mean = value = self._means(raw, base)
                if per_step_draws:
                    dists = [self._pair(raw, i, base) for i in range(self.pairs)]
                    value = self.drawn(dists, [None] * self.pairs)
                    values.append(value)
                prev = mean if self.sampler == "per_mode" else value
                raws.append(raw)
            else:
                mean = prev = raw if base is None else raw + base
            means.append(mean)
            if teacher is not None:
                prev = _teach(prev, teacher[:, t], teacher_prob)
        dists = None
        stacked_means = torch.stack(means, 1)
        if shared:  # one row per agent so far: each of its modes starts from it
            stacked_means = stacked_means.repeat_interleave(modes, 0)
            raws = [torch.stack(raws, 1).repeat_interleave(modes, 0)] if raws else []
            base = None if base is None else base.repeat_interleave(modes, 0)
        elif raws:
            raws = [torch.stack(raws, 1)]
        if self.pairs:
            raw = raws[0]
            stacked_base = None if base is None else base[:, None]
            dists = tuple(self._pair(raw, i, stacked_base) for i in range(self.pairs))
        stacked_values = torch.stack(values, 1) if per_step_draws else stacked_means
        if noise is not None:  # per-mode draws are not fed back: taken once, from all steps
            stacked_values = self.drawn(dists, [eps[:, None] for eps in noise])
        return StreamOutput(stacked_values, stacked_means, dists, modes)

    def can_share(self, sample: bool, teacher: torch.Tensor | None) -> bool:
        """Whether K modes would differ by per-mode draws only (then decoded once): no dropout
        mask, no fed-back draw, no teacher."""
        fed_back = sample and self.pairs and self.sampler != "per_mode"
        return not self.dropout.active and not fed_back and teacher is None

    def _head(self, state: torch.Tensor) -> torch.Tensor:
        """The head's raw output: the means' rows from ``head``, the spreads' from
        ``spread_head`` (or ``head``) with their gradient into ``state`` scaled by
        ``spread_gradient`` (the spreads' own weights learn in full)."""
        raw = self.head(state)
        if self.mean_rows is None:
            return raw
        if torch.is_grad_enabled() and self.spread_gradient < 1:
            held = state.detach()  # the same numbers, a share of the gradient
            state = held + self.spread_gradient * (state - held)
        elif self.spread_head is None:
            return raw
        spread_head = self.head if self.spread_head is None else self.spread_head
        return torch.where(self.mean_rows, raw, spread_head(state))

    def drawn(self, dists: Sequence[Bivariate], noise: list[torch.Tensor | None]) -> torch.Tensor:
        """One draw of each sampled pair (``noise`` per pair, None: fresh), the others' means."""
        drawn = [
            d.sample(e) if i < self.sampled_pairs else d.mu
            for i, (d, e) in enumerate(zip(dists, noise, strict=True))
        ]
        return _joined(drawn)

    def _means(self, raw: torch.Tensor, base: torch.Tensor | None) -> torch.Tensor:
        """The head's means (each pair's first two numbers), plus ``base``: no distribution
        needs building where nothing is drawn."""
        mean = _joined([raw[..., RAW_SIZE * i : RAW_SIZE * i + 2] for i in range(self.pairs)])
        return mean if base is None else mean + base

    @staticmethod
    def _pair(raw: torch.Tensor, i: int, base: torch.Tensor | None) -> Bivariate:
        dist = Bivariate.from_raw(raw[..., RAW_SIZE * i : RAW_SIZE * (i + 1)])
        if base is None:
            return dist
        return Bivariate(dist.mu + base[..., 2 * i : 2 * i + 2], dist.sigma, dist.rho)


def _teach(own: torch.Tensor, truth: torch.Tensor, probability: float) -> torch.Tensor:
    """The truth with ``probability`` per row, else the own output (no gradient through it)."""
    if probability >= 1.0:
        return truth
    keep_truth = torch.rand(own.shape[0], 1, dtype=own.dtype, device=own.device) < probability
    return torch.where(keep_truth, truth, own.detach())


def _joined(parts: list[torch.Tensor]) -> torch.Tensor:
    """One pair's tensor as it is (a view of the head's output), several concatenated."""
    return parts[0] if len(parts) == 1 else torch.cat(parts, -1)
