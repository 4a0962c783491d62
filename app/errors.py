"""One error family for every layer. HTTP status codes are assigned in exactly one place (the API)."""

from typing import Any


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


class InvalidNameError(InvalidInputError):
    """A version, object, model or array name that is not safe as one path component; refused before any
    file is touched."""


class PhysicsUnavailableError(CagenetError):
    """pymunk, the optional physics engine, is not installed (``pip install 'cagenet[physics]'``)."""


class StoreError(CagenetError):
    """The model store cannot do what was asked (base of the store's errors)."""


class StoreBusyError(StoreError):
    """The store's write lock was not acquired within the timeout (another process is writing)."""


class VersionNotFoundError(StoreError, LookupError):
    """No model version of that name exists in the store."""


class ObjectNotFoundError(StoreError, LookupError):
    """No uploaded knowledge-base object of that name exists."""


class NoDefaultModelError(StoreError):
    """The store has no default version yet (nothing was promoted)."""


class StoreConflictError(StoreError):
    """The request contradicts the store's state, e.g. deleting the default version."""


class CorruptStoreError(StoreError):
    """A file of the store is damaged or was edited: it is refused, never served.

    ``path`` is the file (or folder) that failed and ``reason`` what failed about it.
    """

    def __init__(self, message: str, *, path: str, reason: str) -> None:
        super().__init__(message)
        self.path = path
        self.reason = reason


class CorruptVersionError(CorruptStoreError):
    """A model version fails its checks (manifest seal, schema, sha256 of the arrays, layout)."""

    def __init__(self, message: str, *, version: str, path: str, reason: str) -> None:
        super().__init__(message, path=path, reason=reason)
        self.version = version


class UnsupportedSchemaError(CorruptVersionError):
    """A manifest written with a schema_version this cagenet cannot read (newer, or no migration path).

    Not damage, but not servable either, so it is refused like a corrupt version.
    """


class CalibrationError(InvalidInputError):
    """A camera or robot calibration that is refused: the message gives the numbers behind the refusal.

    ``numbers`` holds them as plain values (errors in px and mm, counts, ids) for callers that report
    them (the service adds them to its problem document).
    """

    def __init__(self, message: str, **numbers: Any) -> None:
        super().__init__(message)
        self.numbers: dict[str, Any] = numbers


class MissingMarkersError(CalibrationError):
    """Too few of the layout's markers were found in the image (none, or fewer than the minimum)."""


class DuplicateMarkerError(CalibrationError):
    """A marker id occurs twice: in the layout, or detected twice in the image."""


class CollinearPointsError(CalibrationError):
    """Calibration points (nearly) on one line: a plane's homography or a rigid transform is undefined."""


class IllConditionedCalibrationError(CalibrationError):
    """The points do not pin the transform down: near-degenerate geometry, coincident points, a mirrored
    table frame, or points on both sides of the camera's horizon."""


class CalibrationAccuracyError(CalibrationError):
    """The fitted transform leaves residuals above the accepted threshold (reprojection or fit error)."""


class CalibrationNotFoundError(StoreError, LookupError):
    """No stored calibration of that name (or version)."""
