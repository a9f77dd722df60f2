"""Which layout a folder is in, by the files that mark each one, so that a reader refusing a
folder can say which ``data=`` reads it, or that its parent or a sub-folder is the dataset's
root (a KITTI download given as ``data=folder``, one video's folder given as the root)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

# Sub-folders looked into for a misplaced root: a dataset is a folder of its own, not one of
# many in a large tree, and a hint must not cost a walk of the user's disk.
PROBED_SUBFOLDERS = 16
MANIFEST = "manifest.json"  # what marks a dataset in our layout (data/sources/store.py)


def _sub_folders(folder: Path, most: int) -> list[Path]:
    """Up to ``most`` visible sub-folders of ``folder`` in name order ([] if unreadable)."""
    try:
        with os.scandir(folder) as entries:
            names = sorted(e.name for e in entries if not e.name.startswith(".") and e.is_dir())
    except OSError:
        return []
    return [folder / name for name in names[:most]]


def is_ours(folder: Path) -> bool:
    return (folder / MANIFEST).is_file()


def is_kitti(folder: Path) -> bool:
    return (folder / "label_02").is_dir() or (folder / "training" / "label_02").is_dir()


def is_hevi(folder: Path) -> bool:
    """The first video folder holds the FOL layout's ``imu.csv`` and ``tracks/``."""
    first = _sub_folders(folder, 1)
    return bool(first) and (first[0] / "imu.csv").is_file() and (first[0] / "tracks").is_dir()


# data= name -> (what the layout is, its marker)
LAYOUTS: dict[str, tuple[str, Callable[[Path], bool]]] = {
    "folder": ("a dataset in our layout (manifest.json)", is_ours),
    "kitti": ("KITTI tracking (label_02/; `nemo-lab data kitti` converts it)", is_kitti),
    "hevi": ("HEV-I in the FOL layout (<video>/imu.csv, <video>/tracks/)", is_hevi),
}


def layout_hint(root: str | Path, reader: str) -> str:
    """``'; DIR looks like WHAT: data=NAME data.root=DIR'`` for the first of ``root``, its
    parent and its first sub-folders that another reader (or ``reader``, one level off) reads;
    ``''`` when none does. ``reader``: the ``data=`` name that refused ``root``."""
    root = Path(root)
    for folder in (root, root.parent, *_sub_folders(root, PROBED_SUBFOLDERS)):
        for name, (what, marked) in LAYOUTS.items():
            if (folder != root or name != reader) and marked(folder):
                return f"; {folder} looks like {what}: data={name} data.root={folder}"
    return ""
