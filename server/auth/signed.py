"""Signed tokens of the server's own: JSON claims, base64url, an HMAC-SHA256 under the
server's secret with a domain per kind of token (a token of one kind never verifies as
another). Used by the stop-only capability and the patient screen's display capability."""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
from typing import Any


class UnsignedError(ValueError):
    """A token that is malformed or not signed by this server; the message says which."""


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _mac(secret: str, domain: str, body: str) -> str:
    return hmac.new(secret.encode(), (domain + body).encode(), hashlib.sha256).hexdigest()


def sign(secret: str, domain: str, claims: dict[str, Any]) -> str:
    """The token of ``claims`` (canonical JSON) for ``domain``."""
    body = _b64(json.dumps(claims, separators=(",", ":"), sort_keys=True).encode())
    return f"{body}.{_mac(secret, domain, body)}"


def unsign(secret: str, domain: str, token: str, max_length: int) -> Any:
    """The claims of ``token`` (parsed JSON), or :class:`UnsignedError` ("malformed", "not signed
    by this server"); checking what they say is the caller's."""
    if len(token) > max_length or token.count(".") != 1:
        raise UnsignedError("malformed")
    body, mac = token.split(".")
    if not hmac.compare_digest(_mac(secret, domain, body), mac):
        raise UnsignedError("not signed by this server")
    try:
        return json.loads(_unb64(body))
    except ValueError:
        raise UnsignedError("malformed") from None
