"""The constrained input types every request schema uses, so that bad input is a 422 with a
clear message before it reaches a service or the database (a NUL byte used to be a 500 on
PostgreSQL, ``true`` was taken as the id 1, and a name of three spaces was stored).

* ``Annotated[str, Line(n)]``: one line of text, stripped, no control characters (C0, DEL,
  C1) and no lone surrogates; ``Name(n)`` is a ``Line`` that must not be blank.
* ``Annotated[str, Text(n)]``: free text (notes) that may hold tabs and line breaks, nothing
  else below U+0020.
* :data:`Number`, :data:`StrictBool`: a JSON number or boolean, never a string or a
  boolean standing in for a number (``"a_h": true`` is not 1.0).
* :data:`Id`: a database id given in a body: a strict JSON integer (``true``, ``1.0`` and
  ``"1"`` are refused) within the column's range.
* :data:`PathId`, :data:`RigIdPath`, :data:`SessionIdPath`: the same for path parameters.

:func:`bad_character` is also what the request guard (``server.ops.guard``) applies to the
URL and to every string of every JSON body, so a schema that forgets these types still never
lets a NUL through.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated, Any

from annotated_types import GroupedMetadata
from fastapi import Path
from pydantic import AfterValidator, Field, Strict, StringConstraints

#: Largest id a database integer column holds on every backend (PostgreSQL INTEGER).
MAX_ID = 2**31 - 1

#: What no text may contain: C0 controls except tab/LF/CR, DEL, C1 controls, lone surrogates.
_NEVER = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff]")
#: What a single line may not contain besides: tab, line feed, carriage return.
_NOT_IN_LINE = re.compile(r"[\t\n\r]")

#: What each pattern a request type uses allows, in words: a refusal says this, never the
#: regular expression (:func:`worded` adds one).
PATTERN_WORDS: dict[str, str] = {}


def worded(pattern: str, words: str) -> str:
    """``pattern``, with ``words`` (what it allows) recorded for the refusals' messages."""
    PATTERN_WORDS[pattern] = words
    return pattern


#: Rig ids, as the wire protocol allows them (``controller.protocol.keys``).
RIG_ID_PATTERN = worded(
    r"^[A-Za-z0-9_.-]{1,64}$", "may hold only letters, digits, '.', '-' and '_' (no spaces)"
)
#: Session ids are UUIDs (36 characters, lower-case hex and dashes).
SESSION_ID_PATTERN = worded(
    r"^[0-9a-fA-F]{8}(-[0-9a-fA-F]{4}){3}-[0-9a-fA-F]{12}$", "must be a session id (a UUID)"
)


def bad_character(value: str, *, multiline: bool = True) -> str | None:
    """A description of the first character ``value`` may not hold, or ``None``."""
    found = _NEVER.search(value)
    if found is None and not multiline:
        found = _NOT_IN_LINE.search(value)
    if found is None:
        return None
    return f"contains the control character U+{ord(found.group()):04X} at position {found.start()}"


def _line(value: str) -> str:
    problem = bad_character(value, multiline=False)
    if problem:
        raise ValueError(problem)
    return value


def _text(value: str) -> str:
    problem = bad_character(value, multiline=True)
    if problem:
        raise ValueError(problem)
    return value


@dataclass(frozen=True)
class Line(GroupedMetadata):
    """``Annotated[str, Line(n)]``: one line of text, stripped of surrounding white space,
    then ``min_length`` to ``max_length`` characters, no control characters; optionally
    matching ``pattern``. A strict string (a number is not turned into text)."""

    max_length: int
    min_length: int = 0
    pattern: str | None = None

    def __iter__(self) -> Iterator[Any]:
        yield Strict()
        yield from StringConstraints(
            strip_whitespace=True,
            min_length=self.min_length,
            max_length=self.max_length,
            pattern=self.pattern,
        )
        yield AfterValidator(_line)


def Name(max_length: int, *, pattern: str | None = None) -> Line:
    """A required :class:`Line`: at least one character that is not white space."""
    return Line(max_length, min_length=1, pattern=pattern)


#: What a person's name may not hold besides: bidirectional controls (embeddings, overrides,
#: isolates: U+202A–U+202E, U+2066–U+2069) and zero-width characters (U+200B–U+200D,
#: U+2060, U+FEFF), which make a name read differently from what is stored ("Ada" with
#: U+202E shows reversed, two names that look the same differ).
_HIDDEN_MARKS = re.compile(r"[\u202a-\u202e\u2066-\u2069\u200b-\u200d\u2060\ufeff]")


def hidden_mark(value: str) -> str | None:
    """A description of the first invisible or direction-changing character in ``value``."""
    found = _HIDDEN_MARKS.search(value)
    if found is None:
        return None
    kind = (
        "zero-width"
        if ord(found.group()) in (0x200B, 0x200C, 0x200D, 0x2060, 0xFEFF)
        else ("text-direction control")
    )
    return (
        f"contains the invisible {kind} character U+{ord(found.group()):04X} at position "
        f"{found.start()}: a name must read as it is stored"
    )


def _visible(value: str) -> str:
    problem = hidden_mark(value)
    if problem:
        raise ValueError(problem)
    return value


#: ``Annotated[str, Name(n), VISIBLE]``: a person's name without bidirectional controls or
#: zero-width characters (:func:`hidden_mark`).
VISIBLE = AfterValidator(_visible)


@dataclass(frozen=True)
class Text(GroupedMetadata):
    """``Annotated[str, Text(n)]``: free text up to ``max_length`` characters; tabs and line
    breaks allowed, other control characters not."""

    max_length: int

    def __iter__(self) -> Iterator[Any]:
        yield Strict()
        yield from StringConstraints(max_length=self.max_length)
        yield AfterValidator(_text)


#: A database id in a JSON body: a strict integer in [1, MAX_ID].
Id = Annotated[int, Strict(), Field(ge=1, le=MAX_ID)]
#: A JSON number (an integer is fine; ``true`` and ``"0.1"`` are refused).
Number = Annotated[float, Strict()]
#: A strict JSON boolean (``1`` and ``"true"`` are refused).
StrictBool = Annotated[bool, Strict()]
#: A database id in a path: positive and within the column's range, else a 422.
PathId = Annotated[int, Path(ge=1, le=MAX_ID)]
#: A rig id in a path, as the wire protocol allows it, else a 422.
RigIdPath = Annotated[str, Path(pattern=RIG_ID_PATTERN, max_length=64, description="the rig's id")]
#: A session id (UUID) in a path, else a 422.
SessionIdPath = Annotated[
    str, Path(pattern=SESSION_ID_PATTERN, max_length=36, description="the session's id (UUID)")
]
