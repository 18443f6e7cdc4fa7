"""Linformer attention against torch's multi-head attention, and the short-context rule."""

import pytest
import torch

from catpose.errors import InputError
from catpose.models.linformer import LinformerAttention, LinformerBlock, repeat_to_length


def test_identity_projection_reduces_to_standard_multi_head_attention():
    torch.manual_seed(0)
    dim, n = 16, 12
    ours = LinformerAttention(dim, max_len=n, heads=4, proj_len=n).double()
    with torch.no_grad():
        ours.project_k.copy_(torch.eye(n))
        ours.project_v.copy_(torch.eye(n))
    reference = torch.nn.MultiheadAttention(dim, 4, batch_first=True).double()
    with torch.no_grad():
        reference.in_proj_weight.copy_(
            torch.cat([ours.to_q.weight, ours.to_k.weight, ours.to_v.weight])
        )
        reference.in_proj_bias.copy_(torch.cat([ours.to_q.bias, ours.to_k.bias, ours.to_v.bias]))
        reference.out_proj.weight.copy_(ours.out.weight)
        reference.out_proj.bias.copy_(ours.out.bias)
    query = torch.randn(2, 7, dim, dtype=torch.float64)
    context = torch.randn(2, n, dim, dtype=torch.float64)
    expected, _ = reference(query, context, context)
    assert torch.allclose(ours(query, context), expected, atol=1e-10)


def test_short_contexts_are_repeated_cyclically_and_long_ones_refused():
    torch.manual_seed(1)
    attention = LinformerAttention(8, max_len=10, heads=2, proj_len=4)
    context = torch.randn(1, 4, 8)
    padded = torch.cat([context, context, context[:, :2]], dim=1)  # 0 1 2 3 0 1 2 3 0 1
    assert torch.equal(repeat_to_length(context, 10), padded)
    query = torch.randn(1, 5, 8)
    assert torch.allclose(attention(query, context), attention(query, padded))
    with pytest.raises(InputError, match="max_len=10"):
        attention(query, torch.randn(1, 11, 8))


def test_block_shapes_and_gradients():
    block = LinformerBlock(8, max_len=6, heads=4, proj_len=3)
    x = torch.randn(3, 5, 8, requires_grad=True)
    out = block(x, torch.randn(3, 6, 8))
    assert out.shape == (3, 5, 8)
    out.square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in block.parameters())
    assert block(torch.randn(2, 6, 8)).shape == (2, 6, 8)  # self-attention
