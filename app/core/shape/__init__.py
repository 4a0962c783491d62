"""Shape context and similarity (SPEC §5): describe contours, match them, rank a knowledge base.

Belongie, Malik & Puzicha, "Shape matching and object recognition using shape contexts", PAMI
24(4), 2002, with the caging paper's similarity Sv (Su et al. 2019, Eq. 10-11).
"""

from app.core.shape.bullseye import bullseye
from app.core.shape.descriptor import ShapeDescriptor, describe
from app.core.shape.index import DEFAULT_SHORTLIST, IndexHit, ShapeIndex
from app.core.shape.matching import ShapeMatch, match, shape_context_distance
from app.core.shape.settings import ShapeContextSettings
from app.core.shape.similarity import similarity, similarity_weight

__all__ = [
    "DEFAULT_SHORTLIST",
    "IndexHit",
    "ShapeContextSettings",
    "ShapeDescriptor",
    "ShapeIndex",
    "ShapeMatch",
    "bullseye",
    "describe",
    "match",
    "shape_context_distance",
    "similarity",
    "similarity_weight",
]
