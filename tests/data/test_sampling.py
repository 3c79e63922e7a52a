"""SceneStreamSampler keeps its stream slots when the batches shrink, and a MemoryBank fed by it follows them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from united.data.sampling import SceneStreamSampler
from united.model.temporal import MemoryBank


def scene_of(lengths: list[int]) -> list[tuple[int, int]]:
    """Per dataset sample: (scene, index within the scene)."""
    return [(s, i) for s, n in enumerate(lengths) for i in range(n)]


def random_cases(n: int = 40):
    g = np.random.default_rng(0)
    for _ in range(n):
        lengths = g.integers(1, 12, g.integers(1, 14)).tolist()
        yield lengths, int(g.integers(1, 6)), int(g.integers(1, 3))


@pytest.mark.parametrize("case", list(random_cases()), ids=lambda c: f"{len(c[0])}scenes-{c[1]}slots-{c[2]}ranks")
def test_rows_stay_their_stream_and_batches_shrink_from_the_end(case):
    lengths, slots, ranks = case
    where = scene_of(lengths)
    seen = []
    for rank in range(ranks):
        sampler = SceneStreamSampler(lengths, slots, num_replicas=ranks, rank=rank)
        batches = list(sampler)
        sizes = [len(b) for b in batches]
        assert sizes == sorted(sizes, reverse=True) and all(0 < s <= slots for s in sizes)
        for b, stream in enumerate(sampler.streams):  # row b of every batch is stream b, in its order
            assert [batch[b] for batch in batches if len(batch) > b] == stream
        for prev, cur in zip(batches, batches[1:]):
            for a, b in zip(prev, cur):  # same scene, next frame; or a new scene from its first frame
                assert (where[b][0] == where[a][0] and where[b][1] == where[a][1] + 1) or where[b][1] == 0
        seen += [i for batch in batches for i in batch]
    assert sorted(seen) == list(range(sum(lengths)))  # every sample once over all ranks


def test_a_split_that_ends_unevenly_really_shrinks():
    sampler = SceneStreamSampler([5, 2, 2, 1, 4], num_slots=3)
    # slots (longest first): scenes 3, 4 (6 samples); scene 0 (5); scenes 1, 2 (3): 3 rows, then 2, then 1
    assert sampler.streams == [[7, 8, 10, 11, 12, 13], [0, 1, 2, 3, 4], [5, 6, 9]]
    assert list(sampler) == [[7, 0, 5], [8, 1, 6], [10, 2, 9], [11, 3], [12, 4], [13]]


def test_memory_bank_rows_follow_the_streams_through_a_shrink():
    """Stream a split through a MemoryBank as the evaluation loop does (reset at scene start, read, push): the
    most recent memory of every row is that row's previous sample, also after the batch shrinks."""
    lengths, slots = [6, 1, 2, 3, 2, 1, 4], 3
    where = scene_of(lengths)
    sampler = SceneStreamSampler(lengths, slots)
    sizes = [len(b) for b in sampler]
    assert sizes[0] == slots and sizes[-1] < sizes[0]  # the case under test: the batch shrinks at the end
    topk, shapes, dim = {"agent": 1}, {"agent": (11,)}, 4
    bank = MemoryBank(dim, topk, shapes, 2, "ttm", box_tasks=("agent",), frame_interval=0.5)
    prev = {}
    checked = 0
    for step, batch in enumerate(sampler):
        B = len(batch)
        ids = torch.tensor(batch, dtype=torch.float32)
        start = torch.tensor([where[i][1] == 0 for i in batch])
        poses = torch.eye(4, dtype=torch.float64).expand(B, 4, 4)
        now = torch.full((B,), 0.5 * step, dtype=torch.float64)
        bank.reset(start)
        out = bank.read(poses, now)
        for b, i in enumerate(batch):
            if start[b]:
                assert not out.valid[b].any()
            else:
                assert out.valid[b, 0] and out.slot_queries()[b, 0, 0, 0] == prev[b] == i - 1
                checked += 1
        bank.push(
            {"agent": ids[:, None, None].expand(B, 1, dim)},
            {"agent": torch.zeros(B, 1, 11)},
            {"agent": torch.ones(B, 1)},
            torch.full((B,), 8.0),
            now,
            poses,
        )
        prev = dict(enumerate(batch))
    assert checked == sum(lengths) - len(lengths)  # every non-first frame saw its predecessor
