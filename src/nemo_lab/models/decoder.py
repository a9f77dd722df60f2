"""The autoregressive GRU decoder both streams share (one decode step, written once).

Each step embeds the previous output (and, for the box stream, the step's ego prior), runs the
GRU cell, applies the mode's dropout mask and the head. The head is a point (``dim`` numbers,
MSE) or ``pairs`` bivariate Gaussians (5 raw numbers each, NLL): then each mode feeds back its
mean, or with ``sample`` its own draw. ``teacher`` replaces what is fed back by the truth.
"""

from __future__ import annotations

import torch
from torch import nn

from nemo_lab.core.gaussian import RAW_SIZE, Bivariate
from nemo_lab.models.forecast import StreamOutput
from nemo_lab.models.layers import ModeDropout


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
    ):
        super().__init__()
        self.feedback_embed = feedback_embed  # the ego stream shares it with its encoder
        self.prior_embed = prior_embed
        self.cell = nn.GRUCell(input_dim, hidden_dim)
        self.dropout = ModeDropout(dropout, mc_dropout)
        self.pairs = pairs
        self.head = nn.Linear(hidden_dim, RAW_SIZE * pairs if pairs else dim)

    def forward(
        self,
        h: torch.Tensor,
        prev: torch.Tensor,
        steps: int,
        modes: int,
        sample: bool = False,
        teacher: torch.Tensor | None = None,
        prior: torch.Tensor | None = None,
    ) -> StreamOutput:
        """Decode ``steps`` steps from hidden state ``h`` (N, H) and first input ``prev`` (N, D);
        ``prior`` (N, steps, P) is the per-step ego prior, ``teacher`` (N, steps, D)."""
        mask = self.dropout.mask(h)
        values, means, raws = [], [], []
        for t in range(steps):
            inp = self.feedback_embed(prev)
            if self.prior_embed is not None:
                inp = torch.cat([inp, self.prior_embed(prior[:, t])], -1)
            h = self.cell(inp, h)
            raw = self.head(self.dropout(h, mask))
            if self.pairs:
                dists = [self._pair(raw, i) for i in range(self.pairs)]
                mean = _joined([d.mu for d in dists])
                prev = _joined([d.sample() for d in dists]) if sample else mean
                raws.append(raw)
            else:
                mean = prev = raw
            values.append(prev)
            means.append(mean)
            if teacher is not None:
                prev = teacher[:, t]
        dists = None
        if self.pairs:
            raw = torch.stack(raws, 1)
            dists = tuple(self._pair(raw, i) for i in range(self.pairs))
        return StreamOutput(torch.stack(values, 1), torch.stack(means, 1), dists, modes)

    @staticmethod
    def _pair(raw: torch.Tensor, i: int) -> Bivariate:
        return Bivariate.from_raw(raw[..., RAW_SIZE * i : RAW_SIZE * (i + 1)])


def _joined(parts: list[torch.Tensor]) -> torch.Tensor:
    """One pair's tensor as it is (a view of the head's output), several concatenated."""
    return parts[0] if len(parts) == 1 else torch.cat(parts, -1)
