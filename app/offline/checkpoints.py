"""Loading and saving policy checkpoints, safely.

Native format: a directory with ``model.safetensors`` and ``config.json`` (policy, model
hyper-parameters, I/O spec), plus ``normalization.json`` and ``provenance.json``.
Also recognised, read with ``torch.load(weights_only=True)`` only:

- ``vitacformer-v3``: the official ViTacFormer dict (``format_version`` 3, ``model`` with keys
  prefixed ``model.``, ``policy_config``, ``future_tactile_curriculum``, ``normalization``,
  ``epoch``, ``global_step``);
- ``vitacformer-legacy``: a raw ViTacFormer state dict;
- ``act-raw``: a raw ACT (or ACT w/T) state dict.

Dimensions come from the tensors' shapes; a config that disagrees with them is an error.
Sizes that shapes cannot show (attention heads, camera names and resolution) come from
the config or a ``config.json`` beside the file, otherwise they are listed in ``assumed``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from app.offline.errors import CheckpointError, CheckpointMismatchError, UnknownLayoutError
from app.offline.files import (
    TORCH_SUFFIXES,
    load_safetensors,
    load_torch_file,
    refuse_pickle,
)
from app.offline.hashing import sha256_file
from app.offline.layout import Architecture, infer_architecture, strip_prefix
from app.offline.models import ModelConfig, build_policy
from app.offline.normalization import (
    Normalization,
    load_dataset_stats_pickle,
    load_normalization_json,
)
from app.offline.spec import IOSpec

__all__ = ["LoadedCheckpoint", "load_checkpoint", "save_checkpoint", "sha256_file"]

NATIVE_FORMAT = "vitaceval.policy"
WEIGHTS, CONFIG, NORMALIZATION, PROVENANCE = (
    "model.safetensors",
    "config.json",
    "normalization.json",
    "provenance.json",
)
# Names the official policy_config uses for what we call by another name.
_CONFIG_ALIASES = {
    "num_queries": "chunk_size",
    "nheads": "n_heads",
    "dim_feedforward": "ff_dim",
    "hidden_dim": "hidden_dim",
    "enc_layers": "enc_layers",
    "dec_layers": "dec_layers",
    "latent_dim": "latent_dim",
    "state_dim": "state_dim",
    "action_dim": "action_dim",
    "chunk_size": "chunk_size",
    "n_heads": "n_heads",
    "ff_dim": "ff_dim",
    "tactile_dim": "tactile_dim",
    "tactile_history": "tactile_history",
    "tactile_future": "tactile_future",
    "future_tactile_frames": "tactile_future",
    "state_history": "state_history",
    "history_length": "state_history",
}


@dataclass
class LoadedCheckpoint:
    """A policy ready to run on the CPU (eval mode), with everything needed to evaluate it."""

    policy: str
    model: torch.nn.Module
    spec: IOSpec
    model_config: ModelConfig
    normalization: Normalization
    provenance: dict[str, Any]
    source_format: str
    path: Path
    sha256: str
    files: dict[str, str] = field(default_factory=dict)
    assumed: list[str] = field(default_factory=list)

    def metadata(self) -> dict[str, Any]:
        """What a registry stores about the checkpoint (JSON-ready)."""
        return {
            "policy": self.policy,
            "source_format": self.source_format,
            "path": str(self.path),
            "sha256": self.sha256,
            "files": self.files,
            "io_spec": self.spec.to_dict(),
            "model_config": self.model_config.to_dict(),
            "provenance": self.provenance,
            "assumed": self.assumed,
            "parameters": sum(p.numel() for p in self.model.parameters()),
        }


@dataclass
class _Raw:
    """A checkpoint read from disk, before the model is built."""

    source_format: str
    weights_path: Path
    state_dict: dict[str, torch.Tensor]
    claims: dict[str, Any]
    provenance: dict[str, Any]
    normalization: Normalization | None
    files: dict[str, str]


def load_checkpoint(path: str | Path) -> LoadedCheckpoint:
    """Read any recognised checkpoint, check it against its own metadata, and build the policy."""
    raw = _read(Path(path))
    arch = infer_architecture(raw.state_dict)
    if arch is None:
        raise UnknownLayoutError(_unknown_layout_message(raw))
    policy, spec, config, assumed = _reconcile(arch, raw.claims)
    model = build_policy(policy, spec, config)
    _load_weights(model, raw.state_dict)
    if raw.normalization is None:
        raise CheckpointError(
            f"no normalisation statistics for {raw.weights_path.name}: put normalization.json "
            "or dataset_stats.pkl beside it"
        )
    _check_normalization(raw.normalization, spec)
    return LoadedCheckpoint(
        policy=policy,
        model=model.eval(),
        spec=spec,
        model_config=config,
        normalization=raw.normalization,
        provenance=raw.provenance,
        source_format=raw.source_format,
        path=raw.weights_path,
        sha256=raw.files[raw.weights_path.name],
        files=raw.files,
        assumed=assumed,
    )


def save_checkpoint(
    out_dir: str | Path,
    *,
    policy: str,
    model: torch.nn.Module,
    spec: IOSpec,
    model_config: ModelConfig,
    normalization: Normalization,
    provenance: dict[str, Any],
) -> Path:
    """Write the native format (four files) into ``out_dir``; returns the directory."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(tensors, str(out / WEIGHTS), metadata={"format": NATIVE_FORMAT})
    config = {
        "format": NATIVE_FORMAT,
        "format_version": 1,
        "policy": policy,
        "model": model_config.to_dict(),
        "io": spec.to_dict(),
    }
    _write_json(out / CONFIG, config)
    _write_json(out / NORMALIZATION, normalization.to_dict())
    _write_json(out / PROVENANCE, provenance)
    return out


def _write_json(path: Path, data: Any) -> None:
    """Pretty JSON, written whole."""
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def _read(path: Path) -> _Raw:
    """Dispatch on what the path is: native directory/file, or a torch file."""
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    if path.is_dir():
        if (path / WEIGHTS).exists():
            return _read_native(path)
        candidates = sorted(p for p in path.iterdir() if p.suffix in TORCH_SUFFIXES)
        if len(candidates) != 1:
            raise UnknownLayoutError(
                f"{path} has no {WEIGHTS}, and {len(candidates)} .ckpt/.pth/.pt files; name one"
            )
        path = candidates[0]
    if path.name in (WEIGHTS, CONFIG):
        return _read_native(path.parent)
    if path.suffix == ".pkl":
        raise refuse_pickle(path)
    if path.suffix in TORCH_SUFFIXES:
        return _read_torch(path)
    raise UnknownLayoutError(
        f"{path.name}: not a checkpoint we recognise "
        f"(expected {WEIGHTS} + {CONFIG}, or .ckpt/.pth/.pt)"
    )


def _read_native(directory: Path) -> _Raw:
    """The native directory: weights, config, normalisation, provenance."""
    config_path = directory / CONFIG
    if not config_path.exists():
        raise CheckpointError(f"{directory} has {WEIGHTS} but no {CONFIG}")
    config = json.loads(config_path.read_text())
    files = {WEIGHTS: sha256_file(directory / WEIGHTS), CONFIG: sha256_file(config_path)}
    provenance = _read_json_if_exists(directory / PROVENANCE, files)
    return _Raw(
        source_format="native",
        weights_path=directory / WEIGHTS,
        state_dict=load_safetensors(directory / WEIGHTS),
        claims=_claims_from_native(config),
        provenance=provenance,
        normalization=_sidecar_normalization(directory, files),
        files=files,
    )


def _read_json_if_exists(path: Path, files: dict[str, str]) -> dict[str, Any]:
    """A JSON object from a file beside the checkpoint, or {} (hash recorded when present)."""
    if not path.exists():
        return {}
    files[path.name] = sha256_file(path)
    return json.loads(path.read_text())


def _claims_from_native(config: dict[str, Any]) -> dict[str, Any]:
    """What a native config.json says about the policy, model and I/O."""
    if config.get("format") != NATIVE_FORMAT:
        return _claims_from_policy_config(config)
    return {
        "policy": config.get("policy"),
        "model": dict(config.get("model", {})),
        "io": dict(config.get("io", {})),
    }


def _claims_from_policy_config(policy_config: Mapping[str, Any]) -> dict[str, Any]:
    """Translate an official-style ``policy_config`` into our claims."""
    model_fields = set(ModelConfig.__dataclass_fields__)
    claims: dict[str, Any] = {"policy": None, "model": {}, "io": {}}
    for key, value in policy_config.items():
        name = _CONFIG_ALIASES.get(key)
        if name:
            claims["model" if name in model_fields else "io"][name] = value
    if names := policy_config.get("camera_names"):
        claims["io"]["cameras"] = [{"name": n, "height": 0, "width": 0} for n in names]
    policy_class = str(policy_config.get("policy_class", "")).lower()
    if "vitac" in policy_class:
        claims["policy"] = "vitacformer"
    elif policy_class == "act":
        claims["policy"] = "act-tactile" if policy_config.get("use_tactile") else "act"
    return claims


def _read_torch(path: Path) -> _Raw:
    """A .ckpt/.pth/.pt file: the ViTacFormer v3 dict or a raw state dict."""
    obj = load_torch_file(path)
    files = {path.name: sha256_file(path)}
    sidecar = path.parent / CONFIG
    claims = _claims_from_native(json.loads(sidecar.read_text())) if sidecar.exists() else {}
    provenance = _read_json_if_exists(path.parent / PROVENANCE, files)
    if (
        isinstance(obj, Mapping)
        and isinstance(obj.get("model"), Mapping)
        and ("format_version" in obj or "policy_config" in obj)
    ):
        return _read_v3(path, obj, claims, provenance, files)
    if isinstance(obj, Mapping) and obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        state_dict = strip_prefix(obj, "model.")
        arch = infer_architecture(state_dict)
        policy = arch.policy if arch else None
        source = {"vitacformer": "vitacformer-legacy", None: "raw-state-dict"}.get(
            policy, "act-raw"
        )
        return _Raw(
            source,
            path,
            state_dict,
            claims,
            provenance,
            _sidecar_normalization(path.parent, files),
            files,
        )
    keys = list(obj)[:8] if isinstance(obj, Mapping) else type(obj).__name__
    raise UnknownLayoutError(f"{path.name}: not a state dict nor a ViTacFormer v3 dict ({keys})")


def _read_v3(
    path: Path,
    obj: Mapping[str, Any],
    claims: dict[str, Any],
    provenance: dict[str, Any],
    files: dict[str, str],
) -> _Raw:
    """The official ViTacFormer dict: weights, policy_config, curriculum, normalisation files."""
    version = obj.get("format_version")
    if version != 3:
        raise UnknownLayoutError(f"{path.name}: format_version {version!r}; only 3 is known")
    merged = _claims_from_policy_config(obj.get("policy_config") or {})
    for section in ("model", "io"):
        merged[section].update(claims.get(section, {}))
    merged["policy"] = claims.get("policy") or merged["policy"]
    curriculum = dict(obj.get("future_tactile_curriculum") or {})
    provenance = {
        "epoch": obj.get("epoch"),
        "step": obj.get("global_step"),
        "curriculum": curriculum,
        **provenance,
    }
    normalization = _sidecar_normalization(path.parent, files, obj.get("normalization") or {})
    state_dict = strip_prefix(obj["model"], "model.")
    return _Raw("vitacformer-v3", path, state_dict, merged, provenance, normalization, files)


def _sidecar_normalization(
    directory: Path, files: dict[str, str], recorded: Mapping[str, Any] | None = None
) -> Normalization | None:
    """normalization.json, else dataset_stats.pkl (restricted unpickler, sha256 checked).

    ``normalize.pkl`` is hashed when present but never opened.
    """
    recorded_hashes = _recorded_hashes(recorded or {})
    if (directory / "normalize.pkl").exists():
        files["normalize.pkl"] = sha256_file(directory / "normalize.pkl")
    if (directory / NORMALIZATION).exists():
        files[NORMALIZATION] = sha256_file(directory / NORMALIZATION)
        return load_normalization_json(directory / NORMALIZATION)
    stats_path = directory / recorded_hashes.get("__stats_file__", "dataset_stats.pkl")
    if not stats_path.exists():
        return None
    files[stats_path.name] = sha256_file(stats_path)
    expected = recorded_hashes.get(stats_path.name)
    if expected and expected != files[stats_path.name]:
        raise CheckpointMismatchError(
            f"checkpoint is not what its metadata claims: {stats_path.name} has sha256 "
            f"{files[stats_path.name][:12]}…, the checkpoint recorded {expected[:12]}…"
        )
    return load_dataset_stats_pickle(stats_path)


def _recorded_hashes(recorded: Mapping[str, Any]) -> dict[str, str]:
    """File name -> sha256 from the v3 ``normalization`` entry, whatever its nesting."""
    found: dict[str, str] = {}
    for key, value in recorded.items():
        if isinstance(value, Mapping):
            name = value.get("file") or value.get("path") or value.get("name")
            if name and value.get("sha256"):
                found[Path(str(name)).name] = str(value["sha256"])
            if name and "stats" in str(key):
                found["__stats_file__"] = Path(str(name)).name
        elif isinstance(value, str) and key.endswith("sha256"):
            stem = key[: -len("sha256")].rstrip("_")
            found[f"{stem}.pkl"] = value
    return found


def _reconcile(
    arch: Architecture, claims: dict[str, Any]
) -> tuple[str, IOSpec, ModelConfig, list[str]]:
    """Merge claims with what the tensors say; any disagreement is a mismatch error."""
    claimed_model, claimed_io = dict(claims.get("model", {})), dict(claims.get("io", {}))
    problems = [
        f"config says {name}={claimed[name]!r} but the weights have {found} ({arch.evidence[name]})"
        for section, claimed in (("model", claimed_model), ("io", claimed_io))
        for name, found in getattr(arch, section).items()
        if name in claimed and _differs(claimed[name], found)
    ]
    claimed_policy = claims.get("policy")
    if claimed_policy and claimed_policy != arch.policy:
        problems.insert(
            0, f"config says policy {claimed_policy!r} but the weights are {arch.policy!r}"
        )
    cameras, assumed = _cameras(claimed_io, arch.io["n_cameras"], problems)
    if problems:
        raise CheckpointMismatchError(
            "checkpoint is not what its metadata claims: " + "; ".join(problems)
        )
    if "n_heads" not in claimed_model:
        assumed.append("n_heads")
    config = ModelConfig.from_dict({**claimed_model, **arch.model})
    if config.hidden_dim % config.n_heads:
        raise CheckpointMismatchError(
            f"checkpoint is not what its metadata claims: {config.n_heads} heads do not divide "
            f"hidden_dim {config.hidden_dim}"
        )
    io = {
        **claimed_io,
        **{k: v for k, v in arch.io.items() if k != "n_cameras"},
        "cameras": cameras,
    }
    io.setdefault("joint_groups", {"all": list(range(arch.io["action_dim"]))})
    return arch.policy, IOSpec.from_dict(io), config, assumed


def _differs(claimed: Any, found: Any) -> bool:
    """Compare a claimed value with an inferred one (lists and tuples alike)."""
    if isinstance(found, list):
        return list(claimed) != found
    return claimed != found


def _cameras(
    claimed_io: dict[str, Any], count: int, problems: list[str]
) -> tuple[list[dict], list[str]]:
    """Camera entries: claimed ones (their number checked), else placeholders to bind later."""
    claimed = claimed_io.get("cameras")
    if claimed:
        if len(claimed) != count:
            problems.append(
                f"config names {len(claimed)} cameras but the weights have {count} "
                "(camera_embed.weight)"
            )
        assumed = ["camera_resolution"] if any(not c.get("height") for c in claimed) else []
        return [dict(c) for c in claimed], assumed
    return [{"name": f"camera_{i}", "height": 0, "width": 0} for i in range(count)], [
        "camera_names",
        "camera_resolution",
    ]


def _load_weights(model: torch.nn.Module, state_dict: Mapping[str, torch.Tensor]) -> None:
    """Strict load; missing, unexpected or reshaped tensors are a mismatch error."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    reshaped = sorted(
        f"{k} {tuple(state_dict[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state_dict and state_dict[k].shape != v.shape
    )
    if missing or unexpected or reshaped:
        parts = [
            f"{label}: {', '.join(items[:4])}{' …' if len(items) > 4 else ''}"
            for label, items in (
                ("missing", missing),
                ("unexpected", unexpected),
                ("reshaped", reshaped),
            )
            if items
        ]
        raise CheckpointMismatchError(
            "checkpoint is not what its metadata claims: " + "; ".join(parts)
        )
    model.load_state_dict(state_dict, strict=True)


def _check_normalization(normalization: Normalization, spec: IOSpec) -> None:
    """Every feature the policy reads or writes needs statistics of the right length."""
    needed = {"state": spec.state_dim, "action": spec.action_dim}
    if spec.uses_touch:
        needed["tactile"] = spec.tactile_dim
    for feature, dim in needed.items():
        stats = normalization.stats.get(feature)
        if stats is None:
            raise CheckpointError(f"normalisation statistics have no {feature!r} entry")
        if stats.mean.shape[0] != dim:
            raise CheckpointMismatchError(
                f"checkpoint is not what its metadata claims: {feature} statistics have "
                f"{stats.mean.shape[0]} values, the weights expect {dim}"
            )


def _unknown_layout_message(raw: _Raw) -> str:
    """Say what was found, so that a user can tell a foreign architecture from a broken file."""
    sample = ", ".join(sorted(raw.state_dict)[:5])
    return (
        f"{raw.weights_path.name} ({raw.source_format}): tensor names do not match the reference "
        f"ViTacFormer/ACT layout (first keys: {sample}); convert it to {WEIGHTS} + {CONFIG}"
    )
