"""Camera image reading shared by the real-dataset loaders: DCT-scaled JPEG decoding at the model input size (same
pixels within a few grey levels, same pixel map as a full decode + resize), the per-process image cache and its
bound, and the option checks (the CUDA decoder is only option-checked here)."""

import cv2
import numpy as np
import pytest
import torch

from united.data.sources import DataError, ImageReader, decode_scale, read_image
from united.data.transforms import IMAGENET_MEAN, IMAGENET_STD, normalize_images, resize_images, resize_matrix

STORED = (1080, 1920)  # NAVSIM's camera size
TARGET = (352, 640)  # the paper input


def write_jpeg(path, img: np.ndarray, quality: int = 95) -> str:
    cv2.imwrite(str(path), img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])  # img is RGB
    return str(path)


def smooth_texture(hw, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 255, (hw[0] // 30, hw[1] // 30, 3), dtype=np.uint8)
    return cv2.GaussianBlur(cv2.resize(coarse, hw[::-1], interpolation=cv2.INTER_CUBIC), (0, 0), 3)


def count_decodes(monkeypatch) -> list[int]:
    """The cv2.imdecode flags used from now on (one entry per decoded image)."""
    flags, decode = [], cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda data, flag: flags.append(flag) or decode(data, flag))
    return flags


@pytest.mark.parametrize(
    "src, dst, r",
    [
        (STORED, TARGET, 2),
        ((900, 1600), TARGET, 2),
        (STORED, (128, 256), 4),
        (STORED, (128, 224), 8),
        ((900, 1600), (64, 128), 4),
        (STORED, STORED, 1),
        ((1081, 1920), TARGET, 1),
        ((700, 1200), TARGET, 1),
    ],
)
def test_decode_scale_is_the_largest_exact_reduction_not_below_the_target(src, dst, r):
    assert decode_scale(src, dst) == r


def test_reduced_decode_gives_the_pixels_of_full_decode_and_resize(tmp_path, monkeypatch):
    path = write_jpeg(tmp_path / "cam.jpg", smooth_texture(STORED))
    flags = count_decodes(monkeypatch)
    reader = ImageReader(TARGET)
    fast = reader.read((path,), ("cams.CAM_F0.data_path",), STORED)[0]
    assert flags == [cv2.IMREAD_REDUCED_COLOR_2] and fast.shape == (*TARGET, 3)
    full = resize_images(read_image(path, "cams.CAM_F0.data_path")[None], TARGET)[0]  # the former path
    diff = np.abs(fast.astype(np.int16) - full)
    assert diff.mean() < 0.5 and np.percentile(diff, 99.9) <= 3, (diff.mean(), diff.max())


def blob_centroid(img: np.ndarray) -> np.ndarray:
    """(u, v) intensity centroid of a bright blob on black, pixel centres at integers."""
    w = img[..., 1].astype(np.float64)
    w = np.where(w > 8, w, 0.0)
    v, u = np.mgrid[: w.shape[0], : w.shape[1]]
    return np.array([(u * w).sum(), (v * w).sum()]) / w.sum()


@pytest.mark.parametrize("dst", [TARGET, (128, 224)])  # decoded at 1/2 (+ bilinear 1.5x), at 1/8 (+ 1.07x)
def test_a_projected_point_lands_on_the_same_pixel_either_way(tmp_path, dst):
    k = np.array([[1545.0, 0.0, 960.0], [0.0, 1545.0, 560.0], [0.0, 0.0, 1.0]])
    point = np.array([3.1, -1.7, 10.0])  # camera frame
    u, v = (k @ point)[:2] / point[2]  # (1438.95, 297.35): off the pixel grid
    yy, xx = np.mgrid[: STORED[0], : STORED[1]]
    blob = 250 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 12.0**2))
    path = write_jpeg(tmp_path / "blob.jpg", np.repeat(blob[..., None], 3, -1).astype(np.uint8))

    reader = ImageReader(dst)
    k_dst = reader.intrinsics(k, STORED)
    expected = (k_dst @ point)[:2] / point[2]
    np.testing.assert_allclose(k_dst, resize_matrix(STORED, dst) @ k, rtol=1e-6)
    fast = reader.read((path,), ("blob",), STORED)[0]
    full = resize_images(read_image(path, "blob")[None], dst)[0]
    np.testing.assert_allclose(blob_centroid(fast), expected, atol=0.05)
    np.testing.assert_allclose(blob_centroid(full), expected, atol=0.05)


def test_without_a_target_size_images_and_intrinsics_are_as_stored(tmp_path):
    img = smooth_texture((96, 160))
    path = write_jpeg(tmp_path / "a.jpg", img)
    reader = ImageReader(None)
    np.testing.assert_array_equal(reader.read((path,), ("f",), (96, 160))[0], read_image(path, "f"))
    k = np.array([[50.0, 0, 80], [0, 50, 48], [0, 0, 1]])
    np.testing.assert_array_equal(reader.intrinsics(k, (96, 160)), k.astype(np.float32))
    assert reader.size((96, 160)) == (96, 160)


def test_cache_decodes_each_image_once_and_keeps_at_most_its_size(tmp_path, monkeypatch):
    paths = [write_jpeg(tmp_path / f"{i}.jpg", smooth_texture((64, 128), i)) for i in range(5)]
    flags = count_decodes(monkeypatch)
    reader = ImageReader((32, 64), cache=3)
    first = reader.read(tuple(paths[:3]), ("f",) * 3, (64, 128))
    again = reader.read(tuple(paths[:3]), ("f",) * 3, (64, 128))
    assert len(flags) == reader.decodes == 3
    np.testing.assert_array_equal(first, again)
    again[0] = 0  # callers get copies: the cached image is unchanged
    np.testing.assert_array_equal(reader.read((paths[0],), ("f",), (64, 128))[0], first[0])
    reader.read(tuple(paths[3:]), ("f",) * 2, (64, 128))  # evicts the two least recently used: 1 and 2
    assert len(reader._cache) == 3 and reader.decodes == 5
    reader.read((paths[0], paths[4]), ("f",) * 2, (64, 128))
    assert reader.decodes == 5
    reader.read((paths[1],), ("f",), (64, 128))
    assert reader.decodes == 6 and len(reader._cache) == 3


def test_cache_zero_keeps_nothing(tmp_path):
    path = write_jpeg(tmp_path / "a.jpg", smooth_texture((64, 128)))
    reader = ImageReader((32, 64), cache=0)
    for _ in range(3):
        reader.read((path,), ("f",), (64, 128))
    assert reader.decodes == 3 and not reader._cache


def test_bad_images_name_the_file_and_the_field(tmp_path):
    path = write_jpeg(tmp_path / "a.jpg", smooth_texture((64, 128)))
    with pytest.raises(
        DataError,
        match=r"a\.jpg: the image of field 'cams\.CAM_L0\.data_path' is 64x128, the "
        r"dataset gives 90x160",
    ):
        ImageReader((32, 64)).read((path,), ("cams.CAM_L0.data_path",), (90, 160))
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    (tmp_path / "empty.jpg").write_bytes(b"")
    for name in ("bad.jpg", "empty.jpg", "missing.jpg"):
        with pytest.raises(DataError, match=rf"{name}: cannot read the image of field 'sample_data\[CAM_FRONT\]"):
            ImageReader((32, 64)).read((str(tmp_path / name),), ("sample_data[CAM_FRONT].filename",), (64, 128))


def test_png_is_decoded_in_full_and_resized(tmp_path):
    img = smooth_texture((64, 128))
    path = str(tmp_path / "a.png")
    cv2.imwrite(path, img[..., ::-1])
    out = ImageReader((32, 64)).read((path,), ("f",), (64, 128))[0]
    assert np.abs(out.astype(np.int16) - resize_images(img[None], (32, 64))[0]).max() <= 2


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"device": "gpu"}, "decode_device"),
        ({"cache": -1}, "image_cache"),
        ({"image_hw": (0, 64)}, "image_hw"),
        ({"image_hw": (64,)}, "image_hw"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ImageReader(**{"image_hw": (32, 64), **kwargs})


def test_cuda_decoding_is_an_option_checked_at_construction():
    from torchvision.io import ImageReadMode, decode_jpeg  # noqa: F401  (what the CUDA path calls)

    if torch.cuda.is_available():
        assert ImageReader((32, 64), device="cuda").device == "cuda"
    else:
        with pytest.raises(ValueError, match="decode_device='cuda' needs a CUDA device"):
            ImageReader((32, 64), device="cuda")


def test_normalisation_of_served_images_is_the_imagenet_formula_per_channel():
    images = np.random.default_rng(0).integers(0, 256, (3, 8, 16, 3), dtype=np.uint8)
    expected = ((images / 255.0 - IMAGENET_MEAN) / IMAGENET_STD).transpose(0, 3, 1, 2)
    np.testing.assert_allclose(normalize_images(images), expected, atol=1e-6)
    out = np.zeros((3, 3, 8, 16), np.float32)
    assert normalize_images(images, out=out) is out and np.allclose(out, expected, atol=1e-6)
