"""Which rigs an ingest worker stores: a shard ``I/N`` of the rig ids (their CRC-32 modulo
``N``: stable across processes, machines and Python versions, unlike ``hash()``), or an
explicit list. Every worker of a deployment uses the same ``N``; together the shards
``0/N`` … ``N-1/N`` take every rig exactly once (docs/scaling.md)."""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

_SHARD = re.compile(r"^(\d{1,4})/(\d{1,4})$")


def shard_of(rig: str, count: int) -> int:
    """The shard (``0 … count-1``) of rig id ``rig``."""
    return zlib.crc32(rig.encode("utf-8")) % count


@dataclass(frozen=True)
class Shard:
    """A worker's share: ``index`` of ``count`` shards, or the ``rigs`` named (then
    ``count`` is 0)."""

    index: int = 0
    count: int = 1
    rigs: frozenset[str] = frozenset()

    @classmethod
    def parse(cls, shard: str = "", rigs: list[str] | tuple[str, ...] = ()) -> Shard:
        """``"I/N"`` (``0 <= I < N``) or rig ids; neither: every rig. ``ValueError`` in words."""
        named = frozenset(r.strip() for r in rigs if r.strip())
        if shard and named:
            raise ValueError("give a shard (I/N) or rig ids, not both")
        if named:
            return cls(0, 0, named)
        if not shard:
            return cls()
        m = _SHARD.match(shard.strip())
        if m is None:
            raise ValueError(f"shard {shard!r} is not I/N (for example 0/2)")
        index, count = int(m.group(1)), int(m.group(2))
        if count < 1 or not 0 <= index < count:
            raise ValueError(f"shard {shard!r}: I must be 0 … N-1 and N at least 1")
        return cls(index, count)

    @property
    def everything(self) -> bool:
        """Every rig (the one-process server, or a single worker)."""
        return self.count == 1 and not self.rigs

    def owns(self, rig: str) -> bool:
        if self.rigs:
            return rig in self.rigs
        return self.count == 1 or shard_of(rig, self.count) == self.index

    def __str__(self) -> str:
        if self.rigs:
            return ",".join(sorted(self.rigs))
        return f"{self.index}/{self.count}"
