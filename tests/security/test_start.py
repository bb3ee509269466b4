"""A rig that requires it starts only the session the server configured it for, in the
same exchange (RuntimeLimits.start_needs_config, set by ``rehab controller``)."""

from __future__ import annotations

from controller.protocol import Command, CommandAck, ConfigRequest, Exercise
from controller.runtime.core import ControlCore, State
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import simulated_rig
from tests.runtime.conftest import FaultyRig
from tests.runtime.test_core import PARAMS, outbox


def make_core(**limits: object) -> ControlCore:
    rig = FaultyRig(simulated_rig("passive"))
    core = ControlCore("rig-t", rig, PARAMS, Exercise(), limits=RuntimeLimits(**limits))  # type: ignore[arg-type]
    core.warm_up()
    rig.enable()
    return core


def command(core: ControlCore, kind: str, session: str = "") -> CommandAck:
    core.submit_command(Command(command_id=f"c-{kind}-{session}", kind=kind, session_id=session))  # type: ignore[arg-type]
    core.tick()
    acks = [m for m in outbox(core) if isinstance(m, CommandAck)]
    return acks[-1]


def configure(core: ControlCore, session: str) -> None:
    core.submit_config(ConfigRequest(request_id=f"r-{session}", session_id=session))
    core.tick()
    outbox(core)


def test_a_start_the_server_did_not_configure_is_refused() -> None:
    core = make_core(start_needs_config=True)
    ack = command(core, "start", "made-up")
    assert not ack.accepted and "not configured" in ack.reason
    assert core.state is State.IDLE
    configure(core, "s-1")
    other = command(core, "start", "s-2")
    assert not other.accepted and core.session_id == ""
    ok = command(core, "start", "s-1")
    assert ok.accepted and core.session_id == "s-1"


def test_one_configuration_starts_one_session() -> None:
    core = make_core(start_needs_config=True)
    configure(core, "s-1")
    assert command(core, "start", "s-1").accepted
    assert command(core, "stop").accepted
    for _ in range(300):
        core.tick()
    if core.state is not State.IDLE:
        command(core, "reset")
    again = command(core, "start", "s-1")  # a replayed start without a new configuration
    assert not again.accepted and core.session_id == ""


def test_without_the_requirement_a_start_needs_no_configuration() -> None:
    core = make_core()
    assert command(core, "start", "s-1").accepted
