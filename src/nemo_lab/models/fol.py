"""Future object localisation: ``FOLNet``, box + flow encoders and an ego-conditioned decoder.
Boxes are forecast as centre x, centre y, width, height in pixels."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

import torch
from torch import nn

from nemo_lab.core.arguments import Bounds
from nemo_lab.core.gaussian import MEAN_LOSSES
from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.models.baselines import constant_velocity, floor_size
from nemo_lab.models.decoder import Decoder
from nemo_lab.models.forecast import Forecast, StreamOutput
from nemo_lab.models.layers import Standardizer, embedding
from nemo_lab.models.mixture import MAX_COMPONENTS, MixtureHead
from nemo_lab.models.registry import Features, Fraction, Pixels, Steps, Units, register_net

BOX_FEATURES = 8  # normalised cx, cy, w, h and their change since the previous frame


class BoxInputs(StrEnum):
    """What a learned box stream sees of the past (``FOLNet``'s ``inputs``)."""

    absolute = "absolute"  # boxes over the image size, standardised (the paper's FOL)
    relative = "relative"  # boxes minus the last one, bias-free means: no motion in, none out


@register_net
class FOLNet(nn.Module):
    """GRU box encoder (+ GRU flow encoder), concatenated -> GRU decoder of box offsets.

    At each future step the decoder's input holds the embedding of its own previous output
    and, with an ego prior, the embedding of that step of one sampled ego future (mode k of the
    ego stream conditions mode k of the boxes). Head: 4 numbers (MSE) or two bivariate
    Gaussians, centre and size (10 numbers, NLL), on targets normalised by image size and their
    training-split scale:
    - ``head="offset"``: each step's offset from the last observed box (the FOL target);
    - ``head="residual"``: each step's increment beyond constant-velocity extrapolation of
      centre and size; the path is Const-Vel plus the running sum of the increments, so an
      untrained (zero) head is exactly Const-Vel with scaling. The Gaussian is on increments:
      a mode's position covariance is (sum_s L_s)(sum_s L_s)^T when a mode shares one draw
      over all steps (``sampler="per_mode"``), sum_s Sigma_s when draws are independent.
    ``sample_size=False``: modes differ in their centre only (each mode's size is its mean).
    ``nll_beta``: the beta-NLL weight of the Gaussian loss (0: the NLL; ``Bivariate``);
    ``mean_loss="mse"``: the means fitted by squared error, the spread by the NLL at the
    detached means (``Bivariate.decoupled_loss``); ``spread_gradient``: the share of the
    spread's gradient that reaches the network below the head (0: the means' loss alone);
    ``spread_hidden``: the spread's own MLP (``models.decoder``).
    ``prior_spread``: each step of the prior carries the ego forecast's standard deviation
    beside its value (normalised units; zero for a certain prior: the true future, a held
    motion), so the decoder can learn how far to trust a noisy ego prior.
    ``inputs``: what the encoder sees of the past boxes.
    - ``"absolute"``: each frame's box over the image size and its change since the previous
      frame, standardised (the paper's FOL input);
    - ``"relative"``: each frame's box minus the last observed one and its change, scaled but
      not centred, the ego prior and flow likewise, and no bias on the path to the head's means
      (embeddings, GRUs, the means' head rows). A track that has not moved, seen from an ego at
      rest, then decodes zero increments: it is forecast not to move, whatever the training
      windows' mean motion (the ridge baseline has no intercept for the same reason).
    ``components`` > 1: a mixture head (``models.mixture``): that many box futures per agent,
    each decoded from the encoder state plus its component's offset, with probabilities from
    the encoder state, trained by relaxed winner-takes-all (``wta_relax``) and cross-entropy; a
    forecast's mode k is the k-th most probable component (a draw of it beyond M), conditioned
    on the k-th ego future.
    """

    def __init__(
        self,
        image_size: tuple[Pixels, Pixels],
        t_pred: Steps,
        embed_dim: Units,
        hidden_dim: Units,
        gaussian: bool,
        dropout: Fraction,
        mc_dropout: bool,
        flow_dim: Features = 0,
        ego_dim: Annotated[int, Bounds(0, 16)] = 0,
        head: Literal["residual", "offset"] = "residual",
        sampler: Literal["per_mode", "per_step", "scheduled"] = "per_mode",
        sample_size: bool = False,
        mean_first: bool = False,
        nll_beta: Fraction = 0.5,
        inputs: Literal["absolute", "relative"] = "absolute",
        mean_loss: Literal["nll", "mse"] = "nll",
        spread_gradient: Fraction = 1.0,
        spread_hidden: Features = 0,
        components: Annotated[int, Bounds(1, MAX_COMPONENTS)] = 1,
        wta_relax: Fraction = 0.05,
        prior_spread: bool = False,
    ):
        super().__init__()
        if mean_loss not in MEAN_LOSSES:
            raise ValueError(f"box mean_loss must be one of {MEAN_LOSSES}, got {mean_loss!r}")
        self.mean_loss = mean_loss
        if head not in ("offset", "residual"):
            raise ValueError(f"box head must be 'offset' or 'residual', got {head!r}")
        if inputs not in tuple(BoxInputs):
            raise ValueError(
                f"box inputs must be one of {[str(i) for i in BoxInputs]}, got {inputs!r}"
            )
        self.relative = inputs == BoxInputs.relative
        bias = not self.relative
        self.t_pred, self.gaussian = t_pred, gaussian
        self.residual = head == "residual"
        self.nll_beta = nll_beta
        self.flow_dim, self.ego_dim = flow_dim, ego_dim
        if prior_spread and not ego_dim:
            raise ValueError("box prior_spread needs an ego prior (ego_dim > 0)")
        self.prior_spread = prior_spread
        self.prior_width = ego_dim * (2 if self.prior_spread else 1)  # features a prior step has
        width, height = image_size
        self.register_buffer(
            "image_scale", torch.tensor([width, height, width, height], dtype=torch.float32)
        )
        self.box_norm = Standardizer(BOX_FEATURES, "box features")
        self.offset_norm = Standardizer(4, "box offsets")
        self.box_embed = embedding(BOX_FEATURES, embed_dim, bias)
        self.box_encoder = nn.GRU(embed_dim, hidden_dim, batch_first=True, bias=bias)
        decoder_hidden = hidden_dim
        if flow_dim:
            self.flow_norm = Standardizer(flow_dim, "flow features")
            self.flow_embed = embedding(flow_dim, embed_dim, bias)
            self.flow_encoder = nn.GRU(embed_dim, hidden_dim, batch_first=True, bias=bias)
            decoder_hidden += hidden_dim
        out_embed = embedding(4, embed_dim, bias)
        decoder_in, ego_embed = embed_dim, None
        if ego_dim:
            ego_embed = embedding(self.prior_width, embed_dim, bias)
            decoder_in += embed_dim
        # The ego stream's normalised units + this = uncentred units (relative inputs only; a
        # spread is not shifted).
        shift = torch.zeros(self.prior_width) if ego_dim and self.relative else None
        self.register_buffer("prior_shift", shift)
        self.decoder = Decoder(
            out_embed,
            decoder_in,
            decoder_hidden,
            4,
            2 if gaussian else 0,
            dropout,
            mc_dropout,
            prior_embed=ego_embed,
            sampler=sampler,
            mean_first=mean_first,
            sampled_pairs=None if sample_size else 1,
            bias=bias,
            spread_gradient=spread_gradient,
            spread_hidden=spread_hidden,
        )
        self.mixture = None
        if components > 1:
            self.mixture = MixtureHead(decoder_hidden, components, wta_relax)

    kind = "network"

    def eval_mean(self) -> FOLNet:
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

    def box_features(self, box_past: torch.Tensor) -> torch.Tensor:
        """(B, T, 4) xyxy px -> (B, T, 8): boxes over the image size (minus the last observed
        one when ``relative``) and their per-frame change."""
        boxes = xyxy_to_cxcywh(box_past) / self.image_scale
        if self.relative:
            boxes = boxes - boxes[:, -1:]
        change = torch.cat([torch.zeros_like(boxes[:, :1]), boxes[:, 1:] - boxes[:, :-1]], 1)
        return torch.cat([boxes, change], -1)

    @property
    def sampler(self) -> str:
        return self.decoder.sampler

    def offsets(self, box_past: torch.Tensor, box_future: torch.Tensor) -> torch.Tensor:
        """Targets over the image size: future cxcywh minus the last observed one (offset
        head), or each step's increment minus the last observed step (residual head)."""
        last = xyxy_to_cxcywh(box_past[:, -1:]) / self.image_scale
        future = xyxy_to_cxcywh(box_future) / self.image_scale
        if not self.residual:
            return future - last
        before = xyxy_to_cxcywh(box_past[:, -2:-1]) / self.image_scale
        increments = torch.diff(torch.cat([last, future], 1), dim=1)
        return increments - (last - before)

    def targets(self, box_past: torch.Tensor, box_future: torch.Tensor) -> torch.Tensor:
        """What the decoder predicts: the normalised offsets or increments."""
        return self.offset_norm(self.offsets(box_past, box_future))

    def fit_normalisation(
        self,
        box_past: torch.Tensor,
        box_future: torch.Tensor,
        flow_past: torch.Tensor | None,
        ego_norm: Standardizer | None = None,
    ) -> None:
        """Fit every normaliser on the training split's windows; ``ego_norm``, the ego
        stream's (fitted in its own stage), gives the prior's shift to uncentred units."""
        center = not self.relative
        self.box_norm.fit(self.box_features(box_past), center=center)
        self.offset_norm.fit(self.offsets(box_past, box_future), center=False)
        if self.flow_dim:
            self.flow_norm.fit(flow_past, center=center)
        if self.prior_shift is not None:
            if ego_norm is None:
                raise ValueError("relative inputs with an ego prior need the ego normaliser")
            self.prior_shift[: self.ego_dim].copy_(ego_norm.mean / ego_norm.input_scale)

    def forward(
        self,
        box_past: torch.Tensor,
        flow_past: torch.Tensor | None = None,
        ego_prior: torch.Tensor | None = None,
        modes: int | None = None,
        sample: bool = False,
        teacher: torch.Tensor | None = None,
        teacher_prob: float = 1.0,
    ) -> StreamOutput:
        """``ego_prior`` (B * modes, T_pred, ``prior_width``), the ego stream's normalised
        output (and spread), one future per mode, or (B, T_pred, ``prior_width``), one for all
        modes of a row; ``teacher`` (B,
        T_pred, 4), the normalised true targets, is fed back instead of the own output with
        probability ``teacher_prob``. Modes that differ by their per-mode draws only (one prior
        for all, no dropout mask) are decoded once (``Decoder.can_share``). ``modes=None``
        (training): one future, or a mixture head's M components as decoded (with their
        logits, for the loss), each conditioned on the row's one prior."""
        _, h = self.box_encoder(self.box_embed(self.box_norm(self.box_features(box_past))))
        h = h[-1]
        if self.flow_dim:
            if flow_past is None:
                raise ValueError("this FOLNet has a flow encoder: pass flow_past")
            _, hf = self.flow_encoder(self.flow_embed(self.flow_norm(flow_past)))
            h = torch.cat([h, hf[-1]], -1)
        rows = h.shape[0]
        one_prior = True
        if self.ego_dim:
            if ego_prior is None or ego_prior.shape[0] not in (rows, rows * (modes or 1)):
                raise ValueError(
                    "this FOLNet is conditioned on the ego stream: pass one ego future per row "
                    "or per mode"
                )
            if ego_prior.shape[-1] != self.prior_width:
                raise ValueError(
                    f"this FOLNet's ego prior has {self.prior_width} features a step "
                    f"(prior_spread={self.prior_spread}), got {ego_prior.shape[-1]}"
                )
            one_prior = ego_prior.shape[0] == rows
            if self.prior_shift is not None:
                ego_prior = ego_prior + self.prior_shift
        if self.mixture is not None:
            if self.ego_dim and one_prior:
                ego_prior = ego_prior.repeat_interleave(modes or self.mixture.components, 0)
            prev = torch.zeros(rows, 4, dtype=h.dtype, device=h.device)
            return self.mixture.decode(
                self.decoder, h, prev, self.t_pred, modes, sample, teacher, ego_prior, teacher_prob
            )
        modes = modes or 1
        shared = modes > 1 and one_prior and self.decoder.can_share(sample, teacher)
        if not shared:  # each mode its own rollout (a prior, a dropout mask, fed-back draws)
            h = h.repeat_interleave(modes, 0)
            if self.ego_dim and one_prior:
                ego_prior = ego_prior.repeat_interleave(modes, 0)
        prev = torch.zeros(h.shape[0], 4, dtype=h.dtype, device=h.device)
        if teacher is not None:
            teacher = teacher.repeat_interleave(modes, 0)
        return self.decoder(
            h,
            prev,
            self.t_pred,
            modes,
            sample,
            teacher,
            ego_prior,
            teacher_prob=teacher_prob,
            shared=shared,
        )

    def loss(
        self, out: StreamOutput, box_past: torch.Tensor, box_future: torch.Tensor
    ) -> torch.Tensor:
        """Gaussian loss (centre and size pairs, ``mean_loss``) or MSE, in normalised units,
        averaged over steps; a mixture head's relaxed winner-takes-all over its components."""
        target = self.targets(box_past, box_future).repeat_interleave(out.modes, 0)
        if out.dists is not None:
            centre, size = out.dists
            kind, beta = self.mean_loss, self.nll_beta
            elementwise = centre.loss(target[..., :2], kind, beta) + size.loss(
                target[..., 2:], kind, beta
            )
        else:
            elementwise = (out.means - target).pow(2)
        return elementwise.mean() if out.logits is None else self.mixture.averaged(elementwise, out)

    def to_forecast(
        self, out: StreamOutput, box_past: torch.Tensor, modes_differ: bool
    ) -> Forecast:
        """Modes as centre x, centre y, width, height in pixels: (B, K, T, 4)."""
        scale = self.offset_norm.std * self.image_scale
        unfold = lambda t: t.reshape(-1, out.modes, *t.shape[1:])  # noqa: E731
        if not self.residual:
            last = xyxy_to_cxcywh(box_past[:, -1:]).repeat_interleave(out.modes, 0)
            values = unfold(out.values * scale + last)
            means = unfold(out.means * scale + last)
            covs = None
            if out.dists is not None:
                centre = out.dists[0].affine(scale[:2], last[..., :2]).covariance()
                size = out.dists[1].affine(scale[2:], last[..., 2:]).covariance()
                covs = unfold(torch.stack([centre, size], 2))
            return Forecast(values, means, covs, modes_differ, out.probabilities)
        path = constant_velocity(box_past, self.t_pred, scaling=True)
        path = path.repeat_interleave(out.modes, 0)
        values = floor_size(path + torch.cumsum(out.values * scale, 1))
        means = floor_size(path + torch.cumsum(out.means * scale, 1))
        covs = None
        if out.dists is not None:
            pairs = []
            for i, dist in enumerate(out.dists):
                step = dist.affine(scale[2 * i : 2 * i + 2], torch.zeros(2, device=scale.device))
                if self.sampler == "per_mode":
                    chol = torch.cumsum(step.cholesky(), 1)
                    pairs.append(chol @ chol.transpose(-1, -2))
                else:
                    pairs.append(torch.cumsum(step.covariance(), 1))
            covs = unfold(torch.stack(pairs, 2))
        return Forecast(unfold(values), unfold(means), covs, modes_differ, out.probabilities)
