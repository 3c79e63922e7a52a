"""TTM (Eq. (2)-(3)) against a hand computation, timestep embeddings, and the streaming MemoryBank."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from united.data.geometry import pose_matrix, transform_points
from united.model.embedding import TimestepEmbedder, sinusoidal_encode, timestep_embedding
from united.model.temporal import MemoryBank, TemporalTransition

# ----------------------------------------------------------------------------- embeddings and TTM


def te_by_hand(t: float, dim: int) -> np.ndarray:
    half = dim // 2
    freqs = np.exp(-math.log(10000) * np.arange(half) / half)
    return np.concatenate([np.cos(t * freqs), np.sin(t * freqs)])


def test_timestep_embedding_values_and_odd_dim():
    t = torch.tensor([[0.0, 3.0], [10.5, -2.0]])
    emb = timestep_embedding(t, 7)
    assert emb.shape == (2, 2, 7)
    np.testing.assert_allclose(emb[1, 0, :6].numpy(), te_by_hand(10.5, 6), atol=1e-6)
    assert torch.equal(emb[..., 6], torch.zeros(2, 2))
    assert TimestepEmbedder(32, freq_dim=16)(torch.tensor([1.0, 8.0])).shape == (2, 32)


def test_sinusoidal_encode_layout():
    x = torch.tensor([[0.25, -0.5]])
    emb = sinusoidal_encode(x, num_freqs=3)
    assert emb.shape == (1, 12)
    freqs = 2 * math.pi / 10000 ** (np.arange(3) / 3)
    expected = np.concatenate([np.sin(v * freqs).tolist() + np.cos(v * freqs).tolist() for v in (0.25, -0.5)])
    np.testing.assert_allclose(emb[0].numpy(), expected, atol=1e-6)


def set_deterministic_weights(ttm: TemporalTransition) -> None:
    with torch.no_grad():
        for i, p in enumerate(ttm.parameters()):
            p.copy_(torch.linspace(-0.5, 0.5, p.numel()).reshape(p.shape) * (1 + 0.1 * i))


def test_ttm_matches_equation_by_hand():
    dim, freq = 4, 6
    ttm = TemporalTransition(dim, freq_dim=freq)
    set_deterministic_weights(ttm)
    q = torch.randn(1, 2, 3, dim, generator=torch.Generator().manual_seed(0))
    t_hist, t_cur, dk = torch.tensor([[8.0, 0.0]]), torch.tensor([10.0]), torch.tensor([[1.0, 2.0]])
    out = ttm(q, t_hist, t_cur, dk)[0].double().detach().numpy()

    w = [p.detach().double().numpy() for p in ttm.parameters()]  # W1, b1, W2, b2, W3, b3
    silu = lambda v: v / (1 + np.exp(-v))  # noqa: E731
    for i in range(2):
        cond_in = np.concatenate(
            [
                te_by_hand(t_hist[0, i].item(), freq),
                te_by_hand(10.0 - t_hist[0, i].item(), freq),
                te_by_hand(dk[0, i].item(), freq),
            ]
        )
        c = w[2] @ silu(w[0] @ cond_in + w[1]) + w[3]  # Eq. (2)
        gamma_beta = w[4] @ silu(c) + w[5]
        gamma, beta = gamma_beta[:dim], gamma_beta[dim:]
        qi = q[0, i].double().numpy()
        ln = (qi - qi.mean(-1, keepdims=True)) / np.sqrt(qi.var(-1, keepdims=True) + 1e-6)
        np.testing.assert_allclose(out[i], (1 + gamma) * ln + beta, atol=1e-5)  # Eq. (3)
    assert np.abs(gamma).max() > 0.05  # the hand-set weights really modulate


def test_ttm_zero_init_is_pure_layernorm():
    ttm = TemporalTransition(16, freq_dim=32)
    q = torch.randn(2, 3, 5, 16, generator=torch.Generator().manual_seed(1))
    out = ttm(q, torch.tensor([[3.0, 40, 8], [1, 2, 3]]), torch.tensor([10.0, 20]), torch.tensor([[1.0, 2, 3]] * 2))
    torch.testing.assert_close(out, F.layer_norm(q, (16,), eps=1e-6), atol=0, rtol=0)
    assert ttm.modulation[-1].weight.abs().sum() == 0


# ----------------------------------------------------------------------------- MemoryBank

TOPK = {"agent": 2, "map": 1, "plan": 1}
SHAPES = {"agent": (11,), "map": (3, 2), "plan": (4, 2)}
N_QUERIES = {"agent": 5, "map": 3, "plan": 4}
C = 8


def make_bank(queue_len: int = 3, mode: str = "ttm", topk: dict = TOPK) -> MemoryBank:
    return MemoryBank(C, topk, SHAPES, queue_len, mode, box_tasks=("agent",), frame_interval=0.5)


def frame(value: float, batch: int = 2, seed: int = 0):
    """Queries filled with ``value`` + the query index, scores preferring the last queries."""
    g = torch.Generator().manual_seed(seed)
    queries = {
        k: value + torch.arange(n, dtype=torch.float32)[None, :, None].expand(batch, n, C) for k, n in N_QUERIES.items()
    }
    anchors = {k: torch.randn(batch, n, *SHAPES[k], generator=g) for k, n in N_QUERIES.items()}
    scores = {k: torch.arange(n, dtype=torch.float32).expand(batch, n) for k, n in N_QUERIES.items()}
    return queries, anchors, scores


def identity(batch=2):
    return torch.eye(4, dtype=torch.float64).expand(batch, 4, 4)


def push(bank, value, timestamp, t=5.0, ego2global=None, batch=2, seed=0):
    q, a, s = frame(value, batch, seed)
    bank.push(
        q,
        a,
        s,
        torch.full((batch,), t),
        torch.full((batch,), timestamp, dtype=torch.float64),
        identity(batch) if ego2global is None else ego2global,
    )
    return q, a


def test_topk_by_score_and_detached():
    bank = make_bank(3)
    q, a, s = frame(0.0)
    q["agent"].requires_grad_(True)
    s["agent"] = torch.tensor([[0.1, 0.9, 0.3, 0.8, 0.0], [0.5, 0.1, 0.2, 0.3, 0.4]])
    bank.push(q, a, s, torch.full((2,), 5.0), torch.zeros(2, dtype=torch.float64), identity())
    out = bank.read(identity(), torch.zeros(2, dtype=torch.float64))  # dt = 0: anchors unmoved
    agent = out.slot_queries()[:, 0, bank.task_slices["agent"], 0]  # (B, 2) query index + 0
    assert agent.tolist() == [[1.0, 3.0], [0.0, 4.0]]
    assert not out.queries.requires_grad
    torch.testing.assert_close(out.anchors["agent"][0, 0], a["agent"][0, [1, 3]])


def test_queue_keeps_last_n_frames_in_order_with_dk_and_t():
    bank = make_bank(3)
    for i, ts in enumerate([0.0, 0.5, 1.0, 2.0]):  # a skipped frame between 1.0 and 2.0
        push(bank, 100.0 * i, ts, t=float(i + 1))
    out = bank.read(identity(), torch.full((2,), 2.5, dtype=torch.float64))
    assert len(bank) == 3 and out.queries.shape == (2, 3 * 4, C)
    assert out.slot_queries()[0, :, 0, 0].tolist() == [304.0, 204.0, 104.0]  # most recent first; top agent = 4
    assert out.t_hist.tolist() == [[4.0, 3.0, 2.0]] * 2
    torch.testing.assert_close(out.dk, torch.tensor([[1.0, 3.0, 4.0]] * 2))
    assert out.valid.all()


def test_empty_slots_invalid_and_zero():
    bank = make_bank(3)
    empty = bank.read(identity(), torch.zeros(2, dtype=torch.float64))
    assert not empty.valid.any() and empty.queries.abs().sum() == 0 and empty.anchors["map"].shape == (2, 3, 1, 3, 2)
    push(bank, 7.0, 0.0)
    out = bank.read(identity(), torch.full((2,), 0.5, dtype=torch.float64))
    assert out.valid[0].tolist() == [True] * 4 + [False] * 8
    assert out.queries[:, 4:].abs().sum() == 0 and out.t_hist[:, 1:].abs().sum() == 0


def test_anchors_moved_into_current_ego_frame():
    bank = make_bank(2)
    hist_pose, cur_pose = pose_matrix(10.0, 5.0, 0.3), pose_matrix(18.0, 9.0, 0.3 + math.pi / 2)
    batch_pose = lambda p: torch.from_numpy(p)[None].expand(2, 4, 4)  # noqa: E731
    q, a = push(bank, 0.0, 0.0, ego2global=batch_pose(hist_pose))
    a_agent = a["agent"].clone()
    out = bank.read(batch_pose(cur_pose), torch.full((2,), 0.5, dtype=torch.float64))
    cur_from_hist = np.linalg.inv(cur_pose) @ hist_pose
    # boxes: constant velocity for 0.5 s in the past frame, then the rigid motion (yaw turns by -pi/2)
    box = a_agent[0, 4].double().numpy()  # top-scored agent (index 4) lands first
    centre = box[:3].copy()
    centre[:2] += box[8:10] * 0.5
    moved = out.anchors["agent"][0, 0, 0].double().numpy()
    np.testing.assert_allclose(moved[:3], transform_points(centre, cur_from_hist), atol=1e-5)
    yaw = math.atan2(box[6], box[7]) - math.pi / 2
    rot = cur_from_hist[:2, :2]
    np.testing.assert_allclose(moved[6:8] / np.hypot(*moved[6:8]), [math.sin(yaw), math.cos(yaw)], atol=1e-5)
    np.testing.assert_allclose(moved[8:10], rot @ box[8:10], atol=1e-5)
    np.testing.assert_allclose(moved[[3, 4, 5, 10]], box[[3, 4, 5, 10]], atol=1e-6)  # log sizes, vz kept
    for task in ("map", "plan"):
        pts = a[task][0, -1].double().numpy()  # top-scored query
        np.testing.assert_allclose(out.anchors[task][0, 0, 0].numpy(), transform_points(pts, cur_from_hist), atol=1e-5)


def test_reset_all_and_per_sample():
    bank = make_bank(3)
    push(bank, 1.0, 0.0)
    push(bank, 2.0, 0.5)
    now = torch.full((2,), 1.0, dtype=torch.float64)
    before = bank.read(identity(), now)
    bank.reset(torch.tensor([True, False]))
    out = bank.read(identity(), now)
    assert not out.valid[0].any() and out.queries[0].abs().sum() == 0  # element 0 forgot
    assert out.valid[1, :8].all() and torch.equal(out.queries[1], before.queries[1])  # element 1 kept its memory
    push(bank, 3.0, 1.0)  # the new scene of element 0 starts filling slot 0 only
    out = bank.read(identity(), torch.full((2,), 1.5, dtype=torch.float64))
    assert out.valid[0].tolist() == [True] * 4 + [False] * 8 and out.valid[1].all()
    bank.reset(torch.tensor([True, True]))
    assert not bank.read(identity(), now).valid.any()


def test_off_mode_batch_change_and_bad_input():
    off = make_bank(mode="off")
    push(off, 1.0, 0.0)
    assert off.read(identity(), torch.zeros(2, dtype=torch.float64)) is None and len(off) == 0
    bank = make_bank()
    push(bank, 1.0, 0.0)
    assert not bank.read(identity(3), torch.zeros(3, dtype=torch.float64)).valid.any()  # new stream layout
    with pytest.raises(ValueError, match="mode='fused'"):
        make_bank(mode="fused")
    q, a, s = frame(0.0, batch=3)
    with pytest.raises(ValueError, match="'map' has 3 queries < topk=4"):
        make_bank(topk={**TOPK, "map": 4}).push(q, a, s, torch.zeros(3), torch.zeros(3), identity(3))
    del q["plan"]
    with pytest.raises(ValueError, match="queries tasks"):
        bank.push(q, a, s, torch.zeros(3), torch.zeros(3), identity(3))


def test_shrinking_batch_keeps_the_first_rows_and_growth_clears():
    """The last partial batch of a streaming split keeps the first B' streams (SceneStreamSampler's layout)."""
    bank = make_bank(3)
    for i, ts in enumerate([0.0, 0.5]):
        q, a, s = frame(10.0 * i, batch=3, seed=i)
        q = {k: v + 1000.0 * torch.arange(3.0)[:, None, None] for k, v in q.items()}  # rows tell apart
        poses = identity(3).clone()
        poses[:, 0, 3] = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64) + ts
        bank.push(q, a, s, torch.tensor([1.0, 2.0, 3.0]) + i, torch.full((3,), ts, dtype=torch.float64), poses)
    bank.reset(torch.tensor([False, True, False]))  # row 1 started a new scene: its memory is gone
    pose_now = identity(3).clone()
    pose_now[:, 0, 3] = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    now = torch.full((3,), 1.0, dtype=torch.float64)
    before = bank.read(pose_now, now)
    after = bank.read(pose_now[:2], now[:2])  # the third stream ran out of scenes
    assert len(bank) == 2 and after.queries.shape[0] == 2
    assert after.valid[0, :8].all() and not after.valid[1].any()
    for name in ("queries", "t_hist", "dk", "valid"):
        assert torch.equal(getattr(after, name), getattr(before, name)[:2]), name
    for task in TOPK:
        assert torch.equal(after.anchors[task], before.anchors[task][:2]), task
    push(bank, 20.0, 1.0, batch=2)  # streaming goes on with two rows
    out = bank.read(identity(2), torch.full((2,), 1.5, dtype=torch.float64))
    assert out.valid[0].all() and out.valid[1].tolist() == [True] * 4 + [False] * 8
    assert torch.equal(out.slot_queries()[:, 1:], before.slot_queries()[:2, :2])  # older slots shifted by one
    assert not bank.read(identity(3), torch.zeros(3, dtype=torch.float64)).valid.any()  # growth: new layout
    assert len(bank) == 0
