"""Errors a service raises for the API to turn into a 4xx with a clear message."""

from __future__ import annotations


class DomainError(Exception):
    """A request the domain refuses: ``status`` is the HTTP code, ``message`` the reason."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def not_found(what: str) -> DomainError:
    return DomainError(404, f"{what} not found")


def conflict(message: str) -> DomainError:
    return DomainError(409, message)


def invalid(message: str) -> DomainError:
    return DomainError(422, message)
