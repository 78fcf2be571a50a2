"""Which torch device a run uses: ``auto``, ``cpu``, ``cuda``, ``cuda:N`` or ``mps``.

One rule for both sides: the runner resolves the device a ``load`` asks for inside its worker
environment (its torch), and vitaceval's own torch worker resolves it the same way. ``auto``
takes CUDA where there is a device, else Apple's MPS, else the CPU. A device the machine lacks
is refused, naming the machine and what it has; nothing falls back silently.
Imports the standard library only at module level (torch inside ``resolve``).
"""

from __future__ import annotations

import re
import socket

CHOICES = "auto, cpu, cuda, cuda:N, mps"
_NAME = re.compile(r"auto|cpu|mps|cuda(:\d{1,3})?")


class DeviceUnavailable(RuntimeError):
    """A device name that is none of CHOICES, or a device this machine lacks."""


def check_name(name: str) -> str:
    """``name`` when it is one of CHOICES, else DeviceUnavailable saying what is allowed."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise DeviceUnavailable(f"device {name!r} is none of {CHOICES}")
    return name


def resolve(name: str) -> str:
    """The device to run on (``cuda:0``, ``cpu``…), or DeviceUnavailable naming what this host has."""
    import torch

    check_name(name)
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    mps = bool(getattr(torch.backends, "mps", None) and torch.backends.mps.is_available())
    if name == "auto":
        return "cuda:0" if count else ("mps" if mps else "cpu")
    if name == "cpu":
        return name
    host = socket.gethostname()
    if name == "mps":
        if not mps:
            raise DeviceUnavailable(f"device 'mps' was asked for, but {host} has no MPS (Apple GPU) "
                                    "backend; use cpu, or auto to take a GPU only where there is one")
        return name
    index = int(name.partition(":")[2] or 0)
    if index < count:
        return f"cuda:{index}"
    if count:
        have = ", ".join(f"cuda:{i}" for i in range(count))
        raise DeviceUnavailable(f"device {name!r} was asked for, but {host} has {count} CUDA "
                                f"device{'s' if count > 1 else ''} ({have})")
    build = (f"its torch {torch.__version__} is a CPU build" if torch.version.cuda is None
             else f"torch {torch.__version__} is built for CUDA {torch.version.cuda} but finds no GPU")
    raise DeviceUnavailable(f"device {name!r} was asked for, but {host} has no CUDA device ({build}); "
                            "use cpu, or auto to take a GPU only where there is one")


def describe() -> dict:
    """What this machine offers: CUDA devices by name, MPS, and the torch build."""
    import torch

    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    return {"host": socket.gethostname(), "cpu": True,
            "cuda": [torch.cuda.get_device_name(i) for i in range(count)],
            "mps": bool(getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()),
            "torch": torch.__version__, "torch_cuda": torch.version.cuda, "auto": resolve("auto")}
