# One image for every UnderwaterVLA service; the container's command picks the service
# (`sim`, `mpc`, `cerebellum`, ... — the console scripts of pyproject.toml).
#   docker build -f docker/Dockerfile -t uvla:latest .
#   docker run --rm uvla:latest diag --print-config

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# --- build: wheels for the project and all its dependencies ------------------------------------
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
RUN pip wheel --wheel-dir /wheels .

# --- runtime: slim, no compilers, non-root, tini as PID 1 --------------------------------------
FROM ${PYTHON_IMAGE} AS runtime
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
# tini forwards SIGTERM to the service (which then closes its Zenoh session and exits 0) and
# reaps zombies; libglib2.0-0 is the one shared library opencv-python-headless needs.
RUN apt-get update \
 && apt-get install -y --no-install-recommends tini libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /wheels /wheels
RUN pip install --no-index --find-links /wheels underwater-vla && rm -rf /wheels
# /var/lib/uvla/recordings is where the recorder's named volume mounts: a fresh named volume takes
# the ownership of the image's directory, so it must exist here, owned by the service user.
RUN groupadd --gid 10001 uvla && useradd --uid 10001 --gid 10001 --create-home --home-dir /home/uvla uvla \
 && mkdir -p /var/lib/uvla/recordings && chown -R uvla:uvla /var/lib/uvla
# COPY keeps the mode the build context has; the health check must run whatever the checkout did.
COPY docker/healthcheck.py /usr/local/bin/uvla-healthcheck
RUN chmod 0755 /usr/local/bin/uvla-healthcheck
COPY deploy/vehicle/config /etc/uvla/vehicle
COPY deploy/shore/config /etc/uvla/shore
USER 10001:10001
WORKDIR /var/lib/uvla
# -g: signals go to the whole process group, so helper processes stop too.
ENTRYPOINT ["/usr/bin/tini", "-g", "--"]
CMD ["uvla", "--help"]
