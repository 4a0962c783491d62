"""The validation suite: every shape's caging set checked by simulated squeezes (``cagenet validate``).

Per shape: the analytic caging set (``caging_set``), its suggested starts (``pin_configurations``),
the trust regime (``trust_regime``), and one ``verify_caging`` per start mode with the same seed (the
same samples in both modes), each also run through the core's quasi-static descent so that the
physics and the core can be compared start by start.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.core.caging import CageStatus, caging_set
from app.core.geometry import FloatArray
from app.core.pins import pin_configurations
from app.errors import CagenetError, InvalidInputError
from app.physics.simulation import (
    DEFAULT_SETTINGS,
    START_MODES,
    SimulationSettings,
    StartMode,
    pymunk_version,
)
from app.physics.trust import trust_regime
from app.physics.verify import Outcome, Verification, verify_caging

__all__ = [
    "BAR",
    "Shape",
    "ValidationReport",
    "ValidationRow",
    "builtin_shapes",
    "folder_shapes",
    "validate_shapes",
]

BAR = 0.98  # issue 8: inside the section -> X0, on the trusted shapes
_KB_SETS = ("paper", "novel")


@dataclass(frozen=True)
class Shape:
    name: str
    source: str
    polygon: FloatArray


def builtin_shapes(*, knowledge: bool = True) -> list[Shape]:
    """The golden and concave shapes, then (``knowledge``) every view of the built-in paper and novel
    objects (``build_knowledge_base``: read from its cache, or built, which takes a while when cold)."""
    from app.physics.shapes import CONCAVE, GOLDEN

    shapes = [Shape(n, "golden", p) for n, p in GOLDEN.items()]
    shapes += [Shape(n, "concave", p) for n, p in CONCAVE.items()]
    if knowledge:
        from app.knowledge import build_knowledge_base

        for kb_name in _KB_SETS:
            kb = build_knowledge_base(kb_name, progress=False)
            shapes += [Shape(v.name, kb_name, v.polygon_mm) for task in kb.tasks for v in task.views]
    return shapes


def folder_shapes(folder: Path) -> list[Shape]:
    """Every ``*.json`` polygon ({"points": [[x_mm, y_mm], ...]}, as ``cagenet cage`` reads) in a folder."""
    if not folder.is_dir():
        raise InvalidInputError(f"--shapes must be builtin or a folder, got {str(folder)!r}")
    shapes = []
    for path in sorted(folder.glob("*.json")):
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InvalidInputError(f"{path}: not a readable JSON file ({exc})") from None
        if not isinstance(doc, dict) or "points" not in doc:
            raise InvalidInputError(f'{path} must be a JSON object {{"points": [[x_mm, y_mm], ...]}}')
        shapes.append(Shape(str(doc.get("name") or path.stem), folder.name, np.asarray(doc["points"], float)))
    if not shapes:
        raise InvalidInputError(f"{folder} holds no *.json polygons")
    return shapes


@dataclass(frozen=True)
class ValidationRow:
    """One shape's verdicts: ``verifications`` per start mode (empty without a cage)."""

    name: str
    source: str
    status: str
    reason: str
    trust: dict[str, Any]
    verifications: dict[str, Verification]
    time_s: float

    def n_inside(self, mode: str) -> int:
        v = self.verifications.get(mode)
        return 0 if v is None else v.n_inside

    def rate(self, mode: str, attribute: str) -> float | None:
        v = self.verifications.get(mode)
        value = None if v is None else getattr(v, attribute)
        return None if value is None else float(value)

    def to_dict(self, *, samples: bool = False) -> dict[str, Any]:
        return {
            "name": self.name,
            "source": self.source,
            "status": self.status,
            "reason": self.reason,
            "trust": self.trust,
            "modes": {m: v.to_dict(samples=samples) for m, v in self.verifications.items()},
            "time_s": round(self.time_s, 3),
        }


def _pooled(rows: Iterable[ValidationRow], mode: str, kind: str, ok: Callable[[Any], bool]) -> dict[str, Any]:
    hits = n = 0
    for row in rows:
        v = row.verifications.get(mode)
        if v is None:
            continue
        picked = [s for s in v.samples if s.kind == kind]
        n += len(picked)
        hits += sum(ok(s) for s in picked)
    return {"rate": hits / n if n else None, "n": n}


@dataclass(frozen=True)
class ValidationReport:
    rows: tuple[ValidationRow, ...]
    modes: tuple[StartMode, ...]
    n_inside: int
    n_outside: int
    seed: int
    pin_radius: float
    settings: SimulationSettings
    time_s: float

    def summary(self) -> dict[str, Any]:
        """Pooled rates over the trusted and the untrusted caged shapes, per mode, and the shapes under
        the bar (inside -> X0 below 98 % in the contact mode)."""
        caged = [r for r in self.rows if r.verifications]
        groups = {
            "trusted": [r for r in caged if r.trust["trusted"]],
            "untrusted": [r for r in caged if not r.trust["trusted"]],
        }
        out: dict[str, Any] = {}
        for group, rows in groups.items():
            out[group] = {"shapes": len(rows)}
            for mode in self.modes:
                out[group][mode] = {
                    "inside_x0": _pooled(rows, mode, "inside", lambda s: s.outcome is Outcome.CAGED),
                    "inside_basin": _pooled(
                        rows, mode, "inside", lambda s: s.outcome in (Outcome.CAGED, Outcome.IN_BASIN)
                    ),
                    "outside_not_x0": _pooled(
                        rows, mode, "outside", lambda s: s.outcome is not Outcome.CAGED
                    ),
                }
        first = self.modes[0]
        out["below_bar"] = sorted(
            r.name for r in caged if (r.rate(first, "inside_x0_rate") or 0.0) < BAR and r.n_inside(first)
        )
        out["untrusted_shapes"] = sorted(r.name for r in groups["untrusted"])
        return out

    def to_dict(self, *, samples: bool = False) -> dict[str, Any]:
        return {
            "pymunk": pymunk_version(),
            "modes": list(self.modes),
            "n_inside": self.n_inside,
            "n_outside": self.n_outside,
            "seed": self.seed,
            "pin_radius_mm": self.pin_radius,
            "settings": {k: getattr(self.settings, k) for k in self.settings.__dataclass_fields__},
            "bar": BAR,
            "summary": self.summary(),
            "shapes": [r.to_dict(samples=samples) for r in self.rows],
            "time_s": round(self.time_s, 3),
        }

    def table_lines(self) -> list[str]:
        """The validation table, Markdown."""
        modes = self.modes

        def pct(v: float | None) -> str:
            return "-" if v is None else f"{100 * v:.0f}"

        head = ["shape", "solidity", "trusted"]
        head += [f"in->X0 {m}" for m in modes] + [f"in->basin {modes[0]}"]
        head += [f"out->not X0 {m}" for m in modes] + [f"agree {m}" for m in modes]
        head += ["starts ok", "shove far (mm)", "ms/squeeze"]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in self.rows:
            cells = [r.name, f"{r.trust['solidity']:.2f}", "yes" if r.trust["trusted"] else "**no**"]
            if not r.verifications:
                cells += ["no cage"] + ["-"] * (len(head) - 4)
                lines.append("| " + " | ".join(cells) + " |")
                continue
            cells += [pct(r.rate(m, "inside_x0_rate")) for m in modes]
            cells += [pct(r.rate(modes[0], "inside_basin_rate"))]
            cells += [pct(r.rate(m, "outside_not_x0_rate")) for m in modes]
            cells += [pct(r.rate(m, "core_agreement")) for m in modes]
            cells += ["/".join("yes" if r.verifications[m].starts_ok else "**no**" for m in modes)]
            far = r.verifications.get("far")
            shove = None if far is None else far.median_shove
            cells += ["-" if shove is None else f"{shove[0]:.1f}"]
            medians = [v.median_ms for v in r.verifications.values() if v.median_ms is not None]
            cells += [f"{np.median(medians):.0f}" if medians else "-"]
            lines.append("| " + " | ".join(cells) + " |")
        return lines


def validate_shapes(
    shapes: Sequence[Shape],
    *,
    n_inside: int = 20,
    n_outside: int = 20,
    seed: int = 0,
    pin_radius: float = 0.0,
    modes: Sequence[StartMode] = START_MODES,
    time_budget_s: float = 60.0,
    settings: SimulationSettings = DEFAULT_SETTINGS,
    progress: Callable[[ValidationRow], None] | None = None,
) -> ValidationReport:
    """Verify every shape's caging set in every start mode (``time_budget_s`` per shape and mode)."""
    t0 = time.perf_counter()
    rows = []
    for shape in shapes:
        t1 = time.perf_counter()
        try:
            result = caging_set(shape.polygon, pin_radius)
        except CagenetError as exc:
            raise InvalidInputError(f"shape {shape.name}: {exc}") from None
        trust = trust_regime(shape.polygon, result)
        verifications: dict[str, Verification] = {}
        if result.status is CageStatus.CAGED:
            pins = pin_configurations(result)
            for mode in modes:
                verifications[mode] = verify_caging(
                    result,
                    pins,
                    n_inside,
                    n_outside,
                    seed=seed,
                    time_budget_s=time_budget_s,
                    mode=mode,
                    settings=settings,
                    compare_core=True,
                )
        row = ValidationRow(
            shape.name,
            shape.source,
            result.status.value,
            result.reason,
            {k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else v) for k, v in trust.items()},
            verifications,
            time.perf_counter() - t1,
        )
        rows.append(row)
        if progress is not None:
            progress(row)
    return ValidationReport(
        tuple(rows), tuple(modes), n_inside, n_outside, seed, pin_radius, settings, time.perf_counter() - t0
    )
