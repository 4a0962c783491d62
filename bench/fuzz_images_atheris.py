"""Coverage-guided fuzzing of the image path (decode, segment, outline) with atheris, for as long as asked.

The CI fuzz is the fixed Hypothesis budget of tests/hardening/test_image_fuzz.py; this one runs
libFuzzer's mutator, guided by the coverage of app/core/vision (OpenCV's decoders themselves are not
instrumented), from the same seed images and with the same check: every input ends in a silhouette
inside the image or in a cagenet error the service answers with a 4xx, within 2 s. Anything else
(another exception, a 5xx mapping, a slow input) is a crash that libFuzzer saves as ``crash-<sha1>``.

Optional: ``pip install atheris`` (wheels for CPython on x86-64 Linux). From the repository root:

    python bench/fuzz_images_atheris.py [CORPUS_DIR] [-max_total_time=600] [-rss_limit_mb=2048]

CORPUS_DIR (created when missing) receives the seed images and the inputs that reach new coverage,
and its parent the crashes; without one a temporary folder is used. Other arguments go to libFuzzer
(``-help=1`` lists them).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

try:
    import atheris  # type: ignore[import-not-found, import-untyped, unused-ignore]
except ImportError:
    sys.exit("atheris is not installed: pip install atheris")

# instrumented before anything imports them, or atheris sees no coverage there; not the modules with
# numba kernels, which do not compile from instrumented bytecode (the image path reaches these five)
NUMBA_MODULES = [
    "app.core.distance_transform",
    "app.core.geometry",
    "app.core.vision.corners",
    "app.core.vision.png",
    "app.core.vision.segment",
]
with atheris.instrument_imports(include=["app.core.vision"], exclude=NUMBA_MODULES):
    import app.core.vision.decode
    import app.core.vision.pipeline
    import app.core.vision.silhouette  # noqa: F401

from tests.hardening.test_image_fuzz import core_outcome, fuzz_seeds  # noqa: E402


def one_input(data: bytes) -> None:
    core_outcome(data)


def main(argv: list[str]) -> None:
    folders = [a for a in argv[1:] if not a.startswith("-")]
    corpus = Path(folders[0]) if folders else Path(tempfile.mkdtemp(prefix="cagenet-image-corpus-"))
    corpus.mkdir(parents=True, exist_ok=True)
    for name, data in fuzz_seeds().items():
        (corpus / ("seed-" + name.replace(" ", "-").replace("(", "").replace(")", ""))).write_bytes(data)
    print(f"corpus: {corpus}", file=sys.stderr)
    options = [a for a in argv[1:] if a.startswith("-")]
    if not any(a.startswith("-artifact_prefix=") for a in options):
        options.append(f"-artifact_prefix={corpus.resolve().parent}/")
    atheris.Setup([argv[0], *options, str(corpus)], one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main(sys.argv)
