"""All server settings in one place (environment variables prefixed ``REHAB_``)."""

from __future__ import annotations

from datetime import UTC, datetime, tzinfo
from functools import lru_cache
from typing import Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The secret used in demo mode only; refused otherwise.
DEMO_SECRET = "demo-secret-not-for-clinical-use-000000"
_WEAK = {"", "changeme", "secret", DEMO_SECRET}


class SettingsError(RuntimeError):
    """The settings are unsafe or inconsistent; the server refuses to start."""


class Settings(BaseSettings):
    """Server configuration. ``REHAB_DATABASE_URL`` defaults to a SQLite file under ``var/``;
    ``REHAB_SECRET_KEY`` signs session cookies and must be a real secret (≥ 32 characters)
    unless ``REHAB_DEMO=1``."""

    model_config = SettingsConfigDict(env_prefix="REHAB_", extra="ignore")

    database_url: str = "sqlite:///./var/rehab.db"
    secret_key: SecretStr = SecretStr("")
    demo: bool = False
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    session_hours: float = Field(default=8.0, gt=0.0, le=24.0 * 14)
    cookie_secure: bool = False
    zenoh_enabled: bool = True
    zenoh_mode: Literal["peer", "client"] = "peer"
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_listen: list[str] = Field(default_factory=list)
    ingest_chunk_samples: int = Field(default=1000, ge=50, le=20000)
    rig_offline_s: float = Field(default=3.0, gt=0.0)
    #: This server stores the telemetry itself (the bridge's whole ingest, one process).
    #: ``False`` (``REHAB_INGEST=0``, ``rehab server --no-ingest``): the API still starts and
    #: stops sessions and commands rigs over the bus and serves the live views, and
    #: ``rehab ingest`` workers store (docs/scaling.md).
    ingest: bool = True
    #: An ingest worker's share of the rigs: ``I/N`` takes the rigs whose id's CRC-32 is
    #: ``I`` modulo ``N`` (``rehab ingest --shard``); empty: every rig.
    ingest_shard: str = Field(default="", pattern=r"^(|\d{1,4}/\d{1,4})$")
    #: An ingest worker's explicit rig ids instead of a shard (``rehab ingest --rigs``).
    ingest_rigs: list[str] = Field(default_factory=list)
    #: The server's bus certificates (``rehab pki``): mutual TLS and access control on
    #: Zenoh; ``rehab server`` refuses to start on the bus without them unless in demo mode.
    pki_dir: str = ""
    #: A rig whose liveliness is gone this long has its running session aborted, s.
    rig_lost_grace_s: float = Field(default=15.0, gt=0.0)
    #: How long the server keeps asking an absent rig for a session's missing samples
    #: before it finalises the session with what is stored (and audits the loss), s.
    rig_journal_wait_s: float = Field(default=600.0, gt=0.0, le=7 * 86400.0)
    web_dir: str = ""
    #: The clinic's time zone (an IANA name such as ``Australia/Sydney``) for the days and
    #: times the server writes out in words: recommendations and reports. Empty: the server
    #: machine's own. Stored times stay UTC; the dashboard shows them in the browser's zone.
    timezone: str = ""

    # --- input --------------------------------------------------------------------------
    #: Largest request body, bytes; refused with 413 before it is read.
    max_body_bytes: int = Field(default=1024 * 1024, ge=1024, le=64 * 1024 * 1024)

    # --- sign-in (server/auth) ---------------------------------------------------------
    #: NIST SP 800-63B: 15 characters when the password is the only factor.
    password_min_length: int = Field(default=15, ge=8, le=64)
    #: Failed sign-ins an account (or a browser that signed in before) may make before the
    #: backoff starts, and a client address (many users may share one).
    login_free_failures_account: int = Field(default=5, ge=1, le=100)
    login_free_failures_address: int = Field(default=20, ge=1, le=1000)
    #: The first block, s; each further failure doubles it, up to the maximum.
    login_backoff_base_s: float = Field(default=1.0, gt=0.0, le=60.0)
    login_backoff_max_s: float = Field(default=300.0, gt=0.0, le=3600.0)
    #: A key's failures are forgotten this long after its last one, s.
    login_forget_s: float = Field(default=900.0, gt=0.0, le=86400.0)
    #: Password checks (argon2, ~64 MiB and ~0.25 s each) running at once; others wait.
    login_concurrency: int = Field(default=1, ge=1, le=16)
    #: Audit rows of failed sign-ins: a burst per address and overall, then this rate.
    failed_login_audit_burst: int = Field(default=10, ge=1, le=1000)
    failed_login_audit_per_minute: float = Field(default=2.0, gt=0.0, le=600.0)
    failed_login_audit_overall_burst: int = Field(default=100, ge=1, le=10000)
    failed_login_audit_overall_per_minute: float = Field(default=60.0, gt=0.0, le=6000.0)
    #: The signed cookie of a browser that signed in before, days.
    device_cookie_days: float = Field(default=180.0, gt=0.0, le=3650.0)
    #: ``last_seen_at`` of a sign-in and ``last_used_at`` of an API token are written at
    #: most this often, s (reads do not write on every request).
    session_touch_s: float = Field(default=60.0, ge=0.0, le=3600.0)
    token_touch_s: float = Field(default=300.0, ge=0.0, le=86400.0)

    @field_validator("timezone")
    @classmethod
    def _known_zone(cls, value: str) -> str:
        if value:
            try:
                ZoneInfo(value)
            except (ZoneInfoNotFoundError, ValueError) as exc:
                raise ValueError(
                    f"REHAB_TIMEZONE={value!r} is not a time zone: use an IANA name such as "
                    "Europe/Rome or UTC, or leave it empty for the machine's own"
                ) from exc
        return value

    @property
    def zone(self) -> tzinfo:
        """The clinic's time zone (:attr:`timezone`, else the machine's)."""
        if self.timezone:
            return ZoneInfo(self.timezone)
        return datetime.now().astimezone().tzinfo or UTC

    def checked(self) -> Settings:
        """``self`` if safe to run; :class:`SettingsError` otherwise."""
        secret = self.secret_key.get_secret_value()
        if self.demo:
            if not secret:
                return self.model_copy(update={"secret_key": SecretStr(DEMO_SECRET)})
            return self
        if secret in _WEAK or len(secret) < 32:
            raise SettingsError(
                "REHAB_SECRET_KEY must be a random secret of at least 32 characters "
                "(or run with REHAB_DEMO=1 on a machine without patient data)"
            )
        return self


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read once from the environment."""
    return Settings().checked()
