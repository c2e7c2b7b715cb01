# hydroarm: dashboard + REST + setpoint stream (and, as a separate service, the simulator).
# Not built on the development machines (no Docker engine there); kept simple on purpose.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY server ./server
COPY web ./web
COPY meshes ./meshes
RUN pip install --no-cache-dir . \
    && useradd --create-home --uid 10001 hydroarm
USER hydroarm

# REST + console page, 3D view websocket, Zenoh
EXPOSE 8000 8080 7447
ENTRYPOINT ["hydroarm"]
CMD ["serve", "--host", "0.0.0.0", "--zenoh-listen", "tcp/0.0.0.0:7447"]
