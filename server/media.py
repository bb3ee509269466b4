"""The OpenAPI ``responses`` of answers that are not JSON, so that the document names the
media type the route really sends (Schemathesis's ``content_type_conformance``, ST105, found
the FHIR bundle, the live streams and the metrics documented as ``application/json``)."""

from __future__ import annotations

from typing import Any

#: Text, described as a string (server-sent events, Prometheus text).
TEXT: dict[str, Any] = {"type": "string"}


def only(media_type: str, description: str, schema: dict[str, Any] | None = None) -> Any:
    """``responses=`` for a route whose 200 is ``media_type`` alone (with
    ``response_class=Response`` or ``StreamingResponse``, so FastAPI adds no JSON)."""
    content = {media_type: {"schema": schema} if schema is not None else {}}
    return {200: {"content": content, "description": description}}


#: Server-sent events (``text/event-stream``).
EVENT_STREAM = only("text/event-stream", "server-sent events", TEXT)
#: A JSON object of its own media type (a FHIR Bundle: its profile is FHIR's, not ours).
JSON_OBJECT: dict[str, Any] = {"type": "object", "additionalProperties": True}
