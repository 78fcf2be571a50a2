"""The runner: serves the protocol of ``protocol.py`` on stdin/stdout inside a worker environment.

Started as ``ENV/bin/python -I RUNNER_DIR`` (``-I``: no PYTHONPATH, no user site), so only this
folder and the environment's own packages are importable: nothing of vitaceval's web app.
lerobot and torch are imported by ``load``, so ``hello`` answers in any Python.
"""

from __future__ import annotations

import importlib.metadata
import platform
import sys
import traceback
from typing import Any

import devices
import protocol

RUNNER = "vitaceval-runner"
PACKAGES = ("lerobot", "torch", "torchvision", "numpy")
OPS = ("hello", "devices", "load", "reset", "step")


def _version(name: str) -> str | None:
    """An installed distribution's version, read from its metadata (nothing is imported)."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


class Runner:
    """One policy at a time; each request is answered by the method named like its op."""

    def __init__(self) -> None:
        self.policy: Any = None

    def hello(self, request: dict[str, Any]) -> dict[str, Any]:
        """Versions: of the protocol, this Python and the packages that matter."""
        web_app = sorted(name for name in sys.modules if name == "app" or name.startswith("app."))
        return {"protocol": protocol.PROTOCOL, "runner": RUNNER, "python": platform.python_version(),
                "executable": sys.executable, "packages": {p: _version(p) for p in PACKAGES},
                "web_app_modules": web_app}

    def devices(self, request: dict[str, Any]) -> dict[str, Any]:
        """The devices this machine's torch offers, and what ``auto`` takes."""
        return devices.describe()

    def load(self, request: dict[str, Any]) -> dict[str, Any]:
        """Load a lerobot pretrained-policy folder with lerobot's own factory, on the device asked
        for (``auto`` by default; one this machine lacks is refused before anything loads)."""
        device = devices.resolve(request.get("device") or "auto")
        import lerobot_policy

        self.policy = lerobot_policy.LoadedPolicy.load(request["checkpoint"], device=device,
                                                       seed=request.get("seed"))
        return {"policy": self.policy.describe(), "ms": self.policy.load_ms}

    def reset(self, request: dict[str, Any]) -> dict[str, Any]:
        """A new episode: the policy forgets its observation history."""
        self._loaded().reset()
        return {}

    def step(self, request: dict[str, Any]) -> dict[str, Any]:
        """One frame in, the action chunk predicted at that frame out (raw units).

        With ``predict: false`` the frame only enters the policy's observation history.
        """
        policy, task = self._loaded(), request.get("task") or ""
        if request.get("predict", True) is False:
            policy.observe(request["observation"], task)
            return {}
        actions, ms = policy.step(request["observation"], task)
        return {"actions": actions, "ms": ms}

    def _loaded(self) -> Any:
        if self.policy is None:
            raise RuntimeError("no policy loaded: send 'load' first")
        return self.policy


def serve(stdin: Any = None, stdout: Any = None) -> int:
    """Answer requests until ``exit`` or the end of stdin; returns the exit status."""
    stdin, stdout = stdin or sys.stdin, stdout or sys.stdout
    runner = Runner()
    while True:
        request = protocol.read_message(stdin)
        if request is None or request.get("op") == "exit":
            return 0
        reply: dict[str, Any] = {"id": request.get("id")}
        handler = getattr(runner, str(request.get("op")), None)
        if request.get("op") not in OPS or handler is None:
            reply.update(ok=False, error=f"unknown op {request.get('op')!r}", error_type="ProtocolError")
        else:
            try:
                reply.update(ok=True, **handler(request))
            except Exception as error:  # noqa: BLE001 - every failure is answered, the runner lives on
                traceback.print_exc(file=sys.stderr)
                reply.update(ok=False, error=f"{type(error).__name__}: {error}",
                             error_type=type(error).__name__)
        protocol.write_message(stdout, reply)


if __name__ == "__main__":
    # Anything a library prints must not corrupt the protocol: stdout is kept for replies only.
    replies, sys.stdout = sys.stdout, sys.stderr
    sys.exit(serve(sys.stdin, replies))
