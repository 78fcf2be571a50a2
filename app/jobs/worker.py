"""The worker loop: claim a queued job, run it on a backend, record the outcome, repeat."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import threading
import time

from sqlmodel import Session

from app.core.db import create_db_engine
from app.core.settings import Settings
from app.jobs.backends import LocalBackend, Outcome, RayBackend, make_backend
from app.services import jobs

log = logging.getLogger("vitaceval.worker")


class Worker:
    """One worker: runs jobs one at a time on its backend; ``stop()`` ends the loop."""

    def __init__(self, settings: Settings, *, backend: str | None = None) -> None:
        self.settings = settings
        self.engine = create_db_engine(settings)
        self.backend_name = backend or settings.job_backend
        self._backend: LocalBackend | RayBackend | None = None
        self.name = f"{socket.gethostname()}:{os.getpid()}:{self.backend_name}"
        self._stop = threading.Event()

    @property
    def backend(self) -> LocalBackend | RayBackend:
        """The backend, created on first use (Ray connects only when a job needs it)."""
        if self._backend is None:
            from app.envs.manage import envs_root

            self._backend = make_backend(self.backend_name, ray_address=self.settings.ray_address,
                                         ray_token_file=self.settings.ray_auth_token_file,
                                         envs_dir=envs_root(self.settings.data_dir))
        return self._backend

    def stop(self) -> None:
        """Finish the current job's bookkeeping and leave the loop."""
        self._stop.set()

    def recover(self) -> int:
        """Requeue jobs left running by dead workers; returns how many."""
        with Session(self.engine) as session:
            return jobs.requeue_stale(session, settings=self.settings,
                                      dead_local_worker=_dead_local_worker)

    def run_once(self) -> bool:
        """Run one queued job if there is one; True when a job was run."""
        with Session(self.engine, expire_on_commit=False) as session:
            job = jobs.claim_next(session, worker=self.name, backend=self.backend_name)
        if job is None:
            return False
        log.info("job %s (%s) started on %s", job.id, job.kind, self.backend_name)
        backend = LocalBackend() if job.kind == "inspect" else self.backend
        try:
            outcome = backend.run(job.spec, timeout_s=job.timeout_s, wants_gpu=job.wants_gpu,
                                  heartbeat=lambda p: self._beat(job.id, p))
        except Exception as exc:  # noqa: BLE001 - a backend failure fails the job, not the worker
            log.exception("job %s: backend error", job.id)
            outcome = Outcome(error=f"the {self.backend_name} backend failed: "
                                    f"{type(exc).__name__}: {exc}")
        with Session(self.engine) as session:
            jobs.finish(session, job_id=job.id, worker=self.name, result=outcome.result,
                        error=outcome.error if not outcome.cancelled else "cancelled",
                        cancelled=outcome.cancelled)
        log.info("job %s ended: %s", job.id, "cancelled" if outcome.cancelled
                 else ("failed: " + outcome.error if outcome.error else "succeeded"))
        return True

    def run_forever(self, *, poll_s: float = 1.0) -> None:
        """Loop until stopped: recover orphans now and then, run jobs as they come."""
        last_recover = 0.0
        while not self._stop.is_set():
            if time.monotonic() - last_recover > max(5.0, self.settings.job_stale_after_s / 4):
                self.recover()
                last_recover = time.monotonic()
            if not self.run_once():
                self._stop.wait(poll_s)

    def _beat(self, job_id: int, progress: float | None) -> bool:
        with Session(self.engine) as session:
            return jobs.heartbeat(session, job_id=job_id, worker=self.name, progress=progress)


def _dead_local_worker(worker: str) -> bool:
    """Whether ``worker`` ran on this host in a process that no longer exists."""
    host, _, rest = worker.partition(":")
    pid = rest.partition(":")[0]
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


PARENT_ENV = "VITACEVAL_WORKER_PARENT"


def spawn_worker_process(settings: Settings) -> subprocess.Popen:
    """Start ``vitaceval worker`` beside the web server (it inherits the environment).

    The worker ends with the server however the server is stopped (SIGTERM, SIGINT, even
    SIGKILL): it watches its parent and stops when the parent is gone.
    """
    env = dict(os.environ, VITACEVAL_DATA_DIR=str(settings.data_dir), **{PARENT_ENV: str(os.getpid())})
    if settings.database_url:
        env["VITACEVAL_DATABASE_URL"] = settings.database_url
    return subprocess.Popen([sys.executable, "-m", "app", "worker"], env=env)


def stop_with_parent(worker: Worker, parent_pid: int, *, every_s: float = 0.5) -> threading.Thread:
    """Stop ``worker`` once the process that started it has gone (it is re-parented then)."""

    def watch() -> None:
        while not worker._stop.wait(every_s):
            if os.getppid() != parent_pid:
                log.warning("the server that started this worker is gone; stopping")
                worker.stop()

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread
