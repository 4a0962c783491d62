"""The Dockerfile, checked without a Docker engine: lint it, and run the commands it runs."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = (ROOT / "Dockerfile").read_text()


def test_hadolint_passes() -> None:
    exe = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    out = subprocess.run([exe, str(ROOT / "Dockerfile")], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_copied_paths_exist_and_tests_are_not_shipped() -> None:
    for line in DOCKERFILE.splitlines():
        if line.startswith("COPY "):
            *sources, _dest = line.split()[1:]
            for src in sources:
                assert (ROOT / src).exists(), src
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert "tests" in ignored and ".git" in ignored


def test_smoke_script_runs_against_this_install() -> None:
    """docker/smoke.sh is the image's build-time check; here it runs against the installed package."""
    bindir = Path(sys.executable).parent
    env = {"PATH": f"{bindir}:/usr/bin:/bin"}
    out = subprocess.run(
        ["sh", str(ROOT / "docker" / "smoke.sh"), str(ROOT / "app" / "examples")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "smoke test passed" in out.stdout


def test_default_command_is_the_service_and_it_serves(tmp_path: Path) -> None:
    """The image runs `cagenet serve`; docker/serve_smoke.py (run at build time) starts it and computes a
    caging set over HTTP from a polygon and from a PNG (which compiles the vision kernels into the
    image's cache). Here it runs against this install, on a copy of the shipped store."""
    entry = json.loads(re.search(r"^ENTRYPOINT (\[.*\])$", DOCKERFILE, re.M).group(1))  # type: ignore[union-attr]
    cmd = json.loads(re.search(r"^CMD (\[.*\])$", DOCKERFILE, re.M).group(1))  # type: ignore[union-attr]
    assert [*entry, *cmd] == ["cagenet", "serve"]
    store = tmp_path / "model_store"
    shutil.copytree(ROOT / "model_store", store)
    import app.core  # noqa: F401  (sets NUMBA_CACHE_DIR for this process)

    env = {
        "PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin",
        "HOME": str(tmp_path),
        "CAGENET_STORE": str(store),
        "CAGENET_RESULTS_DIR": str(tmp_path / "results"),
        # as the image sets it (its build compiled the kernels into it): an empty cache would have the
        # server compile every kernel again, 35 s of this test
        "NUMBA_CACHE_DIR": os.environ["NUMBA_CACHE_DIR"],
    }
    out = subprocess.run(
        [sys.executable, str(ROOT / "docker" / "serve_smoke.py")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "serve smoke test passed" in out.stdout


def test_dependency_layer_lists_the_runtime_requirements() -> None:
    import tomllib

    out = subprocess.run(
        [sys.executable, str(ROOT / "docker" / "requirements.py"), str(ROOT / "pyproject.toml"), "physics"],
        capture_output=True,
        text=True,
        check=True,
    )
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    expected = project["dependencies"] + project["optional-dependencies"]["physics"]
    assert out.stdout.split("\n")[:-1] == expected
    assert "docker/requirements.py pyproject.toml physics" in DOCKERFILE, "the image can verify grasps"


def test_healthcheck_probes_a_real_route() -> None:
    from fastapi.testclient import TestClient

    from app.api import Settings, create_app

    url = re.search(r"http://127\.0\.0\.1:8000(/\w+)", DOCKERFILE)
    assert url is not None
    assert "EXPOSE 8000" in DOCKERFILE and "CAGENET_PORT=8000" in DOCKERFILE
    with TestClient(create_app(Settings(store=ROOT / "model_store"))) as client:
        assert client.get(url.group(1)).status_code == 200


def test_compose_file_is_consistent() -> None:
    import yaml

    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    api, proxy = compose["services"]["api"], compose["services"]["proxy"]
    assert (ROOT / "docker" / api["build"]["context"] / api["build"]["dockerfile"]).is_file()
    assert api["deploy"]["replicas"] >= 2
    mounts = {v.split(":")[1] for v in api["volumes"]}
    assert {api["environment"]["CAGENET_STORE"], api["environment"]["CAGENET_RESULTS_DIR"]} <= mounts
    conf = proxy["volumes"][0].split(":")[0]
    assert (ROOT / "docker" / conf).is_file()
    assert "proxy_pass $api" in (ROOT / "docker" / conf).read_text()
    assert "ports" not in api, "the replicas are reached through the proxy's one port"
    # an empty default would pass compose and then stop every replica at start (Settings refuses it)
    assert re.fullmatch(r"\$\{CAGENET_API_TOKEN:\?[^}]+\}", api["environment"]["CAGENET_API_TOKEN"])
    viewer = compose["services"]["viewer"]
    assert viewer["command"][0] == "viewer" and "--port" in viewer["command"]
    assert viewer["environment"]["CAGENET_RESULTS_DIR"] == api["environment"]["CAGENET_RESULTS_DIR"]
    # the command the viewer container runs exists with these flags
    from app.cli import build_parser

    build_parser().parse_args(viewer["command"])


@pytest.mark.parametrize("line", [ln for ln in DOCKERFILE.splitlines() if ln.startswith("FROM ")])
def test_base_image_is_pinned_to_a_python_minor(line: str) -> None:
    assert re.match(r"FROM python:3\.1[1-9]-slim$", line)


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Quick start", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    commands = [ln for ln in block.strip().splitlines() if ln.strip()]
    assert len(commands) == 2
    assert commands[1] in (ROOT / ".ci" / "run").read_text()


def test_compiled_kernels_are_not_cached_inside_the_package(tmp_path: Path) -> None:
    """numba's cache goes to a per-user folder: files in site-packages that pip did not install would
    outlive an uninstall and shadow a later editable install."""
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    code = "import app.core.grasping, numba; print(numba.config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == str(tmp_path / "cache" / "cagenet" / "numba")
