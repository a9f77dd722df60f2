"""Which recordings train, validate and test: never windows of one video in two splits.

Three ways, by config: a seeded random split of videos (``data.split``; with
``data.split.held_out`` the videos of one kind are an out-of-distribution test split); explicit
sequence numbers (``data.sequences``, disjoint); sequence-level cross-validation
(``data.folds``): the videos are dealt into ``count`` folds balanced by their number of box
windows (largest first, each to the lightest fold), and fold ``index`` tests on its own videos,
validates on the next fold's and trains on the rest, so every test video is one the model never
trained or validated on; development videos (``data.folds.dev``, where defaults are chosen) are
never a test or validation video of a fold, and ``data.folds.index=dev`` is their own split.
Every split must be non-empty; only an evaluation's ``data.split.test_all`` (``data/loading.py``)
makes every video the test split and the others empty.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.seeding import check_seed

SPLITS = ("train", "val", "test")  # every split of the data


def check_split(val_fraction: float, test_fraction: float, seed: int) -> None:
    """Refuse split settings no split can honour: each split holds at least one video, so a
    fraction of 0 (or 1 or more) cannot be what it says; the seed is a seed numpy takes."""
    for key, value in (("val_fraction", val_fraction), ("test_fraction", test_fraction)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < 1:
            raise ConfigError(
                f"data.split.{key}", f"{value!r}", "a fraction in (0, 1): each split holds a video"
            )
    check_seed(seed, "data.split.seed")


def split_videos(
    n_videos: int, val_fraction: float, test_fraction: float, seed: int, root: str = "data"
) -> dict[str, list[int]]:
    """Split video indices (never windows) into train/val/test, seeded; each split non-empty
    (``root`` names the data in errors)."""
    if n_videos < 3:
        raise DataError(
            root, "videos", f"{n_videos}", "at least 3 videos: one each to train, validate and test"
        )
    order = np.random.default_rng(seed).permutation(n_videos)
    n_test = max(1, round(test_fraction * n_videos))
    n_val = max(1, round(val_fraction * n_videos))
    if n_test + n_val >= n_videos:
        raise ConfigError(
            "data.split.val_fraction",
            f"{val_fraction} with test_fraction {test_fraction} of {n_videos} videos take "
            f"{n_val} + {n_test}, leaving no training video",
            "fractions that leave the training split at least one video",
        )
    return {
        "test": sorted(order[:n_test].tolist()),
        "val": sorted(order[n_test : n_test + n_val].tolist()),
        "train": sorted(order[n_test + n_val :].tolist()),
    }


def split_held_out(
    video_ids: Sequence[str], held_out: str, val_fraction: float, seed: int
) -> dict[str, list[int]]:
    """The videos whose id holds ``held_out`` test; the others train and validate (seeded)."""
    test = [i for i, video in enumerate(video_ids) if held_out in video]
    rest = np.array([i for i, video in enumerate(video_ids) if held_out not in video])
    if not held_out or not test:
        example = video_ids[0] if video_ids else "none"
        raise ConfigError(
            "data.split.held_out",
            f"{held_out!r} is in no video id (first: {example!r})",
            "a text some video ids hold (the synthetic world's: a manoeuvre, e.g. 'left')",
        )
    if len(rest) < 2:
        raise ConfigError(
            "data.split.held_out",
            f"{held_out!r} holds {len(test)} of {len(video_ids)} videos, leaving {len(rest)}",
            "a text that leaves at least two videos to train and validate on",
        )
    order = rest[np.random.default_rng(seed).permutation(len(rest))]
    n_val = min(len(rest) - 1, max(1, round(val_fraction * len(rest))))
    return {
        "test": test,
        "val": sorted(order[:n_val].tolist()),
        "train": sorted(order[n_val:].tolist()),
    }


def refuse_repeats(values: Sequence[int], source: str, field: str) -> None:
    """A sequence listed twice would be read twice: its windows counted twice in training or in
    a test's mean, or (converting) written twice."""
    twice = sorted({v for v in values if list(values).count(v) > 1})
    if twice:
        raise DataError(source, field, f"{twice} given twice", "each sequence once")


def split_by_numbers(
    numbers: Sequence[int | None],
    train: Sequence[int],
    val: Sequence[int],
    test: Sequence[int],
    root: str,
) -> dict[str, list[int]]:
    """Indices of the recordings whose numbers are listed for each split (disjoint lists)."""
    by_number = {n: i for i, n in enumerate(numbers) if n is not None}
    chosen = {"train": list(train), "val": list(val), "test": list(test)}
    for name, listed in chosen.items():
        refuse_repeats(listed, root, f"data.sequences.{name}")
        missing = [n for n in listed if n not in by_number]
        if missing:
            raise DataError(
                root,
                f"data.sequences.{name}",
                f"sequences {missing} not found",
                f"sequences present in the root: {sorted(by_number)}",
            )
        if not listed:
            raise DataError(root, f"data.sequences.{name}", "empty", "at least one sequence")
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        both = sorted(set(chosen[a]) & set(chosen[b]))
        if both:
            raise DataError(
                root, f"data.sequences.{b}", f"{both} also in {a}", "disjoint train/val/test"
            )
    return {name: [by_number[n] for n in listed] for name, listed in chosen.items()}


def deal_folds(weights: Sequence[int], count: int) -> list[list[int]]:
    """Indices dealt into ``count`` folds: heaviest first, each to the fold lightest so far
    (ties to the lower fold), so folds hold similar numbers of windows."""
    folds: list[list[int]] = [[] for _ in range(count)]
    load = [0] * count
    for i in sorted(range(len(weights)), key=lambda i: (-weights[i], i)):
        lightest = min(range(count), key=lambda f: (load[f], f))
        folds[lightest].append(i)
        load[lightest] += weights[i]
    return [sorted(f) for f in folds]


def split_folds(
    weights: Sequence[int],
    count: int,
    index: int | str,
    root: str,
    dev: Sequence[int] = (),
) -> dict[str, list[int]]:
    """Fold ``index`` of ``count``: test on it, validate on the next fold, train on the rest.

    ``dev`` (indices): the development videos, where every default is chosen; they are never
    dealt into a fold, so never a test or validation video of the table, and every fold trains
    on them. ``index="dev"`` is the development split itself: validate and test on the dev
    videos, train on all the others (what a screen of settings runs on)."""
    dev = sorted(set(dev))
    if index == "dev":
        if not dev:
            raise DataError(root, "data.folds.dev", "empty", "the development sequences")
        train = [i for i in range(len(weights)) if i not in dev]
        return {"train": train, "val": list(dev), "test": list(dev)}
    dealt = [i for i in range(len(weights)) if i not in dev]
    if len(dealt) < 3:
        held = f" ({len(dev)} of {len(weights)} videos are development ones)" if dev else ""
        raise DataError(
            root,
            "data.folds.dev" if dev else "data.folds.count",
            f"{len(dealt)} left to deal into folds{held}",
            "at least 3",
        )
    if count < 3 or count > len(dealt):
        raise DataError(
            root, "data.folds.count", f"{count} for {len(dealt)} videos", f"3 .. {len(dealt)}"
        )
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < count:
        raise DataError(root, "data.folds.index", f"{index!r}", f"0 .. {count - 1}, or dev")
    folds = [[dealt[i] for i in fold] for fold in deal_folds([weights[i] for i in dealt], count)]
    val = (index + 1) % count
    train = [i for f, members in enumerate(folds) if f not in (index, val) for i in members]
    return {"train": sorted(train + dev), "val": folds[val], "test": folds[index]}
