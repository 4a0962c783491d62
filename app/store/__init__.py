"""The model store (SPEC §8): the only code that reads or writes ``model_store/``.

Generic: a version is a mapping of named numpy arrays plus plain-JSON metadata; what they mean (the
learned model) is the learning module's business.
"""

from app.store.manifest import MIGRATIONS, SCHEMA_VERSION
from app.store.model_store import ModelStore, ModelVersion, VersionInfo, format_created_at
from app.store.names import validate_name, validate_version_name
from app.store.objects import ObjectStore, StoredObject

__all__ = [
    "MIGRATIONS",
    "SCHEMA_VERSION",
    "ModelStore",
    "ModelVersion",
    "ObjectStore",
    "StoredObject",
    "VersionInfo",
    "format_created_at",
    "validate_name",
    "validate_version_name",
]
