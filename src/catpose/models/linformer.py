"""Linformer attention (Wang et al. 2020): multi-head attention whose keys and values
are compressed along the sequence axis by learned ``(proj_len, max_len)`` projections,
so the cost is linear in the sequence length.

The projections mix elements *by index*: the layer is not permutation-invariant and
needs a fixed maximum context length ``max_len``. **Rule for shorter contexts:** a
context of ``n < max_len`` elements is repeated cyclically to ``max_len`` (element
``i`` of the padded sequence is element ``i mod n``) before the projection, so every
projection column sees a real element; a context longer than ``max_len`` is an error
(sample it down first). Queries may have any length.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from catpose.errors import InputError

__all__ = ["LinformerAttention", "LinformerBlock", "repeat_to_length"]


def repeat_to_length(sequence: torch.Tensor, length: int) -> torch.Tensor:
    """Repeat ``(B, n, C)`` cyclically along ``n`` to ``(B, length, C)`` (``n <= length``)."""
    n = sequence.shape[1]
    if n > length:
        raise InputError(
            f"Linformer context has {n} elements, more than its max_len={length}; "
            f"sample it down to at most {length}"
        )
    if n == length:
        return sequence
    index = torch.arange(length, device=sequence.device) % n
    return sequence[:, index]


class LinformerAttention(nn.Module):
    """Multi-head attention with sequence-compressed keys and values.

    Args:
        dim: Feature width of queries, keys and values (divisible by ``heads``).
        max_len: Longest context (keys/values) accepted.
        heads: Attention heads.
        proj_len: Length keys and values are compressed to.
    """

    def __init__(self, dim: int, max_len: int, heads: int = 4, proj_len: int = 64):
        super().__init__()
        if dim % heads:
            raise InputError(f"dim={dim} must be divisible by heads={heads}")
        self.dim, self.heads, self.max_len = dim, heads, max_len
        self.proj_len = min(proj_len, max_len)
        self.to_q = nn.Linear(dim, dim)
        self.to_k = nn.Linear(dim, dim)
        self.to_v = nn.Linear(dim, dim)
        self.out = nn.Linear(dim, dim)
        scale = 1.0 / max_len**0.5
        self.project_k = nn.Parameter(torch.randn(self.proj_len, max_len) * scale)
        self.project_v = nn.Parameter(torch.randn(self.proj_len, max_len) * scale)

    def forward(self, query: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """Attend.

        Args:
            query: ``(B, L, dim)``.
            context: ``(B, n, dim)`` keys/values, ``n <= max_len`` (default: ``query``,
                i.e. self-attention).

        Returns:
            ``(B, L, dim)``.
        """
        context = query if context is None else context
        context = repeat_to_length(context, self.max_len)
        b, length, _ = query.shape
        h, d = self.heads, self.dim // self.heads
        q = self.to_q(query).reshape(b, length, h, d).transpose(1, 2)  # (B, h, L, d)
        k = torch.einsum("pn,bnc->bpc", self.project_k, self.to_k(context))
        v = torch.einsum("pn,bnc->bpc", self.project_v, self.to_v(context))
        k = k.reshape(b, self.proj_len, h, d).transpose(1, 2)  # (B, h, P, d)
        v = v.reshape(b, self.proj_len, h, d).transpose(1, 2)
        attended = F.scaled_dot_product_attention(q, k, v)  # (B, h, L, d)
        return self.out(attended.transpose(1, 2).reshape(b, length, self.dim))


class LinformerBlock(nn.Module):
    """Post-norm transformer block around :class:`LinformerAttention`:
    ``x = norm(x + attn(x, context)); x = norm(x + ffn(x))``.

    Args:
        dim: Feature width.
        max_len: Longest context accepted.
        heads: Attention heads.
        proj_len: Compressed key/value length.
        hidden: FFN hidden width (default ``2 * dim``).
    """

    def __init__(
        self, dim: int, max_len: int, heads: int = 4, proj_len: int = 64, hidden: int | None = None
    ):
        super().__init__()
        self.attention = LinformerAttention(dim, max_len, heads, proj_len)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(
            nn.Linear(dim, hidden or 2 * dim), nn.ReLU(), nn.Linear(hidden or 2 * dim, dim)
        )

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, L, dim)`` queries (and ``(B, n, dim)`` context) -> ``(B, L, dim)``."""
        x = self.norm1(x + self.attention(x, context))
        return self.norm2(x + self.ffn(x))
