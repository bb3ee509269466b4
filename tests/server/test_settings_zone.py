"""``REHAB_TIMEZONE``: the clinic's time zone for the days and times the server writes out."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest
from pydantic import ValidationError

from server.cli import main
from server.settings import Settings


def test_an_iana_zone_is_taken_and_empty_is_the_machines(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("REHAB_TIMEZONE", "Europe/Rome")
    assert Settings().zone == ZoneInfo("Europe/Rome")
    monkeypatch.delenv("REHAB_TIMEZONE")
    machine = Settings().zone
    now = datetime.now(UTC)
    assert now.astimezone(machine).utcoffset() == now.astimezone().utcoffset()


@pytest.mark.parametrize("name", ["Mars/Olympus_Mons", "not a zone", "../../etc/passwd", "UTC+2"])
def test_an_unknown_zone_is_refused_with_its_name(name: str) -> None:
    with pytest.raises(ValidationError, match="is not a time zone"):
        Settings(timezone=name)


def test_rehab_with_an_unknown_zone_exits_2_in_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setenv("REHAB_TIMEZONE", "Mars/Olympus_Mons")
    monkeypatch.setenv("REHAB_DATABASE_URL", f"sqlite:///{tmp_path / 'x.db'}")
    assert main(["db", "current"]) == 2
    err = capsys.readouterr().err
    assert "timezone" in err and "is not a time zone" in err and "Traceback" not in err
