"""The one wire schema shared by the controller and the server.

Nothing else serialises what crosses Zenoh::

    from controller.protocol import decode
    frame = decode("rehab/rig/rig-1/telemetry", payload)
    frame.samples["seq"], frame.samples["t"], frame.samples["region"]
"""

from controller.protocol.codec import decode, encode
from controller.protocol.errors import ProtocolError
from controller.protocol.keys import ALL_RIGS_ALIVE, PREFIX, SERVER_ALIVE, RigKeys, parse_key
from controller.protocol.messages import (
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    Event,
    Exercise,
    LoopStats,
    RegionParams,
    ReplayRequest,
    Status,
    StoredAck,
)
from controller.protocol.telemetry import (
    COLUMNS,
    FRAME_VERSION,
    SAMPLE_DTYPE,
    TelemetryFrame,
    decode_frame,
    encode_frame,
)

__all__ = [
    "ALL_RIGS_ALIVE",
    "COLUMNS",
    "FRAME_VERSION",
    "PREFIX",
    "SAMPLE_DTYPE",
    "SERVER_ALIVE",
    "Command",
    "CommandAck",
    "ConfigAck",
    "ConfigRequest",
    "Event",
    "Exercise",
    "LoopStats",
    "ProtocolError",
    "RegionParams",
    "ReplayRequest",
    "RigKeys",
    "Status",
    "StoredAck",
    "TelemetryFrame",
    "decode",
    "decode_frame",
    "encode",
    "encode_frame",
    "parse_key",
]
