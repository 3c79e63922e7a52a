"""Checkpoints are data, never code: hostile, corrupted and foreign checkpoints are refused by name, before anything
is built and without touching a file; the allow-list of ``_target_`` values is the one conf/ gives."""

from __future__ import annotations

import copy
import os
from pathlib import Path

import hydra
import pytest
import torch
from omegaconf import OmegaConf

import united
from tests.conftest import CONF, compose_cfg
from united.data.batch import collate_clips
from united.eval import evaluate
from united.runtime import build_datamodule, resolved_config
from united.train import train
from united.utils.checkpoint import (
    ADDED_NET_OPTIONS,
    CheckpointError,
    CheckpointMismatchError,
    UnsafeCheckpointError,
    read_checkpoint,
    stored_config,
)

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))


@pytest.fixture
def genuine(make_cfg) -> dict:
    """A checkpoint as united.train writes it, without weights: every refusal below happens before any are read."""
    return {"state_dict": {}, "global_step": 0, "united_config": resolved_config(make_cfg("train"))}


class Reduce:
    """Unpickling this runs ``open(victim, "w")``: the classic pickle ``__reduce__`` payload."""

    def __init__(self, victim: Path):
        self.victim = str(victim)

    def __reduce__(self):
        return open, (self.victim, "w")


def _hostile(kind: str, ckpt: dict, victim: Path) -> dict:
    cfg = copy.deepcopy(ckpt["united_config"])
    calls = {
        "open": {"_target_": "builtins.open", "file": str(victim), "mode": "w"},
        "savetxt": {"_target_": "numpy.savetxt", "fname": str(victim.with_name("site.pth")), "X": [[1.0]]},
        "copyfile": {"_target_": "shutil.copyfile", "src": __file__, "dst": str(victim.with_name("copy.txt"))},
    }
    target, where = kind.split("@")
    if where == "top":  # the system itself
        cfg["model"] = calls[target]
    elif where == "nested":  # deep inside the network's config, where the backbone settings go
        cfg["model"]["net"]["backbone"]["extra"] = [{"wrapped": calls[target]}]
    elif where == "data":  # outside the model: the notebook and the benchmark build the datamodule from it
        cfg["data"]["prepare"] = calls[target]
    return {**ckpt, "united_config": cfg}


HOSTILE = [f"{t}@{w}" for t in ("open", "savetxt", "copyfile") for w in ("top", "nested", "data")]


@pytest.mark.parametrize("kind", HOSTILE)
def test_a_stored_target_outside_conf_is_refused_naming_key_and_target(genuine, tmp_path, kind):
    box = tmp_path / "box"
    box.mkdir()
    victim, path = box / "victim.txt", box / "hostile.ckpt"
    victim.write_text("precious")
    torch.save(_hostile(kind, genuine, victim), path)
    target = {"open": "builtins.open", "savetxt": "numpy.savetxt", "copyfile": "shutil.copyfile"}[kind.split("@")[0]]
    with pytest.raises(UnsafeCheckpointError, match=rf"(?s){path}.*united_config\.\S*_target_ = '{target}'"):
        united.load_checkpoint(path)
    assert victim.read_text() == "precious"
    assert sorted(p.name for p in box.iterdir()) == ["hostile.ckpt", "victim.txt"]  # copyfile / savetxt wrote none


def test_a_pickle_reduce_payload_is_refused_without_torch_advice(genuine, tmp_path, make_cfg):
    victim = tmp_path / "created_by_pickle.txt"
    path = tmp_path / "reduce.ckpt"
    torch.save({**genuine, "payload": Reduce(victim)}, path)
    for load in (
        united.load_checkpoint,
        lambda p: evaluate(make_cfg("eval", [f"ckpt_path={p}"], out="eval")),
        lambda p: train(make_cfg("train", [f"ckpt_path={p}"], out="resume")),
    ):
        with pytest.raises(UnsafeCheckpointError, match=rf"{path} refused: it holds the Python object io.open") as err:
            load(path)
        assert err.value.__cause__ is None and err.value.__suppress_context__  # torch's text is not chained
        assert "weights_only=False" not in str(err.value)
    assert not victim.exists()
    assert not (tmp_path / "resume" / "checkpoints").exists()


def test_an_interpolation_in_the_stored_config_is_refused(genuine, tmp_path):
    genuine["united_config"]["model"]["net"]["name"] = "${oc.env:HOME}"
    torch.save(genuine, tmp_path / "interp.ckpt")
    with pytest.raises(UnsafeCheckpointError, match=r"united_config\.model\.net\.name holds an interpolation"):
        united.load_checkpoint(tmp_path / "interp.ckpt")


@pytest.mark.parametrize("url", ["http://127.0.0.1:9/x.ckpt", "https://example.com/last.ckpt", "file:///tmp/x.ckpt"])
def test_a_url_checkpoint_is_refused_by_every_entry_point(make_cfg, tmp_path, url):
    with pytest.raises(UnsafeCheckpointError, match=rf"{url} is a URL"):
        united.load_checkpoint(url)
    with pytest.raises(UnsafeCheckpointError, match=rf"{url} is a URL"):
        train(make_cfg("train", [f"ckpt_path={url}"]))
    with pytest.raises(UnsafeCheckpointError, match=rf"{url} is a URL"):
        evaluate(make_cfg("eval", [f"ckpt_path={url}"], out="eval"))
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.parametrize("damage", ["empty", "truncated", "random", "not_a_dict", "directory"])
def test_a_corrupted_checkpoint_is_refused_naming_the_path(genuine, tmp_path, damage):
    path = tmp_path / f"{damage}.ckpt"
    torch.save(genuine, tmp_path / "whole.ckpt")
    whole = (tmp_path / "whole.ckpt").read_bytes()
    {
        "empty": lambda: path.write_bytes(b""),
        "truncated": lambda: path.write_bytes(whole[: len(whole) // 2]),
        "random": lambda: path.write_bytes(os.urandom(4096)),
        "not_a_dict": lambda: torch.save([1, 2, 3], path),
        "directory": path.mkdir,
    }[damage]()
    error = FileNotFoundError if damage == "directory" else CheckpointError
    with pytest.raises(error, match=str(path)) as err:
        read_checkpoint(path)
    assert "weights_only=False" not in str(err.value)


def test_eval_of_a_checkpoint_without_its_config_says_so(genuine, make_cfg, tmp_path):
    del genuine["united_config"]
    torch.save(genuine, tmp_path / "bare.ckpt")
    with pytest.raises(CheckpointMismatchError, match=r"bare.ckpt carries no 'united_config'"):
        evaluate(make_cfg("eval", [f"ckpt_path={tmp_path / 'bare.ckpt'}"], out="eval"))


@pytest.mark.parametrize("experiment", [None, *EXPERIMENTS])
def test_the_config_of_every_experiment_passes_the_check(tmp_path, experiment):
    """The allow-list is derived from conf/: what united.train stores for any experiment must load."""
    cfg = compose_cfg("train", [f"+experiment={experiment}"] if experiment else [], tmp_path)
    stored = stored_config({"united_config": resolved_config(cfg)}, tmp_path / "x.ckpt")
    assert stored.model._target_ == cfg.model._target_


def test_a_copied_checkpoint_loads_and_predicts_without_the_training_machines_files(trained_run, tmp_path, make_cfg):
    """On another machine the stored config names anchor files and a data root that are not there: the network is
    rebuilt from the anchors its state dict holds."""
    checkpoint = torch.load(Path(trained_run[0].paths.output_dir) / "checkpoints" / "last.ckpt", weights_only=True)
    config, gone = checkpoint["united_config"], tmp_path / "training_machine"
    files = {task: str(gone / Path(file).name) for task, file in config["anchors"]["files"].items()}
    config["anchors"]["files"], config["model"]["net"]["anchors"] = files, dict(files)
    config["data"]["source"]["root"] = config["data"]["prepare"]["root"] = str(gone / "synthetic")
    torch.save(checkpoint, tmp_path / "copied.ckpt")
    system, stored = united.load_checkpoint(tmp_path / "copied.ckpt")
    assert stored.anchors.files == files and not gone.exists()
    for task in ("agent", "map", "plan"):
        assert torch.equal(system.net.anchor(task), checkpoint["state_dict"][f"net.anchor_{task}"]), task
    val = build_datamodule(make_cfg("train"), stage="validate").val_set
    plan = system.net.predict(collate_clips([val[0]]))["plan"]["traj"]
    assert plan.shape == (1, 8, 3) and torch.isfinite(plan).all()


@pytest.mark.parametrize("net", ["cpu", "paper"])
def test_a_checkpoint_of_the_retired_size_presets_loads_as_the_same_network(genuine, make_cfg, tmp_path, net):
    """Configs stored before the presets moved to conf/model/net name ``UniTeD.from_preset`` with the preset's name
    and only the keys the run set; they rebuild today's network of that name, and its weights load."""
    cfg = make_cfg("train", [f"model/net={net}", "data.image_hw=[64,128]"] if net == "paper" else [])
    current = resolved_config(cfg)
    old = copy.deepcopy(current)
    sizes = ("dim", "num_blocks", "num_heads", "num_levels", "memory_topk", "decoder")
    old["model"]["net"] = {k: v for k, v in current["model"]["net"].items() if k not in sizes}
    old["model"]["net"].update({"_target_": "united.model.UniTeD.from_preset", "name": net})
    system = hydra.utils.instantiate(cfg.model)
    torch.save({"state_dict": system.state_dict(), "united_config": old}, tmp_path / "old.ckpt")
    assert OmegaConf.to_container(stored_config(read_checkpoint(tmp_path / "old.ckpt"), "old.ckpt")) == current
    loaded, _ = united.load_checkpoint(tmp_path / "old.ckpt")
    assert all(torch.equal(a, b) for a, b in zip(loaded.state_dict().values(), system.state_dict().values()))


@pytest.mark.parametrize(
    "option, stored_value",
    [(option, None) for option in ADDED_NET_OPTIONS] + [("loss_weights", {"map/pts": 5.0})],
)
def test_a_checkpoint_written_before_an_option_was_added_loads_as_it_was_trained(
    make_cfg, tmp_path, option, stored_value
):
    """Its config lacks the option, or holds overrides of the Python defaults of then: the option gets the values
    such checkpoints were trained with, so the same network is rebuilt, its normaliser ranges (buffers that no
    state dict holds) and loss weights included."""
    trained = ADDED_NET_OPTIONS[option] if stored_value is None else {**ADDED_NET_OPTIONS[option], **stored_value}
    cfg = make_cfg("train")
    OmegaConf.update(cfg, f"model.net.{option}", trained, merge=False)
    old = resolved_config(cfg)
    old["model"]["net"].pop(option)  # what a checkpoint of an earlier version stores
    if stored_value is not None:
        old["model"]["net"][option] = stored_value
    system = hydra.utils.instantiate(cfg.model)
    torch.save({"state_dict": system.state_dict(), "united_config": old}, tmp_path / "old.ckpt")
    loaded, stored = united.load_checkpoint(tmp_path / "old.ckpt")
    assert OmegaConf.to_container(stored.model.net) == resolved_config(cfg)["model"]["net"]
    assert loaded.net.criterion.weights == system.net.criterion.weights
    for got, want in (
        (loaded.state_dict(), system.state_dict()),
        (dict(loaded.named_buffers()), dict(system.named_buffers())),
    ):
        assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)
