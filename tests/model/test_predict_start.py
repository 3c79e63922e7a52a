"""``UniTeD.predict(start=...)``: "noisy" noises the anchors to the truncated start (the paper's inference),
"clean" denoises from the anchors themselves (benchmarks/bench_planner.py's "clean start" row)."""

from __future__ import annotations

import pytest
import torch

from tests.model.test_united import make_batch, tiny_model


def predict(model, start: str) -> dict:
    return model.predict(make_batch(), generator=torch.Generator().manual_seed(0), start=start)


def test_clean_start_hands_the_clean_anchors_to_the_first_pass():
    """Zero-initialised heads refining the sample return x_t itself: the clamped prior only from a clean start."""
    model = tiny_model(refine_from="sample").eval()
    prior = model.decode("plan", model.prior("plan"))
    clean, noisy = (predict(model, s)["intermediates"][0]["candidates"] for s in ("clean", "noisy"))
    torch.testing.assert_close(clean, prior.expand_as(clean))
    assert (noisy - prior).abs().amax() > 0.1  # the default still starts from the noised anchors


def test_clean_start_equals_denoising_from_the_unnoised_anchors(monkeypatch):
    """The whole loop (DDIM, ARS, selection) from the clean anchors: what replacing the start noise by nothing gives."""
    model = tiny_model().eval()
    with torch.no_grad():  # the zero-initialised heads of a new model would return the anchors from any start
        for param in model.parameters():
            param.add_(0.05 * torch.randn(param.shape, generator=torch.Generator().manual_seed(param.numel())))
    clean = predict(model, "clean")
    monkeypatch.setattr(model.diffusion, "init_sample", lambda prior, generator=None, start="noisy": prior)
    reference = predict(model, "noisy")
    for key in ("candidates", "traj"):
        torch.testing.assert_close(clean["plan"][key], reference["plan"][key], rtol=0, atol=0)
    monkeypatch.undo()
    assert not torch.equal(predict(model, "noisy")["plan"]["candidates"], clean["plan"]["candidates"])


def test_unknown_start_is_refused():
    with pytest.raises(ValueError, match="start='warm'.*noisy"):
        predict(tiny_model().eval(), "warm")
