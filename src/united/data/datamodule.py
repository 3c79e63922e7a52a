"""ClipDataModule: train / val / test ClipDatasets over one FrameSource and their DataLoaders.

* train: reproducible shuffling (a seeded generator: the same seed gives the same order in every run;
  under DDP a DistributedSampler with that seed, re-shuffled per epoch by Lightning's ``set_epoch``).
* val / test / predict: scene-ordered streaming (``SceneStreamSampler``): each batch slot walks one scene in
  time order and ``scene_start`` marks where memory resets; under DDP whole scenes are split across ranks
  and every sample is evaluated exactly once. Because this module does its own distributed sampling,
  multi-device runs need ``Trainer(use_distributed_sampler=False)``.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Callable

import numpy as np
import torch
from lightning import LightningDataModule
from torch.utils.data import DataLoader, DistributedSampler, get_worker_info

from united.data.batch import collate_clips
from united.data.clips import ClipDataset, source_root
from united.data.sampling import SceneStreamSampler
from united.data.schema import FrameSource

log = logging.getLogger(__name__)

STAGE_SPLITS = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}


def seed_worker(worker_id: int) -> None:
    """DataLoader worker_init_fn: seed numpy / random (and the dataset's augmentation generator) from the
    per-worker torch seed, which the loader derives from its seeded generator (so runs are reproducible)."""
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)
    dataset = get_worker_info().dataset
    if hasattr(dataset, "rng"):
        dataset.rng = np.random.default_rng(seed)


class ClipDataModule(LightningDataModule):
    """``source``: a FrameSource, or a zero-argument factory of one (called once, in ``setup``; it receives
    ``skip_bad_frames=`` when that is not None — the source does the skipping and the counting).
    ``batch_size`` is global: each device gets ``batch_size // world_size``. ``splits`` names the source's
    train / val / test splits. ``image_stride``: the backbone's coarsest feature stride (32 for the ResNet stages
    of both presets); ``image_hw`` must be a multiple of it, so that every FPN level covers the image exactly and
    the projected keypoints land where the features are."""

    def __init__(
        self,
        source: FrameSource | Callable[..., FrameSource],
        batch_size: int = 4,
        num_workers: int = 0,
        pin_memory: bool = False,
        n_hist: int = 3,
        n_future: int = 8,
        image_hw: tuple[int, int] | None = None,
        image_stride: int = 32,
        bev_range: tuple[float, float, float, float] = (-30.0, 30.0, -15.0, 15.0),
        perception_range: tuple[float, float, float, float] = (-50.0, 50.0, -50.0, 50.0),
        max_agents: int = 64,
        max_map: int = 64,
        augment: bool = False,
        seed: int = 0,
        persistent_workers: bool = False,
        skip_bad_frames: bool | None = None,
        splits: dict[str, str] | None = None,
        prepare: Callable[[], object] | None = None,
    ):
        super().__init__()
        self.save_hyperparameters(ignore=["source", "prepare"], logger=False)
        if skip_bad_frames is not None and hasattr(source, "load_frame"):
            raise ValueError(
                "skip_bad_frames is given but source is already built: pass skip_bad_frames to the "
                "source's constructor, or give ClipDataModule a source factory"
            )
        if image_hw is not None and any(v <= 0 or v % image_stride for v in image_hw):
            raise ValueError(
                f"data.image_hw={list(image_hw)} is not a multiple of data.image_stride={image_stride} "
                f"(the backbone's coarsest stride); use e.g. "
                f"{[max(1, round(v / image_stride)) * image_stride for v in image_hw]}"
            )
        self._source_arg = source
        self._prepare = prepare
        self.source: FrameSource | None = None
        self.splits = {"train": "train", "val": "val", "test": "test", **(splits or {})}
        self.datasets: dict[str, ClipDataset] = {}
        self.batch_size_per_device = batch_size

    # ---------------------------------------------------------------- setup
    def prepare_data(self) -> None:
        """Runs once (rank zero): ``prepare`` creates the data if it is absent, e.g. generating the synthetic world."""
        if self._prepare is not None:
            self._prepare()

    def _world(self) -> tuple[int, int]:
        """(world_size, global_rank) of the attached trainer; (1, 0) without one."""
        trainer = self.trainer
        return (trainer.world_size, trainer.global_rank) if trainer is not None else (1, 0)

    def _build_source(self) -> FrameSource:
        arg, skip = self._source_arg, self.hparams.skip_bad_frames
        if hasattr(arg, "load_frame"):
            return arg
        if not callable(arg):
            raise TypeError(f"ClipDataModule(source=...) must be a FrameSource or a factory of one, got {arg!r}")
        return arg() if skip is None else arg(skip_bad_frames=skip)

    def setup(self, stage: str | None = None) -> None:
        world_size, _ = self._world()
        if self.hparams.batch_size % world_size:
            raise RuntimeError(
                f"batch_size ({self.hparams.batch_size}) is not divisible by the number of devices ({world_size})"
            )
        self.batch_size_per_device = self.hparams.batch_size // world_size
        self.source = self.source or self._build_source()
        for role in STAGE_SPLITS[stage] if stage else ("train", "val", "test"):
            if role not in self.datasets:
                self.datasets[role] = self._dataset(role)
        self._check_disjoint()
        if getattr(self.source, "skipped", 0):
            log.warning("source %r skipped %d bad frames", source_root(self.source), self.source.skipped)

    def _dataset(self, role: str) -> ClipDataset:
        h = self.hparams
        return ClipDataset(
            self.source,
            self.splits[role],
            n_hist=h.n_hist,
            n_future=h.n_future,
            image_hw=h.image_hw,
            bev_range=h.bev_range,
            perception_range=h.perception_range,
            max_agents=h.max_agents,
            max_map=h.max_map,
            augment=h.augment and role == "train",
            seed=h.seed,
        )

    def _check_disjoint(self) -> None:
        """A scene in two splits would leak evaluation data into training: refuse it (two roles may name
        the same split on purpose, e.g. nuScenes evaluates on val)."""
        scenes = {role: {scene for scene, _ in ds.scene_lengths} for role, ds in self.datasets.items()}
        roles = sorted(scenes)
        for i, a in enumerate(roles):
            for b in roles[i + 1 :]:
                if self.splits[a] != self.splits[b] and scenes[a] & scenes[b]:
                    raise ValueError(
                        f"source {source_root(self.source)!r}: scenes {sorted(scenes[a] & scenes[b])} "
                        f"are in both the {a} and the {b} split"
                    )

    def _get(self, role: str) -> ClipDataset:
        if role not in self.datasets:
            raise RuntimeError(f"ClipDataModule: the {role} set is not built; call setup() with a stage that uses it")
        return self.datasets[role]

    @property
    def train_set(self) -> ClipDataset:
        return self._get("train")

    @property
    def val_set(self) -> ClipDataset:
        return self._get("val")

    @property
    def test_set(self) -> ClipDataset:
        return self._get("test")

    # ---------------------------------------------------------------- loaders
    def _loader(self, dataset: ClipDataset, **sampling) -> DataLoader:
        h = self.hparams
        _, rank = self._world()
        return DataLoader(
            dataset,
            num_workers=h.num_workers,
            pin_memory=h.pin_memory,
            collate_fn=collate_clips,
            worker_init_fn=seed_worker,
            persistent_workers=h.persistent_workers and h.num_workers > 0,
            generator=torch.Generator().manual_seed(h.seed + rank),
            **sampling,
        )

    def train_dataloader(self) -> DataLoader:
        # The order of epoch e is a function of (seed, e) alone (Lightning calls set_epoch), also on one device,
        # so a run resumed from a checkpoint sees exactly the batches the uninterrupted run would have seen.
        world_size, rank = self._world()
        sampler = DistributedSampler(
            self.train_set, num_replicas=world_size, rank=rank, shuffle=True, seed=self.hparams.seed
        )
        return self._loader(self.train_set, batch_size=self.batch_size_per_device, sampler=sampler)

    def _stream_loader(self, dataset: ClipDataset) -> DataLoader:
        world_size, rank = self._world()
        lengths = [n for _, n in dataset.scene_lengths]
        sampler = SceneStreamSampler(lengths, self.batch_size_per_device, num_replicas=world_size, rank=rank)
        if len(sampler) == 0:
            log.warning("rank %d of %d got no scene of %d to evaluate", rank, world_size, len(lengths))
        return self._loader(dataset, batch_sampler=sampler)

    def val_dataloader(self) -> DataLoader:
        return self._stream_loader(self.val_set)

    def test_dataloader(self) -> DataLoader:
        return self._stream_loader(self.test_set)

    def predict_dataloader(self) -> DataLoader:
        return self.test_dataloader()
