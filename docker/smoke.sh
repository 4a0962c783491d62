#!/bin/sh
# Smoke test of an installed cagenet: what the image runs at build time, and what the test suite
# runs on the host (tests/test_packaging.py): the Dockerfile's commands are known to work without a
# Docker engine.
set -eu
examples="${1:-app/examples}"
cagenet --version
cagenet cage "$examples/square.json" --grid 41 41 90 --json > /dev/null
# the shipped model answers too (the store: $CAGENET_STORE, else ./model_store)
cagenet cage "$examples/square.json" --grid 41 41 90 --method both --json > /dev/null
echo "cagenet smoke test passed"
