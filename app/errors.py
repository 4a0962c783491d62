"""One error family for every layer. HTTP status codes are assigned in exactly one place (the API)."""


class CagenetError(Exception):
    """Base of every error cagenet raises on purpose."""


class InvalidInputError(CagenetError, ValueError):
    """An argument is out of range or malformed; the message names it, the expected and actual value."""


class InvalidPolygonError(InvalidInputError):
    """A polygon that cannot be an object silhouette: too few points, NaN, zero area, self-intersecting."""
