"""Truncated diffusion schedule with a real DDIM (eta = 0) step in the x0 ("sample") parameterisation.

Notation (paper Eq. (1), DDIM of Song et al.):
    abar_t            alphas_cumprod[t], the product of (1 - beta_s) for s <= t
    x0_pred           the decoder's clean estimate f(x_t, t) (no epsilon head; the decoder predicts x0)
    eps_pred          the noise implied by x0_pred: (x_t - sqrt(abar_t) x0_pred) / sqrt(1 - abar_t)

Unlike diffusers' ``DDIMScheduler.step`` (prev = t - num_train_timesteps // num_inference_steps, the stride that
makes DiffusionDrive step 10 -> 9), the previous level is read from the materialised ``timesteps`` list.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

BETA_SCHEDULES = ("scaled_linear", "linear")
START_MODES = ("noisy", "clean")


def make_betas(num_train_timesteps: int, beta_start: float, beta_end: float, schedule: str) -> Tensor:
    """(T_max,) float64 betas of a diffusers-style schedule."""
    if schedule == "scaled_linear":  # betas = linspace(sqrt(b0), sqrt(b1))^2, as Stable Diffusion / DiffusionDrive
        return torch.linspace(beta_start**0.5, beta_end**0.5, num_train_timesteps, dtype=torch.float64) ** 2
    if schedule == "linear":
        return torch.linspace(beta_start, beta_end, num_train_timesteps, dtype=torch.float64)
    raise ValueError(f"beta_schedule={schedule!r} is not supported; choose one of {BETA_SCHEDULES}")


class TruncatedDiffusion(nn.Module):
    """Forward noising (Eq. (1)) truncated at ``train_trunc`` and a DDIM sampler over ``total_steps`` levels.

    Inference (appendix "Inference Details"): anchors are noised to ``infer_start`` (t = 8) and then denoised with
    ``inference_steps`` DDIM steps of size m = total_steps // inference_steps (T = 20, 2 steps -> [10, 0]). As in
    DiffusionDrive, the first decoder call and DDIM step use the first entry of ``timesteps`` (10) although the
    sample was noised to t = 8; the paper gives both numbers and no rule to reconcile them.

    Levels are 0-based indices into ``alphas_cumprod`` (diffusers' convention: index 0 already carries one step of
    noise, DDPM's t = 1), so Eq. (1)'s t_k in [1, T_trunc] is the index range [0, T_trunc): DiffusionDrive's
    ``torch.randint(0, 50)`` (transfuser_model_v2.py, forward_train). It holds the t = 0 pass that ends every
    inference schedule (the only pass of the 1-step setting) and the t = 0 the memory stores at inference.
    """

    def __init__(
        self,
        num_train_timesteps: int,
        beta_start: float,
        beta_end: float,
        beta_schedule: str,
        train_trunc: int,
        infer_start: int,
        inference_steps: int,
        total_steps: int,
    ):
        """The paper's values live in conf/diffusion/truncated.yaml."""
        super().__init__()
        if not 1 <= train_trunc < num_train_timesteps:
            raise ValueError(f"train_trunc={train_trunc} must lie in [1, num_train_timesteps={num_train_timesteps})")
        if not 0 <= infer_start < train_trunc:
            raise ValueError(
                f"infer_start={infer_start} must lie in the training levels [0, train_trunc={train_trunc})"
            )
        if not 1 <= total_steps <= num_train_timesteps:
            raise ValueError(f"total_steps={total_steps} must lie in [1, num_train_timesteps={num_train_timesteps}]")
        self.num_train_timesteps = num_train_timesteps
        self.train_trunc = train_trunc
        self.infer_start = infer_start
        self.total_steps = total_steps
        betas = make_betas(num_train_timesteps, beta_start, beta_end, beta_schedule)
        self.register_buffer("betas", betas, persistent=False)
        self.register_buffer("alphas_cumprod", torch.cumprod(1.0 - betas, dim=0), persistent=False)
        self.set_timesteps(inference_steps)

    def set_timesteps(self, inference_steps: int) -> None:
        """Rebuild ``timesteps`` with "leading" spacing over ``total_steps``: n=1 -> [0], 2 -> [10, 0], 5 -> [16..0]."""
        if not 1 <= inference_steps <= self.total_steps:
            raise ValueError(f"inference_steps={inference_steps} must lie in [1, total_steps={self.total_steps}]")
        step_size = self.total_steps // inference_steps  # m in Algorithm 1
        timesteps = [i * step_size for i in reversed(range(inference_steps))]
        if timesteps[0] >= self.train_trunc:  # a level the decoder never saw in training
            raise ValueError(
                f"inference timesteps {timesteps} exceed the training levels [0, train_trunc="
                f"{self.train_trunc}); lower total_steps={self.total_steps} or raise train_trunc"
            )
        self.inference_steps, self.timesteps = inference_steps, timesteps

    def prev_timestep(self, t: int) -> int:
        """The entry of ``timesteps`` after ``t``; -1 after the last one (the clean output, abar = 1)."""
        if t not in self.timesteps:
            raise ValueError(f"timestep {t} is not in the inference schedule {self.timesteps}")
        i = self.timesteps.index(t)
        return self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1

    def sample_train_timesteps(self, batch_size: int, device=None, generator: torch.Generator | None = None) -> Tensor:
        """(B,) long, uniform on [0, train_trunc): Eq. (1)'s t_k in [1, T_trunc] as 0-based levels (class docstring)."""
        return torch.randint(0, self.train_trunc, (batch_size,), device=device, generator=generator)

    def alpha_bar(self, t: int | Tensor, like: Tensor) -> Tensor:
        """abar_t as ``like``'s dtype/device, shaped (B, 1, ..., 1) for a (B,) ``t``; t < 0 gives 1
        (set_alpha_to_one)."""
        t = torch.as_tensor(t, device=self.alphas_cumprod.device)
        if t.dim() > 1 or (t.dim() == 1 and t.shape[0] != like.shape[0]):
            raise ValueError(f"timesteps of shape {tuple(t.shape)} must be an int or (B,) with B={like.shape[0]}")
        if (t >= self.num_train_timesteps).any():
            raise ValueError(f"timesteps {t.tolist()} exceed num_train_timesteps={self.num_train_timesteps}")
        abar = torch.where(t >= 0, self.alphas_cumprod[t.clamp(min=0)], torch.ones((), dtype=torch.float64))
        abar = abar.reshape(abar.shape + (1,) * (like.dim() - abar.dim()))
        return abar.to(device=like.device, dtype=like.dtype)

    def add_noise(self, x0: Tensor, noise: Tensor, t: int | Tensor) -> Tensor:
        """Eq. (1): x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise; a (B,) ``t`` broadcasts over trailing dims."""
        abar_t = self.alpha_bar(t, x0)
        return abar_t.sqrt() * x0 + (1.0 - abar_t).sqrt() * noise

    def step(self, x_t: Tensor, x0_pred: Tensor, t: int | Tensor, t_prev: int | Tensor) -> Tensor:
        """One DDIM (eta = 0) update x_t -> x_{t_prev} from the decoder's x0; t_prev < 0 returns ``x0_pred``."""
        if torch.any(torch.as_tensor(t_prev) >= torch.as_tensor(t)):
            raise ValueError(f"DDIM steps go down in noise: got t={t}, t_prev={t_prev}")
        abar_t, abar_prev = self.alpha_bar(t, x_t), self.alpha_bar(t_prev, x_t)
        # DDIM Eq. (12) solved for epsilon with x0 given (prediction_type="sample")
        eps_pred = (x_t - abar_t.sqrt() * x0_pred) / (1.0 - abar_t).sqrt()
        # DDIM Eq. (12) with sigma_t = 0: x_{t'} = sqrt(abar_t') x0 + sqrt(1 - abar_t') eps; at t' < 0 abar = 1 -> x0
        return abar_prev.sqrt() * x0_pred + (1.0 - abar_prev).sqrt() * eps_pred

    def init_sample(self, prior: Tensor, generator: torch.Generator | None = None, start: str = "noisy") -> Tensor:
        """Truncated start of inference: the normalised anchor prior noised to ``infer_start`` (Eq. (1)), or with
        ``start="clean"`` the prior itself (what the start noise costs, benchmarks/bench_planner.py)."""
        if start not in START_MODES:
            raise ValueError(f"start={start!r} is not supported; choose one of {START_MODES}")
        if start == "clean":
            return prior
        noise = torch.randn(prior.shape, generator=generator, device=prior.device, dtype=prior.dtype)
        return self.add_noise(prior, noise, self.infer_start)
