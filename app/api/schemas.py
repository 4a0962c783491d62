"""Request and response bodies of the HTTP contract (SPEC §7): validation and the OpenAPI document."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.core.geometry import MAX_COORDINATE_MM
from app.core.vision.segment import Polarity

__all__ = [
    "CageFormParams",
    "CageJsonRequest",
    "CageResult",
    "CagingSetModel",
    "Health",
    "Info",
    "JobModel",
    "ModelInfo",
    "ModelList",
    "ObjectInfo",
    "ObjectList",
    "ObjectUpload",
    "Readiness",
    "TrainRequest",
]

# the core's bound (app.core.geometry), stated here so the OpenAPI document says it too
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_MM, le=MAX_COORDINATE_MM, allow_inf_nan=False)]
# a list, not a tuple: strict validation (below) takes a JSON array for a list only
Point = Annotated[list[Coordinate], Field(min_length=2, max_length=2)]
MethodName = Literal["learned", "analytic", "both"]

# JSON bodies are taken with JSON's types, as the OpenAPI document states them: pydantic's lax mode
# would read true as the number 1 and "2" as 2. Form fields (text by nature) stay lax.
_JSON_BODY = ConfigDict(extra="forbid", strict=True)


class _Options(BaseModel):
    """Options shared by the image and the polygon forms of POST /v1/cages."""

    model_config = ConfigDict(extra="forbid")

    method: MethodName = Field("both", description="which caging sets to compute")
    pin_radius_mm: float = Field(0.0, ge=0, le=1000, allow_inf_nan=False)
    model_version: str | None = Field(None, description="model version (default: the default version)")
    clearance_mm: float = Field(2.0, ge=0, le=1000, allow_inf_nan=False)
    stroke_mm: float = Field(150.0, gt=0, le=10_000, allow_inf_nan=False)
    verify: Literal["none", "physics"] = Field(
        "none", description="physics: simulate the suggested starts and samples in a rigid-body engine"
    )
    # calibration (issue 10, docs/calibration.md): replaces mm_per_px; a polygon is then in table mm
    calibration: str | None = Field(None, description="stored calibration: name or name@vNNNN (latest)")


class CageJsonRequest(_Options):
    model_config = _JSON_BODY

    polygon_mm: list[Point] = Field(
        min_length=3, description="simple polygon of the object's silhouette, mm, any orientation"
    )


class CageFormParams(_Options):
    """The form fields that go with a multipart ``image`` (or ``mask``)."""

    mm_per_px: float = Field(1.0, gt=0, le=1000, allow_inf_nan=False)
    roi: tuple[int, int, int, int] | None = Field(None, description="x, y, w, h in px")
    polarity: Polarity = Polarity.AUTO
    grabcut: bool = False


class CagingSetModel(BaseModel):
    model_config = ConfigDict(extra="allow")

    status: Literal["caged", "no_cage"]
    reason: str | None = None
    polygon: Any = Field(None, description="[[x_mm, theta_rad], ...] or a list of such pieces")
    area: float | None = None
    volume: float | None = None
    stable_config: dict[str, float | None] | None = None
    spill_depth: float | None = None


class CageResult(BaseModel):
    """The result document (the same one `cagenet cage --json` prints), with its id and links."""

    model_config = ConfigDict(extra="allow")

    id: str
    method: MethodName
    model_version: str | None = None
    object: dict[str, Any]
    caging_set: dict[str, CagingSetModel]
    pin_configurations: list[dict[str, Any]]
    similarities: dict[str, Any] | None = None
    agreement: dict[str, Any] | None = None
    basins: list[dict[str, Any]] | None = None
    timings_ms: dict[str, float]
    links: dict[str, str]


class Hyperparameters(BaseModel):
    model_config = _JSON_BODY

    latent_k: int | None = Field(None, ge=1, le=64)
    mu: float | None = Field(None, ge=0, le=1e3, allow_inf_nan=False)
    lam: float | None = Field(None, ge=0, le=1e3, allow_inf_nan=False)
    bandwidth_factor: float | None = Field(None, gt=0, le=1e3, allow_inf_nan=False)
    design: Literal["constant", "linear", "quadratic"] | None = None
    extrapolate: bool | None = Field(
        None,
        description="extrapolated rounds (MTKRHyperparameters.extrapolate; default: on where the views "
        "outnumber the L step's unknowns)",
    )
    d_thd: float | None = Field(None, gt=0, le=100, allow_inf_nan=False)
    gamma: float | None = Field(None, gt=0, le=1e3, allow_inf_nan=False)
    shortlist: int | None = Field(
        None, ge=1, le=100_000, description="views fully matched per prediction (ZeroShotSettings)"
    )


class TrainRequest(BaseModel):
    model_config = _JSON_BODY

    knowledge_base: Literal["paper", "extended"] = Field(
        "paper", description="the built-in knowledge base to start from"
    )
    include_objects: bool = Field(True, description="add the objects uploaded to /v1/objects")
    hyperparameters: Hyperparameters = Field(default_factory=Hyperparameters)
    make_default: bool = Field(False, description="promote the new version to default")


class ModelInfo(BaseModel):
    version: str
    created_at: str | None
    is_default: bool
    valid: bool
    reason: str | None = None
    knowledge_base: dict[str, Any] | None = None
    metadata: dict[str, Any] | None = None
    links: dict[str, str]


class ModelList(BaseModel):
    default: str | None
    versions: list[ModelInfo]


class ViewUpload(BaseModel):
    model_config = _JSON_BODY

    polygon_mm: list[Point] = Field(min_length=3)
    probability: float | None = Field(None, gt=0, le=1, allow_inf_nan=False)


class ObjectUpload(BaseModel):
    """An object given by the top-down silhouettes of its resting poses."""

    model_config = _JSON_BODY

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
    description: str = Field("", max_length=500)
    views: list[ViewUpload] = Field(min_length=1, max_length=64)


class ObjectInfo(BaseModel):
    name: str
    kind: Literal["mesh", "polygons"]
    size_bytes: int
    sha256: str
    status: Literal["labelled", "labelling", "unlabelled", "failed"]
    views: list[dict[str, Any]] | None = None
    job: dict[str, Any] | None = None
    links: dict[str, str]


class ObjectList(BaseModel):
    objects: list[ObjectInfo]


class JobModel(BaseModel):
    id: str
    kind: str
    subject: str
    status: Literal["queued", "running", "succeeded", "failed"]
    progress: dict[str, int]
    result: dict[str, Any] | None = None
    error: str | None = None
    links: dict[str, str]


class Health(BaseModel):
    status: Literal["ok"]


class Readiness(BaseModel):
    ready: bool
    model_version: str | None
    detail: str


class Info(BaseModel):
    name: str
    version: str
    api_version: str
    default_model: str | None
    limits: dict[str, int]
    auth_required_for_writes: bool
    viewer_url: str | None = None
    links: dict[str, str]
