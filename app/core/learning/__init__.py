"""Learning the caging set of a novel object from known ones (SPEC §6)."""

from app.core.learning.mtkr import (
    FitReport,
    MTKRHyperparameters,
    MTKRModel,
    TaskData,
    design_matrix,
    fit,
    fit_with_report,
    objective,
)

__all__ = [
    "FitReport",
    "MTKRHyperparameters",
    "MTKRModel",
    "TaskData",
    "design_matrix",
    "fit",
    "fit_with_report",
    "objective",
]
