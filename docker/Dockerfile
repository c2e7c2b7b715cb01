# hydroarm: one image for the three services of docker/compose.yaml (router, controller/sim,
# dashboard). It installs the package exactly as the Makefile does (pip install from
# pyproject.toml, the one list of dependencies); the Makefile adds the [test] extra.
# Linted with hadolint (tests/test_deploy.py); never built on the development machines, which
# have no Docker engine.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY server ./server
COPY web ./web
COPY meshes ./meshes
COPY deploy/*.json5 ./deploy/
RUN pip install --no-cache-dir . \
    && useradd --create-home --uid 10001 hydroarm \
    && mkdir -p /app/certs /app/recordings \
    && chown 10001 /app/recordings
# Certificates are mounted at /app/certs (see compose.yaml); the configs name them relative to
# the working directory.
USER 10001

# REST + console page, 3D view websocket, Zenoh (router TLS), Foxglove WebSocket
EXPOSE 8000 8080 7447 8765
ENTRYPOINT ["hydroarm"]
CMD ["serve", "--host", "0.0.0.0", "--no-sim", "--zenoh-config", "deploy/dashboard.json5"]
