"""Run the OFFICIAL ViTacFormer / ACT code once on small official-layout checkpoints and
record what it outputs, so that tests can check vitaceval's ``predict`` against it.

Not part of vitaceval and not run by tests. It imports the official code from the source
tree given on the command line (nothing of it is copied here) and needs that code's own
dependencies (torchvision, opencv, h5py, zarr, transforms3d, IPython) in the interpreter that
runs it; see tests/offline/fixtures/official/README.md. One family per run (the two
repositories both name their packages ``detr``, ``policy`` and ``utils``):

    python scripts/official_fixture.py vitacformer --source /tmp/official-src/vitacformer \
        --out tests/offline/fixtures/official
    python scripts/official_fixture.py act --source /tmp/official-src/act \
        --out tests/offline/fixtures/official
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.offline.official import synth  # noqa: E402  (the writers of inputs; not under test)

SMALL = {"hidden_dim": 32, "dim_feedforward": 64, "enc_layers": 2, "dec_layers": 3, "nheads": 4}
SEED = 7
VITAC_FRAMES = (2, 17)
ACT_FRAMES = (0, 5)
ACT_CAMERAS = ["top", "angle"]


def _shapes(module: torch.nn.Module) -> dict[str, list[int]]:
    """Key -> shape of a module's state dict."""
    return {k: list(v.shape) for k, v in module.state_dict().items()}


def _official_vitacformer(source: Path, use_tactile: bool, sizes: dict):
    """The official ACTPolicy (ViTacFormer) at the given sizes, without pretrained weights."""
    import detr.models.backbone as backbone  # from the official tree

    backbone.is_main_process = lambda: False  # no ImageNet download
    from policy import ACTPolicy

    cameras = list(synth.CAMERA_PREPROCESS)
    config = {
        "num_queries": 100,
        "kl_weight": 10,
        "lr": 1e-4,
        "lr_backbone": 1e-5,
        "backbone": "resnet18",
        "camera_names": cameras,
        "use_tactile": use_tactile,
        **sizes,
    }
    return ACTPolicy(config).eval(), config


def _pipeline_outputs(episode: Path, frame: int, stats: dict, use_tactile: bool) -> dict:
    """The official test pipeline + postprocess for one frame, batch of one."""
    torch.cuda.get_device_properties = lambda _i: SimpleNamespace(total_memory=0)  # config probes a GPU
    if use_tactile:
        from dataset.data_tactile import test_pipeline
    else:
        from dataset.data import test_pipeline
    from dataset.ha_pipelinev2_dataset import HaPipelineV2DatasetD020
    from dataset.pipelines_v2.compose import Compose

    results = Compose(test_pipeline)(
        {"data_path": str(episode), "start_ts": frame, "norm_stats": stats, "max_episode_len": 10**6}
    )
    results.pop("file_handle").close()
    batch = {k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v) for k, v in results.items()}
    batch = {
        k: (v if (isinstance(v, torch.Tensor) and v.ndim == 4) else v[None])
        for k, v in batch.items()
        if isinstance(v, torch.Tensor)
    }
    return HaPipelineV2DatasetD020.postprocess(None, batch, "cpu", use_tactile)


def _official_normalizer(stats: dict):
    """The official LinearNormalizer built by the official get_normalizer."""
    from dataset.ha_base_dataset import HaBaseV2Dataset

    return HaBaseV2Dataset.get_normalizer(SimpleNamespace(normalize_keys=list(stats), norm_stats=stats))


def _vitac_predict(policy, data: dict, normalizer, use_tactile: bool) -> tuple[torch.Tensor, torch.Tensor | None, dict]:
    """The steps of the official inference.py, calling the official functions in its order."""
    from utils import (
        apply_joint_mask,
        denormalize_action,
        denormalize_tactile_next,
        normalize_obs_lowdim,
        normalize_tactile,
    )

    hand_mask = [0, 1, 1, 1, 0, 1, 1, 1, 0, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1]
    qpos = normalize_obs_lowdim(data["lowdim"], normalizer)
    qpos = apply_joint_mask(apply_joint_mask(qpos, hand_mask, start_index=7), hand_mask, start_index=35)
    qpos = qpos.view(qpos.shape[0], -1)
    tactile = None
    if use_tactile:
        tactile = normalize_tactile(data["tactile"], normalizer)
        tactile = tactile.view(tactile.shape[0], -1)
    with torch.inference_mode():
        a_hat, _, _, tactile_hat = policy.model(qpos, data["image"], None, tactile, use_gt_tactile=False)
        via_policy = policy(qpos, data["image"], tactile=tactile)
    assert torch.equal(a_hat, via_policy)
    actions = denormalize_action(a_hat, normalizer) + data["lowdim"][:, -1, :].unsqueeze(1)
    tac = None if tactile_hat is None else denormalize_tactile_next(tactile_hat, normalizer)
    inputs = {
        "state": qpos[0],
        "tactile": None if tactile is None else tactile[0],
        "image_mean": data["image"].mean((0, 3, 4))[0],
    }
    return actions, tac, inputs


def vitacformer(source: Path, out: Path) -> None:
    """Tactile on (format 3) and off (format 2): checkpoint key lists, inputs, expected outputs."""
    sys.path[:0] = [str(source), str(source / "detr")]
    episode = synth.write_vitacformer_episode(out / "vitacformer_data" / "episode_0.hdf5", frames=20, seed=SEED)
    stats = synth.vitacformer_stats(SEED)
    (out / "vitacformer_stats.pkl").write_bytes(pickle.dumps(stats))
    normalizer = _official_normalizer(stats)
    for name, use_tactile in (("vitacformer_tactile", True), ("vitacformer_notactile", False)):
        policy, config = _official_vitacformer(source, use_tactile, SMALL)
        shapes = _shapes(policy)
        policy.load_state_dict(synth.seeded_state(shapes, SEED), strict=True)
        expected = {"policy_config": config, "seed": SEED, "frames": {}}
        for frame in VITAC_FRAMES:
            actions, tac, inputs = _vitac_predict(
                policy, _pipeline_outputs(episode, frame, stats, use_tactile), normalizer, use_tactile
            )
            expected["frames"][str(frame)] = {
                "actions": actions[0].tolist(),
                "tactile": None if tac is None else tac[0].tolist(),
                "inputs": {k: None if v is None else v.tolist() for k, v in inputs.items()},
            }
        _write(out / f"{name}.json", {"shapes": shapes, **expected})
        real, _ = _official_vitacformer(
            source,
            use_tactile,
            {"hidden_dim": 512, "dim_feedforward": 3200, "enc_layers": 4, "dec_layers": 7, "nheads": 8},
        )
        _write(out / f"{name}_real_keys.json", _shapes(real))


def act(source: Path, out: Path) -> None:
    """The original ACT: key lists, inputs, expected outputs for two frames of one episode."""
    sys.path[:0] = [str(source), str(source / "detr")]
    sys.argv = [
        sys.argv[0],
        "--ckpt_dir",
        "x",
        "--policy_class",
        "ACT",
        "--task_name",
        "x",
        "--seed",
        "0",
        "--num_epochs",
        "1",
    ]
    import detr.models.backbone as backbone

    backbone.is_main_process = lambda: False
    torch.nn.Module.cuda = lambda self, device=None: self  # the ACT builder moves the model to a GPU
    from policy import ACTPolicy

    def build(sizes: dict):
        return ACTPolicy(
            {
                "num_queries": 100,
                "kl_weight": 10,
                "lr": 1e-4,
                "lr_backbone": 1e-5,
                "backbone": "resnet18",
                "camera_names": ACT_CAMERAS,
                **sizes,
            }
        ).eval()

    policy = build(SMALL)
    shapes = _shapes(policy)
    policy.load_state_dict(synth.seeded_state(shapes, SEED), strict=True)
    run = out / "act_run"
    synth.save_act(run, synth.seeded_state(shapes, SEED))
    (run / "policy_best.ckpt").unlink()  # tests rebuild the weights from the seed
    stats = pickle.loads((run / "dataset_stats.pkl").read_bytes())
    episode = synth.write_act_episode(
        out / "act_data" / "episode_0.hdf5", cameras=tuple(ACT_CAMERAS), frames=12, seed=SEED, tactile=True
    )
    import h5py

    expected = {"policy_config": {**SMALL, "camera_names": ACT_CAMERAS}, "seed": SEED, "frames": {}}
    with h5py.File(episode, "r") as file:
        for frame in ACT_FRAMES:
            qpos = (file["/observations/qpos"][frame] - stats["qpos_mean"]) / stats["qpos_std"]  # eval_bc's pre_process
            qpos = torch.from_numpy(qpos).float().unsqueeze(0)
            images = np.stack([np.transpose(file[f"/observations/images/{c}"][frame], (2, 0, 1)) for c in ACT_CAMERAS])
            image = torch.from_numpy(images / 255.0).float().unsqueeze(0)  # eval_bc's get_image
            with torch.inference_mode():
                raw = policy(qpos, image).squeeze(0).numpy()
            actions = raw * stats["action_std"] + stats["action_mean"]  # eval_bc's post_process
            expected["frames"][str(frame)] = {"actions": actions.tolist(), "tactile": None}
    _write(out / "act.json", {"shapes": shapes, **expected})
    _write(
        out / "act_real_keys.json",
        _shapes(build({"hidden_dim": 512, "dim_feedforward": 3200, "enc_layers": 4, "dec_layers": 7, "nheads": 8})),
    )


def _write(path: Path, data: dict) -> None:
    """Compact JSON."""
    path.write_text(json.dumps(data, separators=(",", ":")) + "\n")


def main() -> None:
    """Parse the command line and write one family's fixtures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("family", choices=("vitacformer", "act"))
    parser.add_argument("--source", type=Path, required=True, help="checkout of the official repository")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    {"vitacformer": vitacformer, "act": act}[args.family](args.source.resolve(), args.out)


if __name__ == "__main__":
    main()
