"""Configuration: one pydantic-settings ``Settings`` read from ``VITACEVAL_*`` variables."""

from __future__ import annotations

import ipaddress
import os
import secrets
from functools import lru_cache
from pathlib import Path

from pydantic import AliasChoices, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

SQLITE_FILE = "vitaceval.sqlite"
SECRET_FILE = "secret_key"


class Settings(BaseSettings):
    """Everything the service can be told from the environment (prefix ``VITACEVAL_``)."""

    model_config = SettingsConfigDict(env_prefix="VITACEVAL_", extra="ignore")

    data_dir: Path = Path("./var")
    database_url: str | None = None
    secret_key: SecretStr | None = None
    max_upload_bytes: int = Field(default=32 * 1024 * 1024, ge=1024)
    public_read: bool = False
    session_max_age_s: int = 14 * 24 * 3600
    session_idle_timeout_s: int = Field(default=12 * 3600, ge=60, description=(
        "A browser session unused this long is ended."))
    cookie_secure: bool = Field(default=False, description=(
        "Always mark cookies Secure (they are anyway on requests that arrive over HTTPS)."))
    trusted_proxies: str = Field(default="", description=(
        "Addresses or networks (comma-separated) of the reverse proxies whose "
        "X-Forwarded-Proto/-For headers are believed (uvicorn's forwarded_allow_ips). Empty, "
        "the default: nobody's; the client address is the connection's, so no one can choose "
        "their own address (and reset the per-address sign-in throttle) with a header."))
    keep_alive_s: int = Field(default=65, ge=1, le=3600, description=(
        "How long serve keeps an idle connection open. A station that posts again after the "
        "server closed its connection can lose that request (uvicorn's 5 s default made this "
        "common for stations that post every few seconds)."))
    sqlite_busy_timeout_ms: int = 15_000
    concurrent_writes: int = Field(default=2, ge=1, le=64, description=(
        "Writing requests handled at once; the rest queue without holding a thread."))
    cache_entries: int = 256
    server_timing: bool = Field(default=False, description=(
        "Add a Server-Timing header to every answer: the request's wall time and the process "
        "CPU time it took (app;dur=…, cpu;dur=…), for profiling; off by default, because it "
        "tells every client how long the server worked on its request."))
    debug_sql: bool = False
    # Offline evaluation: checkpoint store, shared storage, and the job backend.
    max_checkpoint_bytes: int = Field(default=4 * 1024**3, ge=1024)
    max_video_bytes: int = Field(default=8 * 1024**3, ge=1024, description=(
        "The largest rollout video a station may upload."))
    video_chunk_bytes: int = Field(default=16 * 1024**2, ge=64 * 1024, description=(
        "The largest chunk of a resumable video upload (at most max_upload_bytes)."))
    storage_roots: list[Path] = Field(
        default_factory=list,
        description="Folders whose checkpoints and datasets may be registered by path.")
    job_backend: str = Field(default="local", pattern="^(local|ray)$")
    ray_address: str | None = Field(
        default=None, validation_alias=AliasChoices("VITACEVAL_RAY_ADDRESS", "RAY_ADDRESS"))
    ray_auth_token_file: Path | None = Field(
        default=None, description="The Ray cluster's token file (Ray's RAY_AUTH_TOKEN and "
                                  "RAY_AUTH_TOKEN_PATH are honoured as well).")
    job_timeout_s: int = Field(default=3600, ge=5)
    job_stale_after_s: int = Field(default=60, ge=5,
                                   description="A running job whose worker is silent this long is requeued.")

    @field_validator("trusted_proxies")
    @classmethod
    def _check_proxies(cls, value: str) -> str:
        """Each entry an IP address, a network or "*"; a typo is refused, not ignored."""
        for entry in proxy_entries(value):
            if entry != "*":
                try:
                    ipaddress.ip_network(entry, strict=False)
                except ValueError:
                    raise ValueError(f"VITACEVAL_TRUSTED_PROXIES: {entry!r} is not an IP address "
                                     "or network (write e.g. 10.0.0.5 or 10.0.0.0/29)") from None
        return ",".join(proxy_entries(value))

    @property
    def database_uri(self) -> str:
        """The SQLAlchemy URL: ``VITACEVAL_DATABASE_URL`` or a SQLite file in the data dir."""
        if self.database_url:
            url = self.database_url
            if url.startswith("postgresql://") or url.startswith("postgres://"):
                url = "postgresql+psycopg://" + url.split("://", 1)[1]
            return url
        return f"sqlite:///{(self.data_dir / SQLITE_FILE).resolve()}"

    @property
    def checkpoint_store(self) -> Path:
        """The content-addressed checkpoint store inside the data directory."""
        return self.data_dir / "checkpoints"

    @property
    def video_store(self) -> Path:
        """The content-addressed video store inside the data directory."""
        return self.data_dir / "videos"

    def allowed_roots(self) -> list[Path]:
        """Folders registered paths must lie under: ``storage_roots`` and, of the data
        directory, only the checkpoint store (never the database or the signing key)."""
        return [self.checkpoint_store.resolve(), *(Path(r).resolve() for r in self.storage_roots)]

    @property
    def is_sqlite(self) -> bool:
        """Whether the database is SQLite."""
        return self.database_uri.startswith("sqlite")

    def secret(self) -> str:
        """The signing key: given, or read from (created once in) ``data_dir/secret_key``."""
        if self.secret_key is not None:
            return self.secret_key.get_secret_value()
        path = self.data_dir / SECRET_FILE
        if path.is_file():
            return path.read_text(encoding="utf-8").strip()
        self.data_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        key = secrets.token_urlsafe(48)
        # Write aside, then link into place: two processes starting at once agree on one key.
        tmp = path.with_name(f".{SECRET_FILE}.{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(key)
        try:
            os.link(tmp, path)
        except FileExistsError:
            key = path.read_text(encoding="utf-8").strip()
        finally:
            tmp.unlink()
        return key


def proxy_entries(value: str) -> list[str]:
    """The entries of a comma-separated list of proxies, blanks left out."""
    return [e.strip() for e in value.split(",") if e.strip()]


BROAD_PROXIES = 256
"""More addresses than this in one trusted entry is a warning: a proxy is a few machines."""


def proxy_warnings(value: str) -> list[str]:
    """What ``serve`` warns about at start-up for these trusted proxies (empty: nothing)."""
    out = []
    for entry in proxy_entries(value):
        if entry == "*":
            out.append("VITACEVAL_TRUSTED_PROXIES is '*': every client can choose its own "
                       "address with X-Forwarded-For (and reset the sign-in throttle)")
            continue
        net = ipaddress.ip_network(entry, strict=False)
        if net.num_addresses > BROAD_PROXIES:
            out.append(f"VITACEVAL_TRUSTED_PROXIES entry {entry} covers {net.num_addresses} "
                       "addresses: any of them can choose its client address with "
                       "X-Forwarded-For; name the proxy's own addresses")
        elif net.is_loopback:
            out.append(f"VITACEVAL_TRUSTED_PROXIES trusts {entry}: anything running on this "
                       "machine can choose its client address with X-Forwarded-For; keep it "
                       "only when a proxy on this machine is the only way in")
    if value and not out:
        out.append(f"X-Forwarded-Proto/-For are believed from {value} only")
    return out


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (cached; tests build their own ``Settings``)."""
    return Settings()
