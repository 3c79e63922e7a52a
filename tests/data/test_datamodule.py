"""ClipDataModule: the batch contract, shuffling, scene-ordered streaming (also over 2 ranks), workers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tests.helpers.fake_source import FakeSource
from united.data.batch import BATCH_SPEC, check_batch
from united.data.datamodule import ClipDataModule
from united.data.sampling import SceneStreamSampler

N_HIST, N_FUTURE = 3, 8  # a scene of n frames gives n - 11 samples
SPLITS = {
    "train": [("t0", 14), ("t1", 16), ("t2", 13)],
    "val": [("v0", 13), ("v1", 18), ("v2", 12), ("v3", 15), ("v4", 9)],
    "test": [("x0", 14), ("x1", 12)],
}


def make_dm(splits=SPLITS, **kwargs) -> ClipDataModule:
    kwargs = {"batch_size": 2, "image_hw": (12, 24), "image_stride": 4, "max_agents": 6, "max_map": 5, **kwargs}
    return ClipDataModule(FakeSource(splits), n_hist=N_HIST, n_future=N_FUTURE, **kwargs)


def attach_ranks(dm: ClipDataModule, world_size: int, rank: int) -> ClipDataModule:
    dm.trainer = SimpleNamespace(world_size=world_size, global_rank=rank)  # what the DataModule reads
    return dm


def stream_samples(loader) -> list[list[tuple[str, int, bool]]]:
    """Per batch: (scene, frame index, scene_start) of each row."""
    return [
        [(t.rsplit("-", 1)[0], int(t.rsplit("-", 1)[1]), bool(s)) for t, s in zip(b["token"], b["scene_start"])]
        for b in loader
    ]


def test_batch_has_every_key_of_the_contract_with_its_shape_and_dtype():
    dm = make_dm()
    dm.setup("fit")
    batch = next(iter(dm.val_dataloader()))
    b, t, v, h, w, na, nm = 2, 4, 2, 12, 24, 6, 5
    expected = {
        "img": (b, t, v, 3, h, w),
        "ego2img": (b, t, v, 4, 4),
        "ego2global": (b, t, 4, 4),
        "timestamp": (b, t),
        "frame_valid": (b, t),
        "scene_start": (b,),
        "sample_index": (b,),
        "command": (b,),
        "ego_status": (b, 4),
        "gt_boxes": (b, na, 7),
        "gt_velocity": (b, na, 2),
        "gt_labels": (b, na),
        "gt_track_ids": (b, na),
        "gt_attributes": (b, na),
        "gt_agent_mask": (b, na),
        "gt_agent_future": (b, na, 12, 2),
        "gt_agent_future_mask": (b, na, 12),
        "gt_map_points": (b, nm, 20, 2),
        "gt_map_labels": (b, nm),
        "gt_map_mask": (b, nm),
        "gt_plan": (b, 8, 3),
        "gt_plan_mask": (b, 8),
        "gt_path": (b, 20, 2),
        "gt_path_mask": (b, 20),
        "gt_speed": (b, 6),
        "gt_speed_mask": (b, 6),
    }
    assert set(expected) == set(BATCH_SPEC)
    for key, shape in expected.items():
        assert tuple(batch[key].shape) == shape, key
        assert batch[key].dtype == BATCH_SPEC[key][0], key
    assert batch["image_hw"] == (h, w) and len(batch["token"]) == b and len(batch["scene"]) == b
    assert check_batch(batch) == {"B": b, "T": t, "V": v, "H": h, "W": w, "Na": na, "Nm": nm}
    np.testing.assert_allclose(batch["ego_status"][0].numpy(), [4.0, 0.0, 0.0, 0.0])
    assert batch["command"].tolist() == [1, 1]
    batch["gt_labels"] = batch["gt_labels"].int()
    with pytest.raises(ValueError, match="gt_labels"):
        check_batch(batch)


def test_masks_mark_real_entries_and_padding_in_a_batch():
    dm = make_dm()
    dm.setup("test")
    batch = next(iter(dm.test_dataloader()))
    agent, mp = batch["gt_agent_mask"], batch["gt_map_mask"]
    assert agent.sum(1).tolist() == [3, 3] and mp.sum(1).tolist() == [4, 4]
    assert (batch["gt_labels"][agent] >= 0).all() and (batch["gt_labels"][~agent] == -1).all()
    assert (batch["gt_map_labels"][mp] >= 0).all() and (batch["gt_map_labels"][~mp] == -1).all()
    assert not batch["gt_map_points"][~mp].any() and not batch["gt_agent_future_mask"][~agent].any()
    # x0 (14 frames) at frame 3: 10 frames left -> all 8 poses valid; x1 (12 frames): 8 frames left
    assert batch["gt_plan_mask"].all() and batch["gt_path_mask"][:, :16].all()


def train_order(seed: int, epochs: int = 2) -> list[list[int]]:
    dm = make_dm(seed=seed)
    dm.setup("fit")
    loader = dm.train_dataloader()
    orders = []
    for epoch in range(epochs):
        loader.sampler.set_epoch(epoch)  # what Lightning does at every epoch start
        orders.append(torch.cat([b["sample_index"] for b in loader]).tolist())
    return orders


def test_train_shuffling_is_reproducible_by_seed():
    first = train_order(seed=7)
    assert first == train_order(seed=7)
    assert first[0] != first[1]  # a new order each epoch
    assert first != train_order(seed=8)
    assert sorted(first[0]) == list(range(3 + 5 + 2))


def check_streams(batches: list[list[tuple[str, int, bool]]], n_slots: int) -> None:
    """Row r of consecutive batches continues its scene unless scene_start; batches shrink from the end."""
    sizes = [len(b) for b in batches]
    n_scenes = len({scene for batch in batches for scene, _, _ in batch})
    assert sizes[0] == min(n_slots, n_scenes) and sizes == sorted(sizes, reverse=True)
    for prev, cur in zip(batches, batches[1:]):
        for (scene0, i0, _), (scene1, i1, start) in zip(prev, cur):
            assert (scene1, i1, start) == (scene0, i0 + 1, False) or (start and i1 == N_HIST and scene1 != scene0)
    assert all(start == (index == N_HIST) for batch in batches for _, index, start in batch)


def expected_samples(split: str) -> set[tuple[str, int]]:
    return {(scene, i) for scene, n in SPLITS[split] if n >= 12 for i in range(N_HIST, n - N_FUTURE)}


@pytest.mark.parametrize("batch_size", [1, 3])
def test_validation_streams_each_scene_in_order_per_batch_slot(batch_size):
    dm = make_dm(batch_size=batch_size)
    dm.setup("validate")
    batches = stream_samples(dm.val_dataloader())
    check_streams(batches, batch_size)
    flat = [(scene, i) for batch in batches for scene, i, _ in batch]
    assert len(flat) == len(set(flat)) and set(flat) == expected_samples("val")


def test_two_ranks_split_whole_scenes_and_see_every_sample_once():
    per_rank = []
    for rank in range(2):
        dm = attach_ranks(make_dm(batch_size=4), world_size=2, rank=rank)
        dm.setup("validate")
        assert dm.batch_size_per_device == 2
        batches = stream_samples(dm.val_dataloader())
        check_streams(batches, 2)
        per_rank.append([(scene, i) for batch in batches for scene, i, _ in batch])
    scenes = [{scene for scene, _ in samples} for samples in per_rank]
    assert not scenes[0] & scenes[1] and all(scenes)
    flat = per_rank[0] + per_rank[1]
    assert len(flat) == len(set(flat)) and set(flat) == expected_samples("val")
    assert abs(len(per_rank[0]) - len(per_rank[1])) <= 7  # balanced up to one scene


def test_stream_sampler_schedules_the_next_scene_into_the_first_free_slot():
    sampler = SceneStreamSampler([3, 1, 2, 2], num_slots=2)
    # slot A: scene 0 (samples 0-2); slot B: scene 1 (3), then scene 2 (4, 5); both free after 3 steps, the
    # lower slot A takes scene 3 (6, 7); A (5 samples) stays row 0, B (3) row 1
    assert list(sampler) == [[0, 3], [1, 4], [2, 5], [6], [7]]
    assert len(sampler) == 5


def test_ddp_training_uses_a_seeded_distributed_sampler_over_disjoint_shards():
    shards = []
    for rank in range(2):
        dm = attach_ranks(
            make_dm(batch_size=2, seed=5, splits={**SPLITS, "train": [("t0", 16), ("t1", 15)]}), world_size=2, rank=rank
        )
        dm.setup("fit")
        loader = dm.train_dataloader()
        assert loader.sampler.seed == 5 and loader.batch_size == 1
        shards.append([int(i) for b in loader for i in b["sample_index"]])
    # 9 samples: DistributedSampler pads to 10 (training only), shards cover everything
    assert len(shards[0]) == len(shards[1]) == 5 and set(shards[0]) | set(shards[1]) == set(range(9))
    assert shards[0] != sorted(shards[0]) or shards[1] != sorted(shards[1])  # shuffled


def test_batch_size_must_divide_over_devices():
    dm = attach_ranks(make_dm(batch_size=3), world_size=2, rank=0)
    with pytest.raises(RuntimeError, match=r"batch_size \(3\) is not divisible by the number of devices \(2\)"):
        dm.setup("fit")


def test_splits_share_no_scene_and_a_leak_is_refused():
    dm = make_dm()
    dm.setup()
    scenes = [{s for s, _ in ds.scene_lengths} for ds in (dm.train_set, dm.val_set, dm.test_set)]
    assert all(not a & b for i, a in enumerate(scenes) for b in scenes[i + 1 :])
    leaky = make_dm(splits={**SPLITS, "test": [("t1", 16)]})
    with pytest.raises(ValueError, match=r"\['t1'\] are in both the test and the train split"):
        leaky.setup()


def test_empty_split_error_comes_from_setup():
    with pytest.raises(ValueError, match="split 'test'.*12 frames"):
        make_dm(splits={**SPLITS, "test": [("x0", 5)]}).setup("test")


def test_worker_loading_equals_in_process_loading():
    dm0, dm2 = make_dm(batch_size=3), make_dm(batch_size=3, num_workers=2, persistent_workers=True)
    for dm in (dm0, dm2):
        dm.setup("validate")
    for b0, b2 in zip(dm0.val_dataloader(), dm2.val_dataloader(), strict=True):
        assert b0["token"] == b2["token"]
        assert all(torch.equal(b0[k], b2[k]) for k in BATCH_SPEC)


def test_source_factory_receives_skip_bad_frames_and_source_errors_propagate():
    calls = []

    def factory(**kwargs):
        calls.append(kwargs)
        return FakeSource(SPLITS, bad_frames=[("v0", 1)])

    dm = ClipDataModule(factory, batch_size=1, skip_bad_frames=True)
    dm.setup("validate")
    assert calls == [{"skip_bad_frames": True}]
    with pytest.raises(FileNotFoundError, match="memory://fake/v0/0001.npz"):
        list(dm.val_dataloader())
    with pytest.raises(ValueError, match="skip_bad_frames"):
        ClipDataModule(FakeSource(SPLITS), skip_bad_frames=False)


def test_lightning_predict_keeps_the_stream_order():
    import lightning as L

    class Recorder(L.LightningModule):
        def predict_step(self, batch, batch_idx):
            return batch["sample_index"]

    dm = make_dm(batch_size=2)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        enable_checkpointing=False,
    )
    predicted = trainer.predict(Recorder(), datamodule=dm)
    dm_ref = make_dm(batch_size=2)
    dm_ref.setup("predict")
    reference = [b["sample_index"] for b in dm_ref.predict_dataloader()]
    assert [p.tolist() for p in predicted] == [r.tolist() for r in reference]


def test_image_size_must_be_a_multiple_of_the_backbone_stride():
    with pytest.raises(
        ValueError,
        match=r"data\.image_hw=\[60, 100\] is not a multiple of data\.image_stride=32 "
        r".*\[64, 96\]",
    ):
        make_dm(image_hw=(60, 100), image_stride=32)
    assert make_dm(image_hw=(64, 96), image_stride=32).hparams.image_hw == (64, 96)


def test_prepare_generates_the_world_on_first_use_and_reuses_it_unchanged(tmp_path):
    from functools import partial

    from united.data.synthetic import SyntheticSource, ensure_synthetic

    root = tmp_path / "synthetic"
    settings = {"scenes": 3, "frames": 4, "image_size": (16, 32)}

    def datamodule(**changed) -> ClipDataModule:
        return ClipDataModule(
            partial(SyntheticSource, root),
            n_hist=1,
            n_future=1,
            image_hw=(16, 32),
            image_stride=16,
            prepare=partial(ensure_synthetic, root, **{**settings, **changed}),
        )

    datamodule().prepare_data()
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*")}
    dm = datamodule()
    dm.prepare_data()  # a second run of the same config
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*")} == stamps
    dm.setup("fit")
    assert len(dm.train_set) > 0
    with pytest.raises(FileExistsError, match=r"other settings.*'frames': \(4, 5\)"):
        datamodule(frames=5).prepare_data()
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*")} == stamps
