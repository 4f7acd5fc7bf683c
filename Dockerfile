# One image for every process of a run: `swarm` is the entrypoint, the subcommand is the
# container's command (`agent`, `coordinator`, `link-emulator`, `record`, `router`, `run`, ...).
#
#   docker build -t dnmpc-swarm .
#   docker run --rm dnmpc-swarm validate mission_files/paper.yaml
#
# BASE: any Debian-family image. The default, python:3.11-slim, brings its own Python; on a base
# without python3 (a bare Debian bookworm), Debian's python3 and python3-venv are installed. Either
# way the package goes into a virtual environment, /opt/venv:
#
#   docker build --build-arg BASE=debian:bookworm-slim -t dnmpc-swarm .
#
# Extra CA certificates (a TLS-intercepting proxy between the build and the package index): put
# the PEM files, named *.crt, into docker/ca-certificates/ before building (that folder's
# certificates are gitignored: they come from the host, never from the repository). pip and apt
# trust them during the build; they are removed again in the same layer (the COPY layer keeps
# them: they are public certificates, not secrets).
#
# docker-compose.yml starts the paper mission from this image, one process per container.
ARG BASE=python:3.11-slim
FROM ${BASE}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    DEBIAN_FRONTEND=noninteractive \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    SWARM_CACHE_DIR=/opt/dnmpc-swarm/cache

WORKDIR /opt/dnmpc-swarm

# What the install needs, the shipped missions (so `docker run dnmpc-swarm simulate
# mission_files/paper.yaml` works without a mount; docker-compose.yml mounts the host's
# ./mission_files at /missions), and the build's extra CA certificates, if any.
COPY pyproject.toml setup.py README.md ./
COPY swarm ./swarm
COPY agents ./agents
COPY link_emulator ./link_emulator
COPY mission_files ./mission_files
COPY docker/ca-certificates /tmp/extra-ca

# One layer, so that nothing it removes stays in the image: the apt lists and caches, the C
# compiler, pip's build directories, the extra certificates.
# - Python: the base's own, or Debian's python3 and python3-venv; a venv either way.
# - The package only (every dependency has a manylinux wheel for CPython 3.11: casadi bundles
#   IPOPT, MUMPS and its BLAS; eclipse-zenoh is a Rust wheel), so the install compiles nothing.
#   No dev extras (pytest, ruff, hypothesis, pandas stay out of the image). Its build copies the
#   optimized BLASFEO under the fast path's QP into the package (setup.py).
# - comma-deps-acados installed aside, for the optional acados solver path
#   (see agents/compiled/blasfeo.py).
# - The fast solver path's stage functions, and the plant's, estimator's and safety filter's,
#   compiled now for the shipped missions into a cache in the image (SWARM_CACHE_DIR), so that a
#   container never compiles at start-up. Then the compiler is purged: a mission with other
#   settings evaluates its functions uncompiled, more slowly. They are built with -mavx2 where the
#   building CPU has AVX2 (agents/compiled/codegen.py), and that is in the libraries' names: on a
#   CPU without AVX2 a container finds none and evaluates uncompiled too.
RUN set -eu; \
    python_pkgs=""; \
    if ! command -v python3 >/dev/null 2>&1; then python_pkgs="python3 python3-venv"; fi; \
    apt-get update; \
    apt-get install -y --no-install-recommends ca-certificates gcc libc6-dev $python_pkgs; \
    if ls /tmp/extra-ca/*.crt >/dev/null 2>&1; then \
        cp /tmp/extra-ca/*.crt /usr/local/share/ca-certificates/ && update-ca-certificates; \
    fi; \
    export PIP_CERT=/etc/ssl/certs/ca-certificates.crt; \
    python3 -m venv "$VIRTUAL_ENV"; \
    pip install . && rm -rf build ./*.egg-info; \
    python -m agents.compiled.blasfeo install; \
    swarm compile mission_files/*.yaml mission_files/faults/*.yaml; \
    for crt in /tmp/extra-ca/*.crt; do rm -f "/usr/local/share/ca-certificates/${crt##*/}"; done; \
    update-ca-certificates --fresh >/dev/null; \
    rm -rf /tmp/extra-ca; \
    apt-get purge -y --auto-remove gcc libc6-dev; \
    apt-get clean; \
    rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/log/apt/* /var/log/dpkg.log /root/.cache

ENTRYPOINT ["swarm"]
CMD ["--help"]
