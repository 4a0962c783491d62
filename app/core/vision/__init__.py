"""From a camera image to the object's silhouette in mm: decode, segment, outline (pure, no HTTP)."""

from app.core.vision.decode import DecodedImage, ImageFormat, decode_image
from app.core.vision.segment import Polarity, Segmentation, segment
from app.core.vision.silhouette import Silhouette, silhouette

__all__ = [
    "DecodedImage",
    "ImageFormat",
    "Polarity",
    "Segmentation",
    "Silhouette",
    "decode_image",
    "segment",
    "silhouette",
]
