# syntax=docker/dockerfile:1.7
# sncm-serve image: FastAPI + onnxruntime + OpenVINO, the [serve,openvino] extras only (no torch), as a non-root user.
#
#   docker build -f docker/Dockerfile -t sncm-serve .                      # bundle mounted at run time
#   docker run -p 8000:8000 -v "$PWD/runs/demo/bundle:/models/bundle:ro" sncm-serve
#   docker build -f docker/Dockerfile --target baked \
#       --build-context bundle=runs/demo/bundle -t sncm-serve:baked .      # bundle baked into the image
#
# The build context is the repository root (see .dockerignore). Settings are SNCM_* environment
# variables (service/settings.py); docker/README.md explains the defaults below.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# ---- build: the project wheel and a venv holding it with [serve,openvino] under constraints.txt ----------
FROM ${PYTHON_IMAGE} AS build
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /src
COPY pyproject.toml constraints.txt README.md /src/
COPY sncm /src/sncm
COPY monitor /src/monitor
COPY training /src/training
COPY export /src/export
COPY service /src/service
COPY simulator /src/simulator
COPY clients /src/clients
COPY evaluation /src/evaluation
COPY workflows /src/workflows
COPY docker/install-serve.sh /usr/local/bin/install-serve.sh
# The same script tests/docker runs in a fresh venv: wheel, install .[serve,openvino], fail if torch imports.
RUN --mount=type=cache,target=/root/.cache/pip sh /usr/local/bin/install-serve.sh /opt/venv /src

# ---- runtime: the venv, a non-root user, nothing else -------------------------------------------
FROM ${PYTHON_IMAGE} AS runtime
ARG SNCM_UID=10001
RUN groupadd --system --gid "${SNCM_UID}" sncm \
 && useradd --system --uid "${SNCM_UID}" --gid sncm --home-dir /home/sncm --create-home \
        --shell /usr/sbin/nologin sncm \
 && mkdir -p /models/bundle && chown -R sncm:sncm /models
COPY --from=build /opt/venv /opt/venv
COPY docker/healthcheck.py /usr/local/bin/sncm-healthcheck.py

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    SNCM_BUNDLE=/models/bundle \
    SNCM_HOST=0.0.0.0 \
    SNCM_PORT=8000 \
    SNCM_GRPC_PORT=8001 \
    SNCM_THREADS=2 \
    SNCM_INTER_OP_THREADS=1 \
    SNCM_MAX_BATCH_SIZE=32 \
    SNCM_MAX_WAIT_MS=0 \
    OMP_NUM_THREADS=1
# One server process per container (no uvicorn --workers): the drift monitor and the micro-batcher
# are per-process state, so scale with replicas. SNCM_THREADS should equal the CPUs the
# container may use (onnxruntime's own default counts the host's cores, not the cgroup's quota);
# set it with the CPU limit (compose.yaml, k8s/deployment.yaml do).

USER ${SNCM_UID}:${SNCM_UID}
WORKDIR /home/sncm
# 8000: HTTP (/act, OIP REST, /metrics, the dashboard); 8001: OIP over gRPC and grpc.health.v1
EXPOSE 8000 8001
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python", "/usr/local/bin/sncm-healthcheck.py"]
ENTRYPOINT ["sncm-serve"]

# ---- baked: the runtime image with a bundle inside (docker build --build-context bundle=DIR) ------
# Without --build-context the stage below is empty and the container exits at once with status 2
# ("no manifest.json"): sncm-serve checks SNCM_BUNDLE before it listens (mount one instead).
FROM scratch AS bundle

FROM runtime AS baked
COPY --from=bundle --chown=sncm:sncm . /models/bundle/

# ---- serve: the default target (last stage), the bundle mounted at /models/bundle at run time -----
FROM runtime AS serve
