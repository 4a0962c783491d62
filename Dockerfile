# cagenet: caging grasps for a four-pin gripper. Build: docker build -t cagenet .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    CAGENET_STORE=/srv/cagenet/model_store

WORKDIR /srv/cagenet

COPY pyproject.toml README.md ./
COPY app ./app
COPY docker ./docker
COPY model_store ./model_store

# The image checks itself: the smoke test also compiles and caches the numba kernels.
RUN pip install . \
    && useradd --create-home --uid 10001 cagenet \
    && mkdir -p /tmp/numba-cache /tmp/matplotlib \
    && chown cagenet /tmp/numba-cache /tmp/matplotlib

USER 10001
RUN sh docker/smoke.sh app/examples

ENTRYPOINT ["cagenet"]
CMD ["cage", "app/examples/mug_top.json"]
