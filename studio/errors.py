"""Errors of studio commands, each with the HTTP status the API answers with.

The sim thread, the job manager and the stores raise these; the API maps them to
``{"detail": message}`` with the status; the browser panels show the message as a
notification. Anything else escaping a command is a bug (500).
"""
from __future__ import annotations


class StudioError(Exception):
    """A refused command. ``status`` is the HTTP status (4xx) of the refusal."""

    status = 400

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message)
        if status is not None:
            self.status = status

    @property
    def message(self) -> str:
        return str(self)


class BadRequest(StudioError):
    status = 400


class Unprocessable(StudioError):
    status = 422


class NotFound(StudioError):
    status = 404


class Conflict(StudioError):
    """The command is valid but not now (no goal yet, another client drives, busy)."""

    status = 409
