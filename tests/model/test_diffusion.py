"""TruncatedDiffusion against diffusers' DDIMScheduler (x0 parameterisation, eta = 0) and the paper's schedule."""

from pathlib import Path

import pytest
import torch
from diffusers import DDIMScheduler
from omegaconf import OmegaConf

from united.model.diffusion import TruncatedDiffusion

PAPER = OmegaConf.load(Path(__file__).resolve().parents[2] / "conf" / "diffusion" / "truncated.yaml")


def paper_diffusion(**overrides) -> TruncatedDiffusion:
    """conf/diffusion/truncated.yaml (the paper's schedule) with ``overrides``."""
    return TruncatedDiffusion(**{**{k: v for k, v in PAPER.items() if k != "_target_"}, **overrides})


def ddim_reference(inference_steps: int) -> DDIMScheduler:
    """diffusers' DDIM with its float32 schedule re-accumulated in float64.

    Its own float32 abar carries ~1e-7 rounding, which 1 / sqrt(1 - abar_t) amplifies to ~1e-5 near t = 1; with a
    float64 cumprod of its own betas the comparison below tests the update formulas themselves at 1e-6.
    """
    sched = DDIMScheduler(
        num_train_timesteps=1000,
        beta_schedule="scaled_linear",
        prediction_type="sample",
        clip_sample=False,
        set_alpha_to_one=True,
    )
    sched.alphas_cumprod = torch.cumprod(1.0 - sched.betas.double(), dim=0)
    sched.set_timesteps(inference_steps)  # diffusers' prev_t = t - 1000 // inference_steps
    return sched


def randn(*shape, seed):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


@pytest.fixture
def diffusion():
    return paper_diffusion()


@pytest.mark.parametrize("steps, expected", [(1, [0]), (2, [10, 0]), (5, [16, 12, 8, 4, 0])])
def test_timestep_list(diffusion, steps, expected):
    diffusion.set_timesteps(steps)
    assert diffusion.timesteps == expected
    assert [diffusion.prev_timestep(t) for t in expected] == expected[1:] + [-1]


def test_bad_schedule_options_raise(diffusion):
    with pytest.raises(ValueError, match="inference_steps"):
        diffusion.set_timesteps(21)
    with pytest.raises(ValueError, match="not in the inference schedule"):
        diffusion.prev_timestep(9)
    with pytest.raises(ValueError, match="beta_schedule"):
        paper_diffusion(beta_schedule="cosine")


def test_schedule_matches_diffusers_and_reference_table(diffusion):
    float32_schedule = DDIMScheduler(num_train_timesteps=1000, beta_schedule="scaled_linear").alphas_cumprod
    torch.testing.assert_close(diffusion.alphas_cumprod, float32_schedule.double(), atol=2e-7, rtol=0)
    abar = diffusion.alphas_cumprod
    # scaled_linear at the truncation levels (DiffusionDrive's t = 8 start, the T = 20 schedule's 10), rounded
    assert abs(abar[8].sqrt().item() - 0.99950) < 5e-6
    assert abs((1 - abar[10]).sqrt().item() - 0.0354) < 5e-5


def test_add_noise_matches_diffusers(diffusion):
    x0, noise = randn(4, 30, 11, seed=0), randn(4, 30, 11, seed=1)
    t = torch.tensor([1, 8, 25, 50])
    expected = ddim_reference(100).add_noise(x0, noise, t)
    torch.testing.assert_close(diffusion.add_noise(x0, noise, t), expected, atol=1e-6, rtol=0)
    shared = diffusion.add_noise(x0, noise, 8)  # an int level broadcasts over the batch
    torch.testing.assert_close(shared, ddim_reference(100).add_noise(x0, noise, torch.full((4,), 8)), atol=1e-6, rtol=0)


# (t, t_prev) pairs whose stride divides 1000, so diffusers' global stride lands exactly on t_prev
@pytest.mark.parametrize("t, t_prev", [(10, 0), (20, 10), (16, 12), (45, 40), (49, 24), (10, 9), (8, -2), (0, -1)])
def test_step_matches_diffusers(diffusion, t, t_prev):
    x_t, x0_pred = randn(3, 24, 16, seed=t), randn(3, 24, 16, seed=100 + t)
    ref = ddim_reference(1000 // (t - t_prev))
    expected = ref.step(x0_pred, t, x_t, eta=0.0).prev_sample
    torch.testing.assert_close(diffusion.step(x_t, x0_pred, t, t_prev), expected, atol=1e-6, rtol=0)


def test_real_step_is_not_the_diffusiondrive_quirk(diffusion):
    """[10, 0] must take 10 -> 0, not diffusers' set_timesteps(1000) stride 10 -> 9."""
    x_t, x0_pred = randn(2, 20, 16, seed=2), randn(2, 20, 16, seed=3)
    ours = diffusion.step(x_t, x0_pred, 10, diffusion.prev_timestep(10))
    quirk = ddim_reference(1000).step(x0_pred, 10, x_t).prev_sample
    assert (ours - quirk).abs().max() > 1e-3


def test_step_recovers_forward_marginal_with_exact_x0(diffusion):
    """With the true x0, DDIM (eta = 0) maps add_noise(x0, eps, t) onto add_noise(x0, eps, t_prev)."""
    x0, eps = randn(2, 50, 4, seed=4), randn(2, 50, 4, seed=5)
    x_t = diffusion.add_noise(x0, eps, torch.tensor([30, 12]))
    out = diffusion.step(x_t, x0, torch.tensor([30, 12]), torch.tensor([5, 2]))
    torch.testing.assert_close(out, diffusion.add_noise(x0, eps, torch.tensor([5, 2])), atol=1e-12, rtol=0)


def test_clean_step_returns_x0_exactly(diffusion):
    x_t, x0_pred = torch.randn(2, 7, 3), torch.randn(2, 7, 3)
    assert torch.equal(diffusion.step(x_t, x0_pred, 10, -1), x0_pred)
    with pytest.raises(ValueError, match="go down in noise"):
        diffusion.step(x_t, x0_pred, 10, 10)


def test_train_timesteps_cover_zero_to_trunc(diffusion):
    """Eq. (1)'s [1, T_trunc] as 0-based levels: uniform on {0, ..., 49}, as DiffusionDrive's randint(0, 50)."""
    g = torch.Generator().manual_seed(3)
    t = diffusion.sample_train_timesteps(20000, "cpu", generator=g)
    assert t.dtype == torch.long and t.shape == (20000,)
    assert set(t.tolist()) == set(range(50))
    counts = torch.bincount(t, minlength=50).double()  # 400 expected per value; 5 sigma ~ 100
    assert (counts - 400).abs().max() < 100


@pytest.mark.parametrize("steps", [1, 2, 5, 20])
def test_every_inference_level_is_a_training_level(diffusion, steps):
    """The decoder passes of every schedule (ending at t = 0, the 1-step setting's only pass), the truncated start
    and the t = 0 the memory stores at inference are all drawn in training."""
    diffusion.set_timesteps(steps)
    trained = set(diffusion.sample_train_timesteps(5000, generator=torch.Generator().manual_seed(0)).tolist())
    assert {*diffusion.timesteps, diffusion.infer_start, 0} <= trained


def test_levels_beyond_training_are_rejected():
    with pytest.raises(ValueError, match="exceed the training levels"):
        paper_diffusion(train_trunc=10, infer_start=8, inference_steps=2, total_steps=40)  # [20, 0]
    with pytest.raises(ValueError, match="infer_start"):
        paper_diffusion(train_trunc=8, infer_start=8, total_steps=8)


def test_init_sample_noises_prior_to_infer_start(diffusion):
    prior = torch.randn(2, 24, 16, generator=torch.Generator().manual_seed(4))
    out = diffusion.init_sample(prior, generator=torch.Generator().manual_seed(5))
    noise = torch.randn(prior.shape, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(out, diffusion.add_noise(prior, noise, 8), atol=0, rtol=0)
