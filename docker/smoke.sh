#!/bin/sh
# Smoke test of an installed cagenet: what the image runs at build time, and what tests/test_docker.py
# runs on the host, so that the Dockerfile's commands are known to work without a Docker engine.
set -eu
examples="${1:-app/examples}"
cagenet --version
cagenet cage "$examples/square.json" --grid 41 41 90 --json > /dev/null
echo "cagenet smoke test passed"
