"""Figures like the paper's: ego speed / yaw rate forecasts with their +-1 sigma band (Figs. 4,
6), box-centre forecasts around their track with K modes coloured by ego mode and the final
boxes (Figs. 3, 5, 7); and ours: minADE / minFDE against K, paper against ours, a run's
training curves and the reliability of its distribution over the horizon."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle

from nemo_lab.core.files import atomic_write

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


BOXES_SHOWN = 3  # final boxes drawn per panel: the model's most likely modes


def box_forecast_figure(
    path: str | Path,
    image_size: tuple[int, int],
    past: np.ndarray,
    future: np.ndarray,
    modes: np.ndarray,
    title: str,
    ranks: np.ndarray | None = None,
) -> Path:
    """Box centres, one panel per example, every panel at one scale, centred on its track and
    cut at the image edges (a mode leaving the image does not zoom its panel out).

    ``past`` (N, T_obs, 4), ``future`` (N, T_pred, 4), ``modes`` (N, K, T_pred, 4), all as
    centre x, centre y, width, height in pixels. Past and truth are black (the truth dashed,
    its final box dashed); mode k is drawn in colour k (ego mode k conditioned box mode k),
    the final boxes of the ``BOXES_SHOWN`` most likely modes (``ranks`` (N, K), 0 = the model's
    own most likely; else the first modes) as thin rectangles, the most likely mode thick and
    on top.
    """
    width, height = image_size
    n, k_modes = past.shape[0], modes.shape[1]
    ranks = np.tile(np.arange(k_modes), (n, 1)) if ranks is None else ranks
    boxes = np.concatenate([past, future, modes.reshape(n, -1, 4)], 1)
    low = np.clip(boxes[..., :2] - boxes[..., 2:] / 2, 0, [width, height]).min(1)  # (N, 2)
    high = np.clip(boxes[..., :2] + boxes[..., 2:] / 2, 0, [width, height]).max(1)
    side = float((high - low).max()) * 1.15 + 10  # one scale for every panel
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.6), squeeze=False)
    for col in range(n):
        ax = axes[0, col]
        for k in np.argsort(-ranks[col]):  # the most likely mode drawn last, on top
            colour = MODE_COLOURS(int(k) % 10)
            top = ranks[col, k] == 0
            ax.plot(
                modes[col, k, :, 0],
                modes[col, k, :, 1],
                "-",
                color=colour,
                lw=2.6 if top else 0.9,
                alpha=1.0 if top else 0.7,
                zorder=4 if top else 2,
            )
            if ranks[col, k] < BOXES_SHOWN:
                cx, cy, w, h = modes[col, k, -1]
                ax.add_patch(
                    Rectangle(
                        (cx - w / 2, cy - h / 2),
                        max(w, 1),
                        max(h, 1),
                        fill=False,
                        ec=colour,
                        lw=1.6 if top else 0.8,
                        zorder=4 if top else 2,
                    )
                )
        ax.plot(past[col, :, 0], past[col, :, 1], "k.-", lw=1.2, label="past", zorder=3)
        ax.plot(future[col, :, 0], future[col, :, 1], "k--", lw=1.2, label="truth", zorder=3)
        for box, style in ((past[col, -1], "-"), (future[col, -1], "--")):
            cx, cy, w, h = box
            ax.add_patch(
                Rectangle(
                    (cx - w / 2, cy - h / 2), w, h, fill=False, ec="k", ls=style, lw=1.4, zorder=3
                )
            )
        mx, my = (low[col] + high[col]) / 2
        ax.add_patch(Rectangle((0, 0), width, height, fill=False, ec="0.6", ls=":", lw=1))
        ax.set_xlim(mx - side / 2, mx + side / 2)
        ax.set_ylim(my + side / 2, my - side / 2)
        ax.set_aspect("equal")
        ax.set_xlabel("x [px]")
        ax.grid(alpha=0.2)
    axes[0, 0].set_ylabel("y [px]")
    axes[0, 0].legend(fontsize=7, loc="best")
    handles = [plt.Line2D([], [], color=MODE_COLOURS(k % 10), lw=2) for k in range(k_modes)]
    labels = [f"mode {k + 1}" for k in range(k_modes)]
    fig.legend(
        handles,
        labels,
        loc="lower center",
        ncol=min(k_modes, 10),
        fontsize=7,
        title=f"colour = ego mode k -> box mode k (thick: the model's most likely; final boxes "
        f"of the {BOXES_SHOWN} most likely)",
        title_fontsize=7,
        frameon=False,
    )
    fig.suptitle(f"{title}: K={k_modes} modes, one scale for all panels (dotted: image edge)")
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    return _save(fig, path)


def min_error_vs_k_figure(
    path: str | Path,
    curves: Mapping[str, Mapping[str, Sequence[float]]],
    unit: str,
    references: Mapping[str, tuple[float, float]] | None = None,
) -> Path:
    """``curves[name] = {"min_ade": [...], "min_fde": [...]}`` for K = 1, 2, ...: the lowest
    ADE and the lowest FDE among the first K samples; ``references[name] = (ADE, FDE)`` of
    deterministic rows (e.g. Const-Vel) as horizontal lines."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    longest = 1
    for i, (name, curve) in enumerate(curves.items()):
        for ax, key in zip(axes, ("min_ade", "min_fde"), strict=True):
            values = curve[key]
            longest = max(longest, len(values))
            ax.plot(np.arange(1, len(values) + 1), values, ".-", color=f"C{i}", label=name)
    for j, (name, (ade, fde)) in enumerate((references or {}).items()):
        for ax, value in zip(axes, (ade, fde), strict=True):
            ax.axhline(value, color="0.3", ls=("--", ":", "-.")[j % 3], lw=1, label=name)
    for ax, key in zip(axes, ("minADE", "minFDE"), strict=True):
        ax.set_xlabel("K (samples)")
        ax.set_ylabel(f"{key} [{unit}]")
        ax.set_xticks(range(1, longest + 1, max(1, longest // 10)))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def paper_vs_ours_figure(
    path: str | Path,
    labels: Sequence[str],
    metrics: Sequence[str],
    paper: Sequence[Sequence[float | None]],
    ours: Sequence[Sequence[float | None]],
    spread: Sequence[Sequence[float | None]],
) -> Path:
    """One panel per metric: the paper's value and ours (mean, +- std) for every row."""
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(5.5 * len(metrics), 0.45 * len(labels) + 1.6), squeeze=False
    )
    y = np.arange(len(labels))
    for m, ax in enumerate(axes[0]):
        ours_m = np.array([np.nan if v[m] is None else v[m] for v in ours], dtype=float)
        err = np.array([0 if v[m] is None else v[m] for v in spread], dtype=float)
        paper_m = np.array(
            [np.nan if v is None or v[m] is None else v[m] for v in paper], dtype=float
        )
        ax.barh(y - 0.2, paper_m, height=0.38, color="0.7", label="paper (HEV-I)")
        ax.barh(y + 0.2, ours_m, height=0.38, xerr=err, color="C0", label="ours")
        ax.set_yticks(y, labels, fontsize=8)
        ax.invert_yaxis()
        ax.set_title(metrics[m], fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def training_curves_figure(path: str | Path, stages: Mapping[str, Mapping[str, Any]]) -> Path:
    """``training_curves_plot`` saved to ``path``."""
    return _save(training_curves_plot(stages), path)


def training_curves_plot(stages: Mapping[str, Mapping[str, Any]]) -> plt.Figure:
    """One panel per training stage: ``stages[stage]["train/loss" | "val/loss" | "val/ade"]``
    = ``{"epoch": [...], "value": [...]}`` (each at the epochs it was logged), the losses on
    the left axis and the validation top-1 ADE that picks the checkpoint on the right one, in
    the stage's unit (``stages[stage]["unit"]``)."""
    fig, axes = plt.subplots(1, len(stages), figsize=(5 * len(stages), 3.6), squeeze=False)
    for ax, (stage, series) in zip(axes[0], stages.items(), strict=True):
        for key, style in (("train/loss", "-"), ("val/loss", "--")):
            line = series.get(key) or {}
            if line.get("value"):
                ax.plot(line["epoch"], line["value"], style, color="C0", label=key)
        ax.set_xlabel("epoch")
        ax.set_ylabel("loss")
        ax.set_title(stage)
        ax.grid(alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        ade = series.get("val/ade") or {}
        if ade.get("value"):
            right = ax.twinx()
            unit = series.get("unit", "")
            right.plot(
                ade["epoch"], ade["value"], "o-", color="C1", label=f"val top-1 ADE ({unit})"
            )
            right.set_ylabel(f"validation top-1 ADE ({unit})")
            more_handles, more_labels = right.get_legend_handles_labels()
            handles, labels = handles + more_handles, labels + more_labels
        ax.legend(handles, labels, fontsize=7)
    fig.tight_layout()
    return fig


def reliability_figure(
    path: str | Path, streams: Mapping[str, Mapping[str, Sequence]], dt: Mapping[str, float]
) -> Path:
    """Per stream, the calibrated coverage of each level's ellipse at every step of the
    horizon (solid) against the level itself (dashed): a distribution right at one horizon and
    too narrow or wide at another shows as a line leaving its dash."""
    fig, axes = plt.subplots(1, len(streams), figsize=(5.5 * len(streams), 4), squeeze=False)
    for ax, (stream, reliability) in zip(axes[0], streams.items(), strict=True):
        steps = len(reliability["coverage"][0])
        seconds = np.arange(1, steps + 1) * dt[stream]
        for i, (level, row) in enumerate(
            zip(reliability["levels"], reliability["coverage"], strict=True)
        ):
            colour = MODE_COLOURS(i)
            ax.plot(seconds, row, color=colour, label=f"level {level:.2f}")
            ax.axhline(level, color=colour, linestyle="--", linewidth=0.8)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel("share of the truth inside the ellipse")
        ax.set_title(f"{stream}: calibrated coverage over the horizon")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    try:
        atomic_write(path, lambda handle: fig.savefig(handle, dpi=90, format="png"))
    finally:
        plt.close(fig)
    return path
