"""Decoder blocks: adaLN-Zero identity at init, per-task modulation, SDPA attention against nn.MultiheadAttention,
masked attention, iterative refinement."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from united.model.blocks import Attention, DecoderBlock, Tokens, modulate
from united.model.decoder import DecoderInputs, UnifiedDiffusionDecoder
from united.model.deform_attn import MultiViewFeatures
from united.model.normalize import AnchorNormalizer
from united.utils.instantiate import network_config

C = 32
PAPER = network_config("paper")
PAPER_DECODER = PAPER["decoder"]


class Spatial(nn.Module):
    """A stand-in spatial attention: a linear map, so the block's sublayers all have work to do."""

    def __init__(self):
        super().__init__()
        self.proj = nn.Linear(C, C)

    def forward(self, h):
        return self.proj(h)


def make_block(temporal=True, modulation_std=0.1) -> DecoderBlock:
    torch.manual_seed(0)
    block = DecoderBlock(C, 4, Spatial(), temporal)
    nn.init.normal_(block.adaLN_modulation[-1].weight, std=modulation_std)
    nn.init.zeros_(block.adaLN_modulation[-1].bias)
    return block


def block_inputs(n_tasks=2, n=7, b=2):
    """x, c (B, T, C), task_index (N,), pos."""
    x, pos = torch.randn(2, b, n, C).unbind(0)
    return x, torch.randn(b, n_tasks, C), torch.arange(n) % n_tasks, pos


def test_modulate_is_scale_and_shift():
    x, shift, scale = torch.randn(3, 2, 5, C).unbind(0)
    torch.testing.assert_close(modulate(x, shift, scale), x * (1 + scale) + shift)


def test_modulation_per_task_equals_the_per_query_linear():
    """The adaLN Linear runs once per task condition; indexed per query it equals running it on every query's
    condition, chunked shift / scale / gate per sublayer in the order temporal, self, spatial, FFN."""
    block = make_block()
    _, c, task_index, _ = block_inputs(n_tasks=3, n=8)
    mod = block.modulation(c, task_index)
    per_query = block.adaLN_modulation(c[:, task_index]).chunk(12, dim=-1)  # (B, N, C) each
    for i, name in enumerate(("cross_attn", "attn", "spatial_attn", "mlp")):
        assert mod[name].shape == (2, 8, 3, C)
        for j in range(3):
            torch.testing.assert_close(mod[name][:, :, j], per_query[3 * i + j])
    assert tuple(make_block(temporal=False).modulation(c, task_index)) == ("attn", "spatial_attn", "mlp")


def test_attention_equals_multihead_attention_with_the_same_weights():
    torch.manual_seed(0)
    mha = nn.MultiheadAttention(C, 4, batch_first=True)
    attn = Attention(C, 4)
    attn.qkv.weight.data.copy_(mha.in_proj_weight)
    attn.qkv.bias.data.copy_(torch.randn(3 * C))
    mha.in_proj_bias.data.copy_(attn.qkv.bias)
    attn.proj.load_state_dict(mha.out_proj.state_dict())
    q, k, v = torch.randn(3, 2, 6, C).unbind(0)
    torch.testing.assert_close(attn(q, q, v), mha(q, q, v, need_weights=False)[0])
    valid = torch.tensor([[True, False, True, True, False, True], [False] * 6])  # row 1: no valid key
    want = mha(q, k, v, key_padding_mask=~valid, need_weights=False)[0]
    got = attn(q, k, v, valid)
    torch.testing.assert_close(got[0], want[0])
    assert (got[1] == 0).all()  # a row without keys gives 0, not NaN


def test_attention_ignores_padded_keys():
    torch.manual_seed(0)
    attn = Attention(C, 4)
    q, k = torch.randn(1, 3, C), torch.randn(1, 6, C)
    valid = torch.tensor([[True, True, True, False, False, False]])
    k2 = k.clone()
    k2[:, 3:] = 100.0  # padded keys may hold anything
    torch.testing.assert_close(attn(q, k, k, valid), attn(q, k2, k2, valid))
    assert not torch.allclose(attn(q, k, k), attn(q, k2, k2))


def test_block_changes_queries_once_modulated():
    x, c, task_index, pos = block_inputs()
    memory = Tokens(torch.randn(2, 5, C), torch.randn(2, 5, C), torch.ones(2, 5, dtype=torch.bool))
    torch.testing.assert_close(make_block(modulation_std=0.0)(x, c, task_index, pos, memory=memory), x, rtol=0, atol=0)
    assert not torch.allclose(make_block()(x, c, task_index, pos, memory=memory), x)


def test_memory_sublayer_uses_memory_and_skips_when_none():
    block = make_block()
    x, c, task_index, pos = block_inputs()
    mem_a = Tokens(torch.randn(2, 5, C), torch.zeros(2, 5, C), torch.ones(2, 5, dtype=torch.bool))
    mem_b = Tokens(torch.randn(2, 5, C), torch.zeros(2, 5, C), torch.ones(2, 5, dtype=torch.bool))
    run = lambda mem: block(x, c, task_index, pos, memory=mem)
    assert not torch.allclose(run(mem_a), run(mem_b))
    # a batch element without any valid memory token behaves as if there were no memory
    empty = Tokens(mem_a.feat, mem_a.pos, torch.tensor([[True] * 5, [False] * 5]))
    torch.testing.assert_close(run(empty)[1], run(None)[1])


def agent_boxes(b, n):
    return torch.cat(
        [
            torch.randn(b, n, 3),
            torch.full((b, n, 3), 1.0),
            torch.zeros(b, n, 1),
            torch.ones(b, n, 1),
            torch.zeros(b, n, 3),
        ],
        -1,
    )


def tiny_decoder(tasks, **kw) -> UnifiedDiffusionDecoder:
    """The paper network's decoder options (conf/model/net/paper.yaml) at tiny sizes."""
    torch.manual_seed(0)
    options = {**PAPER_DECODER, "num_freqs": 2, **kw}
    return UnifiedDiffusionDecoder(
        tasks,
        AnchorNormalizer(**PAPER["normalizer"]),
        dim=C,
        num_blocks=2,
        num_heads=4,
        num_views=1,
        num_levels=1,
        temporal=False,
        **options,
    )


def inputs(anchors, b=2, **kw) -> DecoderInputs:
    views = MultiViewFeatures.build([torch.randn(b, C, 8, 16)], torch.eye(4).expand(b, 1, 4, 4), (8, 16))
    return DecoderInputs(anchors, {t: torch.randn(b, C) for t in anchors}, views, **kw)


def test_initialize_weights_makes_every_block_the_identity():
    """adaLN-Zero: at initialisation the final tokens are the initial queries (anchor + task embedding + extra)."""
    dec = tiny_decoder({"agent": 11, "plan": 8}, num_learnable_pts=1)
    b = 2
    anchors = {"agent": agent_boxes(b, 5), "plan": torch.randn(b, 3, 8, 2)}
    extra = torch.randn(b, 1, C)
    _, final = dec(inputs(anchors, query_extra={"plan": extra}))
    want = dec.embed_anchors(anchors) + torch.cat(
        [dec.task_embed.weight[0].expand(b, 5, C), dec.task_embed.weight[1] + extra.expand(b, 3, C)], 1
    )
    torch.testing.assert_close(final.feat, want, rtol=0, atol=0)


def test_decoder_refines_anchors_block_by_block():
    dec = tiny_decoder({"agent": 11, "map": 20, "plan": 8}, num_learnable_pts=1)
    B = 2
    anchors = {"agent": agent_boxes(B, 5), "map": torch.randn(B, 4, 20, 2), "plan": torch.randn(B, 3, 8, 2)}
    outs, _ = dec(inputs(anchors))
    for task, anchor in anchors.items():  # zero-initialised regression branches: each block returns its anchor
        torch.testing.assert_close(outs[-1][task]["anchor"], anchor)
    torch.testing.assert_close(
        outs[-1]["motion"]["trajs"], anchors["agent"][:, :, None, None, :2].expand(-1, -1, 6, 12, -1)
    )
    for heads in dec.heads:  # as after training: non-zero refinements
        for head in heads.values():
            nn.init.normal_(head.reg[-1].weight, std=0.1)
    outs, final = dec(inputs(anchors))
    assert len(outs) == 2 and final.feat.shape == (B, 12, C)
    assert outs[0]["agent"]["logits"].shape == (B, 5, 10) and outs[1]["map"]["logits"].shape == (B, 4, 3)
    assert outs[1]["motion"]["trajs"].shape == (B, 5, 6, 12, 2)
    # block 2 refines block 1's (detached) output: its delta is relative to that anchor
    delta = outs[1]["plan"]["anchor"] - outs[0]["plan"]["anchor"]
    assert not torch.allclose(delta, torch.zeros_like(delta))
    loss = outs[1]["plan"]["anchor"].sum()
    loss.backward()
    assert all(p.grad is None for p in dec.heads[0].parameters())  # detached between blocks


def test_first_block_refines_the_given_references():
    """references replace the input anchors as the first block's base; the queries still embed the input anchors."""
    dec = tiny_decoder({"plan": 8})
    B = 2
    noisy, clean = torch.randn(B, 3, 8, 2), torch.randn(B, 3, 8, 2)
    base = inputs({"plan": noisy})
    outs, _ = dec(DecoderInputs(**{**vars(base), "references": {"plan": clean}}))
    torch.testing.assert_close(outs[0]["plan"]["anchor"], clean)  # zero-initialised heads: the reference itself
    nn.init.normal_(dec.heads[0]["plan"].reg[-1].weight, std=0.1)
    with_refs, _ = dec(DecoderInputs(**{**vars(base), "references": {"plan": clean}}))
    without, _ = dec(base)
    base_delta = with_refs[0]["plan"]["anchor"] - clean
    torch.testing.assert_close(base_delta, without[0]["plan"]["anchor"] - noisy, rtol=1e-4, atol=1e-4)
    assert not torch.allclose(base_delta, torch.zeros_like(base_delta))


def test_unknown_task_is_rejected():
    with pytest.raises(ValueError, match="unknown tasks"):
        tiny_decoder({"lane": 4})
