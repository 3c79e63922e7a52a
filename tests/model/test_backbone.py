"""Image backbone + FPN: documented shapes and strides for V views, level selection, input checks."""

import pytest
import torch

from united.model.backbone import ImageBackbone, PretrainedWeightsError


@pytest.mark.parametrize("name", ["resnet18", "resnet34"])
def test_backbone_shapes_for_multiple_views(name):
    torch.manual_seed(0)
    b, v, h, w = 1, 2, 64, 96
    net = ImageBackbone(name=name, pretrained=False, out_dim=32, num_levels=4).eval()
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
        ImageBackbone(name="resnet18", out_dim=8, num_levels=0)


# ------------------------------------------------------------------ pretrained weights
@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A resnet18 state dict (classifier included, as timm and torchvision ship them) in both file formats."""
    import timm
    from safetensors.torch import save_file

    torch.manual_seed(3)
    state = timm.create_model("resnet18").state_dict()
    out = tmp_path_factory.mktemp("weights")
    save_file(state, str(out / "resnet18.safetensors"))
    torch.save(state, out / "resnet18.pth")
    return state, out


@pytest.mark.parametrize("file", ["resnet18.safetensors", "resnet18.pth"])
def test_local_weights_file_is_loaded(weights, file):
    state, folder = weights
    net = ImageBackbone(name="resnet18", pretrained=str(folder / file), out_dim=8, num_levels=4)
    for key in ("conv1.weight", "layer4.1.bn2.running_var"):
        assert torch.equal(net.body.state_dict()[key], state[key]), key


def test_bad_weights_files_are_named(weights, tmp_path):
    _, folder = weights
    with pytest.raises(PretrainedWeightsError, match=r"resnet34 state dict, \d+ tensors missing.*backbone.pretrained="):
        ImageBackbone(name="resnet34", pretrained=str(folder / "resnet18.pth"), out_dim=8, num_levels=4)
    with pytest.raises(PretrainedWeightsError, match=r"nowhere.pth: no such weights file"):
        ImageBackbone(name="resnet18", pretrained=str(tmp_path / "nowhere.pth"), out_dim=8, num_levels=4)


@pytest.fixture
def offline(monkeypatch):
    """No hub cache and no name resolution, whatever the machine running the test has."""
    import socket

    import huggingface_hub

    def no_network(*args, **kwargs):
        raise socket.gaierror(-2, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", no_network)
    monkeypatch.setattr(huggingface_hub, "try_to_load_from_cache", lambda *a, **k: None)


@pytest.mark.parametrize("experiment", ["navsim_v1", "navsim_v2", "bench2drive", "nuscenes"])
def test_paper_experiments_default_to_imagenet_and_stop_offline_naming_the_file_option(experiment, offline, tmp_path):
    from tests.conftest import compose_cfg

    cfg = compose_cfg("train", [f"+experiment={experiment}"], tmp_path)
    assert cfg.backbone.name == "resnet34" and cfg.backbone.pretrained is True
    with pytest.raises(PretrainedWeightsError, match=r"cannot be downloaded.*backbone\.pretrained=/path/to/resnet34"):
        ImageBackbone(**cfg.backbone, out_dim=8, num_levels=4)


def test_cpu_default_trains_from_scratch_and_a_file_passes_through_the_config(weights, offline, tmp_path):
    from tests.conftest import compose_cfg

    assert compose_cfg("train", [], tmp_path).backbone.pretrained is False
    state, folder = weights
    cfg = compose_cfg("train", [f"backbone.pretrained={folder / 'resnet18.safetensors'}"], tmp_path)
    assert torch.equal(ImageBackbone(**cfg.backbone, out_dim=8, num_levels=4).body.conv1.weight, state["conv1.weight"])
