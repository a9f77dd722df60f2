"""``python -m nemo_lab.data.validate DIR``: check a dataset folder, print what it holds.

Exit status 0 with a summary (videos, tracks, frames, windows) when every file is valid; 1 with
``file: field: problem (expected ...)`` for the first problem found.
"""

from __future__ import annotations

import argparse
import sys

from nemo_lab.core.errors import DataError
from nemo_lab.data.sources.store import read_dataset
from nemo_lab.data.windows import WindowSpec, cut_box_windows, cut_ego_windows


def summarise(root: str, spec: WindowSpec) -> dict[str, int | bool]:
    """Read and validate ``root``; count what a run would see with window ``spec``."""
    dataset = read_dataset(root)
    recs = dataset.recordings
    everything = range(len(recs))
    return {
        "videos": len(recs),
        "tracks": sum(len(r.tracks) for r in recs),
        "frames": sum(int(r.frame_ids.size) for r in recs),
        "track_frames": sum(len(t) for r in recs for t in r.tracks),
        "ego_windows": len(cut_ego_windows(recs, everything, spec)),
        "box_windows": len(cut_box_windows(recs, everything, spec, with_flow=False)),
        "has_flow": dataset.has_flow,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Validate a nemo_lab dataset folder.")
    parser.add_argument("root", help="dataset folder (with manifest.json)")
    parser.add_argument("--t-obs", type=int, default=10)
    parser.add_argument("--t-pred", type=int, default=20)
    parser.add_argument("--stride", type=int, default=1)
    args = parser.parse_args(argv)
    try:
        summary = summarise(args.root, WindowSpec(args.t_obs, args.t_pred, args.stride))
    except DataError as err:
        print(f"invalid dataset: {err}", file=sys.stderr)
        return 1
    print(f"valid dataset {args.root}")
    for key, value in summary.items():
        print(f"  {key:<13} {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
