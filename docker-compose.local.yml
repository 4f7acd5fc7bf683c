# Override for a machine that cannot pull eclipse/zenoh (no Docker Hub): the router is this
# project's own image running `swarm router`, a Zenoh router of the same eclipse-zenoh release
# (multicast scouting off, as in docker-compose.yml). Everything else is docker-compose.yml's.
#
#   docker compose -f docker-compose.yml -f docker-compose.local.yml up --build
#   SWARM_SET="duration_s=15" docker-compose -f docker-compose.yml -f docker-compose.local.yml up
#
# tests/containers/e2e.sh runs the paper mission this way (Compose v1, on a Debian base image).

services:
  router:
    build: .
    image: dnmpc-swarm:latest
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
