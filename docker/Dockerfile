# TunnelNav CI container: the official ROS 2 Jazzy image (Ubuntu 24.04, Python 3.12) with the
# workspace's pinned Python dependencies in a venv that sees the system ROS (PEP 668).
# Build and test from the repository root:
#   docker build -f docker/Dockerfile -t tunnelnav-ci .
#   docker run --rm tunnelnav-ci            # = make test
FROM ros:jazzy-ros-base-noble

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive \
    TUNNELNAV_SYSTEM_ROS=1 \
    PYTHON=/usr/bin/python3 \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

# Versions come from the base image's Ubuntu snapshot; the Python side is pinned in requirements.lock.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-venv python3-dev libusb-1.0-0 make git \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
# The dependency layer first (cached while requirements.lock is unchanged): tools/setup.sh installs
# requirements.lock without its ros- lines, exactly as `make setup` does on a host (plus the wheels).
# It also compiles the numba kernels into numba's cache, src/*/*/__pycache__ in the image
# (tools/precompile_kernels.py; .dockerignore keeps the host's caches out): `make test` in the
# container loads them. Both COPYs give a source the same modification time (the host's, to the
# second), so the second run below finds the stamp current.
COPY requirements.lock requirements.in Makefile colcon.meta ./
COPY tools/ tools/
COPY src/ src/
RUN tools/setup.sh

COPY . .
RUN tools/setup.sh

CMD ["make", "test"]
