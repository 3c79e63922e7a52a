"""PDMSMetric aggregation (token de-duplication, DDP sync) and parallel scoring."""

import math

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as tmp

from united.metrics.pdm import PDMScenario, mean_scores, score_many
from united.metrics.pdm.metric import PDMSMetric
from united.metrics.pdm.scenes import AgentSpec, straight_clip


def row(score: float, ec: float = float("nan")) -> dict:
    return {
        "score": score,
        "nc": 1.0,
        "dac": 1.0,
        "ddc": 1.0,
        "ttc": score,
        "ep": 0.5,
        "comfort": 1.0,
        "tlc": 1.0,
        "lk": 1.0,
        "hc": 1.0,
        "ec": ec,
    }


def test_metric_deduplicates_tokens_and_skips_nan():
    m = PDMSMetric("v2")
    m.update(["a", "b"], [row(1.0, ec=1.0), row(0.0)])
    m.update(["a"], [row(0.2, ec=0.0)])  # duplicate token: ignored
    out = m.compute()
    assert out["epdms"].item() == pytest.approx(0.5)
    assert out["ec"].item() == pytest.approx(1.0)  # only "a" has an EC value
    m.reset()
    m.update(["a"], [row(0.2)])
    assert m.compute()["epdms"].item() == pytest.approx(0.2)
    with pytest.raises(ValueError, match="tokens"):
        m.update(["x"], [])


def _ddp_worker(rank: int, init: str, out: str) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    m = PDMSMetric("v1")
    tokens = [["a", "b"], ["c"]][rank]
    m.update(tokens, [row(s) for s in [[1.0, 0.5], [0.0]][rank]])
    result = {k: v.item() for k, v in m.compute().items()}
    if rank == 0:
        torch.save(result, out)
    dist.destroy_process_group()


def test_metric_syncs_across_two_gloo_processes(tmp_path):
    out = tmp_path / "result.pt"
    # fork: the children inherit the imported modules (a spawn re-imports torch, ~30 s on 2 busy cores)
    tmp.start_processes(
        _ddp_worker, args=(f"file://{tmp_path / 'store'}", str(out)), nprocs=2, join=True, start_method="fork"
    )
    result = torch.load(out)
    assert result["pdms"] == pytest.approx(0.5)  # (1.0 + 0.5 + 0.0) / 3 over both ranks
    assert result["ep"] == pytest.approx(0.5)


def test_score_many_in_parallel_matches_serial_and_mean():
    items = []
    for k, x in enumerate([25.0, 60.0, 90.0]):
        clip = straight_clip(agents=[AgentSpec(1, x, 0.0)], token=f"s{k}")
        items.append((PDMScenario.from_clip(clip), clip.current.ego_future.poses))
    serial = score_many(items, "v1", workers=1)
    parallel = score_many(items, "v1", workers=2)
    assert [r.score for r in serial] == [r.score for r in parallel]
    assert [r.nc for r in serial] == [0.0, 1.0, 1.0]  # only the car 25 m ahead is hit within 4 s
    means = mean_scores(serial)
    assert means["score"] == pytest.approx(np.mean([r.score for r in serial]))
    assert means["nc"] == pytest.approx(2 / 3)
    assert math.isnan(mean_scores(score_many(items[:1], "v2"))["ec"])
