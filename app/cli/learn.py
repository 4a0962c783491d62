"""`cagenet train` and `cagenet models`: build model versions from a knowledge base, list them."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from app.cli.common import int_at_least, non_negative, positive


def register(sub: Any) -> None:
    train = sub.add_parser("train", help="train a model version on a knowledge base")
    train.add_argument(
        "--kb", default="paper", metavar="paper|extended|DIR", help="knowledge base (default: paper)"
    )
    _add_store_option(train)
    add_hyperparameter_options(train)
    train.add_argument("--workers", type=int_at_least(1), default=None, metavar="N", help="label processes")
    train.add_argument(
        "--created-at",
        default=None,
        metavar="ISO8601",
        help="manifest date (fixed: the rebuild is then bit-for-bit identical)",
    )
    train.add_argument("--no-default", action="store_true", help="do not make the new version the default")
    train.set_defaults(run=run_train)

    models = sub.add_parser("models", help="list the model versions in the store")
    _add_store_option(models)
    models.add_argument("--json", action="store_true", help="print one JSON object")
    models.set_defaults(run=run_models)


def add_hyperparameter_options(p: argparse.ArgumentParser) -> None:
    """The flags of app.training.HYPERPARAMETER_NAMES (read back with app.training.hyperparameters)."""
    g = p.add_argument_group("hyperparameters (default: the library's)")
    g.add_argument("--latent-k", type=int_at_least(1), default=None, metavar="K", help="basis size")
    g.add_argument("--mu", type=non_negative, default=None, help="L1 weight on the codes S")
    g.add_argument("--lam", type=non_negative, default=None, help="Frobenius weight on the basis L")
    g.add_argument("--bandwidth-factor", type=positive, default=None, metavar="F", help="kernel width")
    g.add_argument("--design", choices=["constant", "linear", "quadratic"], default=None)
    g.add_argument(
        "--extrapolate",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="try a step past each round's end, kept where it lowers the objective (default: on where "
        "the views outnumber the unknowns of the L step, i.e. large knowledge bases)",
    )
    g.add_argument("--d-thd", type=positive, default=None, metavar="D", help="similarity threshold")
    g.add_argument("--gamma", type=positive, default=None, help="similarity weight exponent")
    g.add_argument(
        "--shortlist",
        type=int_at_least(1),
        default=None,
        metavar="N",
        help="views fully matched per prediction (fewer: faster, and a task none of whose views is "
        "among them gets no weight)",
    )


def _add_store_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--store", default=None, metavar="PATH", help="model store (default: $CAGENET_STORE or ./model_store)"
    )


def store_from(args: argparse.Namespace) -> Any:
    from app.store import ModelStore
    from app.training import default_store_path

    return ModelStore(Path(args.store) if args.store else default_store_path())


def run_train(args: argparse.Namespace) -> int:

    from app.knowledge import build_knowledge_base
    from app.training import hyperparameters, train_model

    hp, zs = hyperparameters(args)
    store = store_from(args)
    started = time.perf_counter()
    kb = build_knowledge_base(args.kb, workers=args.workers)
    built = time.perf_counter()
    version = train_model(kb, store, hp, zs, make_default=not args.no_default, created_at=args.created_at)
    done = time.perf_counter()
    print(
        f"knowledge base {kb.name}: {len(kb.objects)} objects, {len(kb.views)} views "
        f"({built - started:.1f} s); trained in {done - built:.1f} s",
        file=sys.stderr,
    )
    print(version)
    return 0


def run_models(args: argparse.Namespace) -> int:
    store = store_from(args)
    infos = store.versions()
    if args.json:
        doc = {
            "store": str(store.root),
            "default": store.default_version(),
            "versions": [
                {
                    "version": i.version,
                    "created_at": i.created_at,
                    "is_default": i.is_default,
                    "valid": i.valid,
                    "reason": i.reason,
                }
                for i in infos
            ],
        }
        json.dump(doc, sys.stdout)
        sys.stdout.write("\n")
        return 0
    if not infos:
        print(f"no model versions in {store.root}")
    for i in infos:
        mark = "*" if i.is_default else " "
        kb = (i.metadata or {}).get("knowledge_base", {}).get("name", "?") if i.valid else "?"
        state = "ok" if i.valid else f"INVALID: {i.reason}"
        print(f"{mark} {i.version}  {i.created_at}  kb {kb}  {state}")
    return 0
