"""``vitaceval predict`` and the official branch of ``vitaceval evaluate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli._common import REFUSED, fail, write_json

DEVICE_OPTION = typer.Option(help="auto (CUDA where there is a GPU, else MPS, else the CPU), cpu, cuda, "
                             "cuda:N or mps; a device this machine lacks is refused.")


def predict(
    checkpoint: Annotated[Path, typer.Option(help="Official ViTacFormer/ACT .ckpt file, or a lerobot policy folder.")],
    dataset: Annotated[Path, typer.Option(help="Dataset directory (or one episode file).")],
    episode: Annotated[int, typer.Option(min=0, help="Episode: ACT's episode_N, or the N-th ViTacFormer file.")],
    frame: Annotated[int, typer.Option(min=0, help="Frame of the observation.")],
    json_out: Annotated[str, typer.Option("--json", help="Where to write the prediction (- = stdout).")],
    seed: Annotated[int, typer.Option(help="lerobot policies: seed of the sampling noise (Diffusion Policy).")] = 0,
    device: Annotated[str, DEVICE_OPTION] = "auto",
) -> None:
    """The action chunk an official or lerobot checkpoint outputs for one observation (raw units)."""
    from app.offline.device import check_device
    from app.offline.errors import OfflineError
    from app.offline.lerobot_checkpoint import is_lerobot_folder
    from app.offline.official.evaluate import open_official
    from app.offline.official.evaluate import predict as run_predict

    try:
        check_device(device)
        if is_lerobot_folder(checkpoint):
            from app.offline.lerobot_eval import predict_lerobot

            result = predict_lerobot(checkpoint, dataset, episode, frame, seed=seed, device=device)
            write_json(json_out, result)
            typer.echo(f"lerobot {result['checkpoint']['policy']}: {len(result['actions'])} actions for "
                       f"episode {episode} frame {frame}", err=json_out == "-")
            return
        ckpt = open_official(checkpoint, device)
        if ckpt is None:
            raise OfflineError(
                f"{checkpoint.name} is not an official ViTacFormer (format_version 2/3) or ACT "
                "checkpoint; for vitaceval's own checkpoints use `vitaceval evaluate`"
            )
        result = run_predict(ckpt, dataset, episode, frame)
    except OfflineError as error:
        raise fail(error, code=REFUSED) from None
    write_json(json_out, result)
    typer.echo(
        f"{ckpt.format}: {len(result['actions'])} actions for episode {episode} frame {frame}", err=json_out == "-"
    )


def summary(report: dict[str, Any]) -> str:
    """One line for the terminal."""
    m, speed = report["metrics"], report["throughput"]
    return (
        f"{report['source_format']}: chunk L1 {m['action_l1_joint']:.4f} (hold still "
        f"{report['trivial']['action_l1_joint']:.4f}) · temporal ensembling L1 {m['temporal_ensemble_l1']:.4f} · "
        f"query frequency {report['query_frequency']} L1 {m['query_frequency_l1']:.4f} · "
        f"{speed['windows']} windows (stride {report['stride']}), {speed['windows_per_s']:.2f} windows/s"
    )
