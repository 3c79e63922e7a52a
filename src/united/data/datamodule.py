"""ClipDataModule: train / val / test ClipDatasets over one FrameSource and their DataLoaders.

* train: reproducible shuffling (the order of epoch e is a function of (seed, e), on one device as under DDP:
  a DistributedSampler with that seed, re-shuffled per epoch by Lightning's ``set_epoch``), and a loader that
  resumes where a checkpoint left it (``ResumableLoader``).
* val / test / predict: scene-ordered streaming (``SceneStreamSampler``): each batch slot walks one scene in
  time order and ``scene_start`` marks where memory resets; under DDP whole scenes are split across ranks
  and every sample is evaluated exactly once. Because this module does its own distributed sampling,
  multi-device runs need ``Trainer(use_distributed_sampler=False)``.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Iterator

import torch
from lightning import LightningDataModule
from torch.utils.data import DataLoader, DistributedSampler

from united.data.batch import collate_clips
from united.data.clips import ClipDataset, source_root
from united.data.sampling import SceneStreamSampler
from united.data.schema import FrameSource

log = logging.getLogger(__name__)

STAGE_SPLITS = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}


class ResumableSampler(DistributedSampler):
    """A DistributedSampler of (epoch, sample index) keys (``ClipDataset`` draws a sample's jitter from them) whose
    next pass can start ``start`` samples into the epoch (a mid-epoch resume)."""

    start = 0

    def __iter__(self) -> Iterator[tuple[int, int]]:
        start, self.start, epoch = self.start, 0, self.epoch
        return ((epoch, i) for i in itertools.islice(super().__iter__(), start, None))


class ResumableLoader(DataLoader):
    """The train loader, so that a resumed run sees the batches of the uninterrupted one, with or without workers.

    * Its iterator starts at the first ``next``. Lightning creates it before it calls ``set_epoch`` (already in
      ``configure_optimizers``, through ``trainer.estimated_stepping_batches``), and a loader with workers draws its
      first indices at once: a run resumed at epoch e would otherwise train that epoch in the order of epoch 0.
    * ``position`` is (epoch, batches handed out) of the current pass, which ``ClipDataModule.state_dict`` stores in
      the checkpoint; ``resume_from`` set to it makes the pass over that epoch start after those batches (Lightning
      would replay the epoch from its start)."""

    position = (0, 0)
    resume_from: tuple[int, int] | None = None

    def __iter__(self) -> Iterator:
        return self._batches()

    def _batches(self) -> Iterator:
        epoch = getattr(self.sampler, "epoch", 0)
        resumable = isinstance(self.sampler, ResumableSampler)  # Lightning's overfit_batches swaps in its own
        skip = self.resume_from[1] if resumable and self.resume_from and self.resume_from[0] == epoch else 0
        self.resume_from = None
        if skip:
            self.sampler.start = skip * self.batch_size
        self.position = (epoch, skip)
        for batch in super().__iter__():
            self.position = (epoch, self.position[1] + 1)
            yield batch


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
        self._train_loader: ResumableLoader | None = None
        self._train_resume: tuple[int, int] | None = None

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
    def _loader(self, dataset: ClipDataset, loader: type[DataLoader] = DataLoader, **sampling) -> DataLoader:
        h = self.hparams
        _, rank = self._world()
        return loader(
            dataset,
            num_workers=h.num_workers,
            pin_memory=h.pin_memory,
            collate_fn=collate_clips,
            persistent_workers=h.persistent_workers and h.num_workers > 0,
            generator=torch.Generator().manual_seed(h.seed + rank),
            **sampling,
        )

    def train_dataloader(self) -> DataLoader:
        world_size, rank = self._world()
        sampler = ResumableSampler(
            self.train_set, num_replicas=world_size, rank=rank, shuffle=True, seed=self.hparams.seed
        )
        loader = self._loader(self.train_set, ResumableLoader, batch_size=self.batch_size_per_device, sampler=sampler)
        loader.resume_from, self._train_resume = self._train_resume, None
        self._train_loader = loader
        return loader

    # ---------------------------------------------------------------- checkpoint state
    def state_dict(self) -> dict:
        """Where the train loader is (Lightning stores it in every checkpoint): a mid-epoch resume continues there."""
        return {"train_position": list(self._train_loader.position)} if self._train_loader is not None else {}

    def load_state_dict(self, state: dict) -> None:
        if "train_position" not in state:
            return
        try:
            epoch, batches = (int(v) for v in state["train_position"])
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"the checkpoint's ClipDataModule.train_position is not [epoch, batches]: {state['train_position']!r}"
            ) from err
        if self._train_loader is not None:  # strategies that restore after setting up have built it already
            self._train_loader.resume_from = (epoch, batches)
        else:
            self._train_resume = (epoch, batches)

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
