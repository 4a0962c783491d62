"""GET /v1/cages/{id}/view: one result as a self-contained 3-D page (app.viewer, viser's serializer)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from app.api.problems import ProblemError, problem_responses
from app.api.state import ServiceState, service_state

router = APIRouter(prefix="/v1/cages", tags=["cages"])


def _not_found(result_id: str) -> ProblemError:
    return ProblemError(
        404,
        "unknown-result",
        "Unknown result",
        f"no recent result with id {result_id[:40]!r} (results are kept for the last few requests)",
    )


@router.get(
    "/{result_id}/view",
    response_class=HTMLResponse,
    responses={200: {"content": {"text/html": {}}}, **problem_responses(404)},
    summary="The gripper, its pins, the object and the caging set in 3-D: a self-contained HTML page",
)
async def get_view(result_id: str, request: Request) -> HTMLResponse:
    """viser's client with the scene embedded (no second port, no network): the object extruded from
    its silhouette, the gripper at the stable grasp and the suggested starts, the caging set in
    configuration space, and the squeeze from the first start played back. Scene in metres."""
    state = service_state(request)
    html = await state.compute(_page, state, result_id)  # may recompute the exact set: a compute slot
    return HTMLResponse(html, headers={"Cache-Control": "private, max-age=3600"})


def _page(state: ServiceState, result_id: str) -> str:
    from app.viewer import outcome_from_document, render_html

    outcome = state.results.outcome(result_id)
    if outcome is None:
        doc = state.results.document(result_id)
        if doc is None:
            raise _not_found(result_id)
        # another worker computed it: an analytic result is recomputed from the document
        outcome = outcome_from_document(doc)
    html: str = render_html(outcome, object_height_mm=state.settings.object_height_mm)
    return html
