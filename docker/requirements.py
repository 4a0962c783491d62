"""Print the runtime requirements of pyproject.toml, one per line, with those of the named optional
groups (the image's cached dependency layer): ``python docker/requirements.py pyproject.toml physics``."""

from __future__ import annotations

import sys
import tomllib


def requirements(path: str, extras: list[str]) -> list[str]:
    with open(path, "rb") as f:
        project = tomllib.load(f)["project"]
    found = list(project["dependencies"])
    for extra in extras:
        found += project["optional-dependencies"][extra]
    return found


if __name__ == "__main__":
    args = sys.argv[1:] or ["pyproject.toml"]
    print("\n".join(requirements(args[0], args[1:])))
