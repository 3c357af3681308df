"""Errors shared by the object-file parser (`sim.objects`) and the geometry checks
(`sim.geometry`). A module below both, so neither has to import the other for it."""
from __future__ import annotations


class ObjectFileError(ValueError):
    """An object file is missing, unreadable or invalid. The message names the field."""
