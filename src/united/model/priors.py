"""A task's anchor prior (the frozen k-means anchors the model diffuses around), read from an array or from the
`.npy` file that ``python -m united.anchors`` writes, and checked before any model is built."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

COUNTED_NAME = re.compile(r"(?P<kind>.+)_(?P<count>\d+)\.npy")  # plan_16.npy: 16 plan anchors


class AnchorError(ValueError):
    """An anchor prior that cannot be used; the message names the task, the file and what is wrong."""


def load_anchor(task: str, source) -> torch.Tensor:
    """A task's anchor prior (N, ...) from an array or a `.npy` path, checked before any model is built: numeric,
    at least one anchor, finite, and as many anchors as a counted file name (``plan_16.npy``) says."""
    where, expected = f"anchors of task {task!r}", None
    if isinstance(source, (str, Path)):
        path = Path(source)
        counted = COUNTED_NAME.fullmatch(path.name)
        if not path.is_file():
            raise FileNotFoundError(_missing_anchor(task, path, counted))
        where, expected = f"anchor file {path} (task {task!r})", counted and int(counted["count"])
        try:
            source = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise AnchorError(f"{where}: not a readable .npy array ({err})") from err
        if not isinstance(source, np.ndarray):
            raise AnchorError(f"{where}: an .npz archive, not a single .npy array")
    a = np.asarray(source)
    if a.dtype.kind not in "fiu":
        raise AnchorError(f"{where}: expected a numeric array, got dtype {a.dtype}")
    if a.ndim < 2 or len(a) == 0:
        raise AnchorError(f"{where}: shape {a.shape} holds no anchors (expected (N, ...) with N >= 1)")
    bad = ~np.isfinite(a.reshape(len(a), -1)).all(1)
    if bad.any():
        raise AnchorError(
            f"{where}: {int(bad.sum())} of {len(a)} anchors hold NaN or inf (first: anchor "
            f"{int(bad.argmax())}); rebuild them with `python -m united.anchors`"
        )
    if expected is not None and len(a) != expected:
        raise AnchorError(
            f"{where}: holds {len(a)} anchors, its name says {expected}; rebuild it with "
            f"`python -m united.anchors anchors.counts.{counted['kind']}={expected}`"
        )
    return torch.as_tensor(a, dtype=torch.float32)


def _missing_anchor(task: str, path: Path, counted: re.Match | None) -> str:
    """The refusal for an absent anchor file; for a counted name it names the count option and the cached counts."""
    if not counted:
        return (
            f"anchor file for task {task!r} not found: {path}; build it with "
            f"`python -m united.anchors anchors={path.parent.name}`"
        )
    kind, count = counted["kind"], counted["count"]
    cached = sorted(p.name for p in path.parent.glob(f"{kind}_*.npy") if COUNTED_NAME.fullmatch(p.name))
    have = f"{path.parent} has {', '.join(cached)}" if cached else f"{path.parent} has no {kind} anchors"
    return (
        f"anchors.counts.{kind}={count}: no anchor file {path} for task {task!r} ({have}); build it with "
        f"`python -m united.anchors anchors={path.parent.name} anchors.counts.{kind}={count}` (k-means over the "
        f"training split, cached beside the others) or choose a count that is there"
    )
