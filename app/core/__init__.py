"""The pure numeric core: numpy, scipy and small compiled kernels.

No HTTP, no pydantic, no viser, no files.
"""

import os
from pathlib import Path

# numba caches compiled kernels next to their source by default, i.e. inside site-packages: files pip
# never installed and so never removes. They then survive an uninstall as a bare app/ folder that
# shadows a later editable install, and fail on a read-only install. A per-user cache avoids both;
# NUMBA_CACHE_DIR, when set (the Docker image sets it), wins. This must run before numba is imported.
os.environ.setdefault(
    "NUMBA_CACHE_DIR",
    str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cagenet" / "numba"),
)
