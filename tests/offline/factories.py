"""Factories for offline-evaluation tests: small specs, statistics and batches."""

from __future__ import annotations

import numpy as np
import torch

from app.offline.models import ModelConfig
from app.offline.normalization import FeatureStats, Normalization
from app.offline.spec import CameraSpec, IOSpec

# Heads of 8 values: torch on CPU is pathologically slow for heads of 4 values.
TINY = ModelConfig(
    hidden_dim=32, n_heads=4, ff_dim=32, latent_dim=4, backbone_channels=(4, 8, 8, 8)
)


def tiny_spec(**changes: object) -> IOSpec:
    """A small I/O spec, unlike the synthetic data's, so nothing hides behind coincidences."""
    values: dict[str, object] = dict(
        state_dim=3,
        state_history=2,
        action_dim=5,
        chunk_size=4,
        cameras=(CameraSpec("left", 16, 24), CameraSpec("right", 16, 24)),
        tactile_dim=6,
        tactile_history=2,
        tactile_future=3,
        joint_groups={"arm": [0, 1, 2], "hand": [3, 4]},
    )
    values.update(changes)
    return IOSpec(**values)  # type: ignore[arg-type]


def stats_for(spec: IOSpec) -> Normalization:
    """Made-up statistics of the right sizes."""
    rng = np.random.default_rng(0)
    dims = {"state": spec.state_dim, "action": spec.action_dim, "tactile": spec.tactile_dim}
    return Normalization(
        {
            name: FeatureStats(
                rng.normal(size=d).astype(np.float32),
                rng.uniform(0.5, 2.0, size=d).astype(np.float32),
            )
            for name, d in dims.items()
            if d
        }
    )


def random_batch(spec: IOSpec, size: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    """Normalised model inputs of the right shapes."""
    g = torch.Generator().manual_seed(seed)
    camera = spec.cameras[0]
    batch = {
        "state": torch.randn(size, spec.state_history, spec.state_dim, generator=g),
        "images": torch.randint(
            0, 256, (size, len(spec.cameras), camera.height, camera.width, 3), generator=g
        ).to(torch.uint8),
    }
    if spec.uses_touch:
        batch["tactile"] = torch.randn(size, spec.tactile_history, spec.tactile_dim, generator=g)
    if spec.tactile_future:
        batch["future_tactile"] = torch.randn(
            size, spec.tactile_future, spec.tactile_dim, generator=g
        )
    return batch
