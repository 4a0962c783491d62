"""Model versions: list, inspect, train from the knowledge base, promote, delete."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, Request, Response

from app.api.auth import TokenFirstRoute, require_writer
from app.api.problems import ProblemError, problem_responses
from app.api.schemas import ModelInfo, ModelList, TrainRequest
from app.api.state import ServiceState, service_state
from app.errors import CorruptVersionError
from app.store import VersionInfo, validate_version_name

router = APIRouter(prefix="/v1/models", tags=["models"], route_class=TokenFirstRoute)


def _info(info: VersionInfo, *, full: bool = False) -> dict[str, Any]:
    meta = info.metadata or {}
    kb = meta.get("knowledge_base")
    summary = None
    if isinstance(kb, dict):
        objects = kb.get("objects", [])
        summary = {
            "name": kb.get("name"),
            "objects": len(objects),
            "views": sum(len(o.get("views", [])) for o in objects),
        }
    return {
        "version": info.version,
        "created_at": info.created_at,
        "is_default": info.is_default,
        "valid": info.valid,
        "reason": info.reason,
        "knowledge_base": summary,
        "metadata": meta if full else None,
        "links": {"self": f"/v1/models/{info.version}", "default": f"/v1/models/{info.version}/default"},
    }


def _find(state: ServiceState, version: str) -> VersionInfo:
    from app.errors import VersionNotFoundError

    validate_version_name(version)
    for info in state.store.versions():
        if info.version == version:
            return info
    raise VersionNotFoundError(f"no model version {version} in the store")


@router.get("", response_model=ModelList)
def list_models(request: Request) -> dict[str, Any]:
    state = service_state(request)
    infos = state.store.versions()
    default = next((i.version for i in infos if i.is_default), None)
    return {"default": default, "versions": [_info(i) for i in infos]}


def _refused(error: CorruptVersionError, status: int) -> ProblemError:
    """The problem of a version that fails its checks, naming the file and the damage (not the
    server's path to it)."""
    file = Path(error.path).name
    return ProblemError(
        status,
        "corrupt-model",
        "Model version refused",
        f"model version {error.version} is refused: {file}: {error.reason}",
        version=error.version,
        file=file,
        reason=error.reason,
    )


@router.get(
    "/{version}",
    response_model=ModelInfo,
    responses=problem_responses(404, 422, 503),
    description="503 `corrupt-model` when the version fails its checks (a damaged or edited file): "
    "the problem names the file and the damage. The version is then never served; the listing shows "
    "it with `valid: false` once its manifest or size gives it away.",
)
def get_model(version: str, request: Request) -> dict[str, Any]:
    state = service_state(request)
    info = _find(state, version)
    try:
        # the listing reads manifests only; one version's page checks every byte, as serving it would
        state.store.load(version)
    except CorruptVersionError as error:
        raise _refused(error, 503) from None
    return _info(info, full=True)


def _train(state: ServiceState, body: TrainRequest) -> str:
    from app.knowledge import build_knowledge_base
    from app.knowledge.base import KnowledgeBase, knowledge_base_from_folder
    from app.training import hyperparameters, train_model

    mtkr, zero_shot = hyperparameters(body.hyperparameters)
    cache = state.settings.label_cache
    workers = state.settings.label_workers
    kb = build_knowledge_base(body.knowledge_base, cache_dir=cache, workers=workers, progress=False)
    if body.include_objects and state.objects.list():
        uploaded = knowledge_base_from_folder(
            state.objects.root, cache_dir=cache, workers=workers, progress=False
        )
        kb = KnowledgeBase(f"{kb.name}+objects", kb.objects + uploaded.objects, kb.settings)
    return train_model(kb, state.store, mtkr, zero_shot, make_default=body.make_default)


@router.post(
    "",
    response_model=ModelInfo,
    status_code=201,
    dependencies=[Depends(require_writer)],
    responses=problem_responses(400, 401, 403, 409, 422, 503),
    summary="Train a new version on the knowledge base (built-in set plus uploaded objects)",
)
def train(body: TrainRequest, request: Request, response: Response) -> dict[str, Any]:
    state = service_state(request)
    version = _train(state, body)
    response.headers["Location"] = f"/v1/models/{version}"
    return _info(_find(state, version), full=True)


@router.post(
    "/{version}/default",
    response_model=ModelInfo,
    dependencies=[Depends(require_writer)],
    responses=problem_responses(401, 403, 404, 409, 422, 503),
    summary="Make a version the default (checked first: a damaged version is refused)",
)
def promote(version: str, request: Request) -> dict[str, Any]:
    state = service_state(request)
    try:
        state.store.set_default(version)  # verifies the version in full first
    except CorruptVersionError as error:
        raise _refused(error, 409) from None
    return _info(_find(state, version))


@router.delete(
    "/{version}",
    status_code=204,
    response_class=Response,
    dependencies=[Depends(require_writer)],
    responses=problem_responses(401, 403, 404, 409, 422),
)
def delete_model(version: str, request: Request) -> Response:
    state = service_state(request)
    validate_version_name(version)
    state.store.delete(version)
    state.predictors.forget(version)
    return Response(status_code=204)
