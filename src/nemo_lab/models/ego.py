"""Future ego-motion: ``EgoMotionNet``, the GRU encoder-decoder over past odometry."""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated, Literal

import torch
from torch import nn

from nemo_lab.core.arguments import Bounds
from nemo_lab.core.gaussian import MEAN_LOSSES
from nemo_lab.models.decoder import Decoder
from nemo_lab.models.forecast import Forecast, StreamOutput
from nemo_lab.models.layers import Standardizer, embedding
from nemo_lab.models.mixture import MAX_COMPONENTS, MixtureHead, ranked_modes
from nemo_lab.models.registry import Features, Fraction, Steps, Units, register_net


@register_net
class EgoMotionNet(nn.Module):
    """MLP embedding -> GRU encoder over past odometry -> autoregressive GRU decoder.

    The past is encoded once per agent; the K modes are folded into the batch and decoded
    together. Each mode has its own dropout mask (epistemic) and, when ``sample``, its own
    Gaussian draws (aleatoric, as ``sampler`` says: see ``models.decoder``). The head is a point
    (D numbers, MSE) or a bivariate Gaussian over (speed, yaw rate) (5 numbers: the beta-NLL,
    or with ``mean_loss="mse"`` the means by squared error and the spread by the NLL;
    ``spread_gradient``: the share of the spread's gradient that reaches the network below the
    head, 0: it learns from the means' loss alone, as the point head's does; ``spread_hidden``:
    the spread's own MLP, ``models.decoder``).
    ``head="residual"``: the head predicts the change from the last observed odometry, so an
    untrained head forecasts Const-Vel; ``"absolute"`` predicts the odometry itself.
    ``components`` > 1: a mixture head (``models.mixture``): that many decoded futures with
    probabilities, trained by relaxed winner-takes-all (``wta_relax``) and cross-entropy; a
    forecast's modes are its components by probability.
    """

    def __init__(
        self,
        dim: Annotated[int, Bounds(1, 16)],
        t_pred: Steps,
        embed_dim: Units,
        hidden_dim: Units,
        gaussian: bool,
        dropout: Fraction,
        mc_dropout: bool,
        head: Literal["residual", "absolute"] = "residual",
        sampler: Literal["per_mode", "per_step", "scheduled"] = "per_mode",
        mean_first: bool = False,
        nll_beta: Fraction = 0.5,
        mean_loss: Literal["nll", "mse"] = "nll",
        spread_gradient: Fraction = 1.0,
        spread_hidden: Features = 0,
        components: Annotated[int, Bounds(1, MAX_COMPONENTS)] = 1,
        wta_relax: Fraction = 0.05,
    ):
        super().__init__()
        if mean_loss not in MEAN_LOSSES:
            raise ValueError(f"ego mean_loss must be one of {MEAN_LOSSES}, got {mean_loss!r}")
        if head not in ("absolute", "residual"):
            raise ValueError(f"ego head must be 'absolute' or 'residual', got {head!r}")
        if gaussian and dim != 2:
            raise ValueError(
                f"the Gaussian ego head models (speed, yaw rate) pairs: dim must be 2, "
                f"got {dim} (ORB odometry has 3; use a point head)"
            )
        self.dim, self.t_pred, self.gaussian = dim, t_pred, gaussian
        self.residual = head == "residual"
        self.nll_beta = nll_beta  # the beta-NLL weight of the Gaussian loss (0: the NLL)
        self.mean_loss = mean_loss  # what fits a Gaussian head's means (``Bivariate.loss``)
        self.norm = Standardizer(dim, "ego odometry")
        self.embed = embedding(dim, embed_dim)
        self.encoder = nn.GRU(embed_dim, hidden_dim, batch_first=True)
        pairs = 1 if gaussian else 0
        self.decoder = Decoder(
            self.embed,
            embed_dim,
            hidden_dim,
            dim,
            pairs,
            dropout,
            mc_dropout,
            sampler=sampler,
            mean_first=mean_first,
            spread_gradient=spread_gradient,
            spread_hidden=spread_hidden,
        )
        self.mixture = None
        if components > 1:
            self.mixture = MixtureHead(hidden_dim, components, wta_relax)

    kind = "network"

    def eval_mean(self) -> EgoMotionNet:
        """Evaluation mode with MC dropout off: each step's mean fed back, one forecast."""
        self.eval()
        self.decoder.dropout.mc = False
        return self

    @property
    def mc_dropout(self) -> bool:
        """Whether the modes differ by their dropout masks at test (epistemic rows)."""
        return self.decoder.dropout.mc and self.decoder.dropout.p > 0

    @property
    def multimodal(self) -> bool:
        """Whether the forecast's modes are a mixture head's components."""
        return self.mixture is not None

    def forward(
        self,
        past: torch.Tensor,
        modes: int | None = None,
        sample: bool = False,
        teacher: torch.Tensor | None = None,
        teacher_prob: float = 1.0,
    ) -> StreamOutput:
        """Decode ``modes`` futures per agent; ``teacher`` (B, T_pred, D), the normalised true
        future, is fed back instead of the own output with probability ``teacher_prob``.
        ``modes=None`` (training): one future, or a mixture head's M components as decoded
        (with their logits, for the loss)."""
        x = self.norm(past)
        _, h = self.encoder(self.embed(x))
        h, prev = h[-1], x[:, -1]
        if self.mixture is not None:
            return self._mixture(h, prev, modes, sample, teacher, teacher_prob)
        modes = 1 if modes is None else modes
        shared = modes > 1 and self.decoder.can_share(sample, teacher)
        if not shared:  # each mode its own rollout (a dropout mask, fed-back draws)
            h, prev = h.repeat_interleave(modes, 0), prev.repeat_interleave(modes, 0)
        base = prev if self.residual else None
        if teacher is not None:
            teacher = teacher.repeat_interleave(modes, 0)
        return self.decoder(
            h,
            prev,
            self.t_pred,
            modes,
            sample,
            teacher,
            base=base,
            teacher_prob=teacher_prob,
            shared=shared,
        )

    def _mixture(
        self,
        h: torch.Tensor,
        prev: torch.Tensor,
        modes: int | None,
        sample: bool,
        teacher: torch.Tensor | None,
        teacher_prob: float,
    ) -> StreamOutput:
        """The M components decoded together (each its own state offset), then, for a
        forecast (``modes`` given), ranked into ``modes`` modes."""
        components = self.mixture.components
        logits = self.mixture.logits(h)
        prev = prev.repeat_interleave(components, 0)
        if teacher is not None:
            teacher = teacher.repeat_interleave(components, 0)
        out = self.decoder(  # per-mode draws are taken after ranking; fed-back ones here
            self.mixture.states(h),
            prev,
            self.t_pred,
            components,
            sample and self.decoder.sampler != "per_mode",
            teacher,
            base=prev if self.residual else None,
            teacher_prob=teacher_prob,
        )
        if modes is None:
            return replace(out, logits=logits)
        draw = self.decoder.drawn if sample else None
        return ranked_modes(out, logits, modes, draw)

    def one_future(self, out: StreamOutput, draw: bool) -> torch.Tensor:
        """One future per agent (B, T, D) of a training decode (``modes=None``): its values, or
        for a mixture head one component's, drawn by probability (``draw``) or the most
        probable (the prior the box stream trains on)."""
        if out.logits is None:
            return out.values
        if draw:
            chosen = torch.multinomial(out.logits.detach().softmax(1), 1)[:, 0]
        else:
            chosen = out.logits.argmax(1)
        rows = torch.arange(out.logits.shape[0], device=chosen.device) * out.modes + chosen
        return out.values[rows]

    def loss(self, out: StreamOutput, future: torch.Tensor) -> torch.Tensor:
        """Gaussian loss (aleatoric rows, ``mean_loss``) or MSE, in normalised units, averaged
        over steps; a mixture head's relaxed winner-takes-all over its components."""
        target = self.norm(future).repeat_interleave(out.modes, 0)
        if out.dists is not None:
            elementwise = out.dists[0].loss(target, self.mean_loss, self.nll_beta)
        else:
            elementwise = (out.means - target).pow(2)
        return elementwise.mean() if out.logits is None else self.mixture.averaged(elementwise, out)

    @property
    def sampler(self) -> str:
        return self.decoder.sampler

    def to_forecast(self, out: StreamOutput, modes_differ: bool) -> Forecast:
        """Physical units, unfolded to (B, K, T, D)."""
        unfold = lambda t: t.reshape(-1, out.modes, *t.shape[1:])  # noqa: E731
        values = unfold(self.norm.inverse(out.values))
        means = unfold(self.norm.inverse(out.means))
        covs = None
        if out.dists is not None:
            phys = out.dists[0].affine(self.norm.std, self.norm.mean)
            covs = unfold(phys.covariance()).unsqueeze(3)
        return Forecast(values, means, covs, modes_differ, out.probabilities)
