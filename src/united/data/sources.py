"""Helpers shared by the real-dataset loaders (NAVSIM, nuScenes, Bench2Drive).

Every derived quantity a Frame needs (ego future, path, speed profile, agent futures, command) is
computed here from 2 Hz ego poses and per-frame agent tracks, so the three loaders cannot drift apart.
"""

from __future__ import annotations

import hashlib
import logging
import pickle
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from shapely.geometry import LineString, Polygon, box

from united.data.geometry import relative_pose, transform_points, wrap_angle
from united.data.schema import (
    AGENT_FUTURE_STEPS,
    EGO_FUTURE_STEPS,
    FRAME_DT,
    MAP_CLASSES,
    PATH_POINTS,
    PATH_SPACING_M,
    SPEED_STEPS,
    Command,
    EgoFuture,
    SchemaError,
)
from united.data.transforms import resize_matrix

log = logging.getLogger(__name__)

# Default BEV range (x_min, x_max, y_min, y_max) in the ego frame (x forward): MapTR's 60 m x 30 m ROI.
DEFAULT_BEV_RANGE = (-30.0, 30.0, -15.0, 15.0)
# Lateral offset (m) of the ego pose 3 s ahead beyond which nuScenes' command is left/right (UniAD/VAD).
COMMAND_LATERAL_M = 2.0
COMMAND_HORIZON_STEPS = 6


class DataError(SchemaError):
    """Bad dataset input; the message names the file and the field."""


# ---------------------------------------------------------------- safe pickles


class SafeUnpickler(pickle.Unpickler):
    """Unpickler that only rebuilds numpy arrays/scalars and plain builtins.

    Dataset pickles are data, not code: any other global (os.system, a class from some module ...) is
    refused, so a malicious or corrupt file cannot execute anything when it is read."""

    _ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("builtins", "list"),
        ("builtins", "dict"),
        ("builtins", "tuple"),
        ("builtins", "set"),
        ("builtins", "frozenset"),
        ("builtins", "str"),
        ("builtins", "bytes"),
        ("builtins", "int"),
        ("builtins", "float"),
        ("builtins", "bool"),
        ("builtins", "complex"),
        ("_codecs", "encode"),
        ("collections", "OrderedDict"),
    }

    def find_class(self, module: str, name: str):
        if (module, name) not in self._ALLOWED:
            raise pickle.UnpicklingError(f"global '{module}.{name}' is not allowed in a dataset pickle")
        return super().find_class(module, name)


def load_pickle(path: Path):
    """Read a dataset pickle with SafeUnpickler; errors name the file."""
    try:
        with open(path, "rb") as f:
            return SafeUnpickler(f).load()
    except (pickle.UnpicklingError, EOFError, ValueError, ModuleNotFoundError, AttributeError) as e:
        raise DataError(f"{path}: cannot read pickle ({type(e).__name__}: {e})") from e


# ---------------------------------------------------------------- small utilities


def stable_track_id(token: str) -> int:
    """Map a string track token to a persistent non-negative int64 (same token -> same id, any process)."""
    return int.from_bytes(hashlib.blake2b(token.encode(), digest_size=7).digest(), "little")


def require(record: dict, keys: tuple[str, ...], where: str) -> None:
    """Raise DataError naming ``where`` and the first missing key."""
    for k in keys:
        if k not in record:
            raise DataError(f"{where}: missing field '{k}'")


def window_starts(num_frames: int, window: int, interval: int) -> list[int]:
    """NAVSIM ``split_list``: starts of ``frames[i:i+window]`` for i in range(0, n, interval), full windows only."""
    return [i for i in range(0, num_frames, interval) if i + window <= num_frames]


def quaternion_to_matrix(q_wxyz) -> np.ndarray:
    """(3, 3) rotation of a unit quaternion given as w, x, y, z."""
    w, x, y, z = np.asarray(q_wxyz, np.float64) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rigid(rotation: np.ndarray, translation) -> np.ndarray:
    """(4, 4) from a (3, 3) rotation and a (3,) translation."""
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = np.asarray(translation, np.float64)
    return m


# ---------------------------------------------------------------- camera images

# libjpeg's DCT scaling (scale_denom r): the image is decoded at 1/r size straight from the DCT coefficients.
_REDUCED_FLAGS = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
DECODE_DEVICES = ("cpu", "cuda")


def _unreadable(path: str, field: str) -> DataError:
    return DataError(f"{path}: cannot read the image of field '{field}' (missing or corrupt)")


def _file_bytes(path: str, field: str) -> np.ndarray:
    try:
        data = np.fromfile(path, np.uint8)
    except OSError as e:
        raise _unreadable(path, field) from e
    if not data.size:
        raise _unreadable(path, field)
    return data


def _decode(data: np.ndarray, flag: int, path: str, field: str) -> np.ndarray:
    """(H, W, 3) uint8 BGR, as cv2 decodes."""
    try:
        img = cv2.imdecode(data, flag)
    except cv2.error as e:
        raise _unreadable(path, field) from e
    if img is None:
        raise _unreadable(path, field)
    return img


def read_image(path: str, field: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB at the stored size; DataError naming the file and the field that pointed to it."""
    return cv2.cvtColor(_decode(_file_bytes(path, field), cv2.IMREAD_COLOR, path, field), cv2.COLOR_BGR2RGB)


def _sof_hw(data, path: str) -> tuple[int, int]:
    """(H, W) from the SOF marker of JPEG bytes (bytes or a memoryview)."""
    i = 2
    while i + 9 < len(data) and data[i] == 0xFF:
        marker, length = data[i + 1], int.from_bytes(data[i + 2 : i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[i + 5 : i + 7], "big"), int.from_bytes(data[i + 7 : i + 9], "big")
        i += 2 + length
    raise DataError(f"{path}: no JPEG frame header found")


def jpeg_hw(path: str) -> tuple[int, int]:
    """(H, W) from a JPEG's SOF marker, without decoding (frames loaded with_images=False)."""
    try:
        with open(path, "rb") as fh:
            return _sof_hw(fh.read(1 << 16), path)
    except OSError as e:
        raise DataError(f"{path}: cannot open image ({e})") from e


def decode_scale(src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> int:
    """Largest r of 8, 4, 2 that divides both stored sides and keeps src / r >= dst, else 1.

    libjpeg writes ceil(src / r) pixels; with r dividing src that is src / r exactly, and output pixel u averages
    source pixels [r u, r u + r): its centre is source (u + 0.5) r - 0.5, cv2.resize's map, so the intrinsics of
    the image after the following resize are resize_matrix(src, dst) @ K as for a direct resize."""
    for r in (8, 4, 2):
        if all(s % r == 0 and s // r >= d for s, d in zip(src_hw, dst_hw)):
            return r
    return 1


class ImageReader:
    """Camera images of a source as the model reads them: (H, W, 3) uint8 RGB at ``image_hw`` (None = stored size).

    CPU: a JPEG at least twice the target on both sides is decoded at 1/2, 1/4 or 1/8 scale (``decode_scale``);
    the resize that follows is bilinear when it shrinks by at most 2x (it then reads every source pixel; the
    case after a DCT-scaled decode) or enlarges, cv2.INTER_AREA for larger shrinks (sides r does not divide, PNG).
    ``cache`` decoded images, keyed by path and target size, are kept per process (per DataLoader worker),
    least recently used out: clips that overlap in a stream (the next clip of a stream shares all its frames but
    one) then decode each frame once. The cache holds ``cache`` x H x W x 3 bytes (32 images at 352x640: 22 MB).
    ``device='cuda'``: nvJPEG decoding (torchvision.io.decode_jpeg) and an antialiased bilinear resize on the
    GPU, same pixel map; CUDA cannot start in forked DataLoader workers, so it needs num_workers=0."""

    def __init__(self, image_hw: tuple[int, int] | None = None, cache: int = 32, device: str = "cpu"):
        if image_hw is not None and (len(image_hw) != 2 or min(image_hw) <= 0):
            raise ValueError(f"option image_hw must be [H, W] with H, W > 0 or null, got {image_hw}")
        if cache < 0:
            raise ValueError(f"option image_cache must be >= 0 (images kept), got {cache}")
        if device not in DECODE_DEVICES:
            raise ValueError(f"option decode_device must be one of {DECODE_DEVICES}, got {device!r}")
        if device == "cuda":
            _require_cuda_decoder()
        self.image_hw = tuple(int(v) for v in image_hw) if image_hw is not None else None
        self.capacity, self.device = cache, device
        self.decodes = 0  # images decoded (cache misses)
        self._cache: OrderedDict[tuple, np.ndarray] = OrderedDict()

    def size(self, stored_hw: tuple[int, int]) -> tuple[int, int]:
        """(H, W) of the images returned for images stored at ``stored_hw``."""
        return self.image_hw or tuple(int(v) for v in stored_hw)

    def intrinsics(self, k: np.ndarray, stored_hw: tuple[int, int]) -> np.ndarray:
        """(..., 3, 3) float32 intrinsics of the returned images from those of the stored ones (K' = S K)."""
        s = resize_matrix(tuple(stored_hw), self.size(stored_hw))
        return (s @ np.asarray(k, np.float64)).astype(np.float32)

    def read(self, paths: tuple[str, ...], fields: tuple[str, ...], stored_hw: tuple[int, int]) -> np.ndarray:
        """(V, H, W, 3) uint8 RGB; DataError naming the file and the field for an unreadable image or one whose
        stored size is not ``stored_hw`` (its intrinsics would not fit)."""
        return np.stack([self._image(p, f, tuple(stored_hw)) for p, f in zip(paths, fields)])

    def _image(self, path: str, field: str, stored_hw: tuple[int, int]) -> np.ndarray:
        key = (path, self.size(stored_hw))
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        img = self._load(path, field, stored_hw)
        self.decodes += 1
        if self.capacity:
            self._cache[key] = img
            if len(self._cache) > self.capacity:
                self._cache.popitem(last=False)
        return img

    def _load(self, path: str, field: str, stored_hw: tuple[int, int]) -> np.ndarray:
        data = _file_bytes(path, field)
        jpeg = data[:2].tobytes() == b"\xff\xd8"
        try:
            hw = _sof_hw(memoryview(data), path) if jpeg else None
        except DataError as e:
            raise _unreadable(path, field) from e
        if hw is not None and hw != stored_hw:
            raise DataError(
                f"{path}: the image of field '{field}' is {hw[0]}x{hw[1]}, the dataset gives "
                f"{stored_hw[0]}x{stored_hw[1]}"
            )
        dst = self.size(stored_hw)
        if self.device == "cuda" and jpeg:
            return _decode_cuda(data, dst, path, field)
        r = decode_scale(stored_hw, dst) if jpeg else 1
        img = _decode(data, _REDUCED_FLAGS.get(r, cv2.IMREAD_COLOR), path, field)
        if r == 1 and img.shape[:2] != stored_hw:
            raise DataError(
                f"{path}: the image of field '{field}' is {img.shape[0]}x{img.shape[1]}, the dataset "
                f"gives {stored_hw[0]}x{stored_hw[1]}"
            )
        if img.shape[:2] != dst:
            big = img.shape[0] > 2 * dst[0] or img.shape[1] > 2 * dst[1]
            img = cv2.resize(img, dst[::-1], interpolation=cv2.INTER_AREA if big else cv2.INTER_LINEAR)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _require_cuda_decoder() -> None:
    import torch
    from torchvision.io import decode_jpeg  # noqa: F401  (nvJPEG decoding ships with torchvision)

    if not torch.cuda.is_available():
        raise ValueError("option decode_device='cuda' needs a CUDA device; none is available (use 'cpu')")


def _decode_cuda(data: np.ndarray, dst_hw: tuple[int, int], path: str, field: str) -> np.ndarray:
    """nvJPEG decode, then (if needed) an antialiased bilinear resize on the GPU; (H, W, 3) uint8 RGB on the host."""
    import torch
    from torchvision.io import ImageReadMode, decode_jpeg

    try:
        img = decode_jpeg(torch.from_numpy(data), mode=ImageReadMode.RGB, device="cuda")  # (3, H, W)
    except RuntimeError as e:
        raise _unreadable(path, field) from e
    if tuple(img.shape[1:]) != dst_hw:
        img = (
            torch.nn.functional.interpolate(
                img[None].float(), size=dst_hw, mode="bilinear", antialias=True, align_corners=False
            )[0]
            .round_()
            .clamp_(0, 255)
            .to(torch.uint8)
        )
    return img.permute(1, 2, 0).cpu().numpy()


# ---------------------------------------------------------------- ego targets


def ego_future(ego2globals: np.ndarray, index: int) -> EgoFuture:
    """Ego targets of frame ``index`` from the scene's 2 Hz poses ``ego2globals`` (N, 4, 4).

    poses: the next 8 poses in this frame's ego frame; path: arc-length resampling of the driven
    polyline (origin + all later poses) every 1 m; speed: |displacement| / FRAME_DT over the next 6 steps.
    Steps beyond the end of the log are zero with valid=False."""
    cur = ego2globals[index]
    later = ego2globals[index + 1 :]
    rel = np.stack([relative_pose(m, cur) for m in later]) if len(later) else np.zeros((0, 4, 4))
    xy = rel[:, :2, 3]  # (L, 2)
    yaw = np.arctan2(rel[:, 1, 0], rel[:, 0, 0]) if len(rel) else np.zeros(0)

    poses, valid = np.zeros((EGO_FUTURE_STEPS, 3), np.float32), np.zeros(EGO_FUTURE_STEPS, bool)
    n = min(EGO_FUTURE_STEPS, len(xy))
    poses[:n, :2], poses[:n, 2], valid[:n] = xy[:n], wrap_angle(yaw[:n]), True

    track = np.concatenate([np.zeros((1, 2)), xy])  # (L+1, 2) driven polyline from the origin
    step = np.linalg.norm(np.diff(track, axis=0), axis=1)
    speed, speed_valid = np.zeros(SPEED_STEPS, np.float32), np.zeros(SPEED_STEPS, bool)
    m = min(SPEED_STEPS, len(step))
    speed[:m], speed_valid[:m] = step[:m] / FRAME_DT, True

    path, path_valid = arc_length_path(track, step)
    return EgoFuture(poses, valid, path, path_valid, speed, speed_valid)


def ego_motion(ego2globals: np.ndarray, times: np.ndarray, index: int) -> tuple[np.ndarray, np.ndarray]:
    """(2,) velocity and (2,) acceleration in the ego frame of ``index`` from neighbouring poses, for
    datasets without a logged ego state: central differences (one-sided at the ends of the log)."""

    def velocity(i: int) -> np.ndarray:
        a, b = max(i - 1, 0), min(i + 1, len(ego2globals) - 1)
        if a == b:
            return np.zeros(2)
        d = relative_pose(ego2globals[b], ego2globals[i])[:2, 3] - relative_pose(ego2globals[a], ego2globals[i])[:2, 3]
        return d / (times[b] - times[a])

    a, b = max(index - 1, 0), min(index + 1, len(ego2globals) - 1)
    vel = velocity(index)
    if a == b:
        return vel.astype(np.float32), np.zeros(2, np.float32)
    # velocities of the neighbours, rotated into this frame
    va = relative_pose(ego2globals[a], ego2globals[index])[:2, :2] @ velocity(a)
    vb = relative_pose(ego2globals[b], ego2globals[index])[:2, :2] @ velocity(b)
    return vel.astype(np.float32), ((vb - va) / (times[b] - times[a])).astype(np.float32)


def arc_length_path(track: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(20, 2) points at 1, 2, ... 20 m along ``track``; points past its length are invalid (zero)."""
    s = np.concatenate([[0.0], np.cumsum(step)])
    q = PATH_SPACING_M * np.arange(1, PATH_POINTS + 1)
    valid = q <= s[-1] + 1e-6
    path = np.zeros((PATH_POINTS, 2), np.float32)
    if valid.any():
        # np.interp needs increasing s: drop repeated points (ego standing still)
        keep = np.concatenate([[True], step > 1e-6])
        path[valid] = np.stack(
            [np.interp(q[valid], s[keep], track[keep, 0]), np.interp(q[valid], s[keep], track[keep, 1])], -1
        )
    return path, valid


def command_from_future(future: EgoFuture) -> Command:
    """nuScenes has no command: UniAD/VAD derive it from the lateral offset of the pose 3 s ahead
    (y > 2 m left, y < -2 m right, else straight; the last valid pose when the log ends earlier)."""
    valid = np.flatnonzero(future.valid[:COMMAND_HORIZON_STEPS])
    if not len(valid):
        return Command.UNKNOWN
    y = future.poses[valid[-1], 1]
    if y > COMMAND_LATERAL_M:
        return Command.LEFT
    if y < -COMMAND_LATERAL_M:
        return Command.RIGHT
    return Command.STRAIGHT


# ---------------------------------------------------------------- agent futures


@dataclass
class TrackFrame:
    """Agents of one 2 Hz frame in world coordinates, for building futures."""

    track_ids: np.ndarray  # (N,) int64
    centres: np.ndarray  # (N, 2) global x, y


def agent_futures(
    track_ids: np.ndarray, later: list[TrackFrame], global2ego: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 12, 2) future centres in the current ego frame by track id, and their (N, 12) valid mask."""
    n = len(track_ids)
    fut = np.zeros((n, AGENT_FUTURE_STEPS, 2), np.float32)
    valid = np.zeros((n, AGENT_FUTURE_STEPS), bool)
    row = {int(t): i for i, t in enumerate(track_ids)}
    for k, frame in enumerate(later[:AGENT_FUTURE_STEPS]):
        local = transform_points(frame.centres, global2ego) if len(frame.centres) else frame.centres
        for tid, xy in zip(frame.track_ids, local):
            i = row.get(int(tid))
            if i is not None:
                fut[i, k], valid[i, k] = xy, True
    return fut, valid


# ---------------------------------------------------------------- map cropping


def crop_lines(
    lines: list[np.ndarray], labels: list[int], ego2global: np.ndarray, bev_range=DEFAULT_BEV_RANGE
) -> tuple[list[np.ndarray], np.ndarray]:
    """Move global (P, 2) polylines into the ego frame and clip them to ``bev_range`` (x_min, x_max, y_min,
    y_max), MapTR style: a line cut by the range gives one piece per part inside; ped crossings (closed rings)
    are clipped as polygons and stay closed rings."""
    g2e = np.linalg.inv(ego2global)
    roi = box(bev_range[0], bev_range[2], bev_range[1], bev_range[3])
    closed = MAP_CLASSES.index("ped_crossing")
    out, out_labels = [], []
    for line, label in zip(lines, labels):
        local = transform_points(np.asarray(line, np.float64)[:, :2], g2e)
        if len(local) < 2:
            continue
        ring = label == closed and len(local) >= 4
        clipped = (Polygon(local).buffer(0) if ring else LineString(local)).intersection(roi)
        for part in _parts(clipped):
            coords = part.exterior.coords if ring else part.coords
            out.append(np.asarray(coords, np.float32)[:, :2])
            out_labels.append(label)
    return out, np.asarray(out_labels, np.int64)


def _parts(geom) -> list:
    """The non-empty LineString / Polygon pieces of a shapely intersection result."""
    pieces = getattr(geom, "geoms", [geom])
    return [g for g in pieces if g.geom_type in ("LineString", "Polygon") and not g.is_empty]


def local_polygons(polys: list[Polygon], ego2global: np.ndarray) -> list[np.ndarray]:
    """Exterior rings (K, 2) of global shapely polygons, in the ego frame."""
    g2e = np.linalg.inv(ego2global)
    return [
        transform_points(np.asarray(p.exterior.coords)[:, :2], g2e).astype(np.float32) for p in polys if not p.is_empty
    ]


class SkipCounter:
    """Counts and logs frames dropped under ``skip_bad_frames=True``; raises otherwise."""

    def __init__(self, source: str, skip: bool):
        self.source, self.skip, self.count = source, skip, 0

    def handle(self, error: DataError) -> None:
        if not self.skip:
            raise error
        self.count += 1
        log.warning("%s: skipping bad frame (%d so far): %s", self.source, self.count, error)


class SkippingSource:
    """Mixin: ``skipped`` is the number of bad frames/scenes dropped under ``skip_bad_frames=True``
    (the ClipDataModule logs it)."""

    skips: SkipCounter

    @property
    def skipped(self) -> int:
        return self.skips.count


_WARNED: set[str] = set()


def warn_once(key: str, message: str) -> None:
    """Log ``message`` the first time ``key`` is seen in this process (e.g. 'no map' per source)."""
    if key not in _WARNED:
        _WARNED.add(key)
        log.warning(message)
