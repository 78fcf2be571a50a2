"""``--device auto|cpu|cuda[:N]|mps`` on this side of the runner protocol.

The rule itself lives in ``app.envs.runner.devices`` (the runner resolves a lerobot policy's
device with it inside its environment); here its refusals become ``DeviceError``.
"""

from __future__ import annotations

from typing import Any

from app.envs.runner.devices import CHOICES, DeviceUnavailable, check_name, resolve
from app.offline.errors import DeviceError

__all__ = ["CHOICES", "check_device", "torch_device"]


def check_device(name: str) -> str:
    """``name`` when it is a device name (before anything starts), else DeviceError."""
    try:
        return check_name(name)
    except DeviceUnavailable as error:
        raise DeviceError(str(error)) from None


def torch_device(name: str) -> Any:
    """The ``torch.device`` to run vitaceval's own torch on, or DeviceError naming what this host has."""
    import torch

    try:
        return torch.device(resolve(name))
    except DeviceUnavailable as error:
        raise DeviceError(str(error)) from None
