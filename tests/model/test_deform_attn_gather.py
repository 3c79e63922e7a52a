"""The hand-written backward of `bilinear_gather` against finite differences and against autograd through
`F.grid_sample`: every input alone or together, many samples on few rows, no sample at all, and a bf16 table."""

import pytest
import torch
import torch.nn.functional as F

from united.model.deform_attn import bilinear_gather

SHAPES = ((4, 6), (2, 3))  # (H_l, W_l) of two levels


def problem(s: int, g: int = 2, c: int = 6, m: int = 3, spread: float = 1.2, dtype=torch.float64, seed: int = 0):
    """Features of g images per level, their row table, and s samples (some corners off the border)."""
    gen = torch.Generator().manual_seed(seed)
    feats = [torch.randn(g, c, h, w, generator=gen, dtype=dtype) for h, w in SHAPES]
    image = torch.randint(0, g, (s,), generator=gen)
    loc = torch.rand(s, 2, generator=gen, dtype=dtype) * spread + (1 - spread) / 2
    weights = torch.rand(s, len(SHAPES), m, generator=gen, dtype=dtype)
    return feats, image, loc, weights


def table(feats):
    return torch.cat([f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]) for f in feats])


def starts(feats):
    return (0, feats[0].shape[0] * SHAPES[0][0] * SHAPES[0][1])


def grid_sample_reference(feats, image, loc, weights):
    """Per level, grid_sample every sample in its own image, split the channels by head and weight them."""
    s, _, m = weights.shape
    out = 0
    for lvl, f in enumerate(feats):
        grid = (2 * loc - 1).view(s, 1, 1, 2)
        sampled = F.grid_sample(f[image], grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        out = out + (sampled.view(s, m, -1) * weights[:, lvl, :, None]).flatten(1)
    return out


@pytest.mark.parametrize("which", ["rows", "loc", "weights", "all"])
def test_gradients_equal_grid_sample_autograd(which):
    """Each input's gradient, asked for alone or with the others, equals autograd through grid_sample."""
    feats, image, loc, weights = problem(s=40)
    wants = {"rows": which in ("rows", "all"), "loc": which in ("loc", "all"), "weights": which in ("weights", "all")}
    feats = [f.requires_grad_(wants["rows"]) for f in feats]
    loc.requires_grad_(wants["loc"])
    weights.requires_grad_(wants["weights"])
    ours = bilinear_gather(table(feats), SHAPES, starts(feats), image, loc, weights)
    ref = grid_sample_reference(feats, image, loc, weights)
    torch.testing.assert_close(ours, ref)
    inputs = [t for t, k in ((feats[0], "rows"), (feats[1], "rows"), (loc, "loc"), (weights, "weights")) if wants[k]]
    probe = torch.randn_like(ours)
    for a, r in zip(torch.autograd.grad(ours, inputs, probe), torch.autograd.grad(ref, inputs, probe)):
        torch.testing.assert_close(a, r)


def test_gradients_pass_finite_differences():
    feats, image, loc, weights = problem(s=7, m=2, seed=1)
    rows = table(feats).requires_grad_()
    inputs = (rows, loc.requires_grad_(), weights.requires_grad_())
    assert torch.autograd.gradcheck(lambda r, x, w: bilinear_gather(r, SHAPES, starts(feats), image, x, w), inputs)


def test_rows_read_by_many_samples_accumulate_every_contribution():
    """Hundreds of samples on a 4x6 / 2x3 image pair: each row's gradient sums many corners (the sorted path)."""
    feats, image, loc, weights = problem(s=600, g=1, spread=1.0, seed=2)
    feats = [f.requires_grad_() for f in feats]
    ours = bilinear_gather(table(feats), SHAPES, starts(feats), image, loc, weights)
    ref = grid_sample_reference(feats, image, loc, weights)
    probe = torch.randn_like(ours)
    for a, r in zip(torch.autograd.grad(ours, feats, probe), torch.autograd.grad(ref, feats, probe)):
        torch.testing.assert_close(a, r)


def test_no_samples_give_an_empty_output_and_zero_gradients():
    feats, image, loc, weights = problem(s=0)
    rows = table(feats).requires_grad_()
    out = bilinear_gather(rows, SHAPES, starts(feats), image, loc.requires_grad_(), weights.requires_grad_())
    assert out.shape == (0, rows.shape[1])
    out.sum().backward()
    assert torch.equal(rows.grad, torch.zeros_like(rows))
    assert loc.grad.shape == (0, 2) and weights.grad.shape == weights.shape


def test_bf16_table_under_autocast_keeps_each_input_dtype():
    """Autocast hands the gather a bf16 table with fp32 locations and weights: the output is bf16 and every
    gradient comes back in its input's dtype, close to the fp32 gradients."""
    feats, image, loc, weights = problem(s=50, c=8, m=2, dtype=torch.float32, seed=3)
    grads = {}
    for dtype in (torch.float32, torch.bfloat16):
        rows = table(feats).to(dtype).requires_grad_()
        x, w = loc.clone().requires_grad_(), weights.clone().requires_grad_()
        out = bilinear_gather(rows, SHAPES, starts(feats), image, x, w)
        assert out.dtype == dtype
        out.float().square().sum().backward()
        assert (rows.grad.dtype, x.grad.dtype, w.grad.dtype) == (dtype, torch.float32, torch.float32)
        grads[dtype] = (rows.grad.float(), x.grad, w.grad)
    for lo, hi in zip(grads[torch.bfloat16], grads[torch.float32]):
        torch.testing.assert_close(lo, hi, atol=0.05 * hi.abs().max().item(), rtol=0.05)
