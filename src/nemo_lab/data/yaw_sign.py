"""Whether a recording's ego yaw rate turns the way its image moves.

A left turn (a positive yaw rate: counterclockwise, as OXTS and our IMU CSV define it) sweeps
the scene right across a forward camera, so the boxes of the tracks move right with it. A log
whose yaw rate is clockwise-positive passes every bound and forecasts every ego future turning
the wrong way. Over the frames of a video that turns, the median horizontal step of its boxes
follows the yaw rate: correlation 0.72 to 0.80 on the seven KITTI tracking sequences that turn
(yaw-rate spread over ``MIN_YAW_SPREAD``), and above -0.3 on all 85 such videos of the
synthetic world (70 of them above 0.5); a negated log reads the negative of these.
"""

from __future__ import annotations

import logging

import numpy as np

from nemo_lab.data.recording import Recording

log = logging.getLogger(__name__)
MIN_FRAMES = 30  # frames with a box step needed to judge
MIN_YAW_SPREAD = 0.05  # rad/s, the yaw rate's standard deviation there: a video that turns
AGAINST = -0.5  # a correlation below this: the yaw rate runs against the image


def yaw_image_correlation(rec: Recording) -> tuple[float, int] | None:
    """The correlation of the yaw rate with the median horizontal step of the boxes (px, of
    every track holding a frame and the one before it) over the frames that have a step, and
    their number; None where too few frames have one or the video does not turn."""
    rows, steps = [], []
    for track in rec.tracks:
        centre = 0.5 * (track.boxes[:, 0] + track.boxes[:, 2])
        track_rows, follows = track.step_rows(rec.frame_ids)
        rows.append(track_rows)
        steps.append(np.diff(centre)[follows])
    if not rows:
        return None
    row, step = np.concatenate(rows), np.concatenate(steps)
    order = np.argsort(row, kind="stable")
    row, step = row[order], step[order]
    frames, starts = np.unique(row, return_index=True)
    median = np.array([np.median(part) for part in np.split(step, starts[1:])])
    if rec.ego_valid is not None:  # a filled-in frame's odometry says nothing
        measured = rec.ego_valid[frames]
        frames, median = frames[measured], median[measured]
    if frames.size < MIN_FRAMES:
        return None
    yaw = rec.ego_imu[frames, 1]
    if yaw.std() < MIN_YAW_SPREAD or median.std() == 0:
        return None
    return float(np.corrcoef(yaw, median)[0, 1]), int(frames.size)


def warn_if_yaw_against_image(rec: Recording, source: str) -> None:
    """Log a recording whose yaw rate runs against its boxes' motion (``AGAINST``)."""
    judged = yaw_image_correlation(rec)
    if judged is not None and judged[0] < AGAINST:
        correlation, frames = judged
        log.warning(
            "%s: yaw_rate_rps runs against the image: the boxes move left while it says the car "
            "turns left (correlation %.2f with their horizontal steps over %d frames; expected "
            "positive: counterclockwise-positive, a left turn sweeps the scene right). A "
            "clockwise-positive log: negate it",
            source,
            correlation,
            frames,
        )
