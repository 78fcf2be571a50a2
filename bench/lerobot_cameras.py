"""Memory and speed of reading LeRobot cameras: AV1 video (PyAV) and PNG images (Pillow).

    PYTHONPATH=. python bench/lerobot_cameras.py [--height 240] [--width 320] [--frames 300 1200]

Writes one long episode per length as a LeRobot v3 dataset, its camera as AV1 video and as
PNG images, then in a fresh process each: opens it, allocates the episode's frames and
touches them (the baseline), or opens it and loads the episode's camera with the reader.
Prints the peak resident memory above the baseline (what reading costs beyond the frames
themselves: it should not grow with the episode's length) and frames per second.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CHILD = r"""
import json, sys, time
from pathlib import Path
import numpy as np
from app.offline.datasets import open_dataset
path, frames, height, width, decode = sys.argv[1:]
source = open_dataset(path)
import av, PIL.Image  # loaded in the baseline too: their code is not what is measured
started = time.perf_counter()
if decode == "1":
    out = source.load([0], ["camera"], tactile=False)[0].images["camera"]
else:
    out = np.empty((int(frames), int(height), int(width), 3), np.uint8)
    out[:] = 1  # touch every page
seconds = time.perf_counter() - started
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over from the forking parent.
status = Path("/proc/self/status").read_text()
peak = int(next(l for l in status.splitlines() if l.startswith("VmHWM")).split()[1]) / 1024
print(json.dumps({"peak_mb": peak, "seconds": seconds}))
"""


@dataclass
class _Demo:
    """One long episode: only its camera matters here."""

    state: np.ndarray
    action: np.ndarray
    tactile: np.ndarray
    images: dict[str, np.ndarray]


def _pictures(frames: int, height: int, width: int) -> np.ndarray:
    """Moving bars and noise: something a codec has to work for."""
    rng = np.random.default_rng(0)
    images = np.full((frames, height, width, 3), 40, np.uint8)
    for t in range(frames):
        x = (t * 3) % (width - 20)
        images[t, :, x : x + 20] = (200, 60, 40)
        images[t, (t * 2) % height] = (40, 60, 220)
    images += rng.integers(0, 12, images.shape, dtype=np.uint8)
    return images


def _child(path: Path, frames: int, height: int, width: int, decode: bool) -> dict:
    """One measurement in a fresh interpreter."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    args = [str(path), str(frames), str(height), str(width), "1" if decode else "0"]
    result = subprocess.run(
        [sys.executable, "-c", CHILD, *args], capture_output=True, text=True, env=env, check=True
    )
    return json.loads(result.stdout)


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--frames", type=int, nargs="+", default=[300, 1200])
    args = parser.parse_args()
    from app.offline.lerobot_writer import write_lerobot

    with tempfile.TemporaryDirectory() as tmp:
        for frames in args.frames:
            zeros = np.zeros((frames, 2), np.float32)
            demo = _Demo(
                zeros, zeros, zeros, {"camera": _pictures(frames, args.height, args.width)}
            )
            names = {k: ["a", "b"] for k in ("observation.state", "action", "observation.tactile")}
            output_mb = frames * args.height * args.width * 3 / 2**20
            for kind in ("video", "image"):
                path = Path(tmp) / f"{kind}-{frames}"
                write_lerobot(path, [demo], fps=30, names=names, cameras=kind)
                base = _child(path, frames, args.height, args.width, decode=False)
                run = _child(path, frames, args.height, args.width, decode=True)
                print(
                    f"{kind:5} {frames:5} frames {args.height}x{args.width}: output {output_mb:4.0f} MB, "
                    f"peak {run['peak_mb']:5.0f} MB, baseline {base['peak_mb']:5.0f} MB, "
                    f"above it {run['peak_mb'] - base['peak_mb']:6.1f} MB, "
                    f"{frames / run['seconds']:5.0f} frames/s"
                )


if __name__ == "__main__":
    main()
