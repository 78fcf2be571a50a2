"""Reference policies in torch: ViTacFormer, ACT (no touch) and ACT w/T (touch as plain tokens).

All three are conditional VAEs in the style of ACT: a transformer encoder maps the current
state and the expert action chunk to a style variable z (training only; z = 0 at inference),
and a transformer encoder-decoder maps z, proprioception, touch and camera tokens to a chunk
of actions. Batches are dicts of normalised tensors::

    state          (B, state_history, state_dim)
    images         (B, cameras, H, W, 3) uint8, as the cameras deliver them
    tactile        (B, tactile_history, tactile_dim)      policies that use touch
    action         (B, chunk_size, action_dim)            training targets (CVAE posterior)
    future_tactile (B, tactile_future, tactile_dim)       ground truth, for teacher forcing
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import nn

from app.offline.layers import CrossModalEncoder, Decoder, Encoder, ImageBackbone, sine_positions_2d
from app.offline.spec import IOSpec

POLICIES = ("vitacformer", "act", "act-tactile")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture hyper-parameters (sizes that are not the robot's I/O).

    The defaults are a small model that trains on a CPU in under a minute. For scale: ACT's
    published defaults are hidden 512 with 8 heads, and ViTacFormer uses a latent of 32 and
    ResNet-18 image features.
    """

    hidden_dim: int = 32
    n_heads: int = 4
    ff_dim: int = 64
    enc_layers: int = 1
    dec_layers: int = 1
    cvae_layers: int = 1
    latent_dim: int = 16
    dropout: float = 0.0
    backbone_channels: tuple[int, ...] = (8, 8, 16, 16)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        data = asdict(self)
        data["backbone_channels"] = list(self.backbone_channels)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Known fields of ``data``; the rest keep their defaults."""
        names = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in names}
        if "backbone_channels" in values:
            values["backbone_channels"] = tuple(values["backbone_channels"])
        return cls(**values)


@dataclass
class PolicyOutput:
    """What a forward pass returns (normalised units)."""

    actions: torch.Tensor
    future_tactile: torch.Tensor | None = None
    mu: torch.Tensor | None = None
    logvar: torch.Tensor | None = None


class StyleEncoder(nn.Module):
    """CVAE posterior q(z | state, action chunk): a transformer over [CLS, state, actions]."""

    def __init__(self, spec: IOSpec, config: ModelConfig) -> None:
        super().__init__()
        dim = config.hidden_dim
        self.cls_embed = nn.Embedding(1, dim)
        self.encoder_joint_proj = nn.Linear(spec.state_dim, dim)
        self.encoder_action_proj = nn.Linear(spec.action_dim, dim)
        self.pos_embed = nn.Embedding(spec.chunk_size + 2, dim)
        self.encoder = Encoder(
            config.cvae_layers, dim, config.n_heads, config.ff_dim, config.dropout
        )
        self.latent_proj = nn.Linear(dim, 2 * config.latent_dim)

    def forward(self, state: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Current state (B, S) and actions (B, C, A) -> mean and log-variance of z."""
        cls = self.cls_embed.weight.expand(state.shape[0], -1, -1)
        tokens = torch.cat(
            [cls, self.encoder_joint_proj(state)[:, None], self.encoder_action_proj(actions)], dim=1
        )
        hidden = self.encoder(tokens + self.pos_embed.weight[: tokens.shape[1]])
        mu, logvar = self.latent_proj(hidden[:, 0]).chunk(2, dim=-1)
        return mu, logvar


class _Policy(nn.Module):
    """What the three policies share: camera, state and latent tokens, and the action queries."""

    name = ""

    def __init__(self, spec: IOSpec, config: ModelConfig) -> None:
        super().__init__()
        dim = config.hidden_dim
        self.spec, self.config = spec, config
        self.backbone = ImageBackbone(list(config.backbone_channels))
        self.input_proj_image = nn.Conv2d(self.backbone.out_channels, dim, 1)
        self.camera_embed = nn.Embedding(len(spec.cameras), dim)
        self.input_proj_robot_state = nn.Linear(spec.state_dim, dim)
        self.state_pos_embed = nn.Embedding(spec.state_history, dim)
        self.latent_out_proj = nn.Linear(config.latent_dim, dim)
        self.style_encoder = StyleEncoder(spec, config)
        self.query_embed = nn.Embedding(spec.chunk_size, dim)
        self.action_head = nn.Linear(dim, spec.action_dim)

    def vision_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """(B, cameras, H, W, 3) uint8 -> (B, cameras * h * w, D) with position and camera codes."""
        batch, cameras = images.shape[:2]
        # Converting here, not in the data pipeline, moves a quarter of the bytes to the device.
        # Made contiguous in NCHW while converting: the permuted view is channels-last, and
        # oneDNN's channels-last backward convolution corrupted the heap on an AVX-512 CPU
        # (small channel counts, stride 2; seen with torch 2.13.0+cpu).
        pixels = (images.flatten(0, 1).permute(0, 3, 1, 2)
                  .to(torch.float32, memory_format=torch.contiguous_format).div_(255.0))
        features = self.input_proj_image(self.backbone(pixels))
        height, width = features.shape[-2:]
        tokens = features.flatten(2).transpose(1, 2)
        tokens = tokens + sine_positions_2d(height, width, tokens.shape[-1], tokens.device)
        tokens = tokens.reshape(batch, cameras, height * width, -1)
        tokens = tokens + self.camera_embed.weight[None, :cameras, None, :]
        return tokens.flatten(1, 2)

    def state_tokens(self, state: torch.Tensor) -> torch.Tensor:
        """(B, history, S) -> (B, history, D)."""
        return self.input_proj_robot_state(state) + self.state_pos_embed.weight

    def latent(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """z from the posterior while training on actions (reparameterised), else z = 0."""
        state = batch["state"]
        if not (self.training and "action" in batch):
            z = state.new_zeros(state.shape[0], self.config.latent_dim)
            return self.latent_out_proj(z)[:, None], None, None
        mu, logvar = self.style_encoder(state[:, -1], batch["action"])
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        return self.latent_out_proj(z)[:, None], mu, logvar

    def action_queries(self, batch_size: int) -> torch.Tensor:
        """The learned query per step of the action chunk, (B, chunk, D)."""
        return self.query_embed.weight.expand(batch_size, -1, -1)


class ACT(_Policy):
    """ACT: state, camera and latent tokens through a transformer encoder-decoder; no touch."""

    name = "act"

    def __init__(self, spec: IOSpec, config: ModelConfig) -> None:
        super().__init__(spec, config)
        args = (config.hidden_dim, config.n_heads, config.ff_dim, config.dropout)
        self.encoder = Encoder(config.enc_layers, *args)
        self.decoder = Decoder(config.dec_layers, *args)

    def input_tokens(self, batch: dict[str, torch.Tensor], latent: torch.Tensor) -> torch.Tensor:
        """[z, state history, cameras]."""
        state = self.state_tokens(batch["state"])
        return torch.cat([latent, state, self.vision_tokens(batch["images"])], dim=1)

    def forward(
        self, batch: dict[str, torch.Tensor], teacher_forcing: bool = False
    ) -> PolicyOutput:
        """Predict a normalised action chunk; ``teacher_forcing`` is ignored (no touch head)."""
        latent, mu, logvar = self.latent(batch)
        memory = self.encoder(self.input_tokens(batch, latent))
        queries = self.action_queries(memory.shape[0])
        return PolicyOutput(self.action_head(self.decoder(queries, memory)), None, mu, logvar)


class ACTTactile(ACT):
    """ACT w/T: touch frames become plain tokens next to the others (naive token fusion)."""

    name = "act-tactile"

    def __init__(self, spec: IOSpec, config: ModelConfig) -> None:
        super().__init__(spec, config)
        self.input_proj_tactile = nn.Linear(spec.tactile_dim, config.hidden_dim)
        self.tactile_pos_embed = nn.Embedding(spec.tactile_history, config.hidden_dim)

    def input_tokens(self, batch: dict[str, torch.Tensor], latent: torch.Tensor) -> torch.Tensor:
        """[z, state history, tactile history, cameras]."""
        tactile = self.input_proj_tactile(batch["tactile"]) + self.tactile_pos_embed.weight
        state = self.state_tokens(batch["state"])
        return torch.cat([latent, state, tactile, self.vision_tokens(batch["images"])], dim=1)


class ViTacFormer(_Policy):
    """ViTacFormer: cross-modal fusion, a future-touch head, and actions conditioned on it.

    Step 1 fuses [z, state, touch, cameras] with cross-attention both ways and decodes
    ``tactile_future`` frames of future touch. Step 2 appends those frames as tokens to the
    touch group, fuses again, and decodes the action chunk. With ``teacher_forcing`` the
    ground-truth future touch is fed to step 2 instead (first phase of the curriculum); the
    prediction is fed detached, so the touch head learns only from its own loss.
    """

    name = "vitacformer"

    def __init__(self, spec: IOSpec, config: ModelConfig) -> None:
        super().__init__(spec, config)
        dim = config.hidden_dim
        args = (dim, config.n_heads, config.ff_dim, config.dropout)
        self.input_proj_tactile = nn.Linear(spec.tactile_dim, dim)
        self.tactile_pos_embed = nn.Embedding(spec.tactile_history, dim)
        self.fusion_tactile = CrossModalEncoder(config.enc_layers, *args)
        self.tactile_query_embed = nn.Embedding(spec.tactile_future, dim)
        self.tactile_decoder = Decoder(config.dec_layers, *args)
        self.tactile_head = nn.Linear(dim, spec.tactile_dim)
        # Start as "touch stays as it is" and learn only departures from it.
        nn.init.zeros_(self.tactile_head.weight)
        nn.init.zeros_(self.tactile_head.bias)
        self.future_tactile_proj = nn.Linear(spec.tactile_dim, dim)
        self.future_tactile_pos_embed = nn.Embedding(spec.tactile_future, dim)
        self.fusion_action = CrossModalEncoder(config.enc_layers, *args)
        self.action_decoder = Decoder(config.dec_layers, *args)

    def forward(
        self, batch: dict[str, torch.Tensor], teacher_forcing: bool = False
    ) -> PolicyOutput:
        """Predict future touch, then the action chunk from it (both normalised)."""
        latent, mu, logvar = self.latent(batch)
        other = torch.cat([latent, self.state_tokens(batch["state"])], dim=1)
        touch = self.input_proj_tactile(batch["tactile"]) + self.tactile_pos_embed.weight
        vision = self.vision_tokens(batch["images"])
        memory = self.fusion_tactile(
            torch.cat([other, touch, vision], 1), other.shape[1], touch.shape[1]
        )
        queries = self.tactile_query_embed.weight.expand(memory.shape[0], -1, -1)
        # The head predicts the change from the last observed frame (as the official model's
        # tactile features carry deltas): holding the current touch is then the easy default.
        future = batch["tactile"][:, -1:] + self.tactile_head(self.tactile_decoder(queries, memory))
        fed = batch["future_tactile"] if teacher_forcing else future.detach()
        future_tokens = self.future_tactile_proj(fed) + self.future_tactile_pos_embed.weight
        touch = torch.cat([touch, future_tokens], dim=1)
        memory = self.fusion_action(
            torch.cat([other, touch, vision], 1), other.shape[1], touch.shape[1]
        )
        actions = self.action_head(
            self.action_decoder(self.action_queries(memory.shape[0]), memory)
        )
        return PolicyOutput(actions, future, mu, logvar)


_CLASSES: dict[str, type[_Policy]] = {
    "vitacformer": ViTacFormer,
    "act": ACT,
    "act-tactile": ACTTactile,
}


def build_policy(policy: str, spec: IOSpec, config: ModelConfig) -> _Policy:
    """A freshly initialised policy on the CPU (move it with ``.to(device)``)."""
    if policy not in _CLASSES:
        raise ValueError(f"unknown policy {policy!r}; choose one of {', '.join(POLICIES)}")
    if policy != "act" and not spec.uses_touch:
        raise ValueError(f"{policy} needs tactile input but the I/O spec has tactile_dim = 0")
    if policy == "vitacformer" and spec.tactile_future < 1:
        raise ValueError(
            "vitacformer needs tactile_future >= 1 (frames of future touch to predict)"
        )
    return _CLASSES[policy](spec, config)
