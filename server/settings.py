"""All server settings in one place (environment variables prefixed ``REHAB_``)."""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

from pydantic import Field, SecretStr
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
    web_dir: str = ""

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
