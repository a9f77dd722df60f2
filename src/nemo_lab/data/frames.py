"""A video's frames, from a video file (OpenCV) or a folder of numbered images, and what a
video says about them (its frame rate, how many frames it holds); a frame's size is read from
its header and bounded before anything is decoded."""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import read_bytes_prefix, require_regular_file
from nemo_lab.data.recording import FRAME_INTERVAL_S, same_frame_interval

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
# How a folder of frames may be numbered: from 0 (KITTI) or from 1 (MOT's img1/, whose tracks
# must say how they number it: tracks_frame_offset). The tracks and IMU files name a frame by its
# place in the folder, so a clip numbered from 5 by its file names had been read five frames off.
FIRST_FRAME_NUMBERS = (0, 1)
MAX_FRAME_PIXELS = 64_000_000  # 8K video is 33 Mpx; a larger "frame" is refused undecoded
_HEADER_BYTES = 1 << 20  # a JPEG's size can follow up to 64 KB of metadata segments
_JPEG_FRAME_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_header_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG, JPEG or BMP file read from its header, without decoding it
    (a 400 KB PNG can declare 20000 x 20000 pixels: 1.2 GB once decoded)."""
    head = read_bytes_prefix(path, _HEADER_BYTES, "frame")
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head[:2] == b"BM" and len(head) >= 26:
        width = int.from_bytes(head[18:22], "little", signed=True)
        return abs(width), abs(int.from_bytes(head[22:26], "little", signed=True))
    if head[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(head) and head[i] == 0xFF:
            marker, length = head[i + 1], int.from_bytes(head[i + 2 : i + 4], "big")
            if marker in _JPEG_FRAME_MARKERS:
                height = int.from_bytes(head[i + 5 : i + 7], "big")
                return int.from_bytes(head[i + 7 : i + 9], "big"), height
            i += 2 + length
    raise DataError(str(path), "frame", "not a PNG, JPEG or BMP image (no size in its header)")


def check_frame_size(where: str, width: int, height: int) -> None:
    """Refuse a frame that would decode to more than ``MAX_FRAME_PIXELS`` (or to nothing)."""
    if not 0 < width * height <= MAX_FRAME_PIXELS:
        raise DataError(
            where, "frame", f"{width} x {height} px", f"at most {MAX_FRAME_PIXELS} pixels"
        )


def frame_files(folder: Path) -> list[Path]:
    """A folder of frames in frame order: every image is named by its frame number
    (``000042.png``), sorted by that number, not by the name's characters (``10.png`` after
    ``9.png``), and the numbers run without a gap (a missing frame would shift every later
    frame by one) from one of ``FIRST_FRAME_NUMBERS``."""
    numbered = []
    for path in folder.iterdir():
        if path.suffix.lower() not in IMAGE_SUFFIXES or path.name.startswith("."):
            continue
        if not path.stem.isdigit():
            raise DataError(
                str(path), "frame", "not named by its frame number", "names like 000042.png"
            )
        numbered.append((int(path.stem), path))
    if not numbered:
        raise DataError(str(folder), "frames", "no image files", f"files {IMAGE_SUFFIXES}")
    numbered.sort()
    numbers = [n for n, _ in numbered]
    pairs = list(itertools.pairwise(numbers))
    twice = next((n for n, m in pairs if n == m), None)
    if twice is not None:
        raise DataError(str(folder), "frames", f"frame {twice} twice", "one image per frame")
    gap = next((n for n, m in pairs if m != n + 1), None)
    if gap is not None:
        raise DataError(
            str(folder),
            "frames",
            f"frame {gap + 1} missing (frames {numbers[0]}..{numbers[-1]})",
            "one image for every frame",
        )
    if numbers[0] not in FIRST_FRAME_NUMBERS:
        raise DataError(
            str(folder),
            "frames",
            f"numbered from {numbers[0]} ({numbered[0][1].name})",
            "frames numbered from 0, or from 1 as in MOT's img1/: a frame's id in the IMU file "
            "(and the tracks file, less frame_offset) is its place in the folder, so renumber a "
            "clip cut from a longer video",
        )
    return [path for _, path in numbered]


def tracks_frame_offset(video: str | Path, frame_offset: int | None) -> int:
    """What a tracks file's frame numbers are less the video's 0-based frames: ``frame_offset``
    as given; not given, 0 for a video file or a folder numbered from 0, and refused for a folder
    numbered from 1, whose tracks may number frames by file name (MOT's gt.txt) or by place
    from 0: either reads, one of them a frame off, without a word."""
    if frame_offset is not None:
        if frame_offset < 0:
            raise DataError("arguments", "frame_offset", f"{frame_offset}", "0 or more")
        return frame_offset
    source = Path(video)
    if not source.is_dir():
        return 0
    first = frame_files(source)[0]
    if int(first.stem) == 0:
        return 0
    raise DataError(
        str(source),
        "frame_offset",
        f"not given, and the frames are numbered from 1 ({first.name})",
        "frame_offset=1 if the tracks file numbers frames by their file names (MOT's gt.txt), "
        "frame_offset=0 if by their place in the folder from 0",
    )


def _open_video(source: Path) -> cv2.VideoCapture:
    """An opened capture of a video file whose declared frame size is within bounds."""
    require_regular_file(source, "video")
    capture = cv2.VideoCapture(str(source))
    if not capture.isOpened():
        raise DataError(str(source), "video", "OpenCV cannot open it")
    width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    try:
        check_frame_size(str(source), width, height)
    except DataError:
        capture.release()
        raise
    return capture


def _decoded(source: Path) -> Iterator[tuple[str, np.ndarray]]:
    """(where, BGR frame) of a video file or of a folder of images, in order; each frame's size
    is read from its header and checked before it is decoded."""
    if source.is_dir():
        size = None
        for path in frame_files(source):
            header = image_header_size(path)
            check_frame_size(str(path), *header)
            if size is not None and header != size:
                raise DataError(
                    str(path),
                    "frame",
                    f"{header[0]} x {header[1]} px",
                    f"{size[0]} x {size[1]} px like the first frame",
                )
            size = header
            frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if frame is None:
                raise DataError(str(path), "frame", "unreadable image")
            yield str(path), frame
        return
    capture = _open_video(source)
    try:
        index = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            yield f"{source} frame {index}", frame
            index += 1
    finally:
        capture.release()


def read_frames(source: str | Path) -> Iterator[np.ndarray]:
    """BGR frames of a video file (cv2.VideoCapture) or of a folder of images (sorted).

    A source with no frame, or whose frames change size, is a ``DataError`` naming where.
    """
    source = Path(source)
    if not source.exists():
        raise DataError(str(source), "video", "no such file or folder")
    size = None
    for where, frame in _decoded(source):
        if size is None:
            size = frame.shape[:2]
        elif frame.shape[:2] != size:
            raise DataError(
                where,
                "frame",
                f"{frame.shape[1]} x {frame.shape[0]} px",
                f"{size[1]} x {size[0]} px like the first frame",
            )
        yield frame
    if size is None:
        raise DataError(str(source), "video", "no frames", "at least one decodable frame")


def count_frames(source: str | Path, progress: bool = False) -> int:
    """How many frames ``source`` holds: a folder's images by their names, a video file's
    frames by grabbing each (decoded, never converted into an image), as ``read_frames`` would
    yield them; ``progress``: a bar over a file's frames (the count its container declares)."""
    source = Path(source)
    if source.is_dir():
        return len(frame_files(source))
    capture = _open_video(source)
    try:
        grabs: Iterator[bool] = iter(capture.grab, False)
        if progress:
            from tqdm import tqdm

            declared = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None
            grabs = tqdm(grabs, total=declared, desc="counting frames", unit="frame")
        return sum(1 for _ in grabs)
    finally:
        capture.release()


def video_fps(source: str | Path) -> float | None:
    """Frames per second a video file declares (None for a folder of frames or if unknown)."""
    source = Path(source)
    if source.is_dir():
        return None
    require_regular_file(source, "video")
    capture = cv2.VideoCapture(str(source))
    fps = capture.get(cv2.CAP_PROP_FPS) if capture.isOpened() else 0.0
    capture.release()
    return float(fps) if fps and fps > 0 else None


def frame_rate(video: str | Path, fps: float | None, assumed: float | None = None) -> float:
    """The video's frames per second: ``fps`` as given (one a frame interval of
    ``FRAME_INTERVAL_S`` has; 0 is no "unset"; another rate than the file declares is logged),
    else what the file declares, else ``assumed`` (a caller that knows the rate it needs), else
    refused: a folder of frames says no rate, and a guessed one would set every step's length."""
    declared = video_fps(video)
    low, high = (1.0 / dt for dt in reversed(FRAME_INTERVAL_S))
    given = fps if fps is not None else declared
    if given is not None and not low < given <= high:  # a file's: a container's time base, say
        what = f"{fps}" if fps is not None else f"{declared:g} (the file's)"
        raise DataError(str(video), "fps", what, f"a frame rate in ({low:.3g}, {high:g}]")
    if fps is not None:
        if declared is not None and not same_frame_interval(1.0 / fps, 1.0 / declared):
            log.warning("%s: fps=%s taken, the file declares %s", video, fps, declared)
        return float(fps)
    rate = declared or assumed
    if rate is None:
        raise DataError(str(video), "fps", "the video does not say its frame rate", "fps=RATE")
    return rate
