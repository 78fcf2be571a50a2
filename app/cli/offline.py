"""Commands of the offline-evaluation area: ``train``, ``evaluate``, ``dataset synth`` and ``inspect``.

Imports of torch happen inside the command functions, so ``vitaceval --help`` stays light.
Every command prints ``error: <one line>`` on stderr and exits 1 when it refuses its input.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli._common import REFUSED, fail, write_json
from app.cli.official import DEVICE_OPTION, predict, summary


class PolicyName(StrEnum):
    """Policies ``train`` can build."""

    vitacformer = "vitacformer"
    act = "act"
    act_tactile = "act-tactile"


class CameraStorage(StrEnum):
    """How ``dataset synth --format lerobot`` stores cameras."""

    video = "video"
    image = "image"


class DatasetFormat(StrEnum):
    """Layouts ``dataset synth`` can write."""

    lerobot = "lerobot"
    act_hdf5 = "act-hdf5"


def parse_episodes(text: str | None) -> list[int] | None:
    """``"0,3,5-7"`` -> ``[0, 3, 5, 6, 7]``; None stays None."""
    if text is None:
        return None
    episodes: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        low, sep, high = part.partition("-")
        if not (low.isdigit() and (not sep or high.isdigit())):
            raise typer.BadParameter(f"{part!r} is not an episode number or range like 5-7")
        episodes.extend(range(int(low), int(high) + 1) if sep else [int(low)])
    if not episodes:
        raise typer.BadParameter("no episodes given")
    return episodes


def train(
    policy: Annotated[PolicyName, typer.Option(help="Policy to train.")],
    dataset: Annotated[Path, typer.Option(help="LeRobot v3 or ACT episode_N.hdf5 directory.")],
    steps: Annotated[int, typer.Option(min=1, help="Optimisation steps.")],
    out: Annotated[Path, typer.Option(help="Directory for the checkpoint.")],
    episodes: Annotated[
        str | None, typer.Option(help="Training episodes, e.g. 0-7,9 (default: all but a split).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed for the split, initialisation and batches.")] = 0,
    batch_size: Annotated[int, typer.Option(min=1)] = 32,
    chunk_size: Annotated[int, typer.Option(min=1, help="Actions per predicted chunk.")] = 10,
    lr: Annotated[float, typer.Option(help="AdamW learning rate.")] = 1e-3,
    teacher_forcing_fraction: Annotated[
        float, typer.Option(help="Share of steps fed ground-truth future touch.")
    ] = 0.75,
) -> None:
    """Train a reference policy and write a registry-ready checkpoint."""
    chosen = parse_episodes(episodes)
    from app.offline.errors import OfflineError
    from app.offline.train import TrainOptions, train_policy

    options = TrainOptions(
        policy=policy.value,
        steps=steps,
        seed=seed,
        episodes=chosen,
        batch_size=batch_size,
        chunk_size=chunk_size,
        lr=lr,
        teacher_forcing_fraction=teacher_forcing_fraction,
    )
    shown = {"last": -1}

    def progress(fraction: float) -> None:
        if int(fraction * 10) > max(shown["last"], 0):
            shown["last"] = int(fraction * 10)
            typer.echo(f"training {policy.value}: {fraction:.0%}")

    try:
        result = train_policy(dataset, out, options, progress)
    except (OfflineError, ValueError) as error:
        raise fail(error, code=REFUSED) from None
    prov = result.provenance
    switch = prov["curriculum"]["switch_step"]
    curriculum = f", curriculum switch at step {switch}" if switch is not None else ""
    trained, held = prov["training_episodes"], prov["held_out_episodes"]
    typer.echo(
        f"wrote {out} (step {prov['step']}{curriculum}, trained on {trained}, held out {held})"
    )


def evaluate(
    checkpoint: Annotated[Path, typer.Option(help="Checkpoint directory or file.")],
    dataset: Annotated[Path, typer.Option(help="Dataset directory.")],
    json_out: Annotated[
        str, typer.Option("--json", help="Where to write the report (- = stdout).")
    ],
    episodes: Annotated[
        str | None, typer.Option(help="Episodes, e.g. 8,9 (default: those not trained on).")
    ] = None,
    allow_training_episodes: Annotated[
        bool,
        typer.Option("--allow-training-episodes", help="Allow episodes the checkpoint trained on."),
    ] = False,
    batch_size: Annotated[int, typer.Option(min=1, help="Windows per forward pass.")] = 256,
    stride: Annotated[
        int | None,
        typer.Option(min=1, help="Official checkpoints: every N-th frame (default 10 on CPU; 1 = all)."),
    ] = None,
    device: Annotated[str, DEVICE_OPTION] = "auto",
) -> None:
    """Evaluate a checkpoint offline on held-out episodes, next to a trivial predictor.

    A lerobot policy folder runs in the lerobot worker environment (``vitaceval env create lerobot``).
    """
    chosen = parse_episodes(episodes)
    from app.offline.device import check_device
    from app.offline.errors import OfflineError
    from app.offline.evaluate import run_evaluation
    from app.offline.lerobot_checkpoint import is_lerobot_folder
    from app.offline.official.evaluate import evaluate_official

    try:
        check_device(device)
        if is_lerobot_folder(checkpoint):
            from app.offline.lerobot_eval import evaluate_lerobot

            report = evaluate_lerobot(checkpoint, dataset, chosen, allow_training_episodes, device=device)
            write_json(json_out, report)
            typer.echo(summary_line(report), err=json_out == "-")
            return
        official = evaluate_official(checkpoint, dataset, chosen, stride, batch_size, device)
        if official is not None:
            write_json(json_out, official)
            typer.echo(summary(official), err=json_out == "-")
            return
        report = run_evaluation(
            checkpoint, dataset, chosen, allow_training_episodes, batch_size=batch_size, device=device
        )
    except OfflineError as error:
        raise fail(error, code=REFUSED) from None
    write_json(json_out, report)
    typer.echo(summary_line(report), err=json_out == "-")


def summary_line(report: dict[str, Any]) -> str:
    """One line: model vs trivial on action and touch, latency against the budget."""
    model, trivial, latency = report["metrics"], report["trivial"], report["latency_ms"]
    parts = [f"action L1 {model['action_l1']:.3f} (trivial {trivial['action_l1']:.3f})"]
    if model["tactile_l1"] is not None:
        parts.append(
            f"tactile L1 {model['tactile_l1']:.3f} ± {model['tactile_l1_std']:.3f} "
            f"(trivial {trivial['tactile_l1']:.3f})"
        )
    parts.append(
        f"latency p50 {latency['p50']:.1f} ms, p95 {latency['p95']:.1f} ms "
        f"(budget {latency['budget_ms']:.0f} ms)"
    )
    count = len(report["episodes"])
    parts.append(f"{count} episode{'s' if count != 1 else ''}")
    return " · ".join(parts)


def synth(
    out: Annotated[Path, typer.Option(help="Directory to write.")],
    fmt: Annotated[DatasetFormat, typer.Option("--format", help="Layout.")] = DatasetFormat.lerobot,
    episodes: Annotated[int, typer.Option(min=1, help="Number of episodes.")] = 12,
    seed: Annotated[int, typer.Option(help="Seed of the random scenes.")] = 0,
    frames: Annotated[int, typer.Option(min=8, help="Frames per episode.")] = 64,
    cameras: Annotated[
        CameraStorage,
        typer.Option(help="LeRobot cameras as AV1 videos (lerobot's default) or PNG images."),
    ] = CameraStorage.video,
) -> None:
    """Write a small synthetic visuo-tactile dataset (touch depends on contact)."""
    from app.offline.synth import synthesize

    try:
        synthesize(
            out, fmt=fmt.value, episodes=episodes, seed=seed, frames=frames, cameras=cameras.value
        )
    except (OSError, ValueError) as error:
        raise fail(error, code=REFUSED) from None
    stored = f", cameras as {cameras.value}s" if fmt is DatasetFormat.lerobot else ""
    typer.echo(f"wrote {episodes} episodes ({fmt.value}{stored}) to {out}")


def inspect(
    directory: Annotated[Path, typer.Argument(help="LeRobot v3 or ACT episode_N.hdf5 directory.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the description as JSON.")] = False,
) -> None:
    """Describe a dataset: format, episodes, features and their storage, decoders, statistics."""
    from app.offline.errors import OfflineError
    from app.offline.inspection import format_inspection, inspect_dataset

    try:
        report = inspect_dataset(directory)
    except OfflineError as error:
        raise fail(error, code=REFUSED) from None
    if as_json:
        write_json("-", report)
    else:
        typer.echo(format_inspection(report))


def register(cli: typer.Typer) -> None:
    """Add this area's commands to the root command line."""
    cli.command("train")(train)
    cli.command("evaluate")(evaluate)
    cli.command("predict")(predict)
    datasets = typer.Typer(help="Datasets for offline evaluation.", no_args_is_help=True)
    datasets.command("synth")(synth)
    datasets.command("inspect")(inspect)
    cli.add_typer(datasets, name="dataset")
