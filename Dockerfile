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
# BLAS; eclipse-zenoh is a Rust wheel), so the install compiles nothing.
# The package only: no dev extras (pytest, ruff, hypothesis, pandas stay out of the image).
COPY pyproject.toml README.md ./
COPY swarm ./swarm
COPY agents ./agents
COPY link_emulator ./link_emulator
RUN pip install . && rm -rf build ./*.egg-info
# The optimized BLASFEO under the fast path's QP, installed aside (see agents/compiled/blasfeo.py).
RUN python -m agents.compiled.blasfeo install

# The shipped missions, so `docker run dnmpc-swarm simulate mission_files/paper.yaml` works
# without a mount (docker-compose.yml mounts the host's ./mission_files at /missions).
COPY mission_files ./mission_files

# The fast solver path's stage functions, and the plant's, estimator's and safety filter's, compiled
# now for the shipped missions into a cache in the image, so that a container never compiles at
# start-up (the compiler is removed again: a mission with other settings then evaluates its
# functions uncompiled, more slowly). They
# are built with -mavx2 where the building CPU has AVX2 (agents/compiled/codegen.py), and that is in the
# libraries' names: on a CPU without AVX2 a container finds none and evaluates uncompiled too.
ENV SWARM_CACHE_DIR=/opt/dnmpc-swarm/cache
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev \
    && swarm compile mission_files/*.yaml mission_files/faults/*.yaml \
    && apt-get purge -y gcc libc6-dev && apt-get autoremove -y && rm -rf /var/lib/apt/lists/*

ENTRYPOINT ["swarm"]
CMD ["--help"]
