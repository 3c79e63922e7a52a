"""Decoder blocks: adaLN-Zero identity at init, modulation, masked attention, iterative refinement."""

from __future__ import annotations

import torch
from torch import nn

from united.model.blocks import DecoderBlock, Tokens, masked_attention, modulate
from united.model.decoder import UnifiedDiffusionDecoder
from united.model.normalize import AnchorNormalizer

C = 32


class Spatial(nn.Module):
    """A stand-in spatial attention: a linear map, so the block's sublayers all have work to do."""

    def __init__(self):
        super().__init__()
        self.proj = nn.Linear(C, C)


def make_block(temporal=True) -> DecoderBlock:
    torch.manual_seed(0)
    block = DecoderBlock(C, 4, Spatial(), temporal)
    block.initialize_weights()
    return block


def test_modulate_is_scale_and_shift():
    x, shift, scale = torch.randn(3, 2, 5, C).unbind(0)
    torch.testing.assert_close(modulate(x, shift, scale), x * (1 + scale) + shift)


def test_adaln_zero_block_is_identity_at_init():
    block = make_block()
    x, c, pos = torch.randn(3, 2, 7, C).unbind(0)
    memory = Tokens(torch.randn(2, 5, C), torch.randn(2, 5, C), torch.ones(2, 5, dtype=torch.bool))
    out = block(x, c, pos, block.spatial_attn.proj, memory=memory)
    torch.testing.assert_close(out, x, rtol=0, atol=0)
    # once the modulation is non-zero the block does change the queries
    nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.1)
    assert not torch.allclose(block(x, c, pos, block.spatial_attn.proj, memory=memory), x)


def test_memory_sublayer_uses_memory_and_skips_when_none():
    block = make_block()
    nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.1)
    x, c, pos = torch.randn(3, 2, 7, C).unbind(0)
    mem_a = Tokens(torch.randn(2, 5, C), torch.zeros(2, 5, C), torch.ones(2, 5, dtype=torch.bool))
    mem_b = Tokens(torch.randn(2, 5, C), torch.zeros(2, 5, C), torch.ones(2, 5, dtype=torch.bool))
    f = block.spatial_attn.proj
    assert not torch.allclose(block(x, c, pos, f, mem_a), block(x, c, pos, f, mem_b))
    # a batch element without any valid memory token behaves as if there were no memory
    empty = Tokens(mem_a.feat, mem_a.pos, torch.tensor([[True] * 5, [False] * 5]))
    torch.testing.assert_close(block(x, c, pos, f, empty)[1], block(x, c, pos, f, None)[1])


def test_masked_attention_ignores_padded_keys():
    torch.manual_seed(0)
    attn = nn.MultiheadAttention(C, 4, batch_first=True)
    q, k = torch.randn(1, 3, C), torch.randn(1, 6, C)
    valid = torch.tensor([[True, True, True, False, False, False]])
    k2 = k.clone()
    k2[:, 3:] = 100.0  # padded keys may hold anything
    torch.testing.assert_close(masked_attention(attn, q, k, k, valid), masked_attention(attn, q, k2, k2, valid))


def test_decoder_refines_anchors_block_by_block():
    torch.manual_seed(0)
    norm = AnchorNormalizer()
    dec = UnifiedDiffusionDecoder({"agent": 11, "map": 20, "plan": 8}, norm, dim=C, num_blocks=2, num_heads=4,
                                  num_views=1, num_levels=1, temporal=False, num_freqs=2, num_learnable_pts=1)
    B = 2
    anchors = {"agent": torch.cat([torch.randn(B, 5, 3), torch.full((B, 5, 3), 1.0), torch.zeros(B, 5, 1),
                                   torch.ones(B, 5, 1), torch.zeros(B, 5, 3)], -1),
               "map": torch.randn(B, 4, 20, 2), "plan": torch.randn(B, 3, 8, 2)}
    cond = {t: torch.randn(B, C) for t in anchors}
    feats = [torch.randn(B, C, 8, 16)]
    ego2img = torch.eye(4).expand(B, 1, 4, 4)
    outs, _ = dec(anchors, cond, feats, ego2img, (8, 16))
    for task in anchors:  # zero-initialised regression branches: every block returns its anchor at first
        torch.testing.assert_close(outs[-1][task]["anchor"], anchors[task])
    torch.testing.assert_close(outs[-1]["motion"]["trajs"],
                               anchors["agent"][:, :, None, None, :2].expand(-1, -1, 6, 12, -1))
    for heads in dec.heads:  # as after training: non-zero refinements
        for head in heads.values():
            nn.init.normal_(head.reg[-1].weight, std=0.1)
    outs, final = dec(anchors, cond, feats, ego2img, (8, 16))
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
    torch.manual_seed(0)
    dec = UnifiedDiffusionDecoder({"plan": 8}, AnchorNormalizer(), dim=C, num_blocks=2, num_heads=4, num_views=1,
                                  num_levels=1, temporal=False, num_freqs=2)
    B = 2
    noisy, clean = torch.randn(B, 3, 8, 2), torch.randn(B, 3, 8, 2)
    args = ({"plan": torch.randn(B, C)}, [torch.randn(B, C, 8, 16)], torch.eye(4).expand(B, 1, 4, 4), (8, 16))
    outs, _ = dec({"plan": noisy}, *args, references={"plan": clean})
    torch.testing.assert_close(outs[0]["plan"]["anchor"], clean)  # zero-initialised heads: the reference itself
    nn.init.normal_(dec.heads[0]["plan"].reg[-1].weight, std=0.1)
    with_refs, _ = dec({"plan": noisy}, *args, references={"plan": clean})
    without, _ = dec({"plan": noisy}, *args)
    base_delta = with_refs[0]["plan"]["anchor"] - clean
    torch.testing.assert_close(base_delta, without[0]["plan"]["anchor"] - noisy, rtol=1e-4, atol=1e-4)
    assert not torch.allclose(base_delta, torch.zeros_like(base_delta))
