"""The HTTP service (SPEC §7): FastAPI routes over app.pipeline, the model store and the trainer."""

from app.api.app import create_app
from app.api.settings import Settings

__all__ = ["Settings", "create_app"]
