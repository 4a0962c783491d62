"""Knowledge-base fixtures: the paper set on a coarse grid, built once per session into a temporary cache.

The default grid (81 x 81 x 180, refined for thin parts) costs about 0.1-1 s a view; these tests check
structure, caching and parallelism, not caging accuracy (tests/core does that), so they label on the
coarse grid COARSE_GRID (about 10 ms a view).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from app.knowledge import KnowledgeBase, LabelSettings, build_knowledge_base

COARSE_GRID = (31, 31, 60)
COARSE = LabelSettings(grid_shape=COARSE_GRID)


@pytest.fixture(scope="session")
def kb_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("kb-cache")


@pytest.fixture(scope="session")
def paper_kb(kb_cache: Path) -> KnowledgeBase:
    return build_knowledge_base(
        "paper", cache_dir=kb_cache, workers=1, grid_shape=COARSE_GRID, progress=False
    )
