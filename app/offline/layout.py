"""Recognising a policy and its dimensions from the names and shapes of its tensors.

Each dimension is read from one tensor; the tensor's name is kept as evidence, so that a
config that disagrees with the weights can be reported as exactly that.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

# (field, tensor name, axis): where each dimension can be read off the weights.
_DIMENSIONS = [
    ("model", "hidden_dim", "query_embed.weight", 1),
    ("model", "latent_dim", "latent_out_proj.weight", 1),
    ("model", "ff_dim", "style_encoder.encoder.layers.0.ff.1.weight", 0),
    ("io", "chunk_size", "query_embed.weight", 0),
    ("io", "action_dim", "action_head.weight", 0),
    ("io", "state_dim", "input_proj_robot_state.weight", 1),
    ("io", "state_history", "state_pos_embed.weight", 0),
    ("io", "n_cameras", "camera_embed.weight", 0),
    ("io", "tactile_dim", "input_proj_tactile.weight", 1),
    ("io", "tactile_history", "tactile_pos_embed.weight", 0),
    ("io", "tactile_future", "tactile_query_embed.weight", 0),
]
_LAYER_STACKS = {
    "vitacformer": {"enc_layers": "fusion_tactile", "dec_layers": "action_decoder"},
    "act": {"enc_layers": "encoder", "dec_layers": "decoder"},
    "act-tactile": {"enc_layers": "encoder", "dec_layers": "decoder"},
}
_REQUIRED = ("query_embed.weight", "action_head.weight", "input_proj_robot_state.weight")


@dataclass
class Architecture:
    """What the tensors say: the policy, its dimensions, and which tensor each came from."""

    policy: str
    model: dict[str, Any] = field(default_factory=dict)
    io: dict[str, int] = field(default_factory=dict)
    evidence: dict[str, str] = field(default_factory=dict)


def detect_policy(keys: set[str]) -> str | None:
    """``vitacformer``, ``act-tactile`` or ``act`` from the tensor names; None if none fits."""
    if not all(key in keys for key in _REQUIRED):
        return None
    if "tactile_head.weight" in keys and "fusion_tactile.norm.weight" in keys:
        return "vitacformer"
    if "input_proj_tactile.weight" in keys:
        return "act-tactile"
    return "act"


def strip_prefix(state_dict: Mapping[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """Remove a prefix (``model.``) that every key carries; keys without it are kept as they are."""
    if state_dict and all(key.startswith(prefix) for key in state_dict):
        return {key[len(prefix) :]: value for key, value in state_dict.items()}
    return dict(state_dict)


def _count_layers(keys: set[str], stack: str) -> int:
    """Number of ``<stack>.layers.<i>.`` blocks among the keys."""
    pattern = re.compile(rf"^{re.escape(stack)}\.layers\.(\d+)\.")
    indices = {int(m.group(1)) for key in keys if (m := pattern.match(key))}
    return max(indices) + 1 if indices else 0


def _backbone_channels(state_dict: Mapping[str, torch.Tensor]) -> list[int]:
    """Output channels of the stem and of each residual stage."""
    channels = [int(state_dict["backbone.stem.0.weight"].shape[0])]
    stage = 0
    while (key := f"backbone.stages.{stage}.conv1.weight") in state_dict:
        channels.append(int(state_dict[key].shape[0]))
        stage += 1
    return channels


def infer_architecture(state_dict: Mapping[str, torch.Tensor]) -> Architecture | None:
    """Policy and dimensions of a state dict with our reference layout; None if not ours."""
    keys = set(state_dict)
    policy = detect_policy(keys)
    if policy is None or "backbone.stem.0.weight" not in keys:
        return None
    found = Architecture(policy=policy)
    for section, name, key, axis in _DIMENSIONS:
        if key in state_dict:
            getattr(found, section)[name] = int(state_dict[key].shape[axis])
            found.evidence[name] = f"{key} {tuple(state_dict[key].shape)}"
    for name, stack in _LAYER_STACKS[policy].items():
        found.model[name] = _count_layers(keys, stack)
        found.evidence[name] = f"{stack}.layers.* ({found.model[name]} blocks)"
    found.model["cvae_layers"] = _count_layers(keys, "style_encoder.encoder")
    found.evidence["cvae_layers"] = f"style_encoder.encoder.layers.* ({found.model['cvae_layers']})"
    found.model["backbone_channels"] = _backbone_channels(state_dict)
    found.evidence["backbone_channels"] = "backbone.stem.0.weight, backbone.stages.*.conv1.weight"
    return found
