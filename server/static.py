"""Built files sent precompressed: the dashboard's build writes ``name.br`` and ``name.gz``
beside each text file (``web/vite.config.ts``, ``precompress``); a request whose
``Accept-Encoding`` allows one of them gets it with ``Content-Encoding``, Brotli first (the
smaller), else gzip, else the file itself. Every answer for a file that has a variant says
``Vary: Accept-Encoding``, so that a shared cache keeps the encodings apart. Nothing is
compressed while serving: a file without its variants (a build from before) is sent as it is.
"""

from __future__ import annotations

import mimetypes
from pathlib import Path

from fastapi import Request
from fastapi.responses import FileResponse

#: The encodings the build writes, the preferred first, and the suffix of their files.
ENCODINGS: tuple[tuple[str, str], ...] = (("br", ".br"), ("gzip", ".gz"))


def accepted(header: str) -> set[str]:
    """The content codings an ``Accept-Encoding`` value allows (RFC 9110 §12.5.3): each one
    listed without ``q=0``; ``*`` stands for any coding not listed."""
    allowed: set[str] = set()
    refused: set[str] = set()
    for item in header.split(","):
        name, _, params = item.strip().partition(";")
        name = name.strip().lower()
        if not name:
            continue
        quality = 1.0
        for param in params.split(";"):
            key, _, value = param.strip().partition("=")
            if key.strip().lower() == "q":
                try:
                    quality = float(value)
                except ValueError:
                    quality = 0.0
        (allowed if quality > 0 else refused).add(name)
    if "*" in allowed:
        allowed |= {coding for coding, _ in ENCODINGS if coding not in refused}
    return allowed


def variants(path: Path) -> list[tuple[str, Path]]:
    """The precompressed files of ``path`` that are current (not older than it)."""
    built = path.stat().st_mtime
    found = []
    for coding, suffix in ENCODINGS:
        packed = path.with_name(path.name + suffix)
        if packed.is_file() and packed.stat().st_mtime >= built:
            found.append((coding, packed))
    return found


def precompressed(
    path: Path, request: Request, headers: dict[str, str], media_type: str | None = None
) -> FileResponse:
    """``path`` as the request accepts it: its Brotli or gzip file with ``Content-Encoding``
    when there is one and the request allows it, else the file itself; ``headers`` on either
    (plus ``Vary: Accept-Encoding`` when the file has a variant)."""
    media_type = media_type or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    found = variants(path)
    if not found:
        return FileResponse(path, media_type=media_type, headers=headers)
    out = {**headers, "Vary": "Accept-Encoding"}
    allowed = accepted(request.headers.get("accept-encoding", ""))
    for coding, packed in found:
        if coding in allowed:
            out["Content-Encoding"] = coding
            return FileResponse(packed, media_type=media_type, headers=out)
    return FileResponse(path, media_type=media_type, headers=out)
