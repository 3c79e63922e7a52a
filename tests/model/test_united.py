"""UniTeD assembly: paradigm switches train end to end, the predict loop, streaming memory, the net configs."""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from united.model import UniTeD
from united.model.tasks import yaw_from_waypoints
from united.model.united import EGO_STATUS_SCALE
from united.utils.instantiate import build_network

V, H, W = 2, 32, 64


def make_anchors(counts: dict, seed: int = 0, flavour: str = "trajectory") -> dict:
    """GT-like anchors: agent boxes scattered in the BEV, straight map segments, forward trajectories."""
    g = np.random.default_rng(seed)
    na, nm = counts["agent"], counts["map"]
    agent = np.zeros((na, 11), np.float32)
    agent[:, :2] = g.uniform(-30, 30, (na, 2))
    agent[:, 3:6] = np.log([1.9, 4.5, 1.6])
    agent[:, 6], agent[:, 7] = 0.0, 1.0
    s = np.linspace(-4, 4, 20)
    centre = g.uniform(-14, 14, (nm, 2))
    map_ = np.stack([centre[:, :1] + s, np.repeat(centre[:, 1:], 20, 1)], -1).astype(np.float32)
    anchors = {"agent": agent, "map": map_}

    def trajs(n, p, step):
        speed = g.uniform(0.5, 1.5, (n, 1)) * step
        curv = g.uniform(-0.05, 0.05, (n, 1))
        x = speed * np.arange(1, p + 1)
        return np.stack([x, curv * x**2], -1).astype(np.float32)

    if flavour == "trajectory":
        anchors["plan"] = trajs(counts["plan"], 8, 5.0)
    else:
        anchors["path"] = trajs(counts["path"], 20, 1.0)
        anchors["traj"] = trajs(counts["traj"], 6, 5.0)
    return anchors


def camera_rig(num_views: int) -> torch.Tensor:
    """(V, 4, 4) ego -> pixel matrices of cameras looking outwards around the car (x forward, y left, z up)."""
    K = torch.tensor([[W / 2, 0, W / 2], [0, W / 2, H / 2], [0, 0, 1.0]])
    mats = []
    for v in range(num_views):
        yaw = 2 * math.pi * v / num_views
        fwd = torch.tensor([math.cos(yaw), math.sin(yaw), 0.0])
        left = torch.tensor([-math.sin(yaw), math.cos(yaw), 0.0])
        R = torch.stack([-left, torch.tensor([0, 0, -1.0]), fwd])  # camera axes (right, down, forward)
        P = torch.eye(4)
        P[:3, :3] = K @ R
        P[:3, 3] = K @ (-R @ torch.tensor([0.0, 0.0, 1.5]))
        mats.append(P)
    return torch.stack(mats)


def make_batch(B: int = 2, T: int = 2, num_views: int = V, seed: int = 0, flavour="trajectory") -> dict:
    g = torch.Generator().manual_seed(seed)
    na, nm = 5, 4
    boxes = torch.zeros(B, na, 7)
    boxes[..., :2] = torch.rand(B, na, 2, generator=g) * 40 - 20
    boxes[..., 3:6] = torch.tensor([4.5, 1.9, 1.6])
    boxes[..., 6] = torch.rand(B, na, generator=g) * 6 - 3
    mask = torch.ones(B, na, dtype=torch.bool)
    mask[0, -2:] = False
    ts = torch.arange(1, 13).float()
    vel = torch.rand(B, na, 2, generator=g) * 4 - 2
    s = torch.linspace(-5, 5, 20)
    map_pts = torch.stack(
        [
            s.expand(B, nm, 20) + torch.rand(B, nm, 1, generator=g) * 10,
            (torch.rand(B, nm, 1, generator=g) * 20 - 10).expand(B, nm, 20),
        ],
        -1,
    )
    plan_x = torch.arange(1, 9).float() * 4.0
    path_x = torch.arange(1, 21).float()
    ego2global = torch.eye(4, dtype=torch.float64).repeat(B, T, 1, 1)
    ego2global[..., 0, 3] = torch.arange(T, dtype=torch.float64) * 2.0
    return {
        "img": torch.randn(B, T, num_views, 3, H, W, generator=g),
        "ego2img": camera_rig(num_views).expand(B, T, -1, -1, -1).clone(),
        "image_hw": (H, W),
        "ego2global": ego2global,
        "timestamp": torch.arange(T, dtype=torch.float64).expand(B, T) * 0.5,
        "frame_valid": torch.ones(B, T, dtype=torch.bool),
        "scene_start": torch.tensor([True] + [False] * (B - 1)),
        "token": [f"tok{i}" for i in range(B)],
        "scene": [f"scene{i}" for i in range(B)],
        "sample_index": torch.arange(B),
        "command": torch.tensor([1, 0] * B)[:B],
        "ego_status": torch.randn(B, 4, generator=g),
        "gt_boxes": boxes,
        "gt_velocity": vel,
        "gt_labels": torch.where(mask, torch.arange(na) % 10, -1),
        "gt_track_ids": torch.arange(na).expand(B, na),
        "gt_agent_mask": mask,
        "gt_agent_future": boxes[..., None, :2] + vel[..., None, :] * ts[:, None] * 0.5,
        "gt_agent_future_mask": mask[..., None].expand(B, na, 12).clone(),
        "gt_map_points": map_pts,
        "gt_map_labels": torch.tensor([0, 1, 2, 0]).expand(B, nm),
        "gt_map_mask": torch.ones(B, nm, dtype=torch.bool),
        "gt_plan": torch.stack([plan_x, 0.05 * plan_x**2 / 8, torch.zeros(8)], -1).expand(B, 8, 3).clone(),
        "gt_plan_mask": torch.ones(B, 8, dtype=torch.bool),
        "gt_path": torch.stack([path_x, 0.01 * path_x**2], -1).expand(B, 20, 2).clone(),
        "gt_path_mask": torch.ones(B, 20, dtype=torch.bool),
        "gt_speed": torch.full((B, 6), 8.0),
        "gt_speed_mask": torch.ones(B, 6, dtype=torch.bool),
    }


# tiny sizes for speed over conf/model/net/cpu.yaml; resnet10t instead of its resnet18 (the B2D test keeps resnet18)
pytestmark = pytest.mark.usefixtures("one_thread")


TINY = {
    "dim": 32,
    "num_blocks": 2,
    "num_heads": 4,
    "num_views": V,
    "image_hw": (H, W),
    "backbone": {"name": "resnet10t"},
    "decoder": {"attn_dropout": 0.0},
}
COUNTS = {"agent": 12, "map": 6, "plan": 6, "path": 4, "traj": 4}
TOPK = {"agent": 4, "map": 2, "plan": 2, "path": 2, "traj": 2}
CONF = Path(__file__).resolve().parents[2] / "conf"


def tiny_model(flavour="trajectory", **kw) -> UniTeD:
    torch.manual_seed(0)
    kw = {**TINY, "memory_topk": TOPK, **kw}
    kw["memory"] = {"queue_len": 3, **kw.get("memory", {})}  # three slots: the streaming tests fill more than one
    return build_network(make_anchors(COUNTS, flavour=flavour), planning_flavour=flavour, **kw)


def assert_trains(model: UniTeD, batch: dict) -> dict:
    losses = model(batch)
    assert torch.isfinite(losses["loss"]), losses
    losses["loss"].backward()
    bad = [
        n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.isfinite().all())
    ]
    assert not bad, f"parameters without a finite gradient: {bad}"
    return losses


PARADIGM_DIR = CONF / "paradigm"
PRESETS = sorted(p.stem for p in PARADIGM_DIR.glob("*.yaml"))
# not a paper row: the separate layout with diffused perception and the raw queue
EXTRA_PARADIGMS = {"sep_diff_raw": ("separate", "diffusion", "diffusion", "raw", True)}


@functools.cache
def paradigm_specs() -> dict[str, tuple]:
    """preset -> (layout, perception, planning, memory, ars) of every conf/paradigm/*.yaml, composed through Hydra
    as `python -m united.train paradigm=<preset>` composes it."""
    specs = {}
    for name in PRESETS:
        GlobalHydra.instance().clear()
        with initialize_config_dir(version_base="1.3", config_dir=str(PARADIGM_DIR.parent)):
            cfg = compose("train", overrides=[f"paradigm={name}"])
        p = cfg.paradigm
        specs[name] = (p.layout, p.perception, p.planning, cfg.memory.mode, bool(cfg.ars.enabled))
    GlobalHydra.instance().clear()
    return specs


def paradigm_kwargs(layout, perception, planning, memory, ars) -> dict:
    return {
        "paradigm": {"layout": layout, "perception": perception, "planning": planning},
        "memory": {"mode": memory},
        "ars": {"enabled": ars},
    }


@pytest.mark.parametrize("name", PRESETS + sorted(EXTRA_PARADIGMS))
def test_paradigms_train_with_gradients_everywhere(name):
    spec = {**paradigm_specs(), **EXTRA_PARADIGMS}[name]
    model = tiny_model(**paradigm_kwargs(*spec))
    losses = assert_trains(model, make_batch(T=2))
    expected = {
        "det/cls",
        "det/box",
        "det/cns",
        "det/yns",
        "map/cls",
        "map/pts",
        "motion/cls",
        "motion/reg",
        "plan/cls",
        "plan/reg",
        "loss",
    }
    assert set(losses) == expected
    assert (model.ttm is not None) == (spec[3] == "ttm")


def warm_up(model: UniTeD, batch: dict, steps: int = 2) -> None:
    """A few AdamW steps open the adaLN-Zero gates (at initialisation every sublayer is the identity)."""
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    for _ in range(steps):
        opt.zero_grad()
        model(batch)["loss"].backward()
        opt.step()
    opt.zero_grad()


def test_separate_layout_plans_from_attached_perception_at_full_depth():
    """SparseDrive-style separate layout: the planning loss trains the perception decoder (no detach), and each of
    the two decoders is as deep as the unified one."""
    model = tiny_model(**paradigm_kwargs("separate", "regression", "diffusion", "off", True))  # no memory path
    assert [list(d.tasks) for d in model.decoders] == [["agent", "map"], ["plan"]]
    assert [len(d.blocks) for d in model.decoders] == [TINY["num_blocks"]] * 2
    batch = make_batch(T=1)
    warm_up(model, batch)
    model(batch)["plan/reg"].backward()
    grads = [p.grad for p in model.decoders[0].parameters() if p.grad is not None]
    assert grads and max(float(g.abs().max()) for g in grads) > 0


def test_separate_perception_reads_no_planning_history():
    """In the separate layout a change of the planning slots of the memory moves the plan, not the perception."""
    model = tiny_model(**paradigm_kwargs(*paradigm_specs()["t4_id0"]))  # separate, regression, raw queue
    batch = make_batch(T=2)
    warm_up(model, batch)
    model.eval()
    with torch.no_grad():
        readout = model.predict(batch)["memory"].read(batch["ego2global"][:, -1], batch["timestamp"][:, -1])
        frame = model.frame_inputs(batch, model.extract(batch["img"][:, -1:])[0], 1)
        t = torch.zeros(2, dtype=torch.long)
        x = model.clean_or_noisy(2, t)  # regression: the clean priors
        base, _ = model.decode_pass(x, t, frame, readout)
        q = readout.queries.clone().view(2, readout.num_slots, -1, model.dim)
        q[:, :, model.new_memory().task_slices["plan"]] += 1.0
        moved, _ = model.decode_pass(x, t, frame, dataclasses.replace(readout, queries=q.flatten(1, 2)))
    for task in ("agent", "map"):
        torch.testing.assert_close(moved[-1][task]["anchor"], base[-1][task]["anchor"])
    assert (moved[-1]["plan"]["anchor"] - base[-1]["plan"]["anchor"]).abs().max() > 1e-6


def test_motion_gradients_do_not_reach_the_detection_boxes():
    """As SparseDrive's get_motion_anchor: the motion trajectories start at the detached box centre."""
    model = tiny_model()
    batch = make_batch(T=1)
    t = model.sample_t(2, "cpu")
    frame = model.frame_inputs(batch, model.extract(batch["img"][:, -1:])[0], 0)
    blocks, _ = model.decode_pass(model.clean_or_noisy(2, t), t, frame, None)
    for out in blocks:
        box, trajs = out["agent"]["anchor"], out["motion"]["trajs"]
        assert box.requires_grad and trajs.requires_grad
        assert torch.autograd.grad(trajs.sum(), box, retain_graph=True, allow_unused=True)[0] is None


def test_bench2drive_flavour_trains_and_predicts_path_and_speed():
    model = tiny_model(flavour="path_speed", backbone={"name": "resnet18"})
    batch = make_batch(T=2, flavour="path_speed")
    losses = assert_trains(model, batch)
    assert {"path/cls", "path/reg", "traj/cls", "traj/reg"} <= set(losses) and "plan/cls" not in losses
    model.eval()
    plan = model.predict(batch)["plan"]
    assert plan["path"].shape == (2, 20, 2) and plan["traj"].shape == (2, 6, 3) and plan["speed"].shape == (2, 6)
    step = plan["traj"][:, :, :2] - torch.cat([torch.zeros(2, 1, 2), plan["traj"][:, :-1, :2]], 1)
    torch.testing.assert_close(plan["speed"], step.norm(dim=-1) / 0.5)


def test_paper_net_predict_shapes():
    torch.manual_seed(0)
    counts = OmegaConf.load(CONF / "anchors" / "navsim.yaml").counts  # the paper's 900 / 100 / 24
    model = build_network(make_anchors(counts), "paper", image_hw=(H, W)).eval()
    assert len(model.decoders) == 1 and len(model.decoders[0].blocks) == 6
    assert sum(model.num_anchors(t) for t in model.tasks) == 1024
    out = model.predict(make_batch(B=1, T=1, num_views=8))
    assert out["det"]["boxes"].shape == (1, 900, 7) and out["det"]["velocity"].shape == (1, 900, 2)
    assert out["motion"]["trajs"].shape == (1, 900, 6, 12, 2) and out["motion"]["mode_scores"].shape == (1, 900, 6)
    assert out["map"]["points"].shape == (1, 100, 20, 2) and out["map"]["labels"].shape == (1, 100)
    assert out["plan"]["traj"].shape == (1, 8, 3) and out["plan"]["candidates"].shape == (1, 24, 8, 2)
    assert len(out["intermediates"]) == 2 and torch.isfinite(out["plan"]["traj"]).all()


def count_calls(module: torch.nn.Module, log: list) -> None:
    module.register_forward_hook(lambda m, args, out: log.append(args))


@pytest.mark.parametrize("steps", [1, 2, 5])
def test_predict_calls_decoder_per_timestep_and_backbone_once(steps):
    model = tiny_model().eval()
    model.diffusion.set_timesteps(steps)
    dec_calls, bb_calls, t_calls = [], [], []
    count_calls(model.decoders[0], dec_calls)
    count_calls(model.backbone, bb_calls)
    count_calls(model.t_embedder, t_calls)
    out = model.predict(make_batch(B=2, T=3))
    assert len(dec_calls) == steps == len(out["intermediates"])
    assert len(bb_calls) == 1 and bb_calls[0][0].shape[0] == 2 * V  # current frame only, B * V images
    assert [i["t"] for i in out["intermediates"]] == model.diffusion.timesteps
    assert [i["t_prev"] for i in out["intermediates"]] == model.diffusion.timesteps[1:] + [-1]
    assert {int(a[0].unique()) for a in t_calls} == set(model.diffusion.timesteps)
    assert set(out["intermediates"][0]["refreshed"]) == {"agent", "map", "plan"}


def test_regression_paradigm_single_pass_at_t0():
    model = tiny_model(**paradigm_kwargs(*paradigm_specs()["t4_id2"])).eval()
    dec_calls, t_calls = [], []
    count_calls(model.decoders[0], dec_calls)
    count_calls(model.t_embedder, t_calls)
    out = model.predict(make_batch())
    assert len(dec_calls) == 1 and out["intermediates"][0]["refreshed"] == {}
    assert all(bool((a[0] == 0).all()) for a in t_calls)
    # clean anchors in: the first block refines the prior itself, so two runs agree exactly
    again = model.predict(make_batch())
    torch.testing.assert_close(out["plan"]["candidates"], again["plan"]["candidates"])


@pytest.mark.parametrize("refine_from", ["anchor", "sample"])
def test_first_block_refines_the_clean_anchor_or_the_noisy_sample(refine_from):
    """Zero-initialised heads return their base: the clean plan anchors ("anchor") or the noisy x_t ("sample")."""
    model = tiny_model(refine_from=refine_from).eval()
    out = model.predict(make_batch(), generator=torch.Generator().manual_seed(0))
    cand = out["intermediates"][0]["candidates"]
    prior = model.decode("plan", model.prior("plan")).expand_as(cand)  # clamped to the normaliser's range
    if refine_from == "anchor":
        torch.testing.assert_close(cand, prior)
    else:
        assert (cand - prior).abs().amax() > 0.1  # x_t at t = 8: the prior plus visible noise


@pytest.mark.parametrize("steps", [2, 5])
def test_unrolled_training_feeds_a_later_pass_what_inference_gives_it(steps):
    """unroll_prob=1: the trained pass j of the schedule gets x from j no-grad DDIM / ARS iterations of the current
    frame (the code predict() runs), at level t_j; unroll_prob=0: one pass from the noisy anchors, no iteration."""
    for prob in (1.0, 0.0):
        model = tiny_model(unroll_prob=prob, memory={"mode": "off"})
        model.diffusion.set_timesteps(steps)
        iterations, passes = [], []
        step, decode = model.denoise_step, model.decode_pass

        def spy_step(x, t, *args, **kw):
            out = step(x, t, *args, **kw)
            iterations.append((t, out[2]))
            return out

        def spy_decode(x, t, *args):
            passes.append((x, t, torch.is_grad_enabled()))
            return decode(x, t, *args)

        model.denoise_step, model.decode_pass = spy_step, spy_decode
        assert_trains(model, make_batch(T=1))
        x, t, grad = passes[-1]
        assert grad and sum(g for _, _, g in passes) == 1
        if prob == 0:
            assert not iterations and len(passes) == 1
            continue
        j = len(iterations)
        assert 1 <= j < steps and [i[0] for i in iterations] == model.diffusion.timesteps[:j]
        assert bool((t == model.diffusion.timesteps[j]).all())
        for k in model.tasks:
            torch.testing.assert_close(x[k], iterations[-1][1][k], rtol=0, atol=0)
            assert (x[k] - model.prior(k)).abs().amax() > 1e-3  # not the clean anchors


def test_ego_dropout_hides_the_ego_status_in_training_only():
    """ego_dropout=1: the training loss is blind to the ego status (its embedding dropped, not zeroed), predict reads
    it; ego_dropout=0: the loss reads it."""

    def loss_and_plan(model, speed):
        batch = make_batch(T=1)
        batch["ego_status"] = torch.full_like(batch["ego_status"], speed)
        torch.manual_seed(1)
        loss = model.train()(batch)["loss"]
        plan = model.eval().predict(batch, generator=torch.Generator().manual_seed(0))["plan"]["candidates"]
        return loss, plan

    for dropout in (1.0, 0.0):
        model = tiny_model(ego_dropout=dropout, memory={"mode": "off"})
        torch.manual_seed(1)
        with torch.no_grad():
            for p in model.parameters():  # off the zero-initialised heads, whose output ignores every input
                p.add_(0.05 * torch.randn_like(p))
        (loss_a, plan_a), (loss_b, plan_b) = loss_and_plan(model, 0.0), loss_and_plan(model, 5.0)
        assert (plan_a - plan_b).abs().amax() > 1e-4
        if dropout == 1.0:
            torch.testing.assert_close(loss_a, loss_b, rtol=0, atol=0)
        else:
            assert (loss_a - loss_b).abs() > 1e-4
    with pytest.raises(ValueError, match="ego_dropout=-0.1"):
        tiny_model(ego_dropout=-0.1)


def test_unroll_prob_outside_unit_interval_is_refused():
    with pytest.raises(ValueError, match="unroll_prob=1.5"):
        tiny_model(unroll_prob=1.5)


@pytest.mark.parametrize("ego_status", ["full", "velocity", "none"])
def test_planning_reads_only_the_configured_ego_status(ego_status):
    """``ego_status=none`` plans without the ego's speed and acceleration, ``velocity`` without the acceleration:
    changing what is not read leaves the plan bit-identical, changing what is read moves it."""
    model = tiny_model(ego_status=ego_status).eval()
    torch.manual_seed(1)
    with torch.no_grad():
        for p in model.parameters():  # off the zero-initialised heads, whose output ignores every input
            p.add_(0.05 * torch.randn_like(p))
    batch = make_batch()

    def plan(velocity: float, acceleration: float) -> torch.Tensor:
        status = batch["ego_status"].clone()
        status[:, :2] += velocity
        status[:, 2:] += acceleration
        out = model.predict({**batch, "ego_status": status}, generator=torch.Generator().manual_seed(0))
        return out["plan"]["candidates"]

    base = plan(0.0, 0.0)
    moved_v, moved_a = (plan(3.0, 0.0) - base).abs().amax(), (plan(0.0, 1.5) - base).abs().amax()
    assert (moved_v > 1e-4) == (ego_status != "none"), moved_v
    assert (moved_a > 1e-4) == (ego_status == "full"), moved_a
    assert (model.ego_embed is None) == (ego_status == "none")  # no parameter left without a gradient


def test_an_unknown_ego_status_option_is_named():
    with pytest.raises(ValueError, match="ego_status='speed'"):
        tiny_model(ego_status="speed")


def test_yaw_is_the_tangent_on_an_arc_and_held_when_stopped():
    theta = torch.arange(1, 9) * 0.15  # waypoints on a 20 m circle, equal arcs: the tangent yaw is theta itself
    arc = torch.stack([20 * theta.sin(), 20 * (1 - theta.cos())], dim=-1)
    yaw = yaw_from_waypoints(arc)[:, 2]
    torch.testing.assert_close(yaw[:-1], theta[:-1])
    torch.testing.assert_close(yaw[-1], theta[-1] - 0.075)  # the last waypoint: its chord's direction
    stop = torch.tensor([[1.0, 0.0], [2.0, 1.0]] + [[3.0, 2.0]] * 6)
    torch.testing.assert_close(yaw_from_waypoints(stop)[:, 2], torch.tensor([math.pi / 8] + [math.pi / 4] * 7))
    assert yaw_from_waypoints(torch.zeros(2, 8, 2))[..., 2].abs().max() == 0  # never moved: the ego heading


def test_streaming_memory_resets_at_scene_start():
    model = tiny_model().eval()
    batch = make_batch(B=2, T=1)
    batch["scene_start"] = torch.tensor([True, True])
    memory = model.predict(batch)["memory"]
    assert len(memory) == 1
    batch["scene_start"] = torch.tensor([True, False])
    memory = model.predict(batch, memory=memory)["memory"]
    readout = memory.read(batch["ego2global"][:, -1], batch["timestamp"][:, -1])
    per_slot = readout.valid.view(2, memory.queue_len, -1)[..., 0]  # (B, n) slot validity
    assert per_slot.tolist() == [[True, False, False], [True, True, False]]


@pytest.mark.parametrize(
    "perception,planning,memory", [("regression", "regression", "off"), ("diffusion", "diffusion", "ttm")]
)
def test_overfit_one_batch(perception, planning, memory):
    """One sample (for diffusion: with its noise level and noise drawn once, as a fixed batch): the loss falls 4x
    within 200 AdamW steps. A learning model gets there in ~50 steps and reaches ~9-10x by step 200 on the CPUs
    tried; one that does not learn stays near 1x. The bar sits far from both, so no CPU's float path decides it."""
    model = tiny_model(num_views=1, **paradigm_kwargs("unified", perception, planning, memory, False))
    batch = make_batch(B=1, T=1 if memory == "off" else 2, num_views=1)
    opt = torch.optim.AdamW(model.parameters(), lr=5e-3)
    losses = []
    for _ in range(200):
        torch.manual_seed(0)  # the same t and noise every step
        loss = model(batch)["loss"]
        losses.append(float(loss.detach()))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if losses[-1] < losses[0] / 4:
            break
    assert losses[-1] < losses[0] / 4, (losses[0], losses[-1], len(losses))


def test_missing_anchor_file_names_path_and_tool(tmp_path):
    anchors = make_anchors(COUNTS)
    anchors["map"] = str(tmp_path / "nope.npy")
    with pytest.raises(FileNotFoundError, match=r"nope\.npy.*python -m united\.anchors"):
        build_network(anchors, **TINY)
    np.save(tmp_path / "map.npy", make_anchors(COUNTS)["map"])
    anchors["map"] = str(tmp_path / "map.npy")
    assert build_network(anchors, **TINY).num_anchors("map") == COUNTS["map"]


def test_bad_options_are_rejected():
    with pytest.raises(ValueError, match="paradigm.layout"):
        tiny_model(paradigm={"layout": "stacked"})
    with pytest.raises(ValueError, match="planning_flavour"):
        build_network(make_anchors(COUNTS), planning_flavour="speed", **TINY)
    with pytest.raises(ValueError, match="refine_from"):
        tiny_model(refine_from="noise")
    for missing, key in (("~model.net.memory_topk.map", "memory_topk.map"), ("~ars.map", "ars.map")):
        with pytest.raises(ValueError, match=rf"{key} is missing"):  # no default stands in for the config
            build_network(make_anchors(COUNTS), overrides=[missing], **TINY)


def test_ego_speed_moves_the_planning_queries_comparably_to_the_command():
    """At initialisation, 0 -> 10 m/s must shift the planning queries by a sizeable fraction of what a command change
    does. A Linear-ReLU-Linear encoder fails this, and the score head trained with it ignored the speed and picked
    the stationary anchor at every speed."""
    model = tiny_model()
    ego = torch.tensor([[0.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0]]) / torch.tensor(EGO_STATUS_SCALE)
    with torch.no_grad():
        e = model.ego_embed(ego)
        c = model.command_embed.weight
    d_speed = (e[1] - e[0]).pow(2).mean().sqrt()
    d_command = (c[0] - c[1]).pow(2).mean().sqrt()
    assert d_speed > 0.2 * d_command, (float(d_speed), float(d_command))
