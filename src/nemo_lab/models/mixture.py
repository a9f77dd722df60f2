"""Modes with probabilities: a trajectory-level mixture head for a stream's decoder.

M components, each one decode of the stream from the encoder state plus the component's own
learned offset, and a logit per component from the encoder state. Training is relaxed
winner-takes-all: the component with the lowest loss on a sample takes weight 1 - ``relax``,
the others share ``relax`` (so no component is left untrained), and the logits learn by
cross-entropy which component wins. A K-mode forecast lists the components by probability
(mode 0 is the most probable: the top-1 forecast); modes beyond M (e.g. the 20 guesses of the
min-error curve) are draws of the components in the same order, extra guesses with probability
0: the forecast's distribution stays the M components' mixture.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from nemo_lab.core.gaussian import Bivariate
from nemo_lab.models.forecast import StreamOutput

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

    def states(self, h: torch.Tensor) -> torch.Tensor:
        """(B, H) encoder states -> (B * M, H), each agent's M component states in a row."""
        return (h[:, None, :] + self.offsets).reshape(-1, h.shape[-1])

    def loss(self, per_component: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        """Relaxed winner-takes-all over ``per_component`` (B, M) losses, plus the
        cross-entropy of ``logits`` (B, M) on each sample's winner; averaged over samples."""
        winner = per_component.detach().argmin(1)
        weights = torch.full_like(per_component, self.relax / (self.components - 1))
        weights.scatter_(1, winner[:, None], 1.0 - self.relax)
        regression = (weights * per_component).sum(1)
        return (regression + nn.functional.cross_entropy(logits, winner, reduction="none")).mean()


def ranked_modes(
    out: StreamOutput,
    logits: torch.Tensor,
    modes: int,
    draw: Callable[[Sequence[Bivariate], list[torch.Tensor | None]], torch.Tensor] | None,
) -> StreamOutput:
    """``modes`` modes per agent from ``out``'s M components (rows B * M, as decoded) and their
    ``logits`` (B, M): the components by probability, then (modes > M) draws of them in the
    same order, ``draw(dists, noise)`` taking one per mode with noise (N, 1, 2) per pair shared
    by its steps (None: the components repeated as decoded). ``probabilities`` (B, modes):
    the components', 0 for the modes beyond them."""
    agents, components = logits.shape
    probabilities = logits.softmax(1)
    order = torch.sort(probabilities, stable=True, dim=1, descending=True).indices  # (B, M)
    slot = torch.arange(modes, device=logits.device) % components  # (K,): the rank of each mode
    chosen = order[:, slot]  # (B, K) component of each mode
    rows = (torch.arange(agents, device=logits.device)[:, None] * components + chosen).reshape(-1)
    means = out.means[rows]
    dists = None
    if out.dists is not None:
        dists = tuple(Bivariate(d.mu[rows], d.sigma[rows], d.rho[rows]) for d in out.dists)
    values = out.values[rows]
    repeat = (torch.arange(modes, device=logits.device) >= components).repeat(agents)
    if draw is not None and dists is not None and bool(repeat.any()):
        noise = [
            torch.randn(rows.shape[0], 1, 2, dtype=means.dtype, device=means.device) for _ in dists
        ]
        values = torch.where(repeat[:, None, None], draw(dists, noise), values)
    weights = probabilities.gather(1, chosen) * (slot == torch.arange(modes, device=slot.device))
    weights = weights / weights.sum(1, keepdim=True)  # fewer modes than components: renormalised
    return StreamOutput(values, means, dists, modes, probabilities=weights)
