"""Image backbone + FPN: documented shapes and strides for V views, level selection, input checks."""

import pytest
import torch

from united.model.backbone import ImageBackbone


@pytest.mark.parametrize("name", ["resnet18", "resnet34"])
def test_backbone_shapes_for_multiple_views(name):
    torch.manual_seed(0)
    b, v, h, w = 1, 2, 64, 96
    net = ImageBackbone(name=name, pretrained=False, out_dim=32).eval()
    with torch.inference_mode():
        feats = net(torch.randn(b * v, 3, h, w))
    assert net.strides == [4, 8, 16, 32]
    assert [tuple(f.shape) for f in feats] == [(b * v, 32, h // s, w // s) for s in net.strides]
    assert all(f.is_contiguous(memory_format=torch.channels_last) for f in feats)


@pytest.fixture(scope="module")
def coarse():
    torch.manual_seed(1)
    return ImageBackbone(name="resnet18", out_dim=8, num_levels=2).eval()


def test_backbone_level_count_selects_or_extends_levels(coarse):
    extended = ImageBackbone(name="resnet18", out_dim=8, num_levels=5).eval()
    img = torch.randn(2, 3, 64, 128)
    with torch.inference_mode():
        assert [f.shape[-2:] for f in coarse(img)] == [(4, 8), (2, 4)]
        assert [f.shape[-2:] for f in extended(img)] == [(16, 32), (8, 16), (4, 8), (2, 4), (1, 2)]
    assert coarse.strides == [16, 32] and extended.strides == [4, 8, 16, 32, 64]


def test_fpn_top_down_pathway_mixes_coarse_context_into_fine_levels(coarse):
    img = torch.randn(1, 3, 64, 64)
    lateral = coarse.neck.lateral[1].bias
    with torch.inference_mode():
        base = coarse(img)[0]
        lateral.add_(1.0)  # change only the coarse lateral
        changed = coarse(img)[0]
        lateral.sub_(1.0)
    assert not torch.allclose(changed, base)


def test_backbone_rejects_bad_input(coarse):
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        coarse(torch.zeros(1, 2, 3, 32, 32))
    with pytest.raises(ValueError, match="num_levels"):
        ImageBackbone(name="resnet18", num_levels=0)
