"""Building blocks of the reference policies: a ResNet-style image backbone and attention blocks."""

from __future__ import annotations

import math

import torch
from torch import nn


def _norm(channels: int) -> nn.GroupNorm:
    """GroupNorm, which unlike BatchNorm behaves the same for a batch of one at the robot."""
    return nn.GroupNorm(num_groups=math.gcd(8, channels), num_channels=channels)


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection; the first may halve the resolution."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.norm1 = _norm(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.norm2 = _norm(out_channels)
        self.shortcut = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False), _norm(out_channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C', H/stride, W/stride)."""
        y = torch.relu(self.norm1(self.conv1(x)))
        return torch.relu(self.norm2(self.conv2(y)) + self.shortcut(x))


class ImageBackbone(nn.Module):
    """ResNet-style feature extractor: a strided stem, then one strided residual block per stage."""

    def __init__(self, channels: list[int], in_channels: int = 3) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, channels[0], 3, 2, 1, bias=False), _norm(channels[0]), nn.ReLU()
        )
        self.stages = nn.ModuleList(
            ResidualBlock(c_in, c_out, stride=2)
            for c_in, c_out in zip(channels, channels[1:], strict=False)
        )
        self.out_channels = channels[-1]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [0, 1] -> (B, C, H / 2^k, W / 2^k)."""
        x = self.stem(images - 0.5)
        for stage in self.stages:
            x = stage(x)
        return x


def sine_positions_2d(height: int, width: int, dim: int, device: torch.device) -> torch.Tensor:
    """Fixed 2-D sine/cosine position codes, (height * width, dim): no weights, any resolution."""
    quarter = dim // 4
    freqs = torch.exp(-math.log(10000.0) * torch.arange(quarter, device=device) / max(quarter, 1))
    ys = torch.arange(height, device=device, dtype=torch.float32)[:, None] * freqs
    xs = torch.arange(width, device=device, dtype=torch.float32)[:, None] * freqs
    y_codes = torch.cat([ys.sin(), ys.cos()], dim=1)[:, None, :].expand(height, width, -1)
    x_codes = torch.cat([xs.sin(), xs.cos()], dim=1)[None, :, :].expand(height, width, -1)
    codes = torch.cat([y_codes, x_codes], dim=2).reshape(height * width, -1)
    return nn.functional.pad(codes, (0, dim - codes.shape[1]))


class AttentionBlock(nn.Module):
    """Pre-norm attention (self, or cross to a context) followed by an optional feed-forward."""

    def __init__(self, dim: int, heads: int, ff_dim: int, dropout: float, cross: bool) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.norm_context = nn.LayerNorm(dim) if cross else None
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.ff = None
        if ff_dim:
            self.ff = nn.Sequential(
                nn.LayerNorm(dim),
                nn.Linear(dim, ff_dim),
                nn.GELU(),
                nn.Dropout(dropout),
                nn.Linear(ff_dim, dim),
            )

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """Attend from ``x`` to itself, or to ``context`` when this is a cross block."""
        query = self.norm(x)
        keys = query if self.norm_context is None else self.norm_context(context)
        x = x + self.dropout(self.attn(query, keys, keys, need_weights=False)[0])
        if self.ff is not None:
            x = x + self.dropout(self.ff(x))
        return x


class Encoder(nn.Module):
    """A stack of self-attention blocks with a final norm."""

    def __init__(self, layers: int, dim: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            AttentionBlock(dim, heads, ff_dim, dropout, cross=False) for _ in range(layers)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, N, D) -> (B, N, D)."""
        for layer in self.layers:
            tokens = layer(tokens)
        return self.norm(tokens)


class DecoderLayer(nn.Module):
    """Self-attention among queries, then cross-attention to the memory, then feed-forward."""

    def __init__(self, dim: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = AttentionBlock(dim, heads, 0, dropout, cross=False)
        self.cross_attn = AttentionBlock(dim, heads, ff_dim, dropout, cross=True)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """(B, Q, D), (B, N, D) -> (B, Q, D)."""
        return self.cross_attn(self.self_attn(queries), memory)


class Decoder(nn.Module):
    """Learned queries (one per output step) decoded against a memory."""

    def __init__(self, layers: int, dim: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            DecoderLayer(dim, heads, ff_dim, dropout) for _ in range(layers)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """(B, Q, D), (B, N, D) -> (B, Q, D)."""
        for layer in self.layers:
            queries = layer(queries, memory)
        return self.norm(queries)


class CrossModalLayer(nn.Module):
    """Self-attention over all tokens, then tactile->vision and vision->tactile cross-attention.

    Tactile tokens query the vision tokens and vice versa (both from the same input), and the
    two results are concatenated back with the other tokens into the hidden states.
    """

    def __init__(self, dim: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = AttentionBlock(dim, heads, ff_dim, dropout, cross=False)
        self.tactile_from_vision = AttentionBlock(dim, heads, ff_dim, dropout, cross=True)
        self.vision_from_tactile = AttentionBlock(dim, heads, ff_dim, dropout, cross=True)

    def forward(self, tokens: torch.Tensor, n_other: int, n_tactile: int) -> torch.Tensor:
        """Tokens ordered [other, tactile, vision] -> same shape."""
        tokens = self.self_attn(tokens)
        other, tactile, vision = torch.split(
            tokens, [n_other, n_tactile, tokens.shape[1] - n_other - n_tactile], dim=1
        )
        fused_tactile = self.tactile_from_vision(tactile, vision)
        fused_vision = self.vision_from_tactile(vision, tactile)
        return torch.cat([other, fused_tactile, fused_vision], dim=1)


class CrossModalEncoder(nn.Module):
    """A stack of cross-modal layers with a final norm."""

    def __init__(self, layers: int, dim: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            CrossModalLayer(dim, heads, ff_dim, dropout) for _ in range(layers)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, tokens: torch.Tensor, n_other: int, n_tactile: int) -> torch.Tensor:
        """Tokens ordered [other, tactile, vision] -> fused tokens, same shape."""
        for layer in self.layers:
            tokens = layer(tokens, n_other, n_tactile)
        return self.norm(tokens)
