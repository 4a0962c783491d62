"""A throwaway virtualenv holding opencv-contrib, and the OpenCV shape-context reference run inside it.

``opencv-contrib-python-headless`` (which has ``cv2.createShapeContextDistanceExtractor``) and the
project's ``opencv-python-headless`` both install a top-level ``cv2`` package, so they cannot share one
environment. The benchmark therefore runs ``bench/opencv_shape_context.py`` with the interpreter of a
separate virtualenv under ``~/.cache/cagenet/bench-opencv-contrib/``, created on first use with pip
(PyPI is reachable for benchmarks; tests never call this module).

``reference_python()`` returns that interpreter; ``run_opencv_reference(pairs, settings, repeats)``
writes the contours to an .npz in a temporary folder, runs the script in a subprocess and returns its
parsed JSON. Both raise ``ReferenceEnvError`` with a one-line message when something fails.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

ENV_DIR = Path.home() / ".cache" / "cagenet" / "bench-opencv-contrib"
REQUIREMENTS = ("opencv-contrib-python-headless", "numpy")
# written last, so a half-built environment (interrupted pip) is recognised and rebuilt
COMPLETE_MARKER = "cagenet-complete.json"
SCRIPT = Path(__file__).resolve().with_name("opencv_shape_context.py")
CREATE_TIMEOUT_S = 900.0


class ReferenceEnvError(RuntimeError):
    """The reference environment could not be created, or the reference run failed."""


@dataclass(frozen=True)
class OpenCVSettings:
    """Arguments of ``cv2.createShapeContextDistanceExtractor`` and its TPS transformer.

    ``regularisation`` is passed to ``cv2.createThinPlateSplineShapeTransformer``; note that OpenCV's
    extractor overwrites it on every iteration (see the docstring of opencv_shape_context.py).
    """

    angular_bins: int = 12
    radial_bins: int = 5
    inner_radius: float = 0.125
    outer_radius: float = 2.0
    iterations: int = 3
    rotation_invariant: bool = False
    regularisation: float = 0.0
    threads: int | None = None  # cv2.setNumThreads in the child; None leaves OpenCV's default

    def to_cli(self) -> list[str]:
        args = [
            f"--angular-bins={self.angular_bins}",
            f"--radial-bins={self.radial_bins}",
            f"--inner-radius={self.inner_radius!r}",
            f"--outer-radius={self.outer_radius!r}",
            f"--iterations={self.iterations}",
            f"--regularisation={self.regularisation!r}",
        ]
        if self.rotation_invariant:
            args.append("--rotation-invariant")
        if self.threads is not None:
            args.append(f"--threads={self.threads}")
        return args


def _python_in(env_dir: Path) -> Path:
    return env_dir / ("Scripts/python.exe" if sys.platform == "win32" else "bin/python")


def _run(command: list[str], what: str, timeout: float) -> subprocess.CompletedProcess[str]:
    try:
        done = subprocess.run(command, capture_output=True, text=True, check=False, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise ReferenceEnvError(f"{what}: timed out after {timeout:.0f} s") from exc
    except OSError as exc:
        raise ReferenceEnvError(f"{what}: {exc}") from exc
    if done.returncode != 0:
        lines = [line for line in (done.stderr or done.stdout).strip().splitlines() if line.strip()]
        last = lines[-1].strip() if lines else "(no output)"
        raise ReferenceEnvError(f"{what}: exit {done.returncode}: {last}")
    return done


def reference_python(env_dir: Path = ENV_DIR, base_python: str = sys.executable) -> Path:
    """The interpreter of the opencv-contrib virtualenv at ``env_dir``, creating it if needed.

    Creation: ``base_python -m venv env_dir``, then ``pip install opencv-contrib-python-headless numpy``
    and an import check of ``cv2.createShapeContextDistanceExtractor``; a marker file is written last.
    An environment without the marker is removed and built again.
    """
    python = _python_in(env_dir)
    if (env_dir / COMPLETE_MARKER).is_file() and python.is_file():
        return python
    if env_dir.exists():
        shutil.rmtree(env_dir)
    env_dir.parent.mkdir(parents=True, exist_ok=True)
    hint = f"(creating the OpenCV reference environment {env_dir})"
    print(f"creating {env_dir} with {', '.join(REQUIREMENTS)} (once) ...", file=sys.stderr, flush=True)
    _run([base_python, "-m", "venv", str(env_dir)], f"venv creation failed {hint}", CREATE_TIMEOUT_S)
    pip = [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", *REQUIREMENTS]
    _run(pip, f"pip install failed {hint}", CREATE_TIMEOUT_S)
    check = (
        "import json, cv2, numpy; cv2.createShapeContextDistanceExtractor; "
        "print(json.dumps({'cv2': cv2.__version__, 'numpy': numpy.__version__}))"
    )
    done = _run([str(python), "-c", check], f"cv2 shape module missing {hint}", 120.0)
    (env_dir / COMPLETE_MARKER).write_text(done.stdout.strip() + "\n")
    return python


def write_pairs(path: Path, pairs: Sequence[tuple[ArrayLike, ArrayLike]], labels: Sequence[str]) -> None:
    """The .npz layout opencv_shape_context.py reads: ``a_i``, ``b_i`` (n_i, 2) float32, ``labels``."""
    arrays: dict[str, Any] = {}
    for i, (a, b) in enumerate(pairs):
        for key, points in (("a", a), ("b", b)):
            arr = np.asarray(points, dtype=np.float32)
            if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
                raise ValueError(f"pairs[{i}] {key}: expected (n >= 3, 2) points, got shape {arr.shape}")
            arrays[f"{key}_{i}"] = arr
    arrays["labels"] = np.asarray(list(labels), dtype=np.str_)
    np.savez(path, **arrays)


def run_opencv_reference(
    pairs: Sequence[tuple[ArrayLike, ArrayLike]],
    settings: OpenCVSettings,
    repeats: int,
    labels: Sequence[str] | None = None,
    timeout: float = 600.0,
    python: Path | None = None,
) -> dict[str, Any]:
    """Time OpenCV's ShapeContextDistanceExtractor on ``pairs`` in the reference environment.

    pairs : (a, b) contour point sets, each (n, 2), any float dtype (sent as float32, OpenCV's type);
        OpenCV uses exactly these points (it does not resample).
    Returns the script's JSON object (see opencv_shape_context.py: ``pairs`` with per-pair
    ``distance`` and ``median_ms``, ``median_ms`` over pairs, ``cv2_version``, ``settings``).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if not pairs:
        raise ValueError("pairs is empty")
    names = list(labels) if labels is not None else [str(i) for i in range(len(pairs))]
    if len(names) != len(pairs):
        raise ValueError(f"labels: expected {len(pairs)}, got {len(names)}")
    interpreter = python if python is not None else reference_python()
    with tempfile.TemporaryDirectory(prefix="cagenet-opencv-sc-") as tmp:
        npz = Path(tmp) / "pairs.npz"
        write_pairs(npz, pairs, names)
        command = [str(interpreter), str(SCRIPT), str(npz), f"--repeats={repeats}", *settings.to_cli()]
        done = _run(command, "OpenCV reference run failed", timeout)
    try:
        result: dict[str, Any] = json.loads(done.stdout)
    except json.JSONDecodeError as exc:
        raise ReferenceEnvError(f"OpenCV reference run printed no JSON: {done.stdout[:200]!r}") from exc
    result["requested_settings"] = asdict(settings)
    result["python"] = str(interpreter)
    return result
