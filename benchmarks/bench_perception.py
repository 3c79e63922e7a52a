"""Perception that provably learns: overfit a handful of synthetic clips with the CPU default network and report
detection mAP / NDS and map mAP on those same clips over a fixed number of steps (the bar: >= 0.9 both).

The network, anchors, data pipeline and metrics are the default run's (``python -m united.train``): the Hydra
config is composed with only the data root and the learning rate overridden. The clips are one fixed batch,
trained on every step (AdamW, constant lr, backbone at the config's lr multiplier). Evaluation streams each clip
as the validation loop does, its history frame first (scene start), then the clip's frame with the memory bank
carried, through ``UniTeD.predict`` into the project's ``DetectionMAP(classes="present")`` and ``MapAP``: as
evaluated (DDIM + ARS from noise), without ARS, as one pass at t = 0 from the noisy start, and as one pass at t = 0
from the clean anchors (`INFERENCE`): the gaps say which part of the inference loses what the training learned.

Diagnostic modes: ``--freeze-backbone`` (untrained image features computed once: the decoder alone learns);
``--free-queries`` (no decoder: one free latent per clip and query feeds the last block's heads, so only the heads,
the matching, the losses, the box / polyline encodings and the metrics are exercised).

    .venv/bin/python benchmarks/bench_perception.py [--clips 8] [--steps 1200] [--every 200] [--lr 1e-3]
    .venv/bin/python benchmarks/bench_perception.py model.net.unroll_prob=1.0   # the bar: det / map 0.942 / 0.991
                                                                                # at step 1200 (docs/experiments.md)
    .venv/bin/python benchmarks/bench_perception.py --ckpt RUN/checkpoints/last.ckpt [--split val]
"""

from __future__ import annotations

import argparse
import os
import time
from contextlib import contextmanager
from pathlib import Path

import hydra
import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

import united
from united.data.batch import collate_clips
from united.data.synthetic import ensure_synthetic
from united.data.synthetic.storage import FORMAT_VERSION
from united.metrics.collection import DetectionMAP, MapAP
from united.runtime import build_datamodule

ROOT = Path(__file__).resolve().parents[1]
LOSS_COLUMNS = ("loss", "det/cls", "det/box", "map/cls", "map/pts")
TIME_KEYS = ("img", "ego2img", "ego2global", "timestamp", "frame_valid")  # the batch keys with a T axis


def compose_default(world: Path, lr: float, overrides: list[str]):
    os.environ.setdefault("UNITED_ROOT", str(ROOT))
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
        cfg = compose(
            "train",
            overrides=[f"data.source.root={world}", f"model.optimizer.lr={lr}", *overrides],
            return_hydra_config=True,
        )
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = cfg.paths.output_dir = str(world.parent / "run")
        cfg.hydra.job.num = 0
    HydraConfig.instance().set_config(cfg)
    return cfg


def fixed_batch(cfg, num_clips: int) -> dict:
    """`num_clips` training clips spread evenly over the training split, collated as one batch."""
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup("fit")
    dataset = datamodule.train_set
    step = max(len(dataset) // num_clips, 1)
    return collate_clips([dataset[i * step] for i in range(num_clips)])


def history_frame(batch: dict, k: int) -> dict:
    """Frame k of every clip as a batch of its own, at a scene start (the memory bank starts empty)."""
    out = {**batch, **{key: batch[key][:, k : k + 1] for key in TIME_KEYS}}
    out["scene_start"] = torch.ones_like(batch["scene_start"])
    return out


# name -> (start, DDIM steps, ARS): the validation path first, then what each of its parts costs
INFERENCE = {
    "as evaluated": ("noisy", None, True),
    "ARS off": ("noisy", None, False),
    "noisy, 1 pass": ("noisy", 1, True),
    "t=0 clean": ("clean", 1, True),
}


@contextmanager
def inference(net, steps: int | None, ars: bool):
    """`steps` DDIM passes (None: the config's) and ARS on or off; steps=1 is one decoder pass at t = 0."""
    default_steps, thresholds = net.diffusion.inference_steps, net.ars.thresholds
    net.diffusion.set_timesteps(steps or default_steps)
    if not ars:
        net.ars.thresholds = dict.fromkeys(thresholds, 0.0)
    try:
        yield
    finally:
        net.diffusion.set_timesteps(default_steps)
        net.ars.thresholds = thresholds


@torch.no_grad()
def predict_clips(net, batch: dict, start: str, seed: int = 0) -> dict:
    """Stream the clips as validation does (history frames, then the current frame); the last frame's prediction
    from the noisy (truncated) or clean anchors."""
    was_training = net.training
    net.eval()
    g = torch.Generator().manual_seed(seed)
    memory = None
    for k in range(batch["img"].shape[1] - 1):
        memory = net.predict(history_frame(batch, k), memory=memory, generator=g, start=start)["memory"]
    current = {**batch, "scene_start": torch.zeros_like(batch["scene_start"])}
    if memory is None:
        current["scene_start"] = torch.ones_like(batch["scene_start"])
    pred = net.predict(current, memory=memory, generator=g, start=start)
    net.train(was_training)
    return pred


def score_inferences(net, batches, seed: int = 0) -> dict[str, dict[str, float]]:
    """Detection / map scores of every `INFERENCE` setting over the clips of `batches` (an iterable of batches)."""
    metrics = {name: PerceptionScores() for name in INFERENCE}
    for batch in batches:
        for name, (start, steps, ars) in INFERENCE.items():
            with inference(net, steps, ars):
                metrics[name].update(predict_clips(net, batch, start, seed), batch)
    return {name: m.compute() for name, m in metrics.items()}


def optimizer(cfg, net) -> torch.optim.Optimizer:
    """The system's optimiser: the config's AdamW, the backbone at backbone_lr_mult (DrivingSystem)."""
    factory = hydra.utils.instantiate(cfg.model.optimizer)
    backbone = [p for n, p in net.named_parameters() if p.requires_grad and n.startswith("backbone.")]
    rest = [p for n, p in net.named_parameters() if p.requires_grad and not n.startswith("backbone.")]
    lr = cfg.model.optimizer.lr
    groups = [{"params": rest, "lr": lr}, {"params": backbone, "lr": lr * cfg.model.backbone_lr_mult}]
    return factory(params=[g for g in groups if g["params"]])


def freeze_backbone(net) -> None:
    """Compute each frame's image features once, untrained: isolates the decoder, its heads, matching and losses
    from the backbone (and costs a fraction of a full step)."""
    cache, extract = {}, net.extract

    def cached(img):
        key = (img.data_ptr(), tuple(img.shape), tuple(img.stride()))
        if key not in cache:
            with torch.no_grad():
                cache[key] = extract(img)
        return cache[key]

    net.backbone.requires_grad_(False)
    net.extract = cached


class PerceptionScores:
    """The project's detection (over the classes present) and map metrics, accumulated over batches."""

    def __init__(self):
        self.det, self.map = DetectionMAP(classes="present"), MapAP()

    def update(self, pred: dict, batch: dict) -> PerceptionScores:
        self.det.update({**pred["det"], "mask": torch.ones_like(pred["det"]["scores"], dtype=torch.bool)}, batch)
        self.map.update(pred["map"], batch)
        return self

    def compute(self) -> dict[str, float]:
        d, m = self.det.compute(), self.map.compute()
        return {"det/mAP": float(d["mAP"]), "det/NDS": float(d["NDS"]), "map/mAP": float(m["mAP"])}


def score_checkpoint(path: str, split: str, seed: int) -> None:
    """A trained checkpoint's perception on a split under every `INFERENCE` setting (the gap, at scale)."""
    system, cfg = united.load_checkpoint(path)
    datamodule = build_datamodule(cfg, stage="validate" if split == "val" else "test")
    loader = datamodule.val_dataloader() if split == "val" else datamodule.test_dataloader()
    scores = score_inferences(system.net, loader, seed)
    print(f"{path}: {split} split, {len(loader.dataset)} clips")
    print("| inference | det mAP | det NDS | map mAP |\n|---|---|---|---|")
    for name, r in scores.items():
        print(f"| {name} | {r['det/mAP']:.3f} | {r['det/NDS']:.3f} | {r['map/mAP']:.3f} |")


def free_queries(net, batch: dict, args) -> None:
    """Train one latent per (clip, query) and the last block's heads on the criterion; score the heads' outputs."""
    dec = net.decoders[0]
    heads, motion, last = dec.heads[-1], dec.motion[-1], len(dec.heads) - 1
    n = len(batch["token"])
    latents = [torch.nn.Parameter(0.1 * torch.randn(n, net.num_anchors(t), net.dim)) for t in net.tasks]
    refs = {t: net.decode(t, net.prior(t)).expand(n, *net.anchor(t).shape) for t in net.tasks}
    opt = torch.optim.AdamW(latents + list(heads.parameters()) + list(motion.parameters()), lr=args.lr)
    print("| step | loss | det/cls | det/box | map/cls | map/pts | det mAP | det NDS | map mAP | s |")
    print("|" + "---|" * 10)
    start = time.time()
    for step in range(args.steps + 1):
        out = dec._heads(heads, last, refs, latents, [torch.zeros_like(q) for q in latents])
        losses = net.criterion([out], batch, {k: net.anchor(k) for k in net.tasks})
        if step % args.every == 0:
            with torch.no_grad():
                r = PerceptionScores().update(net.perception_outputs(out), batch).compute()
            print(
                f"| {step} | "
                + " | ".join(f"{float(losses[k]):.3f}" for k in LOSS_COLUMNS)
                + f" | {r['det/mAP']:.3f} | {r['det/NDS']:.3f} | {r['map/mAP']:.3f} | {time.time() - start:.0f} |",
                flush=True,
            )
        opt.zero_grad()
        losses["loss"].backward()
        opt.step()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clips", type=int, default=8)
    p.add_argument("--steps", type=int, default=1200)
    p.add_argument("--every", type=int, default=200, help="evaluate every N steps")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--world",
        type=Path,
        default=Path(f"/tmp/united_bench_perception/v{FORMAT_VERSION}_nuscenes6_64x128_n10_f10"),
        help="synthetic world (generated when absent: 10 scenes of 10 frames at 64x128, one clip per training scene; "
        "the format version in the name keeps an older world from being refused)",
    )
    p.add_argument("--freeze-backbone", action="store_true", help="untrained, cached image features")
    p.add_argument("--free-queries", action="store_true", help="free latents into the last block's heads, no decoder")
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides, e.g. 'model.net.loss_weights={map/pts: 5}'")
    p.add_argument("--ckpt", help="score this trained checkpoint's --split clips instead of overfitting")
    p.add_argument("--split", choices=("val", "test"), default="val")
    args = p.parse_args()
    if args.ckpt:
        return score_checkpoint(args.ckpt, args.split, args.seed)
    ensure_synthetic(args.world, scenes=10, seed=0, rig="nuscenes6", frames=10, image_size=(64, 128))
    cfg = compose_default(args.world, args.lr, [f"seed={args.seed}", *args.overrides])
    torch.manual_seed(args.seed)
    net = hydra.utils.instantiate(cfg.model.net)
    batch = fixed_batch(cfg, args.clips)
    if args.freeze_backbone:
        freeze_backbone(net)
    n_gt = int(batch["gt_agent_mask"].sum()), int(batch["gt_map_mask"].sum())
    print(f"{args.clips} clips, {n_gt[0]} GT boxes, {n_gt[1]} GT map elements; lr {args.lr}, {args.steps} steps")
    if args.free_queries:
        return free_queries(net, batch, args)
    opt = optimizer(cfg, net)
    print(
        "as evaluated: DDIM + ARS from noise (the validation path); ARS off: the same without Anchor Refresh; "
        "noisy, 1 pass: one pass at t = 0 from the noisy start; t=0 clean: one pass at t = 0 from the anchors"
    )
    names = list(INFERENCE)
    print(
        "| step | loss | det/cls | det/box | map/cls | map/pts | det NDS | "
        + " | ".join(f"det mAP {n} | map mAP {n}" for n in names)
        + " | s |"
    )
    print("|" + "---|" * (8 + 2 * len(names)))
    start, shown = time.time(), {}
    for step in range(args.steps + 1):
        if step % args.every == 0:
            scores = score_inferences(net, [batch], args.seed)
            print(
                f"| {step} | "
                + " | ".join(f"{shown.get(k, float('nan')):.3f}" for k in LOSS_COLUMNS)
                + f" | {scores['as evaluated']['det/NDS']:.3f} | "
                + " | ".join(f"{scores[n][k]:.3f}" for n in names for k in ("det/mAP", "map/mAP"))
                + f" | {time.time() - start:.0f} |",
                flush=True,
            )
        if step == args.steps:
            break
        torch.manual_seed(args.seed * 100003 + step)  # t, noise and dropout of this step
        losses = net(batch)
        opt.zero_grad()
        losses["loss"].backward()
        opt.step()
        shown = {k: float(losses[k].detach()) for k in LOSS_COLUMNS}  # the last step's training losses


if __name__ == "__main__":
    main()
