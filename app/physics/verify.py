"""Does the object really end at X0? Simulated squeezes of a caging result's starts (issue 8).

``verify_caging`` squeezes, in the engine (``simulation``), the suggested starts of ``pin_configurations``
and configurations sampled uniformly inside the returned section (and outside it) at y = y0, and
reports how many end at the stable grasp X0: the caging set's claim is that every start inside does.
Outside the section nothing is promised (the caging set is a sufficient condition: a start above the
spill level can still slide into X0), so the outside rate measures how tight the section is.

Where a squeeze ends is judged like the core's quasi-static check (``squeeze.classify_squeeze``): at
X0 when within two cells of it, or in its basin's cells within the tolerance of g0. The rest pose is
also located among all basins of the result, up to the object's symmetry and the gripper's quarter
turn, as ``caging.related_minima`` relates minima.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from app.core.caging import CagingResult, Section, _symmetry_images
from app.core.geometry import FloatArray
from app.core.grasping import grasp_function
from app.core.pins import PinConfiguration
from app.core.squeeze import SqueezeOutcome, SqueezeResult, classify_squeeze, squeeze
from app.errors import InvalidInputError
from app.physics.simulation import (
    DEFAULT_SETTINGS,
    START_MODES,
    SimulationSettings,
    SqueezeSimulation,
    StartMode,
    convex_pieces,
    simulate_squeeze,
)

__all__ = [
    "DEFAULT_TIME_BUDGET_S",
    "Outcome",
    "RestBasin",
    "SampleResult",
    "Verification",
    "classify_simulation",
    "locate_rest",
    "sample_section",
    "verify_caging",
    "wedged",
]

DEFAULT_TIME_BUDGET_S = 5.0


class Outcome(Enum):
    """Where a simulated squeeze ends, in the core's terms (``SqueezeOutcome``) plus one of its own."""

    CAGED = "caged"  # at rest at the primary basin's X0
    IN_BASIN = "in_basin"  # at rest inside the primary basin, at a minimum shallower than the tolerance
    OTHER_MINIMUM = "other_minimum"
    ESCAPED = "escaped"
    WEDGED = "wedged"  # held at rest away from X0 with a pin inside a concavity, where g does not apply
    NOT_AT_REST = "not_at_rest"  # still moving after the step limit


@dataclass(frozen=True)
class RestBasin:
    """The basin whose minimum is nearest a pose, up to symmetry.

    ``family``/``member``: indices into ``result.families`` and its ``members``; ``distance_cells``: the
    Chebyshev distance, in grid cells (dx, dy, dtheta), from the pose's nearest symmetry image to that
    minimum; ``at_minimum``: within two cells (how ``related_minima`` matches minima); ``primary``: the
    primary basin's own X0 (no symmetry applied); ``primary_family``: the same grasp up to symmetry.
    """

    family: int | None
    member: int | None
    X0: tuple[float, float, float] | None
    distance_cells: float
    at_minimum: bool
    primary: bool
    primary_family: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "family": self.family,
            "member": self.member,
            "X0": None if self.X0 is None else list(self.X0),
            "distance_cells": _finite(self.distance_cells),
            "at_minimum": self.at_minimum,
            "primary": self.primary,
            "primary_family": self.primary_family,
        }


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _wrap(t: FloatArray) -> FloatArray:
    out: FloatArray = (t + math.pi) % (2 * math.pi) - math.pi
    return out


def locate_rest(result: CagingResult, X: tuple[float, float, float]) -> RestBasin:
    """The basin of ``result`` whose minimum is nearest ``X`` (any family), up to symmetry."""
    grid = result.grid
    steps = np.array([grid.dx, grid.dy, grid.dtheta])
    members = [(fi, mi, b) for fi, fam in enumerate(result.families) for mi, b in enumerate(fam.members)]
    if not members:
        return RestBasin(None, None, None, math.inf, False, False, False)
    X0s = np.array([b.X0 for _, _, b in members])
    images = _symmetry_images(np.array([X], dtype=np.float64), result.symmetry)[0]  # (K, 3)
    diff = images[:, None, :] - X0s[None, :, :]
    diff[..., 2] = _wrap(diff[..., 2])
    cheb = np.abs(diff / steps).max(axis=2)  # (K, B)
    best = np.unravel_index(int(np.argmin(cheb)), cheb.shape)
    fi, mi, basin = members[int(best[1])]
    distance = float(cheb[best])
    primary = result.primary
    at_primary = False
    if primary is not None:
        off = np.abs(np.array(X) - np.array(primary.X0))
        off[2] = abs(math.remainder(X[2] - primary.X0[2], 2 * math.pi))
        at_primary = bool((off / steps).max() <= 2.0)
    return RestBasin(
        family=fi,
        member=mi,
        X0=basin.X0,
        distance_cells=distance,
        at_minimum=distance <= 2.0,
        primary=at_primary,
        primary_family=fi == 0 and distance <= 2.0,
    )


WEDGE_TOLERANCE = 0.01  # of l: the engine's contacts overlap by its slop, far less than this


def wedged(result: CagingResult, sim: SqueezeSimulation) -> bool:
    """A pair ends closer than g's outermost crossing allows: one of its pins sits inside a concavity.

    g assumes each pin arrives from outside along its axis and stops at the outermost crossing; a pin
    that slid into a pocket while the object moved is held there by the pocket's walls instead.
    """
    slack = WEDGE_TOLERANCE * result.scale_mm
    return any(
        math.isfinite(m) and p < m - slack for p, m in zip(sim.openings, sim.model_openings, strict=True)
    )


def _near_region(result: CagingResult, X: tuple[float, float, float]) -> bool:
    """The grid cell nearest X, or one of its 26 neighbours, belongs to the primary basin.

    The continuous minimum of g often lies on a cliff of g (a pin on the lip of a concavity: the
    outermost crossing jumps there), so the nearest cell can be on the cliff's high side, outside the
    region, while the configuration is the basin's own bottom.
    """
    assert result.primary is not None
    grid = result.grid
    nx, ny, nt = grid.shape
    ix, iy, it = grid.nearest_cell(X)
    cells = [
        ((jx * ny) + jy) * nt + (it + c) % nt
        for jx in range(max(ix - 1, 0), min(ix + 2, nx))
        for jy in range(max(iy - 1, 0), min(iy + 2, ny))
        for c in (-1, 0, 1)
    ]
    return bool(np.isin(np.array(cells, dtype=np.int64), result.primary.region).any())


def classify_simulation(result: CagingResult, sim: SqueezeSimulation) -> Outcome:
    """Where a simulated squeeze ended, against the primary basin.

    CAGED: at rest at X0 by the core's rule (``classify_squeeze``: within two cells of X0, or in the
    basin's cells within the tolerance of g0), or next to the basin's cells (``_near_region``) with g
    no more than the tolerance above g0 (g at the result's pin radius). ESCAPED and NOT_AT_REST as the
    simulation says. Elsewhere at rest: WEDGED when a pin is inside a concavity (``wedged``); IN_BASIN
    next to the basin's cells below its spill level (a local minimum the flood absorbed, shallower
    than the tolerance); else OTHER_MINIMUM.
    """
    if sim.escaped:
        return Outcome.ESCAPED
    if not sim.at_rest:
        return Outcome.NOT_AT_REST
    primary = result.primary
    if primary is None:
        return Outcome.OTHER_MINIMUM
    path = np.array([sim.start, sim.final], dtype=np.float64)
    g_start, g_final = (float(v) for v in grasp_function(result.polygon, path, result.pin_radius))
    descent = SqueezeResult(path, np.array([g_start, g_final]), escaped=False)
    verdict = classify_squeeze(descent, primary, result.grid, result.tolerance)
    if verdict is SqueezeOutcome.CAGED:
        return Outcome.CAGED
    near = _near_region(result, sim.final)
    if near and g_final <= primary.g0 + result.tolerance:
        return Outcome.CAGED
    if wedged(result, sim):
        return Outcome.WEDGED
    return Outcome.IN_BASIN if near and g_final <= primary.sigma else Outcome.OTHER_MINIMUM


# ---------------------------------------------------------------------------------------------------
# sampling in the section plane


def _inside(section: Section, pts: FloatArray) -> np.ndarray[Any, np.dtype[np.bool_]]:
    """Even-odd test of (M, 2) [x, theta unwrapped] points against all rings of the section's pieces."""
    inside = np.zeros(len(pts), dtype=bool)
    px, py = pts[:, 0], pts[:, 1]
    for piece in section.pieces:
        for ring in (piece.exterior, *piece.holes):
            ax, ay = ring[:, 0], ring[:, 1]
            bx, by = np.roll(ax, -1), np.roll(ay, -1)
            crosses = (ay[None, :] > py[:, None]) != (by[None, :] > py[:, None])
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = ax[None, :] + (py[:, None] - ay[None, :]) * (bx - ax)[None, :] / (by - ay)[None, :]
            inside ^= (crosses & (px[:, None] < xc)).sum(axis=1) % 2 == 1
    return inside


def sample_section(
    result: CagingResult, n: int, rng: np.random.Generator, *, outside: bool = False
) -> FloatArray:
    """``n`` configurations (n, 3) [x, y0, theta wrapped] uniform inside the primary section (or, with
    ``outside``, uniform over the rest of the feasible plane y = y0, |x| <= R, one turn of theta).

    Rejection sampling in batches; fewer than ``n`` rows only when the region is (nearly) empty.
    """
    section = result.section
    if section is None or n <= 0:
        return np.zeros((0, 3))
    if outside:
        lo = np.array([result.grid.xs[0], section.thetas[0]])
        hi = np.array([result.grid.xs[-1], section.thetas[0] + 2 * math.pi])
    else:
        rings = np.concatenate([p.exterior for p in section.pieces])
        lo, hi = rings.min(axis=0), rings.max(axis=0)
    chosen: list[FloatArray] = []
    have = 0
    for _ in range(200):
        pts = lo + (hi - lo) * rng.random((max(4 * n, 64), 2))
        keep = _inside(section, pts) != outside
        if outside:
            X = np.column_stack([pts[:, 0], np.full(len(pts), section.y0), pts[:, 1]])
            keep &= np.isfinite(grasp_function(result.polygon, X, result.pin_radius))
        if keep.any():
            chosen.append(pts[keep])
            have += int(keep.sum())
        if have >= n:
            break
    if not chosen:
        return np.zeros((0, 3))
    pts = np.concatenate(chosen)[:n]
    return np.column_stack([pts[:, 0], np.full(len(pts), section.y0), _wrap(pts[:, 1])])


# ---------------------------------------------------------------------------------------------------
# verification


@dataclass(frozen=True)
class SampleResult:
    """One simulated start: ``kind`` "stable" | "tolerant" (the suggested starts), "inside", "outside";
    ``core``: the core's quasi-static verdict from the same start, when asked for."""

    kind: str
    X: tuple[float, float, float]
    outcome: Outcome
    rest: RestBasin
    simulation: SqueezeSimulation = field(repr=False)
    core: SqueezeOutcome | None = None

    @property
    def shove(self) -> tuple[float, float] | None:
        """How far the object moved (mm, rad) before both pairs touched: the far mode's real start."""
        touch = self.simulation.touch_config
        if touch is None:
            return None
        return (
            math.hypot(touch[0] - self.X[0], touch[1] - self.X[1]),
            abs(math.remainder(touch[2] - self.X[2], 2 * math.pi)),
        )

    @property
    def agrees(self) -> bool | None:
        """Physics and the core's descent reach the same verdict (caged / other minimum / escaped)."""
        if self.core is None:
            return None
        return _core_class(self.outcome) is self.core

    def to_dict(self) -> dict[str, Any]:
        sim = self.simulation
        return {
            "kind": self.kind,
            "start": list(self.X),
            "outcome": self.outcome.value,
            "final": list(sim.final),
            "openings_mm": [_finite(v) for v in sim.openings],
            "model_openings_mm": [_finite(v) for v in sim.model_openings],
            "at_rest": sim.at_rest,
            "escaped": sim.escaped,
            "escape_reason": sim.escape_reason,
            "asymmetry_mm": round(sim.asymmetry_mm, 4),
            "rest_basin": self.rest.to_dict(),
            "first_touch": sim.first_touch,
            "shove": None if self.shove is None else list(self.shove),
            "steps": sim.steps,
            "wall_ms": round(sim.wall_ms, 3),
            "core": None if self.core is None else self.core.value,
        }


def _core_class(outcome: Outcome) -> SqueezeOutcome:
    """The core's three verdicts: caged at X0, escaped, or resting anywhere else."""
    if outcome is Outcome.CAGED:
        return SqueezeOutcome.CAGED
    if outcome is Outcome.ESCAPED:
        return SqueezeOutcome.ESCAPED
    return SqueezeOutcome.OTHER_MINIMUM


def _rate(hits: int, n: int) -> float | None:
    return hits / n if n else None


@dataclass(frozen=True)
class Verification:
    """Simulated squeezes of one caging result in one start mode.

    ``inside_x0_rate``: fraction of the inside samples ending (at rest) at X0; ``outside_not_x0_rate``:
    fraction of the outside samples ending elsewhere (escaped, another minimum, or still moving);
    ``starts_ok``: every suggested start ends at X0. ``truncated``: the time budget ran out before every
    planned simulation ran (rates are over the ones that ran). ``core_agreement``: fraction of starts
    where the physics and the core's quasi-static descent agree (None unless asked for).
    """

    mode: StartMode
    seed: int
    samples: tuple[SampleResult, ...]
    time_s: float
    truncated: bool
    planned: int

    def _of(self, kind: str) -> list[SampleResult]:
        return [s for s in self.samples if s.kind == kind]

    @property
    def starts(self) -> list[SampleResult]:
        return [s for s in self.samples if s.kind not in ("inside", "outside")]

    @property
    def starts_ok(self) -> bool:
        return all(s.outcome is Outcome.CAGED for s in self.starts)

    @property
    def n_inside(self) -> int:
        return len(self._of("inside"))

    @property
    def n_outside(self) -> int:
        return len(self._of("outside"))

    @property
    def inside_x0_rate(self) -> float | None:
        inside = self._of("inside")
        return _rate(sum(s.outcome is Outcome.CAGED for s in inside), len(inside))

    @property
    def inside_basin_rate(self) -> float | None:
        """Inside samples ending at rest in X0's basin: at X0 or at a minimum the flood absorbed."""
        inside = self._of("inside")
        return _rate(sum(s.outcome in (Outcome.CAGED, Outcome.IN_BASIN) for s in inside), len(inside))

    @property
    def outcomes(self) -> dict[str, dict[str, int]]:
        """Counts of each outcome per kind of start."""
        counts: dict[str, dict[str, int]] = {}
        for s in self.samples:
            kind = "starts" if s.kind not in ("inside", "outside") else s.kind
            row = counts.setdefault(kind, {})
            row[s.outcome.value] = row.get(s.outcome.value, 0) + 1
        return counts

    @property
    def outside_not_x0_rate(self) -> float | None:
        outside = self._of("outside")
        return _rate(sum(s.outcome is not Outcome.CAGED for s in outside), len(outside))

    @property
    def outside_escape_rate(self) -> float | None:
        outside = self._of("outside")
        return _rate(sum(s.outcome is Outcome.ESCAPED for s in outside), len(outside))

    @property
    def outside_other_minimum_rate(self) -> float | None:
        outside = self._of("outside")
        return _rate(sum(s.outcome is Outcome.OTHER_MINIMUM for s in outside), len(outside))

    @property
    def core_agreement(self) -> float | None:
        judged = [s.agrees for s in self.samples if s.agrees is not None]
        return _rate(sum(judged), len(judged))

    @property
    def median_shove(self) -> tuple[float, float] | None:
        """Median (mm, rad) the object moved before both pairs touched, over the runs where both did."""
        shoves = [s.shove for s in self.samples if s.shove is not None]
        if not shoves:
            return None
        arr = np.array(shoves)
        return float(np.median(arr[:, 0])), float(np.median(arr[:, 1]))

    @property
    def median_ms(self) -> float | None:
        if not self.samples:
            return None
        return float(np.median([s.simulation.wall_ms for s in self.samples]))

    def to_dict(self, *, samples: bool = False) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "mode": self.mode,
            "seed": self.seed,
            "starts": [
                {"kind": s.kind, "outcome": s.outcome.value, "final": list(s.simulation.final)}
                for s in self.starts
            ],
            "starts_ok": self.starts_ok,
            "n_inside": self.n_inside,
            "n_outside": self.n_outside,
            "inside_x0_rate": self.inside_x0_rate,
            "inside_basin_rate": self.inside_basin_rate,
            "outside_not_x0_rate": self.outside_not_x0_rate,
            "outside_escape_rate": self.outside_escape_rate,
            "outside_other_minimum_rate": self.outside_other_minimum_rate,
            "outcomes": self.outcomes,
            "core_agreement": self.core_agreement,
            "time_s": round(self.time_s, 4),
            "median_squeeze_ms": None if self.median_ms is None else round(self.median_ms, 3),
            "median_shove": None if self.median_shove is None else list(self.median_shove),
            "truncated": self.truncated,
        }
        if samples:
            doc["samples"] = [s.to_dict() for s in self.samples]
        return doc


def verify_caging(
    result: CagingResult,
    pins: list[PinConfiguration],
    n_inside: int = 20,
    n_outside: int = 20,
    *,
    seed: int = 0,
    time_budget_s: float = DEFAULT_TIME_BUDGET_S,
    mode: StartMode = "contact",
    settings: SimulationSettings = DEFAULT_SETTINGS,
    compare_core: bool = False,
) -> Verification:
    """Simulate the suggested starts ``pins`` and ``n_inside`` (``n_outside``) configurations sampled
    inside (outside) the primary section, each squeezed in the engine in ``mode``.

    Deterministic for a ``seed`` (the engine is deterministic; the seed draws the samples) as long as
    the ``time_budget_s`` does not run out: then the remaining simulations are skipped and
    ``truncated`` is set. Order: the suggested starts, then inside and outside samples alternately, so
    a truncated run keeps both kinds. ``compare_core`` also runs the core's quasi-static squeeze from
    every start (slower: not counted against the budget's purpose, but inside it).
    """
    if mode not in START_MODES:
        raise InvalidInputError(f"start mode must be one of {START_MODES}, got {mode!r}")
    if not (math.isfinite(time_budget_s) and time_budget_s > 0):
        raise InvalidInputError(f"time_budget_s must be a finite number > 0, got {time_budget_s!r}")
    for name, n in (("n_inside", n_inside), ("n_outside", n_outside)):
        if not (isinstance(n, int) and 0 <= n <= 100_000):
            raise InvalidInputError(f"{name} must be a whole number in [0, 100000], got {n!r}")
    t0 = time.perf_counter()
    if result.primary is None or result.section is None:
        return Verification(mode, seed, (), time.perf_counter() - t0, False, 0)
    rng = np.random.default_rng(seed)
    inside = sample_section(result, n_inside, rng)
    outside = sample_section(result, n_outside, rng, outside=True)
    plan: list[tuple[str, tuple[float, float, float]]] = [(p.kind, p.X) for p in pins]
    for i in range(max(len(inside), len(outside))):
        if i < len(inside):
            plan.append(("inside", (float(inside[i, 0]), float(inside[i, 1]), float(inside[i, 2]))))
        if i < len(outside):
            plan.append(("outside", (float(outside[i, 0]), float(outside[i, 1]), float(outside[i, 2]))))
    pieces = convex_pieces(result.polygon)
    done: list[SampleResult] = []
    truncated = False
    for kind, X in plan:
        if time.perf_counter() - t0 > time_budget_s:
            truncated = True
            break
        sim = simulate_squeeze(result.polygon, X, result.pin_radius, mode, settings, pieces=pieces)
        core = None
        if compare_core:
            descent = squeeze(result.polygon, X, result.grid, result.pin_radius)
            core = classify_squeeze(descent, result.primary, result.grid, result.tolerance)
        done.append(
            SampleResult(kind, X, classify_simulation(result, sim), locate_rest(result, sim.final), sim, core)
        )
    return Verification(mode, seed, tuple(done), time.perf_counter() - t0, truncated, len(plan))
