"""What the object-file parser (`sim.objects`) and the geometry checks (`sim.geometry`)
share: the error they raise and the smallest feature they accept. A module below both,
so neither has to import the other for it."""
from __future__ import annotations


class ObjectFileError(ValueError):
    """An object file is missing, unreadable or invalid. The message names the field."""


#: Smallest plug feature (mm): rect sides and circle diameters must exceed it, and so must
#: any profile's largest inscribed circle (a polygon or union as thin as a hair is refused).
MIN_FEATURE_MM = 0.5
