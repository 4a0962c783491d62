"""The knowledge base of objects, views and exact labels (SPEC §6): meshes, stable poses, rendering,
label cache. Outside the pure core: it reads and writes files and uses trimesh and shapely."""

from app.knowledge.base import (
    BUILTIN,
    KnowledgeBase,
    KnowledgeObject,
    View,
    build_knowledge_base,
    knowledge_base_from_folder,
    object_from_mesh,
    object_from_polygons,
)
from app.knowledge.labels import Label, LabelSettings, compute_labels, default_cache_dir
from app.knowledge.render import RenderedView, render_view
from app.knowledge.views import MeshView, mesh_views, pose_silhouette

__all__ = [
    "BUILTIN",
    "KnowledgeBase",
    "KnowledgeObject",
    "Label",
    "LabelSettings",
    "MeshView",
    "RenderedView",
    "View",
    "build_knowledge_base",
    "compute_labels",
    "default_cache_dir",
    "knowledge_base_from_folder",
    "mesh_views",
    "object_from_mesh",
    "object_from_polygons",
    "pose_silhouette",
    "render_view",
]
