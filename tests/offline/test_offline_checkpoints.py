"""Safe loading: native round trip, official layouts, refusals that never run a payload."""

from __future__ import annotations

import hashlib
import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from app.offline.checkpoints import load_checkpoint, save_checkpoint, sha256_file
from app.offline.errors import (
    CheckpointError,
    CheckpointMismatchError,
    TruncatedCheckpointError,
    UnknownLayoutError,
    UnsafeCheckpointError,
)
from app.offline.models import build_policy
from app.offline.normalization import load_dataset_stats_pickle
from app.offline.safe_pickle import safe_load_pickle
from tests.offline.factories import TINY, random_batch, stats_for, tiny_spec

MARKER = "payload-ran.txt"


class Payload:
    """Unpickling this creates a marker file: proof that pickled code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):  # noqa: ANN204 - pickle protocol
        return (open, (self.marker, "w"))


def _policy(name: str, seed: int = 0) -> tuple[torch.nn.Module, object]:
    """A freshly initialised tiny policy and its spec."""
    spec = (
        tiny_spec()
        if name != "act"
        else tiny_spec(tactile_dim=0, tactile_history=0, tactile_future=0)
    )
    if name == "act-tactile":
        spec = tiny_spec(tactile_future=0)
    torch.manual_seed(seed)
    return build_policy(name, spec, TINY).eval(), spec


def _same_outputs(a: torch.nn.Module, b: torch.nn.Module, spec: object) -> bool:
    """Both models give identical action chunks on the same inputs."""
    batch = random_batch(spec)
    with torch.inference_mode():
        return torch.equal(a(batch).actions, b(batch).actions)


def _stats_pickle(path: Path, spec: object, flat: bool = False) -> Path:
    """Write dataset_stats.pkl as the official code does (nested) or as ACT does (flat)."""
    norm = stats_for(spec)
    keys = {"state": "qpos", "action": "action", "tactile": "tactile"}
    if flat:
        data = {
            f"{keys[n]}_{k}": getattr(s, k) for n, s in norm.stats.items() for k in ("mean", "std")
        }
        data["example_qpos"] = np.zeros((2, 3))
    else:
        data = {
            keys[n]: {"mean": s.mean, "std": s.std, "min": s.mean - 1, "max": s.mean + 1}
            for n, s in norm.stats.items()
        }
    path.write_bytes(pickle.dumps(data, protocol=4))
    return path


@pytest.mark.parametrize("policy", ["vitacformer", "act", "act-tactile"])
def test_native_round_trip_restores_weights_spec_and_metadata(tmp_path: Path, policy: str) -> None:
    model, spec = _policy(policy)
    provenance = {"step": 7, "training_episodes": [0, 2]}
    save_checkpoint(
        tmp_path / "ck",
        policy=policy,
        model=model,
        spec=spec,
        model_config=TINY,
        normalization=stats_for(spec),
        provenance=provenance,
    )
    loaded = load_checkpoint(tmp_path / "ck")
    assert loaded.policy == policy and loaded.source_format == "native"
    assert loaded.spec == spec and loaded.model_config == TINY and loaded.assumed == []
    assert loaded.provenance == provenance
    np.testing.assert_array_equal(
        loaded.normalization.stats["action"].std, stats_for(spec).stats["action"].std
    )
    assert _same_outputs(model, loaded.model, spec)
    assert (
        loaded.sha256
        == hashlib.sha256((tmp_path / "ck/model.safetensors").read_bytes()).hexdigest()
    )
    assert load_checkpoint(tmp_path / "ck" / "model.safetensors").sha256 == loaded.sha256


def test_official_format_version_3_dict_is_recognised(tmp_path: Path) -> None:
    model, spec = _policy("vitacformer")
    stats = _stats_pickle(tmp_path / "dataset_stats.pkl", spec)
    (tmp_path / "normalize.pkl").write_bytes(pickle.dumps(Payload(tmp_path / MARKER)))
    checkpoint = {
        "format_version": 3,
        "model": {f"model.{k}": v for k, v in model.state_dict().items()},
        "optimizer": {"state": {}, "param_groups": [{"lr": 1e-4}]},
        "scheduler": {"last_epoch": 99},
        "epoch": 99,
        "global_step": 12345,
        "policy_config": {
            "policy_class": "ViTacFormer",
            "hidden_dim": 32,
            "num_queries": 4,
            "nheads": 4,
            "camera_names": ["left", "right"],
            "use_tactile": True,
        },
        "future_tactile_curriculum": {"mode": "hard_switch", "teacher_forcing_epochs": 75},
        "normalization": {
            "dataset_stats": {"file": "dataset_stats.pkl", "sha256": sha256_file(stats)},
            "normalize": {
                "file": "normalize.pkl",
                "sha256": sha256_file(tmp_path / "normalize.pkl"),
            },
        },
    }
    torch.save(checkpoint, tmp_path / "policy_last.ckpt")
    loaded = load_checkpoint(tmp_path / "policy_last.ckpt")
    assert (loaded.source_format, loaded.policy) == ("vitacformer-v3", "vitacformer")
    assert loaded.provenance["epoch"] == 99 and loaded.provenance["step"] == 12345
    assert loaded.provenance["curriculum"]["teacher_forcing_epochs"] == 75
    assert loaded.spec.camera_names == ["left", "right"] and loaded.spec.chunk_size == 4
    assert (loaded.spec.tactile_dim, loaded.spec.tactile_future) == (6, 3)
    assert "normalize.pkl" in loaded.files and not (tmp_path / MARKER).exists()
    assert _same_outputs(model, loaded.model, spec)
    # Also found when the directory is given instead of the file.
    assert load_checkpoint(tmp_path).source_format == "vitacformer-v3"


def test_v3_dict_with_stats_that_do_not_match_their_recorded_hash_is_refused(
    tmp_path: Path,
) -> None:
    model, spec = _policy("vitacformer")
    _stats_pickle(tmp_path / "dataset_stats.pkl", spec)
    checkpoint = {
        "format_version": 3,
        "model": model.state_dict(),
        "policy_config": {},
        "normalization": {"dataset_stats": {"file": "dataset_stats.pkl", "sha256": "0" * 64}},
    }
    torch.save(checkpoint, tmp_path / "policy.ckpt")
    with pytest.raises(CheckpointMismatchError, match="dataset_stats.pkl has sha256"):
        load_checkpoint(tmp_path / "policy.ckpt")


@pytest.mark.parametrize(
    ("policy", "source", "prefix", "flat"),
    [
        ("vitacformer", "vitacformer-legacy", "model.", False),
        ("act", "act-raw", "model.", True),
        ("act-tactile", "act-raw", "", True),
    ],
)
def test_raw_state_dicts_are_recognised_from_their_tensors(
    tmp_path: Path, policy: str, source: str, prefix: str, flat: bool
) -> None:
    model, spec = _policy(policy)
    torch.save(
        {prefix + k: v for k, v in model.state_dict().items()}, tmp_path / "policy_best.ckpt"
    )
    _stats_pickle(tmp_path / "dataset_stats.pkl", spec, flat=flat)
    loaded = load_checkpoint(tmp_path / "policy_best.ckpt")
    assert (loaded.policy, loaded.source_format) == (policy, source)
    # No config beside it: sizes come from the shapes; what shapes cannot show is listed.
    assert (loaded.spec.state_dim, loaded.spec.action_dim, loaded.spec.chunk_size) == (3, 5, 4)
    assert loaded.spec.state_history == 2 and len(loaded.spec.cameras) == 2
    assert {"n_heads", "camera_names"} <= set(loaded.assumed)
    assert _same_outputs(model, loaded.model, spec)


def test_the_payload_would_run_if_unpickled(tmp_path: Path) -> None:
    """Control for the refusal tests: the marker does appear when pickle runs the payload."""
    pickle.loads(pickle.dumps(Payload(tmp_path / MARKER)))
    assert (tmp_path / MARKER).exists()


def test_payload_in_a_torch_checkpoint_is_refused_and_never_runs(tmp_path: Path) -> None:
    model, _ = _policy("act")
    torch.save(
        {"model": model.state_dict(), "normalizer": Payload(tmp_path / MARKER)}, tmp_path / "x.pt"
    )
    with pytest.raises(UnsafeCheckpointError, match="convert it"):
        load_checkpoint(tmp_path / "x.pt")
    assert not (tmp_path / MARKER).exists()


def test_plain_pickle_workspace_is_refused_and_never_runs(tmp_path: Path) -> None:
    """A Diffusion Policy .ckpt is a (dill) pickle of a whole workspace."""
    workspace = {
        "cfg": {"name": "train_diffusion"},
        "state_dicts": {},
        "x": Payload(tmp_path / MARKER),
    }
    (tmp_path / "latest.ckpt").write_bytes(pickle.dumps(workspace))
    with pytest.raises(UnsafeCheckpointError, match="would run pickled code"):
        load_checkpoint(tmp_path / "latest.ckpt")
    assert not (tmp_path / MARKER).exists()


def test_dill_workspace_is_named_as_such(tmp_path: Path) -> None:
    # GLOBAL opcode naming a dill function, as dill writes them; dill need not be installed.
    (tmp_path / "epoch=0100.ckpt").write_bytes(b"\x80\x02cdill._dill\n_load_type\nq\x00.")
    with pytest.raises(UnsafeCheckpointError, match="dill/Diffusion Policy workspace"):
        load_checkpoint(tmp_path / "epoch=0100.ckpt")


def test_payload_in_dataset_stats_is_refused_and_never_runs(tmp_path: Path) -> None:
    model, _ = _policy("act")
    torch.save(model.state_dict(), tmp_path / "policy_best.ckpt")
    (tmp_path / "dataset_stats.pkl").write_bytes(
        pickle.dumps({"action": Payload(tmp_path / MARKER)})
    )
    with pytest.raises(
        UnsafeCheckpointError, match="dataset_stats.pkl: refused to unpickle io.open"
    ):
        load_checkpoint(tmp_path / "policy_best.ckpt")
    assert not (tmp_path / MARKER).exists()


def test_normalize_pkl_is_never_loaded(tmp_path: Path) -> None:
    (tmp_path / "normalize.pkl").write_bytes(pickle.dumps(Payload(tmp_path / MARKER)))
    with pytest.raises(UnsafeCheckpointError, match="rebuilt from dataset_stats.pkl"):
        load_checkpoint(tmp_path / "normalize.pkl")
    assert not (tmp_path / MARKER).exists()


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_restricted_unpickler_reads_numpy_stats(tmp_path: Path, protocol: int) -> None:
    data = {
        "qpos": {"mean": np.arange(3.0), "std": np.ones(3, np.float32)},
        "n": np.float64(2.5),
        "action": {"mean": np.zeros(5), "std": np.full(5, 2.0)},
        "names": ("a", "b"),
    }
    (tmp_path / "s.pkl").write_bytes(pickle.dumps(data, protocol=protocol))
    loaded = safe_load_pickle(tmp_path / "s.pkl")
    np.testing.assert_array_equal(loaded["qpos"]["mean"], np.arange(3.0))
    assert loaded["n"] == 2.5 and loaded["names"] == ("a", "b")
    stats = load_dataset_stats_pickle(tmp_path / "s.pkl")
    np.testing.assert_array_equal(stats.stats["action"].std, np.full(5, 2.0, np.float32))


def test_truncated_safetensors_is_reported(tmp_path: Path) -> None:
    model, spec = _policy("act")
    save_checkpoint(
        tmp_path,
        policy="act",
        model=model,
        spec=spec,
        model_config=TINY,
        normalization=stats_for(spec),
        provenance={},
    )
    weights = tmp_path / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(TruncatedCheckpointError, match="truncated"):
        load_checkpoint(tmp_path)


def test_a_truncated_lerobot_folder_is_refused_in_the_same_words_as_a_native_one(tmp_path: Path) -> None:
    import json

    from safetensors.numpy import save_file

    from app.offline.files import load_safetensors
    from app.offline.lerobot_checkpoint import inspect_lerobot

    folder = tmp_path / "lerobot"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"type": "act", "output_features": {
        "action": {"type": "ACTION", "shape": [4]}}}))
    save_file({"w": np.zeros(1000, np.float32)}, str(folder / "model.safetensors"))
    weights = folder / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-100])  # the header says 4000 bytes of tensors
    with pytest.raises(TruncatedCheckpointError) as lerobot:
        inspect_lerobot(folder)  # no torch: the registry's inspection
    with pytest.raises(TruncatedCheckpointError) as native:
        load_safetensors(weights)  # the torch worker's loader
    assert str(lerobot.value) == str(native.value) == (
        "model.safetensors is truncated: its tensors need 4000 bytes, the file has 3900")


@pytest.mark.parametrize("zip_format", [True, False])
def test_truncated_torch_file_is_reported(tmp_path: Path, zip_format: bool) -> None:
    model, _ = _policy("act")
    path = tmp_path / "policy.pth"
    torch.save(model.state_dict(), path, _use_new_zipfile_serialization=zip_format)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(TruncatedCheckpointError):
        load_checkpoint(path)


def test_truncated_stats_pickle_is_reported(tmp_path: Path) -> None:
    model, spec = _policy("act")
    torch.save(model.state_dict(), tmp_path / "policy.ckpt")
    stats = _stats_pickle(tmp_path / "dataset_stats.pkl", spec)
    stats.write_bytes(stats.read_bytes()[:40])
    with pytest.raises(TruncatedCheckpointError):
        load_checkpoint(tmp_path / "policy.ckpt")


def _native(tmp_path: Path, policy: str = "vitacformer") -> Path:
    model, spec = _policy(policy)
    return save_checkpoint(
        tmp_path / "ck",
        policy=policy,
        model=model,
        spec=spec,
        model_config=TINY,
        normalization=stats_for(spec),
        provenance={},
    )


def _edit_config(directory: Path, section: str, key: str, value: object) -> None:
    config = json.loads((directory / "config.json").read_text())
    config[section][key] = value
    (directory / "config.json").write_text(json.dumps(config))


@pytest.mark.parametrize(
    ("section", "key", "value", "evidence"),
    [
        ("io", "action_dim", 7, "action_head.weight"),
        ("io", "chunk_size", 100, "query_embed.weight"),
        ("model", "hidden_dim", 64, "query_embed.weight"),
        ("io", "tactile_future", 18, "tactile_query_embed"),
    ],
)
def test_config_that_contradicts_the_weights_is_a_mismatch(
    tmp_path: Path, section: str, key: str, value: object, evidence: str
) -> None:
    directory = _native(tmp_path)
    _edit_config(directory, section, key, value)
    with pytest.raises(CheckpointMismatchError, match="not what its metadata claims") as error:
        load_checkpoint(directory)
    assert f"{key}={value}" in str(error.value) and evidence in str(error.value)


def test_wrong_policy_or_camera_count_is_a_mismatch(tmp_path: Path) -> None:
    directory = _native(tmp_path)
    config = json.loads((directory / "config.json").read_text())
    config["policy"] = "act"
    config["io"]["cameras"] = config["io"]["cameras"][:1]
    (directory / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointMismatchError, match="policy 'act'.*1 cameras"):
        load_checkpoint(directory)


def test_unreadable_config_is_a_checkpoint_error(tmp_path: Path) -> None:
    directory = _native(tmp_path)
    (directory / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="config.json is not readable JSON"):
        load_checkpoint(directory)


def test_stats_of_the_wrong_size_are_a_mismatch(tmp_path: Path) -> None:
    directory = _native(tmp_path)
    norm = json.loads((directory / "normalization.json").read_text())
    norm["features"]["action"] = {"mean": [0.0] * 2, "std": [1.0] * 2}
    (directory / "normalization.json").write_text(json.dumps(norm))
    with pytest.raises(CheckpointMismatchError, match="action statistics have 2 values"):
        load_checkpoint(directory)


def test_unknown_layouts_are_reported(tmp_path: Path) -> None:
    torch.save({"encoder.weight": torch.zeros(2, 2)}, tmp_path / "foreign.pt")
    with pytest.raises(UnknownLayoutError, match="do not match the reference"):
        load_checkpoint(tmp_path / "foreign.pt")
    model, _ = _policy("act")
    torch.save(
        {"format_version": 2, "model": model.state_dict(), "policy_config": {}}, tmp_path / "v2.pt"
    )
    with pytest.raises(UnknownLayoutError, match="format_version 2"):
        load_checkpoint(tmp_path / "v2.pt")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(UnknownLayoutError):
        load_checkpoint(tmp_path / "notes.txt")


def test_sha256_file_matches_hashlib(tmp_path: Path) -> None:
    path = tmp_path / "blob"
    path.write_bytes(bytes(range(256)) * 5000)
    assert sha256_file(path) == hashlib.sha256(path.read_bytes()).hexdigest()


def test_copied_native_checkpoint_loads_from_anywhere(tmp_path: Path) -> None:
    directory = _native(tmp_path)
    moved = shutil.copytree(directory, tmp_path / "elsewhere")
    assert load_checkpoint(moved).files == load_checkpoint(directory).files
