"""Throughput of offline evaluation against bare batched forward passes of the same model.

    PYTHONPATH=. python bench/offline_eval.py [--episodes 40] [--frames 64] [--threads 1]

Writes a synthetic dataset and a briefly trained ViTacFormer into a temporary directory,
then times, alternately: ``run_evaluation`` end to end (checkpoint and data loading,
hashing, batching, metrics for model and trivial predictor, latency sampling, traces),
and the model's forward passes alone over the very same windows, batched the same way and
gathered beforehand. Prints episodes/s of each and their ratio (target: at least 0.8), from
the best of the repeats (on a shared machine, other load only ever slows a run down), and
the ratio of CPU time as well, which other load barely moves.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch

from app.offline.checkpoints import load_checkpoint
from app.offline.datasets import open_dataset
from app.offline.evaluate import INPUTS, run_evaluation
from app.offline.synth import synthesize
from app.offline.train import TrainOptions, train_policy
from app.offline.windows import FrameTable, window_batch


def bare_forward_seconds(
    checkpoint: Path, dataset: Path, episodes: list[int], batch: int
) -> tuple[float, float]:
    """Wall and CPU seconds of forward passes only, over pre-gathered batches of every window."""
    loaded = load_checkpoint(checkpoint)
    spec = loaded.spec
    data = open_dataset(dataset).load(episodes, spec.camera_names, tactile=True)
    table = FrameTable.build(data, loaded.normalization, spec.camera_names, tactile=True)
    batches = [
        {
            k: v
            for k, v in window_batch(
                table, torch.arange(lo, min(lo + batch, len(table))), spec
            ).items()
            if k in INPUTS
        }
        for lo in range(0, len(table), batch)
    ]
    with torch.inference_mode():
        loaded.model(batches[0])  # warm-up, as the evaluation's own first batch is not
        began, cpu = time.perf_counter(), time.process_time()
        for inputs in batches:
            loaded.model(inputs)
        return time.perf_counter() - began, time.process_time() - cpu


def main() -> None:
    """Build the inputs, time both ways, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--train-steps", type=int, default=20)
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default: torch's)"
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        dataset = synthesize(Path(tmp) / "data", episodes=args.episodes, frames=args.frames)
        checkpoint = Path(tmp) / "ck"
        train_policy(dataset, checkpoint, TrainOptions("vitacformer", steps=args.train_steps))
        episodes = open_dataset(dataset).record.episodes
        evaluation, bare = [], []
        for _ in range(args.repeats):
            began, cpu = time.perf_counter(), time.process_time()
            report = run_evaluation(
                checkpoint,
                dataset,
                episodes,
                allow_training_episodes=True,
                batch_size=args.batch_size,
            )
            evaluation.append((time.perf_counter() - began, time.process_time() - cpu))
            bare.append(bare_forward_seconds(checkpoint, dataset, episodes, args.batch_size))
    n = len(episodes)
    (eval_wall, eval_cpu), (bare_wall, bare_cpu) = (
        (min(t[0] for t in runs), min(t[1] for t in runs)) for runs in (evaluation, bare)
    )
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, "
        f"{n} episodes x {args.frames} frames = {report['throughput']['windows']} windows, "
        f"batch {args.batch_size}, best of {args.repeats}"
    )
    print(f"run_evaluation:        {n / eval_wall:8.2f} episodes/s")
    print(f"bare forward passes:   {n / bare_wall:8.2f} episodes/s")
    print(f"ratio (wall clock):    {bare_wall / eval_wall:8.2f} (target >= 0.80)")
    print(f"ratio (CPU time):      {bare_cpu / eval_cpu:8.2f}")
    seconds, latency = report["throughput"]["seconds"], report["latency_ms"]
    print(
        f"last evaluation: checkpoint and selection {seconds['prepare']:.2f} s, "
        f"reading+windows {seconds['windows']:.2f} s, total {seconds['total']:.2f} s; "
        f"latency p50 {latency['p50']:.1f} ms, p95 {latency['p95']:.1f} ms"
    )


if __name__ == "__main__":
    main()
