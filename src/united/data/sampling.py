"""Scene-ordered streaming for evaluation: a batch sampler that gives every batch slot its own scene stream.

Each slot walks one scene frame by frame; when its scene ends it takes the next scene not yet taken
(list scheduling, the slot that frees first takes the next scene). Row b of consecutive batches therefore
continues the same stream, and a new scene starts exactly where the sample's ``scene_start`` is True.
Slots are ordered by total length, longest first, so when the scenes run out the batches shrink from the
end: the remaining rows stay a prefix and keep their row index (a model with per-row memory keeps the
first B' rows of its memory when the batch shrinks to B').

Under DDP the whole scenes are first split across ranks (by the same scheduling, so ranks get similar
numbers of samples): every sample is evaluated exactly once over all ranks, none is padded or duplicated.
Ranks may then run a few batches more or less than each other; metrics must sync at epoch end (torchmetrics
states), not per step.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator, Sequence


def distribute(lengths: Sequence[int], num_bins: int) -> list[list[int]]:
    """Assign items (in order) to ``num_bins`` bins, each next item to the least-loaded bin (ties: lowest
    bin). Returns per bin the item indices in order; bins sorted by total length, longest first."""
    if num_bins < 1:
        raise ValueError(f"num_bins must be >= 1, got {num_bins}")
    heap = [(0, b) for b in range(num_bins)]
    bins: list[list[int]] = [[] for _ in range(num_bins)]
    totals = [0] * num_bins
    for item, length in enumerate(lengths):
        load, b = heapq.heappop(heap)
        bins[b].append(item)
        totals[b] = load + length
        heapq.heappush(heap, (totals[b], b))
    order = sorted(range(num_bins), key=lambda b: -totals[b])  # stable: ties keep the lower bin first
    return [bins[b] for b in order]


class SceneStreamSampler:
    """Batch sampler over a dataset whose samples are grouped by scene, contiguous and in time order.

    ``scene_lengths`` = number of samples of each scene in dataset order; ``num_slots`` = batch size."""

    def __init__(self, scene_lengths: Sequence[int], num_slots: int, num_replicas: int = 1, rank: int = 0):
        if not 0 <= rank < num_replicas:
            raise ValueError(f"rank must be in [0, num_replicas={num_replicas}), got {rank}")
        offsets = [sum(scene_lengths[:s]) for s in range(len(scene_lengths))]
        scenes = distribute(scene_lengths, num_replicas)[rank]
        slots = distribute([scene_lengths[s] for s in scenes], num_slots)
        samples = [range(offsets[s], offsets[s] + scene_lengths[s]) for s in scenes]  # per scene of this rank
        self.num_slots = num_slots
        self.streams = [[i for k in slot for i in samples[k]] for slot in slots]

    def __len__(self) -> int:
        return max((len(s) for s in self.streams), default=0)

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(len(self)):
            yield [stream[step] for stream in self.streams if step < len(stream)]
