# One image for the Ray head and the worker nodes of a meps-dist cluster.
# NOTE: not built on the project's development machines, which have no Docker engine; a test
# (tests/test_docker.py) checks that this file and compose.yaml agree with pyproject.toml.
FROM python:3.11-slim

# Must satisfy pyproject.toml's ray range; the version the test suite ran with.
ARG RAY_VERSION=2.61.0
ARG MEPS_DIST_VERSION=0.1.0
LABEL org.opencontainers.image.title="meps-dist" org.opencontainers.image.version="${MEPS_DIST_VERSION}"

# EGL and OpenGL libraries for offscreen MuJoCo rendering (MUJOCO_GL=egl).
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/meps-dist
COPY pyproject.toml README.md ./
COPY meps_dist ./meps_dist
COPY workers ./workers
COPY meps_dist_cli ./meps_dist_cli
RUN pip install --no-cache-dir . "ray[default,tune]==${RAY_VERSION}"

ENV MUJOCO_GL=egl
# Token authentication on every node (docs/cluster.md): `ray start` refuses to run
# without a token, which comes at run time (RAY_AUTH_TOKEN_PATH to a mounted secret, as
# compose.yaml does, or RAY_AUTH_TOKEN), never baked into the image.
ENV RAY_AUTH_MODE=token
# Ray head: GCS, dashboard / job API, client server.
EXPOSE 6379 8265 10001
CMD ["ray", "start", "--head", "--port=6379", "--dashboard-host=0.0.0.0", "--block"]
