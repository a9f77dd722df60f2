"""Modes with probabilities: a trajectory-level mixture head for a stream's decoder.

M components, each one decode of the stream from the encoder state plus the component's own
learned offset, and a logit per component from the encoder state. Training is relaxed
winner-takes-all: the component with the lowest loss on a sample takes weight 1 - ``relax``,
the others share ``relax`` (so no component is left untrained), and the logits learn by
cross-entropy which component wins. A K-mode forecast lists the components by probability
(mode 0 is the most probable: the top-1 forecast); modes beyond M (e.g. the 20 guesses of the
min-error curve) are draws of the components in the same order, extra guesses with probability
0: the forecast's distribution stays the M components' mixture. The ego stream decodes its M
components and ranks them (``ranked_modes``); the box stream ranks first and decodes each mode
from its chosen component's state (``rank_components``), so that box mode k can be conditioned
on ego mode k.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import torch
from torch import nn

from nemo_lab.core.gaussian import Bivariate
from nemo_lab.models.forecast import StreamOutput

# The most components a mixture head may have (far above any useful setting).
MAX_COMPONENTS = 64
# Spread of the components' initial offsets of a GRU state (whose units lie in [-1, 1]): wide
# enough that the components decode apart from the first step, so winner-takes-all has a winner.
OFFSET_STD = 0.5


class MixtureHead(nn.Module):
    def __init__(self, hidden_dim: int, components: int, relax: float):
        super().__init__()
        if components < 2:
            raise ValueError(f"a mixture needs at least 2 components, got {components}")
        if not 0.0 <= relax < 1.0:
            raise ValueError(f"the winner-takes-all relaxation must be in [0, 1), got {relax}")
        self.components, self.relax = components, relax
        self.offsets = nn.Parameter(OFFSET_STD * torch.randn(components, hidden_dim))
        self.logits = nn.Linear(hidden_dim, components)

    def states(self, h: torch.Tensor, chosen: torch.Tensor | None = None) -> torch.Tensor:
        """(B, H) encoder states -> (B * M, H), each agent's M component states in a row, or
        with ``chosen`` (B, K) components, (B * K, H): each agent's chosen ones in that order."""
        offsets = self.offsets if chosen is None else self.offsets[chosen]
        return (h[:, None, :] + offsets).reshape(-1, h.shape[-1])

    def loss(self, per_component: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        """Relaxed winner-takes-all over ``per_component`` (B, M) losses, plus the
        cross-entropy of ``logits`` (B, M) on each sample's winner; averaged over samples."""
        winner = per_component.detach().argmin(1)
        weights = torch.full_like(per_component, self.relax / (self.components - 1))
        weights.scatter_(1, winner[:, None], 1.0 - self.relax)
        regression = (weights * per_component).sum(1)
        return (regression + nn.functional.cross_entropy(logits, winner, reduction="none")).mean()

    def decode(
        self,
        decoder: nn.Module,
        h: torch.Tensor,
        prev: torch.Tensor,
        steps: int,
        modes: int | None,
        sample: bool,
        teacher: torch.Tensor | None,
        prior: torch.Tensor | None,
        teacher_prob: float,
    ) -> StreamOutput:
        """A decode that ranks before it decodes (the box stream's): ``modes`` None (training),
        the M components of each row of ``h`` (B, H), ``prev`` (B, D) and ``teacher`` (B, T,
        D), with their logits; else each of ``modes`` modes decoded from its chosen
        component's state, per-mode draws only for the modes beyond M (``rank_components``).
        ``prior``: (B * M or B * modes, T, P), one per decoded row. Fed-back draws as the
        sampler says (``models.decoder``)."""
        logits = self.logits(h)
        ranks = None
        if modes is None:
            modes, states = self.components, self.states(h)
        else:
            ranks = rank_components(logits, modes)
            states = self.states(h, ranks.chosen)
        if teacher is not None:
            teacher = teacher.repeat_interleave(modes, 0)
        out = decoder(
            states,
            prev.repeat_interleave(modes, 0),
            steps,
            modes,
            sample and decoder.sampler != "per_mode",
            teacher,
            prior,
            teacher_prob=teacher_prob,
        )
        if ranks is None:
            return replace(out, logits=logits)
        draw = decoder.drawn if sample else None
        values = with_extra_draws(out.values, out.dists, ranks.extra, draw)
        return replace(out, values=values, probabilities=ranks.probabilities)

    def averaged(self, elementwise: torch.Tensor, out: StreamOutput) -> torch.Tensor:
        """A stream's loss from its ``elementwise`` losses (N, T, ...) of ``out``: relaxed
        winner-takes-all over each sample's components, their means over steps (``loss``)."""
        per_component = elementwise.reshape(-1, out.modes, elementwise[0].numel()).mean(-1)
        return self.loss(per_component, out.logits)


@dataclass(frozen=True)
class ModeRanks:
    """Which component each of a forecast's K modes is: ``chosen`` (B, K), the components by
    probability, then (K > M) again in the same order; ``probabilities`` (B, K), the
    components', 0 for the modes beyond them (renormalised when K < M); ``extra`` (B * K,)
    whether a row is a mode beyond the components (a draw of its component, not its mean)."""

    chosen: torch.Tensor
    probabilities: torch.Tensor
    extra: torch.Tensor


def rank_components(logits: torch.Tensor, modes: int) -> ModeRanks:
    """``modes`` modes of each agent from its components' ``logits`` (B, M)."""
    agents, components = logits.shape
    probabilities = logits.softmax(1)
    if torch.onnx.is_in_onnx_export():  # ONNX has no stable sort (ties of learned
        order = probabilities.topk(components, dim=1).indices  # probabilities do not occur)
    else:
        order = torch.sort(probabilities, stable=True, dim=1, descending=True).indices  # (B, M)
    slot = torch.arange(modes, device=logits.device) % components  # (K,): the rank of each mode
    chosen = order[:, slot]  # (B, K) component of each mode
    first = slot == torch.arange(modes, device=slot.device)
    weights = probabilities.gather(1, chosen) * first
    weights = weights / weights.sum(1, keepdim=True)  # fewer modes than components: renormalised
    return ModeRanks(chosen, weights, (~first).repeat(agents))


def with_extra_draws(
    values: torch.Tensor,
    dists: Sequence[Bivariate] | None,
    extra: torch.Tensor,
    draw: Callable[[Sequence[Bivariate], list[torch.Tensor | None]], torch.Tensor] | None,
) -> torch.Tensor:
    """``values`` (N, T, D) with the ``extra`` rows replaced by ``draw(dists, noise)``, one draw
    per row with noise (N, 1, 2) per pair shared by its steps (unchanged when ``draw`` or
    ``dists`` is None or no row is extra)."""
    if draw is None or dists is None or not bool(extra.any()):
        return values
    noise = [
        torch.randn(values.shape[0], 1, 2, dtype=values.dtype, device=values.device) for _ in dists
    ]
    return torch.where(extra[:, None, None], draw(dists, noise), values)


def ranked_modes(
    out: StreamOutput,
    logits: torch.Tensor,
    modes: int,
    draw: Callable[[Sequence[Bivariate], list[torch.Tensor | None]], torch.Tensor] | None,
) -> StreamOutput:
    """``modes`` modes per agent from ``out``'s M components (rows B * M, as decoded) and their
    ``logits`` (B, M), as ``rank_components`` orders them; the modes beyond M are draws of
    their component (``with_extra_draws``; ``draw`` None: the components repeated as decoded).
    ``probabilities`` (B, modes): ``ModeRanks.probabilities``."""
    agents, components = logits.shape
    ranks = rank_components(logits, modes)
    offset = torch.arange(agents, device=logits.device)[:, None] * components
    rows = (offset + ranks.chosen).reshape(-1)
    means = out.means[rows]
    dists = None
    if out.dists is not None:
        dists = tuple(Bivariate(d.mu[rows], d.sigma[rows], d.rho[rows]) for d in out.dists)
    values = with_extra_draws(out.values[rows], dists, ranks.extra, draw)
    return StreamOutput(values, means, dists, modes, probabilities=ranks.probabilities)
