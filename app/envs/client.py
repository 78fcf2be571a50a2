"""The host side of the runner protocol: start a runner in a worker environment, ask it things.

The runner is a child in this process's group, so whoever stops a job's process group (the
job backend on a timeout or a cancel) stops the runner with it.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import threading
from collections import deque
from pathlib import Path
from typing import Any

from app.envs.manage import runner_command
from app.envs.runner import protocol
from app.offline.errors import DeviceError, RunnerError

_STDERR_LINES = 40


class RunnerClient:
    """One runner process; ``request`` sends one op and returns its reply's fields."""

    def __init__(self, python: Path, *, env: dict[str, str] | None = None) -> None:
        # Offline: a policy is loaded from its folder, never fetched from a hub.
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", **(env or {})}
        self.proc = subprocess.Popen(runner_command(python), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env, bufsize=1)
        self._ids = itertools.count(1)
        self._stderr: deque[str] = deque(maxlen=_STDERR_LINES)
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        """Keep the runner's log lines (its stderr) for error messages."""
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._stderr.append(line.rstrip())

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        """Send ``op``; the reply without ``id``/``ok``, or a RunnerError saying what went wrong."""
        message_id = next(self._ids)
        assert self.proc.stdin is not None and self.proc.stdout is not None
        try:
            protocol.write_message(self.proc.stdin, {"id": message_id, "op": op, **fields})
            reply = protocol.read_message(self.proc.stdout)
        except (BrokenPipeError, protocol.ProtocolError) as error:
            raise self._died(op, error) from None
        if reply is None:
            raise self._died(op, None)
        if reply.get("id") != message_id:
            raise RunnerError(f"the runner answered message {reply.get('id')} to {op} #{message_id}")
        if not reply.pop("ok", False):
            if reply.get("error_type") == "DeviceUnavailable":  # the caller's choice, not a fault
                raise DeviceError(str(reply.get("error")).removeprefix("DeviceUnavailable: "))
            raise RunnerError(f"the runner refused {op}: {reply.get('error')}")
        reply.pop("id", None)
        return reply

    def _died(self, op: str, error: Exception | None) -> RunnerError:
        """The error for a runner that stopped answering."""
        code = self.proc.wait(timeout=30)
        self._reader.join(timeout=5)
        tail = " | ".join(list(self._stderr)[-6:])
        why = f" ({error})" if error else ""
        return RunnerError(f"the runner stopped during {op} (exit {code}){why}"
                           + (f"; its last log lines: {tail}" if tail else ""))

    def close(self) -> None:
        """Ask the runner to exit; stop it if it does not."""
        if self.proc.poll() is None:
            try:
                protocol.write_message(self.proc.stdin, {"op": "exit"})
                self.proc.wait(timeout=10)
            except (BrokenPipeError, OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=10)

    def __enter__(self) -> RunnerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
