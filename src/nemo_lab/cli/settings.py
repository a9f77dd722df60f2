"""The settings of every ``key=value`` command: plain dataclasses, checked by OmegaConf (types,
unknown keys, required values). The command implementations receive them as keyword arguments.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import MISSING


@dataclass
class PredictSettings:
    """Forecast every track of a video K modes ahead; write forecasts.jsonl and forecast.mp4.

    example: nemo-lab predict ckpt=outputs/rnn_ae/RUN video=demo/video.mp4
             tracks=demo/tracks.csv imu=demo/imu.csv out=demo/forecast
    ckpt is a run folder or a checkpoint file; tracks: frame,track_id,x1,y1,x2,y2 (0-based
    frames unless frame_offset; a folder of frames numbered from 1 must give it); imu:
    frame_id,speed_mps,yaw_rate_rps (frame_id 0-based: frame_offset is the tracks file's only).
    forecasts.jsonl numbers frames from 0.
    """

    ckpt: str = MISSING
    video: str = MISSING
    tracks: str = MISSING
    imu: str = MISSING
    out: str = "predictions"
    k: int = 10
    top_modes: int | None = None  # modes drawn per track in the video (ranked); None: 3, or k
    fps: float | None = None
    frame_offset: int | None = None  # None: 0, but a folder numbered from 1 must say
    flow_preset: str | None = None  # None: fast (DIS); a row that reads no flow takes neither
    flow_downscale: float | None = None  # None: 0.5, or finer for a video smaller than training's
    video_out: bool = True
    seed: int = 0


@dataclass
class ExportSettings:
    """Export a trained row's deterministic (mean) forecaster for use without nemo_lab.

    example: nemo-lab export ckpt=outputs/rnn_ae/RUN out=forecaster.pt format=torchscript
    Inputs and outputs are boxes x1 y1 x2 y2 px; format torchscript or onnx (.onnx).
    """

    ckpt: str = MISSING
    out: str = "forecaster.pt"
    format: str = "torchscript"


@dataclass
class ReportSettings:
    """Tabulate run folders against the paper: results.md / .csv / .html and figures.

    example: nemo-lab report runs=multirun/table2 table=2 out=experiments/table2
    runs: one folder or a list [a,b]; table: 1, 2 or null (every table with runs).
    """

    runs: list[str] = MISSING
    table: int | None = None
    out: str = "."
    command: str | None = None
    wall_time_s: float | None = None
    allow_debug: bool = False  # tabulate smoke / fast-dev runs (marked as such) instead of refusing


@dataclass
class ReplaySettings:
    """Other validation schedules replayed on the validation curves runs logged: the epoch each
    would have stopped at, its checkpoint's validation score, without training again.

    example: nemo-lab replay runs=multirun/kitti every=[2,4] patience=[8] stage=box
    every: validate every n-th epoch; patience: early stopping's, in epochs (each value of
    one list with each of the other is one schedule); stage: box (the box or joint stage) or
    ego.
    """

    runs: list[str] = MISSING
    every: list[int] = MISSING
    patience: list[int] = MISSING
    stage: str = "box"


@dataclass
class BenchSettings:
    """Speed figures, each beside its baseline measured in the same run.

    example: nemo-lab bench json=bench.json quick=true
    """

    json: str | None = None
    quick: bool = False  # under a minute: small batches only, no compiled path, no projection
    compile: bool = True  # also measure torch.compile (reports its compile time)
    threads: int = 1  # torch intra-op threads, as a run uses by default


@dataclass
class SyntheticSettings:
    """Write the synthetic world as a dataset in our layout.

    example: nemo-lab data synthetic out=/tmp/world seed=0 videos=230
    """

    out: str = MISSING
    seed: int = 0
    videos: int = 230


@dataclass
class RenderSettings:
    """Render one synthetic video with its tracks and IMU CSVs (the inputs predict takes).

    example: nemo-lab data render out=demo
    """

    out: str = MISSING
    seed: int = 0
    videos: int = 8  # size of the world to draw from
    video: int = 0  # which video of that world
    scale: float = 0.25  # of 1920 x 1200
    frames: bool = False  # PNG frames instead of an MP4


@dataclass
class KittiSettings:
    """Convert KITTI tracking (official download or derived pose files) to our layout.

    example: nemo-lab data kitti root=../shared/data/kitti_tracking out=kitti_dataset
    """

    root: str = MISSING
    out: str = MISSING
    sequences: list[int] | None = None
    layout: str = "auto"
    classes: list[str] = field(default_factory=lambda: ["Car", "Van", "Truck"])
    smoothing_frames: int = 1
    metric_orb: bool = False  # keep ORB translation in metres (default: unit length)


@dataclass
class FromVideoSettings:
    """Build a dataset in our layout from a video, its tracks CSV and an IMU CSV, with flow.

    example: nemo-lab data from-video video=demo/video.mp4 tracks=demo/tracks.csv
             imu=demo/imu.csv out=demo_dataset
    """

    video: str = MISSING
    tracks: str = MISSING
    imu: str = MISSING
    out: str = MISSING
    method: str = "dis"
    preset: str = "fast"
    downscale: float = 0.5
    fps: float | None = None
    frame_offset: int | None = None  # None: 0, but a folder numbered from 1 must say


@dataclass
class ValidateSettings:
    """Check a dataset folder in our layout and print what it holds.

    example: nemo-lab data validate root=/tmp/world
    """

    root: str = MISSING
    t_obs: int = 10
    t_pred: int = 20
    stride: int = 1
