"""The domains' view of the bridge (server.ports): the real bridge implements the port
member by member, and mypy refuses a stand-in that drifts from it."""

from __future__ import annotations

import inspect
import textwrap
from pathlib import Path

from mypy import api as mypy_api

from server.bridge.service import Bridge
from server.ports import BridgePort

ROOT = Path(__file__).resolve().parents[2]


def _members(port: type) -> dict[str, object]:
    """The protocol's own members (its methods and properties), by name."""
    out: dict[str, object] = {}
    for klass in reversed(port.__mro__):
        if klass is object or klass.__name__ in ("Protocol", "Generic"):
            continue
        for name, value in vars(klass).items():
            if not name.startswith("_"):
                out[name] = value
    return out


def test_the_bridge_has_every_member_of_the_port_with_its_parameters() -> None:
    members = _members(BridgePort)
    assert {"live", "running", "send_config", "command", "configure", "live_samples"} <= set(
        members
    )
    for name, member in members.items():
        assert hasattr(Bridge, name) or name in ("running", "live"), name  # set in __init__
        if callable(member) and not isinstance(member, property):
            ours = inspect.signature(getattr(Bridge, name)).parameters
            theirs = inspect.signature(member).parameters
            assert [(p.name, p.kind, p.default) for p in ours.values()] == [
                (p.name, p.kind, p.default) for p in theirs.values()
            ], name
    init = inspect.getsource(Bridge.__init__)
    assert "self.running" in init and "self.live:" in init


DRIFTED = {
    "a stand-in without send_config": """
        class Fake:
            running: bool = True
            def stop(self) -> None: ...
    """,
    "a send_config that lost a parameter": """
        class Fake:
            running: bool = True
            def send_config(self, session: Any, params: Any, reason: str) -> Any: ...
    """,
    "an answer without 'accepted'": """
        class Answer:
            reason: str = ""
        class Fake:
            running: bool = True
            def send_config(self, session: Any, params: Any, reason: str, user: str) -> Answer:
                return Answer()
    """,
}


GOOD = """
    class Answer:
        accepted: bool = True
        reason: str = ""
    class Fake:
        running: bool = True
        def send_config(self, session: Any, params: Any, reason: str, user: str) -> Answer:
            return Answer()
"""


def test_mypy_refuses_every_stand_in_that_drifted_and_only_those(tmp_path: Path) -> None:
    """One mypy run over a module per case: the stand-in the patients' tests use (the
    canary: it passes) and each drifted one (refused, naming the port)."""
    cases = {"good": GOOD} | {f"drift{i}": body for i, body in enumerate(DRIFTED.values())}
    for name, body in cases.items():
        source = "from typing import Any\nfrom server.ports import ConfigPort\n"
        source += textwrap.dedent(body) + "\nport: ConfigPort = Fake()\n"
        (tmp_path / f"{name}.py").write_text(source)
    out, err, _ = mypy_api.run(
        ["--config-file", str(ROOT / "pyproject.toml"), *map(str, sorted(tmp_path.glob("*.py")))]
    )
    errors = [line for line in (out + err).splitlines() if ": error:" in line]
    by_file = {name: [e for e in errors if f"{name}.py:" in e] for name in cases}
    assert by_file["good"] == [], out + err
    for i, case in enumerate(DRIFTED):
        found = by_file[f"drift{i}"]
        assert any("Incompatible types in assignment" in e and "ConfigPort" in e for e in found), (
            case,
            out + err,
        )
