# One image for every process of a run: `swarm` is the entrypoint, the subcommand is the
# container's command (`agent`, `coordinator`, `link-emulator`, `record`, `router`, `run`, ...).
#
#   docker build -t dnmpc-swarm .
#   docker run --rm dnmpc-swarm validate mission_files/paper.yaml
#
# docker-compose.yml starts the paper mission from this image, one process per container.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

WORKDIR /opt/dnmpc-swarm

# Every dependency has a manylinux wheel for CPython 3.11 (casadi bundles IPOPT, MUMPS and its
# BLAS; eclipse-zenoh is a Rust wheel), so nothing is compiled and no apt package is needed.
# The package only: no dev extras (pytest, ruff, hypothesis, pandas stay out of the image).
COPY pyproject.toml README.md ./
COPY swarm ./swarm
COPY agents ./agents
COPY link_emulator ./link_emulator
RUN pip install . && rm -rf build ./*.egg-info

# The shipped missions, so `docker run dnmpc-swarm simulate mission_files/paper.yaml` works
# without a mount (docker-compose.yml mounts the host's ./mission_files at /missions).
COPY mission_files ./mission_files

# The solver is built at run time (CasADi → IPOPT, in memory); there is no compiled solver
# cache yet. When a compiled solver path exists (controller.solver other than `baseline`), a RUN
# step here should generate and compile it (for the shipped missions' settings) into a cache
# directory in the image, at image build time, so that a container never compiles at start-up:
# a slim image has no compiler, and the vehicles must not wait for one.

ENTRYPOINT ["swarm"]
CMD ["--help"]
