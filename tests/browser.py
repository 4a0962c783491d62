"""Debian's headless Chromium as the browser tests launch it (never a downloaded browser)."""

from __future__ import annotations

from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
# the machine's network is closed: without the background-networking flags Chromium's own
# connections are refused by the dozen at every start
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
# WebGL (the 3-D viewer) on the CPU
WEBGL_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
