"""Service settings: environment variables with the CAGENET_ prefix (pydantic-settings), checked at start."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.core.vision.decode import DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS

__all__ = ["Settings"]


class Settings(BaseSettings):
    """Every knob of the service. ``CAGENET_STORE=/srv/models`` sets ``store`` and so on."""

    model_config = SettingsConfigDict(env_prefix="CAGENET_", extra="ignore", frozen=True)

    store: Path = Field(Path("model_store"), description="model store folder (SPEC §8)")
    host: str = Field("127.0.0.1", description="bind address; loopback unless asked otherwise")
    port: int = Field(8000, ge=0, le=65535)
    workers: int = Field(1, ge=1, le=64, description="uvicorn worker processes")
    api_token: SecretStr | None = Field(
        None, description="when set, writes need 'Authorization: Bearer <token>'"
    )
    max_request_bytes: int = Field(DEFAULT_MAX_BYTES + 1_000_000, ge=1_000)
    body_timeout_s: float = Field(
        30.0,
        gt=0,
        le=3600,
        description="a request whose body has not fully arrived this long after its headers is answered "
        "408 and its connection closed (a slow client cannot hold a connection for ever)",
    )
    graceful_shutdown_s: int = Field(
        8,
        ge=1,
        le=3600,
        description="on SIGTERM or SIGINT, requests in flight get this long to finish before they are "
        "cancelled; below docker stop's 10 s, so that the service still shuts down in order",
    )
    max_image_bytes: int = Field(DEFAULT_MAX_BYTES, ge=100)
    max_image_pixels: int = Field(DEFAULT_MAX_PIXELS, ge=1)
    max_polygon_vertices: int = Field(20_000, ge=3)
    max_mesh_bytes: int = Field(50_000_000, ge=1_000)
    grid: tuple[int, int, int] | None = Field(
        None, description="configuration grid nx ny nt (default: the core's adaptive grid)"
    )
    recent_results: int = Field(256, ge=1, le=100_000, description="results kept for GET /v1/cages/{id}")
    recent_outcomes: int = Field(
        4,
        ge=1,
        le=1_000,
        description="results whose g landscape (~10 MB each) stays in memory for plots and 3-D views; "
        "older ones are recomputed from their document",
    )
    results_dir: Path | None = Field(
        None,
        description="folder shared by the workers for recent result documents (default: a temporary "
        "folder named after the store, so the workers of one service share it)",
    )
    verify_samples: int = Field(
        20, ge=0, le=1000, description="verify=physics: configurations sampled inside (and outside) the set"
    )
    verify_time_budget_s: float = Field(
        5.0, gt=0, le=120, description="verify=physics: the simulations' time budget per request"
    )
    match_threads: int = Field(
        2,
        ge=1,
        le=64,
        description="threads for one prediction's shape-context matches (latency; same result)",
    )
    heap_trim_interval_s: float = Field(
        1.0,
        ge=0,
        le=3600,
        description="once a worker has been idle this many seconds, malloc_trim (glibc: freed heap back "
        "to the system), at most once per this interval; 0 turns it off",
    )
    warm_up: bool = Field(
        True,
        description="before /readyz says ready, each worker cages a small image once, so that its first "
        "request does not pay for loading (or compiling) the numba kernels",
    )
    compute_slots: int = Field(
        2,
        ge=1,
        le=256,
        description="caging computations (POST /v1/cages, plots) one worker runs at once; more wait "
        "their turn, so a burst neither splits the cores into slivers nor multiplies the memory held",
    )
    label_workers: int = Field(1, ge=1, le=64, description="processes for knowledge-base labels")
    sync_label_seconds: float = Field(
        3.0,
        ge=0,
        le=600,
        description="an object upload whose labels are ready within this time answers 201; a longer "
        "labelling continues as a job and the upload answers 202",
    )
    label_cache: Path | None = Field(None, description="cache of exact labels (default: the user cache)")
    objects_dir: Path | None = Field(None, description="uploaded objects (default: <store>/kb)")
    viewer_url: str | None = Field(None, description="link to the live 3-D viewer, shown on the web page")
    viewer_host: str = Field("127.0.0.1", description="bind address of the live 3-D viewer (cagenet viewer)")
    viewer_port: int = Field(8080, ge=0, le=65535, description="port of the live 3-D viewer")
    object_height_mm: float = Field(
        20.0, gt=0, le=10_000, description="height of the object's extruded solid in the 3-D views"
    )

    # -- calibrations and robot execution (docs/calibration.md) ------------------------------------
    calibrations_dir: Path | None = Field(
        None, description="stored calibrations (default: <store>/calibrations)"
    )
    calibration_max_rms_px: float = Field(
        1.0, gt=0, le=100, description="refuse a table calibration whose RMS reprojection error is above this"
    )
    calibration_min_markers: int = Field(
        3, ge=1, le=1000, description="fewest layout markers a calibration needs"
    )
    ur_approach_height_mm: float = Field(
        80.0, gt=0, le=2000, description="pins' tips above the table on approach"
    )
    ur_grasp_height_mm: float = Field(
        2.0, ge=0, le=500, description="pins' tips above the table while squeezing"
    )
    ur_lift_height_mm: float = Field(
        60.0, ge=0, le=2000, description="lift after the squeeze, above the grasp"
    )
    ur_joint_speed_rad_s: float = Field(0.5, gt=0, le=3.2, description="movej speed to the approach pose")
    ur_joint_acceleration_rad_s2: float = Field(1.0, gt=0, le=40, description="movej acceleration")
    ur_linear_speed_mm_s: float = Field(100.0, gt=0, le=1000, description="movel speed of the lift")
    ur_descent_speed_mm_s: float = Field(25.0, gt=0, le=500, description="movel speed of the descent")
    ur_linear_acceleration_mm_s2: float = Field(500.0, gt=0, le=5000, description="movel acceleration")
    ur_open_output: int = Field(0, ge=0, le=7, description="standard digital output that opens the pins")
    ur_close_output: int = Field(1, ge=0, le=7, description="standard digital output that squeezes")
    ur_opening_analog_x: int = Field(0, ge=0, le=1, description="analog output: x pair opening / stroke")
    ur_opening_analog_y: int = Field(1, ge=0, le=1, description="analog output: y pair opening / stroke")
    ur_open_wait_s: float = Field(1.0, ge=0, le=60, description="wait for the pins to reach the opening")
    ur_close_wait_s: float = Field(1.5, ge=0, le=60, description="wait for the squeeze to settle")

    @field_validator("grid")
    @classmethod
    def _odd_grid(cls, grid: tuple[int, int, int] | None) -> tuple[int, int, int] | None:
        if grid is not None and (min(grid) < 3 or grid[0] % 2 == 0 or grid[1] % 2 == 0):
            raise ValueError("grid must be nx ny nt with nx, ny odd and every size >= 3")
        return grid

    @field_validator("api_token")
    @classmethod
    def _usable_token(cls, token: SecretStr | None) -> SecretStr | None:
        # an empty or blank token (a template's unfilled variable) would lock every write behind a
        # 401 no one can pass: refused at start, where the operator sees it
        if token is not None and not token.get_secret_value().strip():
            raise ValueError("api_token is empty: unset CAGENET_API_TOKEN for open writes, or give a token")
        return token

    @property
    def resolved_results_dir(self) -> Path:
        if self.results_dir is not None:
            return self.results_dir
        # not inside the store: it may be read-only (the Docker image) and results are not models
        tag = hashlib.sha256(str(self.store.resolve()).encode()).hexdigest()[:12]
        return Path(tempfile.gettempdir()) / f"cagenet-results-{os.getuid()}-{tag}"

    @property
    def resolved_objects_dir(self) -> Path:
        return self.objects_dir if self.objects_dir is not None else self.store / "kb"

    @property
    def resolved_calibrations_dir(self) -> Path:
        return self.calibrations_dir if self.calibrations_dir is not None else self.store / "calibrations"
