"""The 3-D viewer (issue 7): the gripper, its pins, the object and the caging set in viser.

A component of its own over the core, the pipeline and the store (never the service): ``scene`` builds
one result's scene on a viser server, ``static`` turns it into a self-contained HTML page (what
``GET /v1/cages/{id}/view`` returns), ``live`` runs the interactive viewer (``cagenet viewer``).
"""

from app.viewer.model import DEFAULT_OBJECT_HEIGHT_MM, ViewModel, view_model
from app.viewer.static import outcome_from_document, render_html, render_model_html

__all__ = [
    "DEFAULT_OBJECT_HEIGHT_MM",
    "ViewModel",
    "outcome_from_document",
    "render_html",
    "render_model_html",
    "view_model",
]
