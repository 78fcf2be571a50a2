"""The official ViTacFormer and ACT module trees, for inference.

``OfficialPolicy.state_dict()`` has the keys and shapes the official code saves
(``model.backbones.0.0.body.*``, ``model.transformer.encoder.layers.N.*``, ``model.encoder.*``,
``model.pos_table``, …), so their files load with ``strict=True``. Written from reading
RoboVerseOrg/ViTacFormer and tonyzhaozh/act (``detr/models``); the computation is theirs:

- DETR post-norm encoder/decoder; the ACT encoder layer names its norms ``norm1``/``norm2``,
  ViTacFormer's ``norm1``/``norm4`` with ``cross_attn_1``/``cross_attn_2`` + ``norm2``/``norm3``
  between them when tactile is on (tactile tokens attend to image tokens and back).
- At inference the CVAE latent is zero, and the action chunk is read from the *first*
  decoder layer's output (the official code indexes the stacked intermediate outputs with
  ``[0]``); the later decoder layers cannot change the result, so they are not run.
- ViTacFormer with tactile runs the transformer twice: once with ``query_embed_tactile`` to
  predict the next 18 tactile frames, whose projection is then fed back as an extra token
  for the action pass.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from app.offline.official.resnet import ResNet18Trunk

LATENT_DIM = 32


@dataclass(frozen=True)
class OfficialConfig:
    """Sizes of an official model; ``family`` is ``vitacformer`` or ``act``."""

    family: str
    hidden_dim: int = 512
    ff_dim: int = 3200
    enc_layers: int = 4
    dec_layers: int = 7
    n_heads: int = 8
    chunk_size: int = 100
    action_dim: int = 58
    state_input_dim: int = 348
    tactile: bool = False
    tactile_dim: int = 120
    tactile_frames: int = 18
    camera_names: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        """JSON-ready sizes."""
        return {**asdict(self), "camera_names": list(self.camera_names)}


def sinusoid_table(positions: int, dim: int) -> torch.Tensor:
    """table[p, j] = sin(p / 10000^(2*(j//2)/dim)) for even j, cos(...) for odd j; (1, P, dim)."""
    exponent = 2 * (np.arange(dim) // 2) / dim
    angles = np.arange(positions)[:, None] / np.power(10000, exponent)[None, :]
    angles[:, 0::2], angles[:, 1::2] = np.sin(angles[:, 0::2]), np.cos(angles[:, 1::2])
    return torch.FloatTensor(angles).unsqueeze(0)


def sine_positions(height: int, width: int, dim: int) -> torch.Tensor:
    """DETR's normalised sine embedding of a (height, width) grid: (1, dim, height, width).

    y, x = row, column counted from 1, scaled to (0, 2*pi] by y / (H + 1e-6) * 2*pi;
    each half of the channels holds sin/cos of y (then x) over 10000^(2*(i//2)/(dim/2)).
    """
    feats = dim // 2
    ones = torch.ones(1, height, width)
    y, x = ones.cumsum(1, dtype=torch.float32), ones.cumsum(2, dtype=torch.float32)
    y = y / (y[:, -1:, :] + 1e-6) * 2 * np.pi
    x = x / (x[:, :, -1:] + 1e-6) * 2 * np.pi
    dim_t = torch.arange(feats, dtype=torch.float32)
    dim_t = 10000 ** (2 * (dim_t // 2) / feats)
    pos_x, pos_y = x[..., None] / dim_t, y[..., None] / dim_t
    pos_x = torch.stack((pos_x[..., 0::2].sin(), pos_x[..., 1::2].cos()), dim=4).flatten(3)
    pos_y = torch.stack((pos_y[..., 0::2].sin(), pos_y[..., 1::2].cos()), dim=4).flatten(3)
    return torch.cat((pos_y, pos_x), dim=3).permute(0, 3, 1, 2)


class EncoderLayer(nn.Module):
    """Post-norm self-attention + feed-forward, optionally with the tactile cross-attention."""

    def __init__(self, cfg: OfficialConfig, ffn_norm: str, cross: bool) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.self_attn = nn.MultiheadAttention(d, cfg.n_heads)
        self.linear1, self.linear2 = nn.Linear(d, cfg.ff_dim), nn.Linear(cfg.ff_dim, d)
        self.norm1 = nn.LayerNorm(d)
        self.cross = cross
        if cross:
            self.cross_attn_1 = nn.MultiheadAttention(d, cfg.n_heads)
            self.cross_attn_2 = nn.MultiheadAttention(d, cfg.n_heads)
            self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.ffn_norm = ffn_norm
        self.add_module(ffn_norm, nn.LayerNorm(d))

    def forward(self, src: torch.Tensor, pos: torch.Tensor, tactile_tokens: int) -> torch.Tensor:
        """src, pos: (tokens, batch, dim); the first ``tactile_tokens`` tokens are tactile."""
        q = src + pos
        src = self.norm1(src + self.self_attn(q, q, value=src, need_weights=False)[0])
        if self.cross:
            src = self._cross(src, pos, tactile_tokens)
        out = self.linear2(torch.relu(self.linear1(src)))
        return getattr(self, self.ffn_norm)(src + out)

    def _cross(self, src: torch.Tensor, pos: torch.Tensor, n: int) -> torch.Tensor:
        """Tactile tokens attend to the image tokens and back; latent/proprio pass through."""
        touch, middle, other = src[:n], src[n : n + 2], src[n + 2 :]
        touch_q, other_q = touch + pos[:n], other + pos[n + 2 :]
        touch2 = self.cross_attn_1(touch_q, other_q, value=other, need_weights=False)[0]
        other2 = self.cross_attn_2(other_q, touch_q, value=touch, need_weights=False)[0]
        return torch.cat([self.norm2(touch + touch2), middle, self.norm3(other + other2)], dim=0)


class DecoderLayer(nn.Module):
    """Post-norm self-attention, cross-attention to the memory, feed-forward."""

    def __init__(self, cfg: OfficialConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.self_attn = nn.MultiheadAttention(d, cfg.n_heads)
        self.multihead_attn = nn.MultiheadAttention(d, cfg.n_heads)
        self.linear1, self.linear2 = nn.Linear(d, cfg.ff_dim), nn.Linear(cfg.ff_dim, d)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)

    def forward(self, tgt, memory, pos, query_pos):  # noqa: ANN001, ANN201
        """tgt, query_pos: (queries, batch, dim); memory, pos: (tokens, batch, dim)."""
        q = tgt + query_pos
        tgt = self.norm1(tgt + self.self_attn(q, q, value=tgt, need_weights=False)[0])
        attended = self.multihead_attn(tgt + query_pos, memory + pos, value=memory, need_weights=False)[0]
        tgt = self.norm2(tgt + attended)
        return self.norm3(tgt + self.linear2(torch.relu(self.linear1(tgt))))


class Stack(nn.Module):
    """``layers`` (and, for the decoder, a final ``norm``), named as the official modules."""

    def __init__(self, layers: list[nn.Module], norm: nn.Module | None = None) -> None:
        super().__init__()
        self.layers = nn.ModuleList(layers)
        if norm is not None:
            self.norm = norm


class Transformer(nn.Module):
    """The DETR encoder-decoder over [extra tokens, image tokens]."""

    def __init__(self, cfg: OfficialConfig) -> None:
        super().__init__()
        act = cfg.family == "act"
        self.encoder = Stack(
            [EncoderLayer(cfg, "norm2" if act else "norm4", cfg.tactile) for _ in range(cfg.enc_layers)]
        )
        self.decoder = Stack([DecoderLayer(cfg) for _ in range(cfg.dec_layers)], nn.LayerNorm(cfg.hidden_dim))

    def forward(self, image_src, image_pos, extra, extra_pos, queries, tactile_tokens=0):  # noqa: ANN001, ANN201
        """First decoder layer's normed output (batch, queries, dim), as the official ``hs[0]``."""
        bs = image_src.shape[0]
        src = torch.cat([torch.stack(extra, 0), image_src.flatten(2).permute(2, 0, 1)], 0)
        pos = torch.cat([extra_pos.unsqueeze(1), image_pos.flatten(2).permute(2, 0, 1)], 0).repeat(1, bs, 1)
        for layer in self.encoder.layers:
            src = layer(src, pos, tactile_tokens)
        query_pos = queries.unsqueeze(1).repeat(1, bs, 1)
        out = self.decoder.layers[0](torch.zeros_like(query_pos), src, pos, query_pos)
        return self.decoder.norm(out).transpose(0, 1)


class _Backbone(nn.Module):
    """Holds the trunk as ``body`` (the official ``BackboneBase``)."""

    def __init__(self) -> None:
        super().__init__()
        self.body = ResNet18Trunk()


class DetrVae(nn.Module):
    """The official ``DETRVAE`` (ACT, ViTacFormer), inference path only."""

    def __init__(self, cfg: OfficialConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.cfg = cfg
        self.transformer = Transformer(cfg)
        cvae = EncoderLayer(cfg, "norm2" if cfg.family == "act" else "norm4", cross=False)
        self.encoder = Stack([cvae] + [EncoderLayer(cfg, cvae.ffn_norm, False) for _ in range(cfg.enc_layers - 1)])
        self.action_head, self.is_pad_head = nn.Linear(d, cfg.action_dim), nn.Linear(d, 1)
        self.query_embed = nn.Embedding(cfg.chunk_size, d)
        self.input_proj = nn.Conv2d(ResNet18Trunk.channels, d, kernel_size=1)
        self.backbones = nn.ModuleList([nn.Sequential(_Backbone())])
        self.input_proj_robot_state = nn.Linear(cfg.state_input_dim, d)
        if cfg.tactile:
            self.input_proj_tactile = nn.Linear(cfg.tactile_frames * cfg.tactile_dim, d)
            self.tactile_head = nn.Linear(d, cfg.tactile_dim)
            self.query_embed_tactile = nn.Embedding(cfg.tactile_frames, d)
        self.cls_embed = nn.Embedding(1, d)
        self.encoder_action_proj = nn.Linear(cfg.action_dim, d)
        self.encoder_joint_proj = nn.Linear(cfg.state_input_dim, d)
        self.latent_proj = nn.Linear(d, LATENT_DIM * 2)
        self.register_buffer("pos_table", sinusoid_table(2 + cfg.chunk_size, d))
        self.latent_out_proj = nn.Linear(LATENT_DIM, d)
        self.additional_pos_embed = nn.Embedding(4 if cfg.tactile else 2, d)

    def image_tokens(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, cams, 3, H, W) -> features (B, d, h, cams*w) and their positions (1, d, h, cams*w)."""
        b, cams = images.shape[:2]
        feats = self.input_proj(self.backbones[0][0].body(images.flatten(0, 1)))
        _, d, h, w = feats.shape
        src = feats.reshape(b, cams, d, h, w).permute(0, 2, 3, 1, 4).reshape(b, d, h, cams * w)
        pos = sine_positions(h, w, d).to(feats).repeat(1, 1, 1, cams)
        return src, pos

    def forward(self, state: torch.Tensor, images: torch.Tensor, tactile: torch.Tensor | None = None):  # noqa: ANN201
        """Normalised action chunk (B, chunk, action_dim) and predicted tactile (B, 18, 120) or None."""
        src, pos = self.image_tokens(images)
        latent = self.latent_out_proj(torch.zeros(state.shape[0], LATENT_DIM, dtype=state.dtype, device=state.device))
        proprio = self.input_proj_robot_state(state)
        ape = self.additional_pos_embed.weight
        if not self.cfg.tactile:
            hs = self.transformer(src, pos, [latent, proprio], ape, self.query_embed.weight)
            return self.action_head(hs), None
        touch = self.input_proj_tactile(tactile)
        first_pos = ape[[0, 2, 3]]
        hs_t = self.transformer(src, pos, [touch, latent, proprio], first_pos, self.query_embed_tactile.weight, 1)
        tactile_hat = self.tactile_head(hs_t)
        fed_back = self.input_proj_tactile(tactile_hat.flatten(1))
        hs = self.transformer(src, pos, [touch, fed_back, latent, proprio], ape, self.query_embed.weight, 2)
        return self.action_head(hs), tactile_hat


class OfficialPolicy(nn.Module):
    """The official ``ACTPolicy`` wrapper: everything under ``model.``."""

    def __init__(self, cfg: OfficialConfig) -> None:
        super().__init__()
        self.model = DetrVae(cfg)

    def forward(self, state, images, tactile=None):  # noqa: ANN001, ANN201
        """See ``DetrVae.forward``."""
        return self.model(state, images, tactile)
