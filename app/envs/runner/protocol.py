"""The runner protocol, version 2: JSON lines over the runner's stdin and stdout.

The host writes one request per line, ``{"id": N, "op": NAME, ...}``; the runner answers
each with one line, ``{"id": N, "ok": true, ...}`` or ``{"id": N, "ok": false, "error":
TEXT, "error_type": NAME}``. Logs go to stderr, never stdout. Operations:

    hello                                  -> protocol, runner, python, packages
    devices                                -> host, cuda [names], mps, torch, torch_cuda, auto
    load   checkpoint, device, seed        -> policy (what lerobot's config declares, and the
           device: auto|cpu|cuda[:N]|mps      device it runs on), ms; a device the machine lacks:
                                              ok false, error_type DeviceUnavailable
    reset                                  -> (start of an episode: the policy's queues empty)
    step   observation {key: array}, task  -> actions (chunk, action_dim) raw units, ms
           predict: false                  -> (the frame only joins the observation history)
    exit                                   -> (the runner ends)

Arrays travel as ``{"__array__": {"dtype", "shape", "b64"}}`` (raw C-order bytes, base64),
so a float32 arrives bit for bit. Version 2 added ``devices`` and ``load``'s ``auto`` (version 1
loaded on the CPU unless told otherwise). This module imports the standard library only: the
host (vitaceval) and the runner (inside a worker environment) both import it.
"""

from __future__ import annotations

import base64
import json
from typing import IO, Any

PROTOCOL = 2
ARRAY = "__array__"


class ProtocolError(RuntimeError):
    """A line that is not a protocol message, or a reply that does not match its request."""


def encode_array(array: Any) -> dict[str, Any]:
    """A numpy array as a JSON object (dtype, shape, base64 of its C-order bytes)."""
    import numpy as np

    data = np.ascontiguousarray(array)
    return {ARRAY: {"dtype": data.dtype.str, "shape": list(data.shape),
                    "b64": base64.b64encode(data.tobytes()).decode("ascii")}}


def decode_array(value: dict[str, Any]) -> Any:
    """Inverse of ``encode_array``."""
    import numpy as np

    spec = value[ARRAY]
    raw = base64.b64decode(spec["b64"])
    return np.frombuffer(raw, dtype=np.dtype(spec["dtype"])).reshape(spec["shape"]).copy()


def _default(value: Any) -> Any:
    """JSON for arrays (numpy, or anything with ``__array__``) and numpy scalars."""
    if hasattr(value, "__array__") and hasattr(value, "shape"):
        return encode_array(value)
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"cannot send a {type(value).__name__} over the runner protocol")


def _decode(value: Any) -> Any:
    """Arrays back from their JSON objects, anywhere in a message."""
    if isinstance(value, dict):
        if ARRAY in value and len(value) == 1:
            return decode_array(value)
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    return value


def write_message(stream: IO[str], message: dict[str, Any]) -> None:
    """One message as one line, flushed."""
    stream.write(json.dumps(message, default=_default, allow_nan=False) + "\n")
    stream.flush()


def read_message(stream: IO[str]) -> dict[str, Any] | None:
    """The next message, or None at the end of the stream."""
    line = stream.readline()
    if not line:
        return None
    try:
        message = json.loads(line)
    except ValueError as error:
        raise ProtocolError(f"not a protocol line: {line[:200]!r} ({error})") from None
    if not isinstance(message, dict):
        raise ProtocolError(f"not a protocol message: {line[:200]!r}")
    return _decode(message)
