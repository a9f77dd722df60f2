"""Figures like the paper's: ego speed / yaw rate forecasts with their +-1 sigma band (Figs. 4,
6), box-centre forecasts on the image canvas with K modes coloured by ego mode and the final
boxes (Figs. 3, 5, 7), and minADE / minFDE against K."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle

MODE_COLOURS = plt.get_cmap("tab10")


def ego_forecast_figure(
    path: str | Path,
    dt: float,
    past: np.ndarray,
    future: np.ndarray,
    forecasts: Mapping[str, tuple[np.ndarray, np.ndarray | None]],
) -> Path:
    """One column per example window, rows speed and yaw rate.

    ``past`` (N, T_obs, 2), ``future`` (N, T_pred, 2); ``forecasts`` maps a model name to its
    mean (N, T_pred, 2) and standard deviation (N, T_pred, 2) or None.
    """
    n = past.shape[0]
    fig, axes = plt.subplots(2, n, figsize=(4 * n, 5), squeeze=False, sharex=True)
    t_past = (np.arange(past.shape[1]) - past.shape[1] + 1) * dt
    t_future = (np.arange(future.shape[1]) + 1) * dt
    for col in range(n):
        for row, (label, unit) in enumerate((("speed", "m/s"), ("yaw rate", "rad/s"))):
            ax = axes[row, col]
            ax.plot(t_past, past[col, :, row], "k.-", label="past")
            ax.plot(t_future, future[col, :, row], "g.-", label="ground truth")
            for i, (name, (mean, std)) in enumerate(forecasts.items()):
                style = "--" if std is None else "-"
                (line,) = ax.plot(t_future, mean[col, :, row], style, color=f"C{i}", label=name)
                if std is not None:
                    ax.fill_between(
                        t_future,
                        mean[col, :, row] - std[col, :, row],
                        mean[col, :, row] + std[col, :, row],
                        color=line.get_color(),
                        alpha=0.2,
                        label=f"{name} ±1σ",
                    )
            ax.set_ylabel(f"{label} [{unit}]")
            ax.grid(alpha=0.3)
        axes[1, col].set_xlabel("time from last observation [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def box_forecast_figure(
    path: str | Path,
    image_size: tuple[int, int],
    past: np.ndarray,
    future: np.ndarray,
    modes: np.ndarray,
    title: str,
) -> Path:
    """Box centres on the image canvas, one panel per example.

    ``past`` (N, T_obs, 4), ``future`` (N, T_pred, 4), ``modes`` (N, K, T_pred, 4), all as
    centre x, centre y, width, height in pixels; mode k is drawn in colour k (ego mode k
    conditioned box mode k), its final box as a thin rectangle.
    """
    width, height = image_size
    n = past.shape[0]
    fig, axes = plt.subplots(1, n, figsize=(5 * n, 5 * height / width + 0.8), squeeze=False)
    for col in range(n):
        ax = axes[0, col]
        for k in range(modes.shape[1]):
            colour = MODE_COLOURS(k % 10)
            ax.plot(modes[col, k, :, 0], modes[col, k, :, 1], "-", color=colour, lw=1, alpha=0.8)
            cx, cy, w, h = modes[col, k, -1]
            ax.add_patch(
                Rectangle(
                    (cx - w / 2, cy - h / 2),
                    max(w, 1),
                    max(h, 1),
                    fill=False,
                    ec=colour,
                    lw=0.6,
                    alpha=0.7,
                )
            )
        ax.plot(past[col, :, 0], past[col, :, 1], "k.-", label="past")
        ax.plot(future[col, :, 0], future[col, :, 1], "g.-", label="ground truth")
        cx, cy, w, h = future[col, -1]
        ax.add_patch(Rectangle((cx - w / 2, cy - h / 2), w, h, fill=False, ec="g", lw=1.5))
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)
        ax.set_aspect("equal")
        ax.set_xlabel("x [px]")
    axes[0, 0].set_ylabel("y [px]")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{title}: K={modes.shape[1]} modes (colour = ego mode), final boxes")
    fig.tight_layout()
    return _save(fig, path)


def min_error_vs_k_figure(
    path: str | Path, curves: Mapping[str, Mapping[str, Sequence[float]]], unit: str
) -> Path:
    """``curves[name] = {"ade": [...], "fde": [...]}`` for K = 1, 2, ...; one panel each."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, (name, curve) in enumerate(curves.items()):
        for ax, key in zip(axes, ("ade", "fde"), strict=True):
            values = curve[key]
            ax.plot(np.arange(1, len(values) + 1), values, ".-", color=f"C{i}", label=name)
    for ax, key in zip(axes, ("minADE", "minFDE"), strict=True):
        ax.set_xlabel("K (samples)")
        ax.set_ylabel(f"{key} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
