"""Reading weight files without running code: safetensors, and torch files with weights_only.

Errors are classified for the user: a truncated file, a file that needs arbitrary
unpickling (refused, with how to convert it), or a file we cannot read at all.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file

from app.offline.errors import (
    CheckpointError,
    TruncatedCheckpointError,
    UnknownLayoutError,
    UnsafeCheckpointError,
)
from app.offline.safetensors_header import read_header

TORCH_SUFFIXES = (".ckpt", ".pth", ".pt")
_ZIP_MAGIC = b"PK\x03\x04"
_CONVERT_HINT = (
    "convert it where it was made: load it there, then save the policy's state_dict with "
    "safetensors.torch.save_file(state_dict, 'model.safetensors') next to a config.json "
    "(or torch.save(state_dict) as a plain .pt), and the statistics as normalization.json"
)


def refuse_pickle(path: Path) -> UnsafeCheckpointError:
    """The error for a bare pickle offered as a checkpoint (never unpickled)."""
    if path.name == "normalize.pkl":
        return UnsafeCheckpointError(
            f"refused {path.name}: it is a pickled normalizer module and loading it would run "
            "code; it is never loaded, the normaliser is rebuilt from dataset_stats.pkl"
        )
    return UnsafeCheckpointError(
        f"refused {path.name}: a pickle needs arbitrary unpickling to load; {_CONVERT_HINT}"
    )


def load_safetensors(path: Path) -> dict[str, torch.Tensor]:
    """Tensors of a safetensors file, after checking that its header and data are complete."""
    read_header(path)  # complete, or refused as truncated
    try:
        return load_file(str(path), device="cpu")
    except Exception as error:  # safetensors raises its own SafetensorError
        raise CheckpointError(f"cannot read {path.name}: {error}") from error


def load_torch_file(path: Path) -> Any:
    """``torch.load(path, map_location="cpu", weights_only=True)`` with errors a user can act on."""
    with open(path, "rb") as handle:
        magic = handle.read(4)
    if magic == _ZIP_MAGIC and not zipfile.is_zipfile(path):
        raise TruncatedCheckpointError(f"{path.name} is truncated: its zip directory is missing")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        raise _classify_unpickling_error(path, str(error)) from None
    except (EOFError, RuntimeError) as error:
        message = str(error)
        if any(word in message for word in ("EOF", "corrupt", "central directory", "truncated")):
            raise TruncatedCheckpointError(
                f"{path.name} is truncated or corrupt: {_first_line(message)}"
            ) from None
        raise CheckpointError(f"cannot read {path.name}: {_first_line(message)}") from None


def _classify_unpickling_error(path: Path, message: str) -> CheckpointError:
    """An unsafe-payload error naming the refused global, or a truncation error."""
    found = re.search(r"GLOBAL ([\w.]+)", message) or re.search(r"global[: ]+([\w.]+)", message)
    if found or "Weights only load failed" in message:
        culprit = found.group(1) if found else "an unsupported object"
        workspace = (
            " (a dill/Diffusion Policy workspace)"
            if culprit.startswith(("dill", "hydra", "omegaconf", "diffusion_policy"))
            else ""
        )
        return UnsafeCheckpointError(
            f"refused {path.name}: loading it would run pickled code{workspace} via {culprit}; "
            f"{_CONVERT_HINT}"
        )
    if "truncated" in message or "EOF" in message:
        return TruncatedCheckpointError(f"{path.name} is truncated: {_first_line(message)}")
    return UnknownLayoutError(f"cannot read {path.name}: {_first_line(message)}")


def _first_line(message: str) -> str:
    """The first non-empty line of an error message, without terminal escapes."""
    cleaned = re.sub(r"\x1b\[[0-9;]*m", "", message)
    return next((line.strip() for line in cleaned.splitlines() if line.strip()), cleaned)
