"""AnchorNormalizer ranges and round trips; 11-d box encoding (w before l, log sizes, sin/cos yaw)."""

import math

import pytest
import torch

from united.model.normalize import AnchorNormalizer, decode_box, encode_box
from united.utils.instantiate import network_config

RANGES = network_config()["normalizer"]  # conf/model/net/paper.yaml: the ranges checked below


@pytest.fixture
def norm():
    return AnchorNormalizer(**RANGES)


def uniform(lo, hi, n, seed):
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(lo, dtype=torch.float64), torch.tensor(hi, dtype=torch.float64)
    return lo + (hi - lo) * torch.rand(n, lo.shape[0], generator=g, dtype=torch.float64)


@pytest.mark.parametrize(
    "task, lo, hi",
    [
        ("map", [-30.0, -15.0], [30.0, 15.0]),
        ("plan", [-1.2, -20.0], [55.7, 26.0]),
        ("path", [-2.0, -20.0], [22.0, 20.0]),
        (
            "agent",
            [-50, -50, -5, math.log(0.1), math.log(0.1), math.log(0.1), -1, -1, -20, -20, -20],
            [50, 50, 5, math.log(20), math.log(20), math.log(20), 1, 1, 20, 20, 20],
        ),
    ],
)
def test_documented_ranges_map_to_unit_interval(norm, task, lo, hi):
    bounds = torch.tensor([lo, hi], dtype=torch.float64)
    torch.testing.assert_close(norm.encode(bounds, task), torch.tensor([[-1.0], [1.0]]).double().expand_as(bounds))
    x = uniform(lo, hi, 1000, seed=0)
    u = norm.encode(x, task)
    assert u.min() >= -1 and u.max() <= 1
    torch.testing.assert_close(norm.decode(u, task), x, atol=1e-12, rtol=0)


def test_plan_matches_diffusiondrive_norm_odo(norm):
    pts = uniform([-1.2, -20.0], [55.7, 26.0], 200, seed=1).view(25, 8, 2)
    expected = torch.stack([2 * (pts[..., 0] + 1.2) / 56.9 - 1, 2 * (pts[..., 1] + 20) / 46 - 1], -1)
    torch.testing.assert_close(norm.encode(pts, "plan"), expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(norm.decode(norm.encode(pts, "plan"), "plan"), pts, atol=1e-12, rtol=0)


def test_float32_round_trips(norm):
    g = torch.Generator().manual_seed(2)
    polylines, path, box11 = (
        torch.randn(4, 20, 20, 2, generator=g) * 10,
        torch.randn(3, 20, 2, generator=g) * 5,
        torch.randn(6, 900, 11, generator=g),
    )
    torch.testing.assert_close(norm.decode(norm.encode(polylines, "map"), "map"), polylines, atol=1e-5, rtol=0)
    torch.testing.assert_close(norm.decode(norm.encode(path, "path"), "path"), path, atol=1e-5, rtol=0)
    torch.testing.assert_close(norm.decode(norm.encode(box11, "agent"), "agent"), box11, atol=1e-5, rtol=0)
    torch.testing.assert_close(norm.encode(box11, "agent")[..., 6:8], box11[..., 6:8])  # sin/cos pass unchanged


def test_bad_options_and_shapes_raise(norm):
    with pytest.raises(ValueError, match="map_range x"):
        AnchorNormalizer(**{**RANGES, "map_range": (30.0, -30.0, -15.0, 15.0)})
    with pytest.raises(ValueError, match="plan_range must be"):
        AnchorNormalizer(**{**RANGES, "plan_range": (0.0, 1.0)})
    with pytest.raises(ValueError, match="size_range needs positive sizes"):
        AnchorNormalizer(**{**RANGES, "size_range": (0.0, 20.0)})
    with pytest.raises(ValueError, match="last dim must be 11"):
        norm.encode(torch.zeros(3, 10), "agent")
    with pytest.raises(ValueError, match="unknown space 'lane'"):
        norm.encode(torch.zeros(3, 2), "lane")


def test_encode_box_layout_and_round_trip():
    boxes7 = torch.tensor([[1.0, -2.0, 0.5, 4.0, 2.0, 1.5, 0.3], [10.0, 3.0, -1.0, 0.8, 0.6, 1.7, -2.9]])
    vel = torch.tensor([[3.0, -1.0], [0.0, 0.5]])
    box11 = encode_box(boxes7, vel)
    assert box11.shape == (2, 11)
    torch.testing.assert_close(box11[0, 3:6], torch.tensor([2.0, 4.0, 1.5]).log())  # log w, log l, log h
    torch.testing.assert_close(box11[0, 6:8], torch.tensor([math.sin(0.3), math.cos(0.3)]))
    torch.testing.assert_close(box11[:, 8:10], vel)
    assert torch.equal(box11[:, 10], torch.zeros(2))
    dec_boxes, dec_vel = decode_box(box11)
    torch.testing.assert_close(dec_boxes, boxes7)
    torch.testing.assert_close(dec_vel, vel)


def test_decode_box_wraps_yaw_and_keeps_pads_finite():
    yaw = torch.tensor([3 * math.pi / 2, -5.0, 7.0, math.pi - 1e-3])
    boxes7 = torch.zeros(4, 7)
    boxes7[:, 3:6], boxes7[:, 6] = 1.0, yaw
    dec_yaw = decode_box(encode_box(boxes7, torch.zeros(4, 2)))[0][:, 6]
    wrapped = torch.remainder(yaw + math.pi, 2 * math.pi) - math.pi
    torch.testing.assert_close(dec_yaw, wrapped, atol=1e-5, rtol=0)
    assert dec_yaw.abs().max() <= math.pi
    assert torch.isfinite(encode_box(torch.zeros(2, 7), torch.zeros(2, 2))).all()  # zero-size padded GT
    with pytest.raises(ValueError, match="non-negative"):
        encode_box(-torch.ones(1, 7), torch.zeros(1, 2))
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        encode_box(torch.zeros(1, 9), torch.zeros(1, 2))
