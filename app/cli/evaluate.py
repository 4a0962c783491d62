"""`cagenet eval`: learned caging sets against the exact ones (issue 5, "Evaluation").

A thin layer over ``app.training.evaluation``: it builds the knowledge base and the test sets, runs the
protocols in one ``Evaluator`` (so a later protocol reuses the shape matches and exact truths of an
earlier one) and prints the report's tables, or one JSON object. docs/learning.md explains the metrics
and the rows, and holds the numbers this command reproduces.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from app.cli.common import int_at_least, load_outline, positive, positive_int
from app.cli.learn import add_hyperparameter_options
from app.errors import InvalidInputError

# The library's names, repeated so that `cagenet --help` does not load it (a test keeps them equal).
PROTOCOLS = ("loo", "novel", "mpeg7", "curve")
ALL_METHODS = ("mtkr", "nearest_view", "weighted_mean", "single_task", "oracle_view", "encoding")
# The curve's default rows: the encoding's ceiling does not depend on the training objects.
CURVE_METHODS = ALL_METHODS[:5]
BUILTIN_SETS = ("paper", "extended", "novel")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".gif")
# Where the MPEG-7 png folder is looked for when --mpeg7 is not given: next to the working directory
# (the repository root, as the docs run it), then next to the source tree.
MPEG7_CANDIDATES = (
    Path("..") / "shared" / "data" / "mpeg7" / "png",
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "mpeg7" / "png",
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate learned caging sets against the exact ones (MTKR and baselines)",
        description="IoU, precision, X0 error and suggested-start success of the learned caging set, per "
        "test object and on average, for MTKR zero-shot and the baselines (docs/learning.md).",
    )
    p.add_argument(
        "--kb",
        default="paper",
        metavar="paper|extended|DIR",
        help="knowledge base to train on (default: paper)",
    )
    p.add_argument(
        "--novel",
        default="builtin",
        metavar="builtin|none|DIR",
        help="test set of the novel protocol and extra test set of the curve: the built-in mouse, mug and "
        "knife, none, or a folder of meshes, JSON polygons (SHAPE.json) and silhouette images or photos "
        "(one object each) (default: builtin)",
    )
    p.add_argument(
        "--protocol",
        nargs="+",
        choices=PROTOCOLS,
        default=["novel"],
        metavar="loo|novel|mpeg7|curve",
        help="one or more of: leave one object out, novel set, MPEG-7, learning curve (default: novel)",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        choices=ALL_METHODS,
        default=None,
        metavar="METHOD",
        help=f"rows, any of {', '.join(ALL_METHODS)} (default: all; the curve leaves out encoding)",
    )
    add_hyperparameter_options(p)
    p.add_argument(
        "--no-starts", action="store_true", help="skip the squeeze check of the suggested starts (faster)"
    )
    m = p.add_argument_group("MPEG-7 protocol")
    m.add_argument(
        "--mpeg7",
        default=None,
        metavar="DIR",
        help="the MPEG-7 CE-Shape-1 png folder (default: ../shared/data/mpeg7/png when present)",
    )
    m.add_argument(
        "--mpeg7-per-class", type=positive_int, default=2, metavar="N", help="images per class (default 2)"
    )
    m.add_argument(
        "--mpeg7-size", type=positive, default=60.0, metavar="MM", help="largest extent of a silhouette (60)"
    )
    c = p.add_argument_group("curve protocol (default: the library's)")
    c.add_argument("--curve-sizes", type=int_at_least(2), nargs="+", default=None, metavar="N")
    c.add_argument("--curve-seeds", type=positive_int, default=None, metavar="N")
    c.add_argument("--curve-holdout", type=positive_int, default=None, metavar="N", help="held-out objects")
    p.add_argument(
        "--mm-per-px", type=positive, default=1.0, metavar="S", help="scale of the images in --novel DIR (1)"
    )
    p.add_argument("--workers", type=positive_int, default=None, metavar="N", help="label processes")
    p.add_argument("--json", action="store_true", help="the last line of stdout is one JSON object")
    p.set_defaults(run=run)


def _mpeg7_dir(args: argparse.Namespace, protocols: list[str]) -> Path | None:
    if "mpeg7" not in protocols:
        return None
    if args.mpeg7 is not None:
        folder = Path(args.mpeg7)
        if not folder.is_dir():
            raise InvalidInputError(f"--mpeg7 must be the MPEG-7 png folder, got {args.mpeg7} (not a folder)")
        return folder
    for candidate in MPEG7_CANDIDATES:
        if candidate.is_dir():
            return candidate
    raise InvalidInputError(
        f"protocol mpeg7 needs the MPEG-7 CE-Shape-1 png folder: pass --mpeg7 DIR ({MPEG7_CANDIDATES[0]} "
        "does not exist)"
    )


def _novel_folder(args: argparse.Namespace) -> Path | None:
    """The folder of --novel DIR (checked before anything is built), None for a built-in set or none."""
    if args.novel in ("builtin", "none", *BUILTIN_SETS):
        return None
    folder = Path(args.novel)
    if not folder.is_dir():
        raise InvalidInputError(f"--novel must be builtin, none or a folder, got {args.novel!r}")
    return folder


def _novel_set(args: argparse.Namespace, settings: Any) -> Any:
    """The test set of "novel" and "curve", labelled with the knowledge base's label settings: built in,
    or a folder of meshes and JSON polygons (as ``--kb DIR``) and images (one object of one view each)."""
    from app.knowledge import (
        KnowledgeBase,
        build_knowledge_base,
        default_cache_dir,
        knowledge_base_from_folder,
        object_from_polygons,
    )

    label = {
        "pin_radius_mm": settings.pin_radius_mm,
        "grid_shape": settings.grid_shape,
        "m_x": settings.m_x,
        "m_y": settings.m_y,
    }
    folder = _novel_folder(args)
    if folder is None:
        return build_knowledge_base(
            "novel" if args.novel == "builtin" else args.novel, workers=args.workers, **label
        )
    # Case keys inside the Evaluator are "<test set name>:<object>:<view>", and "kb" and "mpeg7" are
    # the names of the other test sets: a folder of either name must not share their keys.
    name = folder.resolve().name
    name = f"novel {name}" if name in ("kb", "mpeg7") else name
    kb = knowledge_base_from_folder(folder, name=name, workers=args.workers, **label)
    objects = list(kb.objects)
    for path in sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES):
        outline_px = load_outline(str(path))
        points_mm = [(args.mm_per_px * u, -args.mm_per_px * v) for u, v in outline_px]  # y up
        objects.append(
            object_from_polygons(
                path.stem,
                [points_mm],
                description="silhouette image",
                source=str(path),
                settings=settings,
                cache_dir=default_cache_dir(),
                workers=args.workers,
            )
        )
    if not objects:
        raise InvalidInputError(f"--novel {args.novel} holds no meshes, JSON polygons or images")
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise InvalidInputError(f"--novel {args.novel}: object names must be unique, got {sorted(names)}")
    objects.sort(key=lambda o: Path(o.source).name)  # file name order, as a --kb folder
    return KnowledgeBase(kb.name, tuple(objects), kb.settings, kb.timings_s)


def _describe(kb: Any) -> dict[str, Any]:
    return {
        "name": kb.name,
        "objects": len(kb.objects),
        "views": len(kb.views),
        "caged_views": sum(v.caged for v in kb.views),
    }


def _protocol_doc(report: Any) -> dict[str, Any]:
    doc = report.as_dict()
    objects: dict[str, dict[str, Any]] = {}
    for row in doc["objects"]:
        objects.setdefault(row["object"], {})[row["method"]] = row
    return {
        "knowledge_base": doc["knowledge_base"],
        "test_set": doc["test_set"],
        "methods": doc["methods"],
        "overall": {row["method"]: row for row in doc["overall"]} if doc["views"] else {},
        "objects": objects,
        "curve": doc["curve"],
        "curve_table": [
            {"method": m, "test_set": t, "n_objects": n, "iou_mean": mean, "iou_std": std, "seeds": k}
            for m, t, n, mean, std, k in report.curve_table()
        ],
        "settings": doc["settings"],
        "seconds": report.timings_s["total"],
    }


def run(args: argparse.Namespace) -> int:
    from app.knowledge import build_knowledge_base, default_cache_dir
    from app.training import hyperparameters
    from app.training.evaluation import Evaluator, mpeg7_knowledge_base

    started = time.perf_counter()
    protocols = list(dict.fromkeys(args.protocol))
    if "novel" in protocols and args.novel == "none":
        raise InvalidInputError("protocol novel needs a test set: --novel builtin or --novel DIR")
    mpeg7_dir = _mpeg7_dir(args, protocols)
    _novel_folder(args)
    hp, zs = hyperparameters(args)
    curve = {
        name: getattr(args, f"curve_{name}")
        for name in ("sizes", "seeds", "holdout")
        if getattr(args, f"curve_{name}") is not None
    }
    seconds: dict[str, float] = {}

    kb = build_knowledge_base(args.kb, workers=args.workers)
    seconds["knowledge_base"] = time.perf_counter() - started
    novel = None
    if args.novel != "none" and ("novel" in protocols or "curve" in protocols):
        t = time.perf_counter()
        novel = _novel_set(args, kb.settings)
        seconds["novel_set"] = time.perf_counter() - t  # building it; "novel" is the protocol
    mpeg7 = None
    if mpeg7_dir is not None:
        t = time.perf_counter()
        mpeg7 = mpeg7_knowledge_base(
            mpeg7_dir,
            kb.settings,
            per_class=args.mpeg7_per_class,
            size_mm=args.mpeg7_size,
            cache_dir=default_cache_dir(),
            workers=args.workers,
            progress=True,
        )
        seconds["mpeg7_set"] = time.perf_counter() - t
    print(
        f"knowledge base {kb.name}: {len(kb.objects)} objects, {len(kb.views)} views",
        file=sys.stderr,
    )

    evaluator = Evaluator(kb, zs.shape, progress=True)
    reports = {}
    for protocol in protocols:
        methods = args.methods or (CURVE_METHODS if protocol == "curve" else ALL_METHODS)
        reports[protocol] = evaluator.run(
            protocol,
            novel=mpeg7 if protocol == "mpeg7" else novel,
            hyperparameters=hp,
            zero_shot_settings=zs,
            methods=methods,
            check_starts=not args.no_starts,
            **{f"curve_{k}": v for k, v in curve.items()},
        )
        seconds[protocol] = reports[protocol].timings_s["total"]
    seconds["total"] = time.perf_counter() - started

    if args.json:
        doc = {
            "knowledge_base": _describe(kb),
            "novel": None if novel is None else _describe(novel),
            "mpeg7": None if mpeg7 is None else {**_describe(mpeg7), "folder": str(mpeg7_dir)},
            "settings": {
                "protocols": protocols,
                "hyperparameters": hp.as_dict(),
                "zero_shot": zs.as_dict(),
                "label_settings": kb.settings.token(),
                "check_starts": not args.no_starts,
                "mpeg7_per_class": args.mpeg7_per_class,
                "mpeg7_size_mm": args.mpeg7_size,
                "mm_per_px": args.mm_per_px,
            },
            "protocols": {name: _protocol_doc(r) for name, r in reports.items()},
            "seconds": seconds,
        }
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    # (an unset extrapolate is decided per fit: on where the views outnumber the L step's unknowns)
    settings = {**hp.as_dict(), "extrapolate": "auto" if hp.extrapolate is None else hp.extrapolate}
    hp_text = ", ".join(f"{k} {v}" for k, v in settings.items() if v is not None)
    print(f"MTKR: {hp_text}")
    print(f"zero shot: d_thd {zs.d_thd:g}, gamma {zs.gamma:g}, shortlist {zs.shortlist}")
    print()
    for name, report in reports.items():
        print(report.markdown())
        print(f"({name}: {seconds[name]:.1f} s)")
        print()
    print(f"total {seconds['total']:.1f} s")
    return 0
