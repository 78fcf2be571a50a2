"""Camera frames as LeRobot stores them: ``image`` (PNG/JPEG bytes) and ``video`` (mp4).

``image`` features are a ``struct<bytes, path>`` column of the data parquet, one encoded
picture per frame, decoded with Pillow. ``video`` features are mp4 files (AV1 by default,
also h264 and others) under ``videos/<key>/chunk-XXX/file-XXX.mp4``, several episodes one
after the other in a file, decoded with PyAV (its wheels bundle FFmpeg with dav1d).

A video frame is found by time: the frame shown at ``from_timestamp + timestamp`` seconds
(the episode's start in its file plus the frame's own timestamp) is the decoded frame
nearest to that time, accepted when it lies within ``1/fps - 0.1 ms`` of it, as lerobot
does. Decoding starts at the key frame before the episode and goes forward once; each frame
is converted straight into its row of the output array, so memory holds the output and
one frame, whatever the length of the episode or the file.
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from app.offline.errors import DatasetError

IMAGE_MODES = {1: "L", 3: "RGB", 4: "RGBA"}
VIDEO_CODEC = "libsvtav1"  # what lerobot writes; h264 ("libx264") is the other common choice
VIDEO_OPTIONS = {"g": "2", "crf": "30", "preset": "12"}  # lerobot's defaults: a key frame every 2
CODEC_NAMES = {"libsvtav1": "av1", "libx264": "h264", "libaom-av1": "av1"}


def decoders() -> dict[str, str]:
    """The libraries that decode cameras here, with their versions."""
    import av
    import PIL

    return {
        "image": f"Pillow {PIL.__version__}",
        "video": f"PyAV {av.__version__} (FFmpeg {av.ffmpeg_version_info})",
    }


def decode_images(
    values: Any, shape: list[int], key: str, rows: np.ndarray | None = None
) -> np.ndarray:
    """Rows of a ``struct<bytes, path>`` column -> (rows, H, W, C) uint8, decoded with Pillow.

    The column's encoded bytes are read in place, one picture at a time: nothing is copied
    but the decoded pixels.
    """
    import pyarrow as pa

    chunks = values.chunks if isinstance(values, pa.ChunkedArray) else [values]
    if (
        not chunks
        or not pa.types.is_struct(chunks[0].type)
        or chunks[0].type.get_field_index("bytes") < 0
    ):
        kind = chunks[0].type if chunks else "empty"
        raise DatasetError(
            f"{key} is declared as image but its column is {kind}, not struct<bytes, path>"
        )
    blobs = [chunk.flatten()[chunks[0].type.get_field_index("bytes")] for chunk in chunks]
    starts = np.cumsum([0, *(len(c) for c in chunks)])
    wanted = np.arange(starts[-1]) if rows is None else np.asarray(rows)
    out = np.empty((len(wanted), *shape), np.uint8)
    for at, row in enumerate(wanted):
        chunk = int(np.searchsorted(starts, row, side="right")) - 1
        data = blobs[chunk][int(row - starts[chunk])].as_buffer()
        if data is None:
            raise DatasetError(
                f"{key}: frame {row} has no embedded image bytes (only a path); "
                "re-save the dataset with its images embedded in the parquet files"
            )
        out[at] = decode_image(data, shape, key)
    return out


def decode_image(data: Any, shape: list[int], key: str) -> np.ndarray:
    """One encoded picture -> (H, W, C) uint8; its size is checked before decoding."""
    from PIL import Image, UnidentifiedImageError

    height, width, channels = shape
    try:
        with Image.open(io.BytesIO(memoryview(data))) as image:
            if image.size != (width, height):
                raise DatasetError(
                    f"{key}: an image is {image.size[0]}x{image.size[1]}, "
                    f"meta/info.json declares {width}x{height}"
                )
            pixels = np.asarray(image.convert(IMAGE_MODES[channels]))
    except (UnidentifiedImageError, OSError) as error:
        raise DatasetError(f"{key}: an image cannot be decoded: {error}") from None
    return pixels.reshape(height, width, channels)


def encode_image(pixels: np.ndarray) -> bytes:
    """(H, W, C) uint8 -> PNG bytes (lossless, what lerobot writes)."""
    from PIL import Image

    frame = pixels[..., 0] if pixels.shape[-1] == 1 else pixels
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(frame)).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def decode_video(path: Path, times: np.ndarray, fps: float, out: np.ndarray, key: str) -> None:
    """Fill ``out[i]`` with the frame shown at ``times[i]`` seconds (ascending) of ``path``."""
    import av

    tolerance = 1.0 / fps - 1e-4
    try:
        with av.open(str(path)) as container:
            stream = _video_stream(container, path, out.shape[1:3])
            stream.thread_type = "AUTO"
            start = int(np.floor(times[0] / stream.time_base)) - 1
            container.seek(max(start, 0), backward=True, any_frame=False, stream=stream)
            done = _match_frames(container.decode(stream), times, tolerance, out)
    except av.FFmpegError as error:
        raise DatasetError(f"{key}: {path.name} cannot be decoded: {error}") from None
    if done < len(times):
        raise DatasetError(
            f"{key}: {path} has no frame within {tolerance * 1000:.1f} ms of "
            f"{times[done]:.4f} s (the video ends or skips there)"
        )


def _video_stream(container: Any, path: Path, size: tuple[int, ...]) -> Any:
    """The file's video stream, checked against the declared height and width."""
    if not container.streams.video:
        raise DatasetError(f"{path} has no video stream")
    stream = container.streams.video[0]
    context = stream.codec_context
    if (context.height, context.width) != tuple(size):
        raise DatasetError(
            f"{path} is {context.width}x{context.height}, meta/info.json declares {size[1]}x{size[0]}"
        )
    return stream


def _match_frames(
    frames: Iterable[Any], times: np.ndarray, tolerance: float, out: np.ndarray
) -> int:
    """Write the nearest decoded frame for each wanted time; returns how many rows were filled."""
    wanted, previous = 0, None
    for frame in frames:
        if frame.time is None:
            continue
        current = (frame, float(frame.time))
        while wanted < len(times) and current[1] >= times[wanted] - 1e-9:
            best = current
            if previous is not None and abs(previous[1] - times[wanted]) < abs(
                current[1] - times[wanted]
            ):
                best = previous
            if abs(best[1] - times[wanted]) >= tolerance:
                return wanted
            out[wanted] = best[0].to_ndarray(format="rgb24")
            wanted += 1
        if wanted == len(times):
            return wanted
        previous = current
    # The file ended: its last frame may still be the one shown at the remaining times.
    while (
        previous is not None
        and wanted < len(times)
        and abs(previous[1] - times[wanted]) < tolerance
    ):
        out[wanted] = previous[0].to_ndarray(format="rgb24")
        wanted += 1
    return wanted


def encode_video(
    path: Path, frames: Iterable[np.ndarray], fps: int, codec: str = VIDEO_CODEC
) -> None:
    """Encode (H, W, 3) uint8 frames into an mp4 at ``fps``, yuv420p, lerobot's settings."""
    import av

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration otherwise
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = None
        for pixels in frames:
            if stream is None:
                options = VIDEO_OPTIONS if codec == "libsvtav1" else {"g": "2", "crf": "23"}
                stream = container.add_stream(codec, rate=fps, options=options)
                stream.height, stream.width = pixels.shape[:2]
                stream.pix_fmt = "yuv420p"
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(pixels), format="rgb24")
            container.mux(stream.encode(frame))
        if stream is not None:
            container.mux(stream.encode())


def probe_video(path: Path) -> dict[str, Any]:
    """Codec, size, frame count and duration of an mp4, without decoding it."""
    import av

    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            context = stream.codec_context
            seconds = float(stream.duration * stream.time_base) if stream.duration else None
            return {
                "codec": context.codec.canonical_name,
                "decoder": context.codec.name,
                "pix_fmt": context.pix_fmt,
                "height": context.height,
                "width": context.width,
                "frames": stream.frames,
                "seconds": seconds,
            }
    except (av.FFmpegError, IndexError) as error:
        raise DatasetError(f"{path} is not a readable video: {error}") from None
