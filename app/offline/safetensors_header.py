"""A safetensors file's header, read without torch (the registry's inspection runs in the web's
worker, the native loader in the torch worker: both check weights the same way)."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

from app.offline.errors import TruncatedCheckpointError


def read_header(path: Path) -> dict[str, Any]:
    """{tensor name: {dtype, shape, data_offsets}} of a safetensors file, checked to be complete.

    The 8-byte header length, the JSON header, and every tensor's end offset against the
    file's size; anything short or unparsable is a TruncatedCheckpointError naming the file.
    ``__metadata__`` is left out.
    """
    size = path.stat().st_size
    with open(path, "rb") as handle:
        prefix = handle.read(8)
        if len(prefix) < 8:
            raise TruncatedCheckpointError(f"{path.name} is truncated: {size} bytes, no header")
        (header_size,) = struct.unpack("<Q", prefix)
        if 8 + header_size > size:
            raise TruncatedCheckpointError(
                f"{path.name} is truncated: header claims {header_size} bytes, file has {size}")
        try:
            header = json.loads(handle.read(header_size))
        except ValueError as error:
            raise TruncatedCheckpointError(f"{path.name} has a corrupt header: {error}") from error
    if not isinstance(header, dict):
        raise TruncatedCheckpointError(f"{path.name} has a corrupt header: not a JSON object")
    header.pop("__metadata__", None)
    try:
        ends = [int(entry["data_offsets"][1]) for entry in header.values()]
    except (TypeError, KeyError, IndexError, ValueError):
        raise TruncatedCheckpointError(f"{path.name} has a corrupt header: a tensor without "
                                       "data_offsets") from None
    available = size - 8 - header_size
    if ends and max(ends) > available:
        raise TruncatedCheckpointError(
            f"{path.name} is truncated: its tensors need {max(ends)} bytes, the file has {available}")
    return header
