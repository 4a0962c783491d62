# cagenet: the caging-grasp service for a four-pin gripper (SPEC §7).
# Build: docker build -t cagenet .   Run: docker run -p 8000:8000 cagenet
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    CAGENET_STORE=/srv/cagenet/model_store \
    CAGENET_HOST=0.0.0.0 \
    CAGENET_PORT=8000 \
    MALLOC_ARENA_MAX=2

WORKDIR /srv/cagenet

# OpenMP for numba's thread-safe parallel layer: the service runs kernels from concurrent requests.
# Unpinned on purpose: the base image's Debian release decides the GCC runtime's version.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/*

# Dependencies first, from pyproject.toml alone: this layer is rebuilt only when they change.
COPY pyproject.toml README.md ./
COPY docker/requirements.py ./docker/requirements.py
RUN python docker/requirements.py pyproject.toml physics > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

COPY app ./app
COPY static ./static
COPY docker ./docker
COPY model_store ./model_store

# The image checks itself: the smoke tests also compile and cache the numba kernels.
RUN pip install --no-deps . \
    && useradd --create-home --uid 10001 cagenet \
    && mkdir -p /tmp/numba-cache /tmp/matplotlib \
    && chown -R cagenet /tmp/numba-cache /tmp/matplotlib /srv/cagenet/model_store

USER 10001
RUN sh docker/smoke.sh app/examples && python docker/serve_smoke.py

# Trained versions and uploaded objects outlive the container; replicas share it (docker/compose.yaml).
VOLUME ["/srv/cagenet/model_store"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]

ENTRYPOINT ["cagenet"]
CMD ["serve"]
