"""One silhouette against many stored views: a cheap shortlist, then full matching (SPEC §5-6).

The cascade:

1. cheap distance to every stored view at once: Belongie's nearest-neighbour shape-context cost,
   with the chi-square replaced by the squared Hellinger distance h(a, b) = 1 - sum sqrt(a b)
   (for normalised histograms). h is a dot product of square-rooted histograms, so the costs of the
   query against all N views are one matrix product, and h <= chi-square <= 2 h bin by bin sum, so
   it ranks like the chi-square. No warp, no assignment.
2. full ``match`` (correspondences, TPS, d_p) on the ``shortlist`` views with the lowest cheap
   distance; the others are not matched.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from app.core.shape.descriptor import ShapeDescriptor, mirrored
from app.core.shape.matching import ShapeMatch, match
from app.core.shape.settings import ShapeContextSettings
from app.errors import InvalidInputError

FloatArray = NDArray[np.float64]

__all__ = ["DEFAULT_SHORTLIST", "IndexHit", "ShapeIndex"]

DEFAULT_SHORTLIST = 50
# views per matrix product: 2 orientations x 256 views x 100 x 100 points of float32 is 20 MB
_CHUNK_VIEWS = 256


@dataclass(frozen=True)
class IndexHit:
    """One stored view in a query's ranking.

    Attributes
    ----------
    index : int
        Position of the view in the index (the order of the descriptors it was built from).
    distance : float
        d_p of the full match, +inf for a view outside the shortlist (never fully matched).
    cheap_distance : float
        The shortlist distance (Hellinger nearest-neighbour cost, in [0, 2]); computed for every view.
    match : ShapeMatch or None
        The full match, for shortlisted views.
    """

    index: int
    distance: float
    cheap_distance: float
    match: ShapeMatch | None


class ShapeIndex:
    """Stored views' descriptors, stacked once for fast queries.

    Parameters
    ----------
    descriptors : sequence of ShapeDescriptor
        The stored views, all described with ``settings``; at least one.
    settings : ShapeContextSettings, optional
        Defaults to ``ShapeContextSettings()``.
    """

    def __init__(self, descriptors: Sequence[ShapeDescriptor], settings: ShapeContextSettings | None = None):
        self.settings = ShapeContextSettings() if settings is None else settings
        views = tuple(descriptors)
        if not views:
            raise InvalidInputError("descriptors must hold at least one ShapeDescriptor, got none")
        key = self.settings.descriptor_key()
        for k, d in enumerate(views):
            if not isinstance(d, ShapeDescriptor):
                raise InvalidInputError(f"descriptors[{k}] must be a ShapeDescriptor, got {type(d).__name__}")
            if d.key != key:
                raise InvalidInputError(
                    f"descriptors[{k}] was described with other settings ({d.key}) than {key}"
                )
        self.descriptors = views
        # (K, N n) float32: a query's Bhattacharyya coefficients against every stored point are one
        # matrix product; single precision halves the memory traffic of this (memory-bound) stage,
        # and its 1e-7 rounding does not matter for a shortlist
        stacked = np.concatenate([d.sqrt_histograms for d in views], axis=0)
        self._flat = np.ascontiguousarray(stacked.T, dtype=np.float32)
        self._flat.setflags(write=False)

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def size(self) -> int:
        """Number of stored views."""
        return len(self.descriptors)

    def cheap_distances(
        self, descriptor: ShapeDescriptor, flipped: ShapeDescriptor | None = None
    ) -> FloatArray:
        """(N,) shortlist distance of ``descriptor`` to every view (with mirror: the better of the two;
        ``flipped`` is its mirror image when the caller has it)."""
        self._check(descriptor)
        queries = [descriptor.sqrt_histograms]
        if self.settings.mirror:
            flip = mirrored(descriptor, self.settings) if flipped is None else flipped
            queries.append(flip.sqrt_histograms)
        q = np.concatenate(queries, axis=0).astype(np.float32)
        r, n = len(queries), self.settings.n_points
        out = np.empty(len(self))
        for start in range(0, len(self), _CHUNK_VIEWS):
            stop = min(len(self), start + _CHUNK_VIEWS)
            # bc[o, i, v, j] = sum_k sqrt(q_ik s_jk) for query orientation o and point j of view v
            bc = (q @ self._flat[:, start * n : stop * n]).reshape(r, n, stop - start, n)
            # nearest neighbour = largest coefficient; h = 1 - bc, clipped against rounding above 1
            near_q = np.maximum(1.0 - bc.max(axis=3), 0.0).mean(axis=1)  # (r, B)
            near_v = np.maximum(1.0 - bc.max(axis=1), 0.0).mean(axis=2)  # (r, B)
            out[start:stop] = (near_q + near_v).min(axis=0)
        return out

    def _check(self, descriptor: ShapeDescriptor) -> None:
        if not isinstance(descriptor, ShapeDescriptor):
            raise InvalidInputError(f"descriptor must be a ShapeDescriptor, got {type(descriptor).__name__}")
        if descriptor.key != self.settings.descriptor_key():
            raise InvalidInputError(
                f"descriptor was described with other settings ({descriptor.key}) than the index's "
                f"({self.settings.descriptor_key()})"
            )

    def query(
        self,
        descriptor: ShapeDescriptor,
        shortlist: int | None = DEFAULT_SHORTLIST,
        *,
        threads: int = 1,
    ) -> list[IndexHit]:
        """Rank every stored view by its similarity to ``descriptor``.

        Parameters
        ----------
        descriptor : ShapeDescriptor
            The query, described with the index's settings. It is ``a`` of ``match(a, view)``: the
            query is warped onto each view.
        shortlist : int or None
            How many views (lowest cheap distance) get the full match; None matches every view
            (exhaustive, the cheap stage only fills ``cheap_distance``).
        threads : int
            Threads for the full matches. The matching kernels release the GIL (three quarters of a
            match's time), so two threads on two idle cores nearly halve one query's latency; under
            concurrent queries they only add contention, so the default is 1. Same result either way.

        Returns
        -------
        list of IndexHit, one per stored view
            The fully matched views first by increasing d_p, then the rest by increasing cheap
            distance; ties by index.
        """
        if shortlist is not None and (
            isinstance(shortlist, bool) or not isinstance(shortlist, int) or shortlist < 1
        ):
            raise InvalidInputError(f"shortlist must be a positive integer or None, got {shortlist!r}")
        # the query's mirror image once, not once per view
        flip = mirrored(descriptor, self.settings) if self.settings.mirror else None
        cheap = self.cheap_distances(descriptor, flip)
        order = np.argsort(cheap, kind="stable")
        chosen = order if shortlist is None else order[:shortlist]
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise InvalidInputError(f"threads must be a positive integer, got {threads!r}")

        def one(i: int) -> ShapeMatch:
            return match(descriptor, self.descriptors[i], self.settings, a_mirrored=flip)

        views = [int(i) for i in chosen]
        if threads == 1 or len(views) < 2:
            matched = {i: one(i) for i in views}
        else:
            with ThreadPoolExecutor(min(threads, len(views))) as pool:
                matched = dict(zip(views, pool.map(one, views), strict=True))
        hits = [
            IndexHit(
                index=i,
                distance=matched[i].distance if i in matched else np.inf,
                cheap_distance=float(cheap[i]),
                match=matched.get(i),
            )
            for i in range(len(self))
        ]
        hits.sort(key=lambda h: (h.distance, h.cheap_distance, h.index))
        return hits
