"""Anchor Refresh (Algorithm 1): refreshed queries ~ N(sqrt(abar) a, (1 - abar) I), the rest take the DDIM step."""

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from tests.model.test_diffusion import paper_diffusion
from united.model.ars import AnchorRefresh

PAPER_ARS = OmegaConf.load(Path(__file__).resolve().parents[2] / "conf" / "ars" / "paper.yaml")


@pytest.fixture
def diffusion():
    return paper_diffusion(inference_steps=5)  # timesteps [16, 12, 8, 4, 0]


def inputs(batch, n, d, seed):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(batch, n, d, generator=g, dtype=torch.float64) for _ in range(3)]


def test_refreshed_queries_follow_renoised_prior(diffusion):
    n = 40000  # samples of one query; CLT tolerances at 5 sigma
    x_t, x0_pred, _ = inputs(1, n, 3, seed=0)
    prior = torch.tensor([0.7, -0.4, 0.1], dtype=torch.float64).expand(1, n, 3)
    ars = AnchorRefresh({"agent": 0.3})
    x_prev, refreshed = ars.step(
        diffusion, x_t, x0_pred, torch.zeros(1, n), prior, 16, 12, "agent", generator=torch.Generator().manual_seed(1)
    )
    assert refreshed.all()
    abar = diffusion.alphas_cumprod[12]
    sigma = (1 - abar).sqrt()
    mean, std = x_prev[0].mean(0), x_prev[0].std(0)
    assert (mean - abar.sqrt() * prior[0, 0]).abs().max() < 5 * sigma / n**0.5
    assert (std - sigma).abs().max() < 5 * sigma / (2 * n) ** 0.5


def test_confident_queries_take_the_exact_ddim_step_and_mask_is_returned(diffusion):
    x_t, x0_pred, prior = inputs(2, 6, 4, seed=2)
    scores = torch.tensor([[0.9, 0.1, 0.45, 0.3, 0.31, 0.0], [0.2, 0.8, 0.46, 0.44, 1.0, 0.29]])
    ars = AnchorRefresh({"map": PAPER_ARS.map})
    x_prev, refreshed = ars.step(diffusion, x_t, x0_pred, scores, prior, 12, 8, "map")
    assert torch.equal(refreshed, scores <= 0.45)  # tau = 0.45 for mapping; s <= tau is refreshed
    ddim = diffusion.step(x_t, x0_pred, 12, 8)
    assert torch.equal(x_prev[~refreshed], ddim[~refreshed])
    assert not torch.allclose(x_prev[refreshed], ddim[refreshed])


def test_tau_zero_refreshes_nothing(diffusion):
    x_t, x0_pred, prior = inputs(2, 5, 3, seed=3)
    x_prev, refreshed = AnchorRefresh({"plan": 0.0}).step(
        diffusion, x_t, x0_pred, torch.zeros(2, 5), prior, 8, 4, "plan"
    )
    assert not refreshed.any()
    assert torch.equal(x_prev, diffusion.step(x_t, x0_pred, 8, 4))


def test_clean_level_returns_prior_for_refreshed_and_x0_for_others(diffusion):
    x_t, x0_pred, prior = inputs(1, 4, 2, seed=4)
    scores = torch.tensor([[0.9, 0.1, 0.5, 0.2]])
    x_prev, refreshed = AnchorRefresh({"agent": 0.3}).step(diffusion, x_t, x0_pred, scores, prior[0], 0, -1, "agent")
    assert torch.equal(x_prev[refreshed], prior[refreshed])  # (N, D) prior broadcast over the batch
    assert torch.equal(x_prev[~refreshed], x0_pred[~refreshed])


def test_trailing_dims_refresh_whole_queries_and_generator_is_deterministic(diffusion):
    g = torch.Generator().manual_seed(5)
    x_t, x0_pred, prior = (torch.randn(2, 6, 8, 2, generator=g) for _ in range(3))  # plan (B, N, K, 2)
    scores = torch.rand(2, 6, generator=g)
    ars = AnchorRefresh({"plan": 0.5})
    run = [
        ars.step(diffusion, x_t, x0_pred, scores, prior, 16, 12, "plan", torch.Generator().manual_seed(6))
        for _ in range(2)
    ]
    assert torch.equal(run[0][0], run[1][0])
    ddim = diffusion.step(x_t, x0_pred, 16, 12)
    same = (run[0][0] == ddim).flatten(2).all(-1)  # (B, N): whole query equal to DDIM
    assert torch.equal(same, ~run[0][1])


def test_bad_options_raise(diffusion):
    with pytest.raises(ValueError, match="'map'.*\\[0, 1\\]"):
        AnchorRefresh({"map": 1.5})
    x_t, x0_pred, prior = inputs(1, 3, 2, seed=7)
    with pytest.raises(ValueError, match="no threshold for task 'motion'"):
        AnchorRefresh({"agent": 0.3}).step(diffusion, x_t, x0_pred, torch.zeros(1, 3), prior, 8, 4, "motion")
    with pytest.raises(ValueError, match="must agree on"):
        AnchorRefresh({"agent": 0.3}).step(diffusion, x_t, x0_pred, torch.zeros(1, 4), prior, 8, 4, "agent")
