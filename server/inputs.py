"""The constrained input types every request schema uses, so that bad input is a 422 with a
clear message before it reaches a service or the database (a NUL byte used to be a 500 on
PostgreSQL, ``true`` was taken as the id 1, and a name of three spaces was stored).

* ``Annotated[str, Line(n)]``: one line of text, stripped, no control characters (C0, DEL,
  C1) and no lone surrogates; ``Name(n)`` is a ``Line`` that must not be blank;
  ``visible=True``: a person's name, without bidirectional controls or zero-width marks.
* ``Annotated[str, Text(n)]``: free text (notes) that may hold tabs and line breaks, nothing
  else below U+0020.
* :data:`IsoDate`, :data:`IsoDateTime`: ISO 8601 text, never a number (``0`` was read as
  1970-01-01).

Each type states its rules in the OpenAPI document too (a ``pattern`` beside the lengths), so
that the document is the contract: Schemathesis with every check on holds the server to it
(``tests/server/test_api_contract.py``).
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
from datetime import date, datetime
from typing import Annotated, Any

from annotated_types import GroupedMetadata
from fastapi import Path
from pydantic import AfterValidator, BeforeValidator, Field, Strict, StringConstraints
from pydantic.config import JsonDict
from pydantic_core import PydanticCustomError

#: Largest id a database integer column holds on every backend (PostgreSQL INTEGER).
MAX_ID = 2**31 - 1

#: What no text may contain: C0 controls except tab/LF/CR, DEL, C1 controls, lone surrogates.
_NEVER = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff]")
#: What a single line may not contain besides: tab, line feed, carriage return.
_NOT_IN_LINE = re.compile(r"[\t\n\r]")

#: The same rules as JSON Schema patterns, for the OpenAPI document only (the validators above
#: and the request guard enforce them, with messages in words). Lone surrogates are left out:
#: JSON Schema's regular expressions cannot name them. A line is stripped before it is
#: checked, so white space (tabs and line breaks too) may surround it, never stand inside it,
#: and its length is the stripped length: the pattern says it (a ``maxLength`` would count
#: the white space around).
_CONTROL = r"\x00-\x1f\x7f-\x9f"
_HIDDEN = r"\u200b-\u200d\u2060\u202a-\u202e\u2066-\u2069\ufeff"
_EDGE = r"[^\S\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]*"  # white space a strip removes
TEXT_SCHEMA_PATTERN = r"^[^\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]*$"
#: Free text that is not blank: at least one character that is not white space.
NONBLANK_TEXT_PATTERN = (
    r"^[^\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]*[^\s\x00-\x1f\x7f-\x9f]"
    r"[^\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]*$"
)


def line_schema_pattern(max_length: int, *, required: bool, visible: bool) -> str:
    """What a :class:`Line` of at most ``max_length`` characters once stripped
    (``required``: a :func:`Name`; ``visible``: without hidden marks) accepts, as a JSON
    Schema pattern: white space a strip removes, then the line (its first and last
    characters not white space), then white space again."""
    hidden = _HIDDEN if visible else ""
    solid = f"[^\\s{_CONTROL}{hidden}]"
    inner = f"[^{_CONTROL}{hidden}]{{0,{max(max_length - 2, 0)}}}"
    line = f"{solid}(?:{inner}{solid})?" if max_length > 1 else solid
    return f"^{_EDGE}{line if required else f'(?:{line})?'}{_EDGE}$"


def _line_schema(max_length: int, *, required: bool, visible: bool) -> Any:
    """A ``json_schema_extra`` that puts :func:`line_schema_pattern` in place of the
    lengths."""
    pattern = line_schema_pattern(max_length, required=required, visible=visible)

    def update(schema: dict[str, Any]) -> None:
        schema.pop("minLength", None)
        schema.pop("maxLength", None)
        schema["pattern"] = pattern

    return update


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
    visible: bool = False

    def __iter__(self) -> Iterator[Any]:
        yield Strict()
        yield from StringConstraints(
            strip_whitespace=True,
            min_length=self.min_length,
            max_length=self.max_length,
            pattern=self.pattern,
        )
        yield AfterValidator(_line)
        if self.visible:
            yield AfterValidator(_visible)
        if self.pattern is None:  # an explicit pattern already names the allowed characters
            required = self.min_length > 0
            yield Field(
                json_schema_extra=_line_schema(
                    self.max_length, required=required, visible=self.visible
                )
            )


def Name(max_length: int, *, pattern: str | None = None, visible: bool = False) -> Line:
    """A required :class:`Line`: at least one character that is not white space;
    ``visible``: a person's name, without hidden marks (:func:`hidden_mark`)."""
    return Line(max_length, min_length=1, pattern=pattern, visible=visible)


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


@dataclass(frozen=True)
class Text(GroupedMetadata):
    """``Annotated[str, Text(n)]``: free text up to ``max_length`` characters; tabs and line
    breaks allowed, other control characters not."""

    max_length: int

    def __iter__(self) -> Iterator[Any]:
        yield Strict()
        yield from StringConstraints(max_length=self.max_length)
        yield AfterValidator(_text)
        yield Field(json_schema_extra={"pattern": TEXT_SCHEMA_PATTERN})


def _iso_date(value: Any) -> Any:
    """A date must come as ISO 8601 text: ``0`` is not a date (pydantic would read a number
    as seconds since 1970: ``date_of_birth: 0`` was stored as 1970-01-01)."""
    if isinstance(value, date) or (isinstance(value, str) and _ISO.match(value)):
        return value
    raise PydanticCustomError("date_type", "not a date in ISO 8601 text")


def _iso_datetime(value: Any) -> Any:
    """The same for a date and time (``since=0.5`` was half a second after 1970)."""
    if isinstance(value, datetime) or (isinstance(value, str) and _ISO.match(value)):
        return value
    raise PydanticCustomError("datetime_parsing", "not a date and time in ISO 8601 text")


_ISO = re.compile(r"^\d{4}-\d{2}-\d{2}")
#: The earliest date of birth the API takes, and the rule as a pattern (the year at least
#: 1900; "not in the future" is checked by the schema's validator and cannot be a pattern).
EARLIEST_BIRTH = date(1900, 1, 1)
BIRTH_PATTERN = r"^(19|[2-9]\d)\d{2}-\d{2}-\d{2}$"
#: A date as JSON text (``YYYY-MM-DD``), never a number.
IsoDate = Annotated[date, BeforeValidator(_iso_date)]
#: A date and time as ISO 8601 text (a query parameter), never a number of seconds.
IsoDateTime = Annotated[datetime, BeforeValidator(_iso_datetime)]
#: An ISO 8601 date and time with its time zone, as a JSON Schema pattern (the audit's query).
ZONED_PATTERN = r"^\d{4}-\d{2}-\d{2}[Tt ]\d{2}:\d{2}(:\d{2}(\.\d+)?)?([Zz]|[+-]\d{2}:\d{2})$"
#: What a query parameter's text may hold, for the OpenAPI document (the request guard
#: refuses control characters, tabs and line breaks in the URL): ``Query(json_schema_extra=…)``.
QUERY_TEXT: JsonDict = {"pattern": r"^[^\x00-\x1f\x7f-\x9f]*$"}
#: A password as the request guard takes it: tabs and line breaks, no other control character.
PASSWORD_SCHEMA: JsonDict = {"pattern": TEXT_SCHEMA_PATTERN}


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
