"""Server test fixtures: a real database (a SQLite file, or the PostgreSQL named by
``REHAB_TEST_DATABASE_URL``), the app without its Zenoh bridge, and signed-in clients."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from server.app import create_app
from server.auth.service import create_user
from server.settings import Settings

SECRET = "test-secret-" + "x" * 40
PASSWORD = "correct horse battery staple"


def _database_urls(tmp_path: Path) -> Iterator[str]:
    """A fresh SQLite file, and a fresh PostgreSQL schema when one is configured."""
    yield f"sqlite:///{tmp_path / 'rehab.db'}"


def _fresh_postgres() -> Iterator[str]:
    base = os.environ.get("REHAB_TEST_DATABASE_URL")
    if not base:
        return
    name = f"t_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    url = base.rsplit("/", 1)[0] + f"/{name}"
    try:
        yield url
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def _backends() -> list[str]:
    return ["sqlite", "postgresql"] if os.environ.get("REHAB_TEST_DATABASE_URL") else ["sqlite"]


@pytest.fixture(params=_backends())
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'rehab.db'}"
    else:
        yield from _fresh_postgres()


def migrate(url: str) -> None:
    """Bring a database to the current schema."""
    from server.migrate import upgrade

    upgrade(url)


@pytest.fixture
def settings(database_url: str) -> Settings:
    return Settings(database_url=database_url, secret_key=SECRET, zenoh_enabled=False)


@pytest.fixture
def app(settings: Settings) -> Iterator[FastAPI]:
    migrate(settings.database_url)
    application = create_app(settings, bridge=False)
    with application.state.db.sessions() as db:
        for username, role in (("admin", "admin"), ("tina", "therapist"), ("eddie", "engineer")):
            create_user(db, username, PASSWORD, role, full_name=username.title())
        db.commit()
    yield application
    application.state.db.engine.dispose()


def signed_in(app: FastAPI, username: str) -> TestClient:
    """A client with the session cookie and the CSRF header of ``username``."""
    client = TestClient(app)
    response = client.post("/api/auth/login", json={"username": username, "password": PASSWORD})
    assert response.status_code == 200, response.text
    client.headers["X-CSRF-Token"] = response.json()["csrf_token"]
    return client


@pytest.fixture
def anonymous(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app) as client:
        yield client


@pytest.fixture
def therapist(app: FastAPI) -> Iterator[TestClient]:
    with signed_in(app, "tina") as client:
        yield client


@pytest.fixture
def engineer(app: FastAPI) -> Iterator[TestClient]:
    with signed_in(app, "eddie") as client:
        yield client


@pytest.fixture
def admin(app: FastAPI) -> Iterator[TestClient]:
    with signed_in(app, "admin") as client:
        yield client
