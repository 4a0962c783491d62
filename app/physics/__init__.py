"""Physics verification of caging sets (issue 8): the squeeze simulated in a rigid-body engine.

``simulation``: one squeeze in pymunk (Chipmunk2D), the object between four pins on two symmetric
linkages under constant forces; ``verify``: many squeezes of a caging result's starts and samples,
judged against its basins; ``trust``: the regime where the caging set verified, checkable without the
engine. pymunk is an optional dependency (the ``physics`` group): the engine is imported only when a
squeeze runs, so ``trust_regime`` and this package import without it.
"""

from app.physics.simulation import (
    DEFAULT_SETTINGS,
    START_MODES,
    PhysicsUnavailableError,
    SimulationSettings,
    SqueezeSimulation,
    StartMode,
    convex_pieces,
    pymunk_version,
    require_engine,
    simulate_squeeze,
)
from app.physics.trust import cliff_ratio, solidity, trust_regime
from app.physics.verify import (
    DEFAULT_TIME_BUDGET_S,
    Outcome,
    RestBasin,
    SampleResult,
    Verification,
    classify_simulation,
    locate_rest,
    sample_section,
    verify_caging,
)

__all__ = [
    "DEFAULT_SETTINGS",
    "DEFAULT_TIME_BUDGET_S",
    "START_MODES",
    "Outcome",
    "PhysicsUnavailableError",
    "RestBasin",
    "SampleResult",
    "SimulationSettings",
    "SqueezeSimulation",
    "StartMode",
    "Verification",
    "classify_simulation",
    "cliff_ratio",
    "convex_pieces",
    "locate_rest",
    "pymunk_version",
    "require_engine",
    "sample_section",
    "simulate_squeeze",
    "solidity",
    "trust_regime",
    "verify_caging",
]
