"""Figures that tell the truth: validation points where they were taken, each unit on its own
axis, box panels at one scale and cut at the image, debug rows marked in the report."""

from __future__ import annotations

import numpy as np

from nemo_lab.run.figures import training_curves
from nemo_lab.viz.figures import training_curves_plot


def _log(folder, stage: str, rows: list[dict]) -> None:
    path = folder / "csv" / stage / "attempt_1" / "metrics.csv"
    path.parent.mkdir(parents=True)
    columns = sorted({c for r in rows for c in r})
    lines = [",".join(columns)] + [",".join(str(r.get(c, "")) for c in columns) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def test_validation_points_are_drawn_at_the_epochs_they_were_taken(tmp_path):
    """Joint stage validated every 2nd of 8 epochs: its points at epochs 2, 4, 6, 8 (after
    the epoch), in pixels on their own axis; the ego stage's in metres on another panel."""
    joint = [{"epoch": e, "train/loss": 1.0 / (e + 1)} for e in range(8)]
    joint += [{"epoch": e, "val/loss": 0.5, "val/ade_px_top1": 20.0 - e} for e in (1, 3, 5, 7)]
    ego = [{"epoch": e, "train/loss": 1.0, "val/ade_m_top1": 0.3} for e in range(3)]
    _log(tmp_path, "joint", joint)
    _log(tmp_path, "ego", ego)
    stages = training_curves(tmp_path)
    assert stages["joint"]["val/ade"] == {"epoch": [2, 4, 6, 8], "value": [19.0, 17.0, 15.0, 13.0]}
    assert stages["joint"]["train/loss"]["epoch"] == list(range(1, 9))
    fig = training_curves_plot(stages)
    panels = {ax.get_title(): ax for ax in fig.axes if ax.get_title()}
    assert set(panels) == {"ego", "joint"}
    units = {}
    for ax in fig.axes:
        for line in ax.get_lines():
            if "ADE" in str(line.get_label()):
                units[ax.get_ylabel()] = list(line.get_xdata())
    assert units == {
        "validation top-1 ADE (m)": [1, 2, 3],
        "validation top-1 ADE (px)": [2, 4, 6, 8],
    }


def test_box_panels_share_one_scale_and_a_mode_leaving_the_image_does_not_zoom_out(tmp_path):
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_hex

    from nemo_lab.viz import figures

    steps = np.arange(10, dtype=float)[:, None]
    past = np.stack([np.hstack([100 + steps, 100 + 0 * steps, 20 + 0 * steps, 10 + 0 * steps])] * 2)
    future = past + np.array([10.0, 0.0, 0.0, 0.0])
    modes = np.repeat(future[:, None], 4, 1).copy()
    modes[1, 3, :, 0] += np.linspace(0, 5000, 10)  # a mode that leaves the image
    shown = {}
    original = figures._save

    def keep(fig, path):
        shown["axes"] = [ax for ax in fig.axes if ax.get_xlabel()]
        shown["limits"] = [(ax.get_xlim(), ax.get_ylim()) for ax in shown["axes"]]
        shown["lines"] = [
            [(line.get_label(), to_hex(line.get_color())) for line in ax.get_lines()]
            for ax in shown["axes"]
        ]
        return original(fig, path)

    figures._save = keep
    try:
        figures.box_forecast_figure(
            tmp_path / "b.png", (640, 480), past, future, modes, "t", np.tile(np.arange(4), (2, 1))
        )
    finally:
        figures._save = original
        plt.close("all")
    widths = [x[1] - x[0] for x, _ in shown["limits"]]
    assert widths[0] == widths[1] < 700  # one scale, the image's width at most
    for lines in shown["lines"]:  # no mode in the truth's colour
        truth = {colour for label, colour in lines if label == "truth"}
        modes_drawn = {colour for label, colour in lines if label not in ("truth", "past")}
        assert len(truth) == 1 and not truth & modes_drawn and len(modes_drawn) == 4
    assert (tmp_path / "b.png").stat().st_size > 0
