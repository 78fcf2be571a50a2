"""Recognising official checkpoints, their statistics and hashes, and saying what is wrong."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest
import torch

from app.offline.checkpoints import load_checkpoint
from app.offline.errors import CheckpointError, CheckpointMismatchError, UnknownLayoutError
from app.offline.official import synth
from app.offline.official.evaluate import open_official
from app.offline.official.models import OfficialConfig, OfficialPolicy

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "official"
SMALL = {"hidden_dim": 16, "ff_dim": 32, "enc_layers": 1, "dec_layers": 2, "n_heads": 2}
MARKER = "unpickled.marker"


class Payload:
    """Unpickling this creates a marker file: proof that a pickle was run."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):  # noqa: ANN204
        return (Path.touch, (self.path,))


@pytest.mark.parametrize(
    ("name", "config"),
    [
        ("vitacformer_tactile_real_keys", OfficialConfig("vitacformer", tactile=True)),
        ("vitacformer_notactile_real_keys", OfficialConfig("vitacformer")),
        ("act_real_keys", OfficialConfig("act", action_dim=14, state_input_dim=14)),
    ],
)
def test_real_size_trees_have_the_official_keys_and_shapes(name: str, config: OfficialConfig) -> None:
    with torch.device("meta"):
        ours = OfficialPolicy(config).state_dict()
    official = json.loads((FIXTURES / f"{name}.json").read_text())
    assert {k: list(v.shape) for k, v in ours.items()} == official
    assert len(official) == {"act_real_keys": 344, "vitacformer_notactile_real_keys": 344}.get(name, 397)


def _small_state(tactile: bool = True, family: str = "vitacformer") -> dict[str, torch.Tensor]:
    """Seeded weights of a small official model."""
    dims = {"action_dim": 14, "state_input_dim": 14} if family == "act" else {}
    shapes = {
        k: tuple(v.shape)
        for k, v in OfficialPolicy(OfficialConfig(family, tactile=tactile, **SMALL, **dims)).state_dict().items()
    }
    return synth.seeded_state(shapes, 0)


def test_v3_with_tactile_and_v2_without_are_recognised_with_their_sizes(tmp_path: Path) -> None:
    v3 = open_official(synth.save_vitacformer(tmp_path / "a", _small_state(), {"nheads": 2}))
    v2 = open_official(synth.save_vitacformer(tmp_path / "b", _small_state(False), {"nheads": 2}, version=2))
    assert (v3.format, v3.config.tactile, v3.config.hidden_dim, v3.config.dec_layers) == ("vitacformer-v3", True, 16, 2)
    assert (v2.format, v2.config.tactile) == ("vitacformer-v2", False)
    assert {"dataset_stats.pkl", "normalize.pkl"} <= set(v3.files)
    assert v3.assumed == ["camera_names (the official four)"]


def test_normalize_pkl_is_hashed_never_unpickled(tmp_path: Path) -> None:
    path = synth.save_vitacformer(tmp_path, _small_state(), {"nheads": 2})
    (tmp_path / "normalize.pkl").write_bytes(pickle.dumps(Payload(tmp_path / MARKER)))
    with pytest.raises(CheckpointMismatchError, match="normalize.pkl is not the file this checkpoint was trained with"):
        open_official(path)
    checkpoint = torch.load(path, weights_only=True)
    checkpoint["normalization"]["normalizer"]["sha256"] = synth._sha(tmp_path / "normalize.pkl")
    torch.save(checkpoint, path)
    assert open_official(path).format == "vitacformer-v3"
    assert not (tmp_path / MARKER).exists()


def test_stats_that_differ_from_the_recorded_hash_are_refused(tmp_path: Path) -> None:
    path = synth.save_vitacformer(tmp_path, _small_state(), {"nheads": 2})
    (tmp_path / "dataset_stats.pkl").write_bytes(pickle.dumps(synth.vitacformer_stats(seed=5)))
    with pytest.raises(CheckpointMismatchError, match="dataset_stats.pkl is not the file"):
        open_official(path)


def test_v3_without_its_normalization_entry_or_an_unknown_version_is_refused(tmp_path: Path) -> None:
    path = synth.save_vitacformer(tmp_path, _small_state(), {"nheads": 2})
    checkpoint = torch.load(path, weights_only=True)
    del checkpoint["normalization"]
    torch.save(checkpoint, path)
    with pytest.raises(CheckpointError, match="format_version 3 checkpoint has no 'normalization'"):
        open_official(path)
    checkpoint["format_version"] = 4
    torch.save(checkpoint, path)
    with pytest.raises(UnknownLayoutError, match="format_version 4: vitaceval reads versions 2, 3"):
        open_official(path)


def test_official_stats_keys_are_parsed_and_missing_ones_named(tmp_path: Path) -> None:
    path = synth.save_vitacformer(tmp_path, _small_state(), {"nheads": 2}, version=2)
    ckpt = open_official(path)
    assert ckpt.stats.summary()["/state/right_arm/joint_angle"] == 7
    assert ckpt.stats.summary()["/observe/tactile/total_force"] == 120
    stats = synth.vitacformer_stats()
    del stats["/action/neck/joint_angle/rel"]
    (tmp_path / "dataset_stats.pkl").write_bytes(pickle.dumps(stats))
    from app.offline.official.inference import check_stats

    with pytest.raises(CheckpointMismatchError, match="/action/neck/joint_angle/rel missing"):
        check_stats(open_official(path))


def test_act_raw_state_dict_is_named_act_and_reads_its_stats(tmp_path: Path) -> None:
    ckpt = open_official(synth.save_act(tmp_path, _small_state(family="act")))
    assert ckpt.format == "act" and ckpt.config.family == "act"
    assert ckpt.stats.summary() == {"qpos_mean": 14, "qpos_std": 14, "action_mean": 14, "action_std": 14}
    assert "n_heads (8, the official value)" in ckpt.assumed


def test_the_native_loader_names_official_files_and_suggests_no_converter(tmp_path: Path) -> None:
    path = synth.save_act(tmp_path / "act", _small_state(family="act"))
    with pytest.raises(UnknownLayoutError, match="is an official act checkpoint"):
        load_checkpoint(path)
    torch.save({"encoder.weight": torch.zeros(2, 2)}, tmp_path / "foreign.pt")
    with pytest.raises(UnknownLayoutError, match="no converter") as error:
        load_checkpoint(tmp_path / "foreign.pt")
    assert "convert it" not in str(error.value)


def test_weights_that_do_not_fit_the_official_tree_are_named(tmp_path: Path) -> None:
    state = _small_state()
    state["transformer.encoder.layers.0.linear1.bias"] = torch.zeros(5)
    with pytest.raises(CheckpointMismatchError, match="reshaped: model.transformer.encoder.layers.0.linear1.bias"):
        open_official(synth.save_vitacformer(tmp_path, state, {"nheads": 2}))


def test_a_policy_config_that_disagrees_with_the_weights_is_refused(tmp_path: Path) -> None:
    path = synth.save_vitacformer(tmp_path, _small_state(tactile=False), {"nheads": 2, "use_tactile": True})
    with pytest.raises(CheckpointMismatchError, match="use_tactile=True but the weights have False"):
        open_official(path)
