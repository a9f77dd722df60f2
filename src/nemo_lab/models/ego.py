"""Future ego-motion: ``EgoMotionNet`` (GRU encoder-decoder) and the ``ConstVelEgo`` baseline."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from nemo_lab.core.gaussian import RAW_SIZE, Bivariate
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.layers import ModeDropout, Standardizer, embedding


@dataclass(frozen=True)
class StreamOutput:
    """A stream's decoded modes in normalised units, folded as (B * K, T, D)."""

    values: torch.Tensor
    means: torch.Tensor
    dists: tuple[Bivariate, ...] | None
    modes: int


class EgoMotionNet(nn.Module):
    """MLP embedding -> GRU encoder over past odometry -> autoregressive GRU decoder.

    The past is encoded once per agent; the K modes are folded into the batch and decoded
    together. Each mode has its own dropout mask (epistemic) and, when ``sample``, feeds its own
    Gaussian draw back at every step (aleatoric). The head is a point (D numbers, MSE) or a
    bivariate Gaussian over (speed, yaw rate) (5 numbers, NLL).
    """

    def __init__(
        self,
        dim: int,
        t_pred: int,
        embed_dim: int,
        hidden_dim: int,
        gaussian: bool,
        dropout: float,
        mc_dropout: bool,
    ):
        super().__init__()
        if gaussian and dim != 2:
            raise ValueError(
                f"the Gaussian ego head models (speed, yaw rate) pairs: dim must be 2, "
                f"got {dim} (ORB odometry has 3; use a point head)"
            )
        self.dim, self.t_pred, self.gaussian = dim, t_pred, gaussian
        self.norm = Standardizer(dim)
        self.embed = embedding(dim, embed_dim)
        self.encoder = nn.GRU(embed_dim, hidden_dim, batch_first=True)
        self.decoder = nn.GRUCell(embed_dim, hidden_dim)
        self.dropout = ModeDropout(dropout, mc_dropout)
        self.head = nn.Linear(hidden_dim, RAW_SIZE if gaussian else dim)

    def forward(
        self,
        past: torch.Tensor,
        modes: int = 1,
        sample: bool = False,
        teacher: torch.Tensor | None = None,
    ) -> StreamOutput:
        """Decode ``modes`` futures per agent; ``teacher`` (B, T_pred, D), the normalised true
        future, replaces the fed-back output (teacher forcing: Gaussian heads learn the
        one-step conditional that ancestral sampling at test then chains)."""
        x = self.norm(past)
        _, h = self.encoder(self.embed(x))
        h = h[-1].repeat_interleave(modes, 0)
        prev = x[:, -1].repeat_interleave(modes, 0)
        mask = self.dropout.mask(h)
        values, means, raws = [], [], []
        for t in range(self.t_pred):
            h = self.decoder(self.embed(prev), h)
            raw = self.head(self.dropout(h, mask))
            if self.gaussian:
                dist = Bivariate.from_raw(raw)
                mean = dist.mu
                prev = dist.sample() if sample else mean
                raws.append(raw)
            else:
                mean = prev = raw
            values.append(prev)
            means.append(mean)
            if teacher is not None:
                prev = teacher[:, t]
        dists = (Bivariate.from_raw(torch.stack(raws, 1)),) if self.gaussian else None
        return StreamOutput(torch.stack(values, 1), torch.stack(means, 1), dists, modes)

    def loss(self, out: StreamOutput, future: torch.Tensor) -> torch.Tensor:
        """Gaussian NLL (aleatoric rows) or MSE, in normalised units, averaged over steps."""
        target = self.norm(future).repeat_interleave(out.modes, 0)
        if out.dists is not None:
            return out.dists[0].nll(target).mean()
        return (out.means - target).pow(2).mean()

    def forecast(self, out: StreamOutput, stochastic: bool) -> Forecast:
        """Physical units, unfolded to (B, K, T, D)."""
        unfold = lambda t: t.reshape(-1, out.modes, *t.shape[1:])  # noqa: E731
        values = unfold(self.norm.inverse(out.values))
        means = unfold(self.norm.inverse(out.means))
        covs = None
        if out.dists is not None:
            phys = out.dists[0].affine(self.norm.std, self.norm.mean)
            covs = unfold(phys.covariance()).unsqueeze(3)
        return Forecast(values, means, covs, stochastic)


class ConstVelEgo(nn.Module):
    """Repeat the last observed speed and yaw rate over the horizon."""

    def __init__(self, t_pred: int):
        super().__init__()
        self.t_pred = t_pred

    def forward(self, past: torch.Tensor) -> Forecast:
        values = past[:, -1:, :].expand(-1, self.t_pred, -1).unsqueeze(1).contiguous()
        return Forecast(values, values, None, stochastic=False)
