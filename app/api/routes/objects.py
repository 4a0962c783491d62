"""Knowledge-base objects added through the service: upload a mesh or polygons, label their views."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, Request, Response
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from app.api.auth import require_writer
from app.api.bodies import invalid, json_body, media_type, validated
from app.api.jobs import ProgressFn
from app.api.problems import ProblemError, problem_responses
from app.api.schemas import JobModel, ObjectInfo, ObjectList, ObjectUpload
from app.api.state import ServiceState, service_state
from app.errors import InvalidInputError
from app.store import StoredObject, validate_name

router = APIRouter(tags=["objects"])

MESH_TYPES = {".stl": "stl", ".obj": "obj", ".ply": "ply"}

OBJECT_REQUEST_BODY: dict[str, Any] = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["name", "file"],
                "properties": {
                    "name": {"type": "string", "pattern": "^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"},
                    "file": {
                        "type": "string",
                        "format": "binary",
                        "description": "STL, OBJ or PLY mesh in mm",
                    },
                },
            }
        },
        "application/json": {"schema": {"$ref": "#/components/schemas/ObjectUpload"}},
    },
}


def _mesh_suffix(filename: str | None, data: bytes) -> str:
    suffix = Path(filename or "").suffix.lower()
    if suffix in MESH_TYPES:
        return suffix
    head = data[:256].lstrip()
    if head.startswith(b"ply"):
        return ".ply"
    if head.startswith(b"solid") or (
        len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")
    ):
        return ".stl"
    if b"\nv " in data[:4096] or head.startswith(b"v "):
        return ".obj"
    raise ProblemError(
        415, "unsupported-type", "Unsupported mesh type", "the file is not an STL, OBJ or PLY mesh"
    )


def _check_mesh(data: bytes, suffix: str) -> None:
    import trimesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=MESH_TYPES[suffix], force="mesh")
    except Exception as error:  # trimesh raises many kinds on bad files; all mean "not a mesh"
        raise InvalidInputError(f"the {suffix[1:].upper()} file does not parse: {error}") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) < 4:
        raise InvalidInputError("the file holds no closed triangle mesh")
    if not loaded.is_watertight:
        raise InvalidInputError("the mesh is not watertight: its stable poses are undefined")
    extent = float(max(loaded.extents))
    if not 1.0 <= extent <= 2000.0:
        raise InvalidInputError(f"the mesh is {extent:.3g} mm across: give it in mm (1 to 2000)")


def _label(state: ServiceState, stored: StoredObject, progress: ProgressFn) -> dict[str, Any]:
    import tempfile

    from app.knowledge.base import knowledge_base_from_folder

    # the folder reader is the one training uses, so the views labelled here are the ones trained on
    with tempfile.TemporaryDirectory(prefix="cagenet-object-") as tmp:
        link = Path(tmp) / stored.path.name
        link.symlink_to(stored.path.resolve())
        kb = knowledge_base_from_folder(
            tmp, cache_dir=state.settings.label_cache, workers=state.settings.label_workers, progress=False
        )
    obj = kb.objects[0]
    views = [
        {
            "name": v.name,
            "probability": round(v.probability, 6),
            "caged": v.caged,
            "scale_mm": round(v.scale_mm, 6),
            "polygon_mm": [[round(float(x), 4), round(float(y), 4)] for x, y in v.polygon_mm],
        }
        for v in obj.views
    ]
    with state.labelled_lock:
        state.labelled[stored.name] = (stored.sha256, views)
    progress(len(views), len(views))
    return {"object": stored.name, "views": len(views), "caged": sum(v["caged"] for v in views)}


def _object_doc(state: ServiceState, stored: StoredObject, *, with_views: bool) -> dict[str, Any]:
    with state.labelled_lock:
        known = state.labelled.get(stored.name)
    job = state.jobs.active_for(stored.name)
    if known is not None and known[0] == stored.sha256:
        status, views = "labelled", known[1]
    else:
        status, views = ("labelling" if job is not None else "unlabelled"), None
    return {
        "name": stored.name,
        "kind": stored.kind,
        "size_bytes": stored.size_bytes,
        "sha256": stored.sha256,
        "status": status,
        "views": views if with_views else None,
        "job": None if job is None else job.document(),
        "links": {"self": f"/v1/objects/{stored.name}"},
    }


@router.get("/v1/objects", response_model=ObjectList)
def list_objects(request: Request) -> dict[str, Any]:
    state = service_state(request)
    return {"objects": [_object_doc(state, o, with_views=False) for o in state.objects.list()]}


@router.get("/v1/objects/{name}", response_model=ObjectInfo, responses=problem_responses(404, 422))
def get_object(name: str, request: Request) -> dict[str, Any]:
    state = service_state(request)
    stored = state.objects.get(name)
    with state.labelled_lock:
        known = state.labelled.get(name)
    if (known is None or known[0] != stored.sha256) and state.jobs.active_for(name) is None:
        # labelled by another worker or before a restart: the label cache makes this quick
        _label(state, stored, lambda done, total: None)
    return _object_doc(state, stored, with_views=True)


async def _parse_upload(request: Request, state: ServiceState) -> tuple[str, str, bytes]:
    """(name, file suffix, file bytes) of a mesh or polygons upload, validated."""
    content_type = media_type(request)
    if content_type == "application/json":
        upload = validated(ObjectUpload, await json_body(request))
        limit = state.settings.max_polygon_vertices
        for i, view in enumerate(upload.views):
            if len(view.polygon_mm) > limit:
                raise ProblemError(
                    413, "too-large", "Polygon too large", f"views[{i}] has more than {limit:,} vertices"
                )
        from app.core.geometry import as_polygon

        for view in upload.views:
            as_polygon(view.polygon_mm)  # InvalidPolygonError (422) names what is wrong
        doc = upload.model_dump(exclude_none=True)
        return upload.name, ".json", json.dumps(doc, sort_keys=True).encode()
    if content_type != "multipart/form-data":
        raise ProblemError(
            415,
            "unsupported-type",
            "Unsupported media type",
            "send multipart/form-data (a mesh file and its name) or application/json (polygons)",
        )
    form = await request.form(max_files=1, max_fields=4)
    try:
        name, part = form.get("name"), form.get("file")
        if not isinstance(name, str):
            raise invalid("name", "field required", "missing")
        if not isinstance(part, UploadFile):
            raise invalid("file", "a mesh file part is required", "missing")
        data = await part.read()
        filename = part.filename
    finally:
        await form.close()
    validate_name("object", name)
    if len(data) > state.settings.max_mesh_bytes:
        raise ProblemError(
            413,
            "too-large",
            "Mesh too large",
            f"the mesh has {len(data):,} bytes, more than {state.settings.max_mesh_bytes:,}",
        )
    suffix = _mesh_suffix(filename, data)
    await run_in_threadpool(_check_mesh, data, suffix)
    return name, suffix, data


@router.post(
    "/v1/objects",
    response_model=ObjectInfo,
    status_code=201,
    dependencies=[Depends(require_writer)],
    openapi_extra={"requestBody": OBJECT_REQUEST_BODY},
    responses={
        202: {"model": ObjectInfo, "description": "labelling continues as a job"},
        **problem_responses(400, 401, 403, 409, 413, 415, 422, 503),
    },
    summary="Add an object (mesh or silhouette polygons) to the knowledge base and label its views",
)
async def create_object(request: Request, response: Response) -> dict[str, Any]:
    state = service_state(request)
    name, suffix, data = await _parse_upload(request, state)
    stored = await run_in_threadpool(state.objects.save, name, suffix, data)

    def work(progress: ProgressFn) -> dict[str, Any]:
        try:
            return _label(state, stored, progress)
        except BaseException:
            # an object that cannot be labelled must not stay in the knowledge base and break training
            state.objects.delete(name)
            raise

    job = state.jobs.submit("label-object", name, work)
    deadline = time.monotonic() + state.settings.sync_label_seconds
    while job.status in ("queued", "running") and time.monotonic() < deadline:
        await _sleep(0.02)
    response.headers["Location"] = f"/v1/objects/{name}"
    if job.status == "failed":
        raise ProblemError(422, "labelling-failed", "Labelling failed", str(job.error), object=name)
    if job.status != "succeeded":
        response.status_code = 202
    return _object_doc(state, stored, with_views=job.status == "succeeded")


async def _sleep(seconds: float) -> None:
    import anyio

    await anyio.sleep(seconds)


@router.delete(
    "/v1/objects/{name}",
    status_code=204,
    response_class=Response,
    dependencies=[Depends(require_writer)],
    responses=problem_responses(401, 403, 404, 422, 503),
)
def delete_object(name: str, request: Request) -> Response:
    state = service_state(request)
    state.objects.delete(name)
    with state.labelled_lock:
        state.labelled.pop(name, None)
    return Response(status_code=204)


@router.get("/v1/jobs/{job_id}", response_model=JobModel, tags=["jobs"], responses=problem_responses(404))
def get_job(job_id: str, request: Request) -> dict[str, Any]:
    doc = service_state(request).jobs.document(job_id)
    if doc is None:
        raise ProblemError(404, "unknown-job", "Unknown job", f"no job {job_id[:40]!r}")
    return doc
