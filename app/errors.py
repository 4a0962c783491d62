"""One error family for every layer. HTTP status codes are assigned in exactly one place (the API)."""


class CagenetError(Exception):
    """Base of every error cagenet raises on purpose."""


class InvalidInputError(CagenetError, ValueError):
    """An argument is out of range or malformed; the message names it, the expected and actual value."""


class InvalidPolygonError(InvalidInputError):
    """A polygon that cannot be an object silhouette: too few points, NaN, zero area, self-intersecting."""


class ImageError(InvalidInputError):
    """An image that cannot be used as it is."""


class ImageDecodeError(ImageError):
    """The bytes are not a complete image of a supported type (empty, truncated, corrupt)."""


class UnsupportedImageTypeError(ImageError):
    """The content is not PNG, JPEG, BMP or TIFF (decided by the bytes, not the file name)."""


class ImageTooLargeError(ImageError):
    """More bytes or pixels than the configured limits; refused before the full decode."""


class SegmentationError(CagenetError):
    """The image decodes, but no single trustworthy object silhouette comes out of it."""


class NoObjectError(SegmentationError):
    """Nothing in the image (or the region of interest) stands out from the background."""


class SeveralObjectsError(SegmentationError):
    """More than one comparable object: the caller must say which (a region of interest)."""

    def __init__(self, message: str, bboxes: list[tuple[int, int, int, int]]) -> None:
        super().__init__(message)
        self.bboxes = bboxes

    @property
    def count(self) -> int:
        return len(self.bboxes)


class ObjectCutError(SegmentationError):
    """The object touches the image (or region-of-interest) border, so its outline is incomplete."""


class ObjectTooSmallError(SegmentationError):
    """The object covers too few pixels for a trustworthy contour."""
