"""Print the runtime requirements of pyproject.toml, one per line (the image's cached dependency layer)."""

from __future__ import annotations

import sys
import tomllib


def main(path: str) -> None:
    with open(path, "rb") as f:
        project = tomllib.load(f)["project"]
    print("\n".join(project["dependencies"]))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "pyproject.toml")
