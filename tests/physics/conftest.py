"""The physics tests need the optional engine; ``test_trust`` does not."""

from __future__ import annotations

from functools import cache

from app.core.caging import CagingResult, caging_set
from app.physics.shapes import validation_shapes


@cache
def physics_caging(name: str, pin_radius: float = 0.0) -> CagingResult:
    """Caging set of a validation shape (``app.physics.shapes``) on the default grid."""
    return caging_set(validation_shapes()[name], pin_radius=pin_radius)
