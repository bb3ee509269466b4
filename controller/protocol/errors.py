"""The one error the wire schema raises."""


class ProtocolError(ValueError):
    """A message that cannot be decoded: malformed, truncated, wrong version or wrong key."""
