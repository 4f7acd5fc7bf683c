# The paper mission as containers: a Zenoh router, the coordinator, the link emulator, the
# recorder and one container per AUV (README, "Containers and several machines").
#
#   docker compose up --build                # logs of every process; Ctrl-C once the recorder has exited
#   docker compose up --build -d && docker compose wait recorder && docker compose down
#   SWARM_SET="duration_s=15" docker compose up --build   # a shorter run: --set for every process
#   docker compose -f docker-compose.yml -f docker-compose.local.yml up --build
#                                            # the router from this image (`swarm router`), no eclipse/zenoh
#
# Compose v2 (`docker compose`) and v1 (`docker-compose` 1.29, Debian's) both accept this file.
# Results land in ./runs/compose/ (the recorder's --out). Every swarm service runs the same
# subcommand and flags as `swarm run` starts on one machine (swarm/runtime/launcher.py, process_commands),
# in client mode against tcp/router:7447, with one shared --run-id; nothing here is
# compose-only (tests/cli/test_deploy.py checks this file against the CLI). No top-level `name:`:
# Compose v1 refuses it; the project takes the folder's name, or `-p NAME`.

x-swarm: &swarm
  build: .
  image: dnmpc-swarm:latest
  init: true
  volumes:
    - ./mission_files:/missions:ro
  # Mission overrides for every process alike (`swarm ... --set` reads SWARM_SET when given no
  # --set): passed through from the shell that runs compose, unset by default.
  environment:
    - SWARM_SET
  depends_on:
    - router
  # A Zenoh client gives up at once when its router is not listening yet, and depends_on only
  # waits for the router's container to start, not for zenohd to listen: a process that loses
  # that race exits non-zero and is started again.
  restart: on-failure:5

services:
  router:
    # zenohd of the same release as the eclipse-zenoh pin in pyproject.toml.
    image: eclipse/zenoh:1.10.2
    init: true
    # Listen on the compose network only; no multicast scouting (the processes connect to
    # tcp/router:7447 by name, as every session of the project does: no discovery).
    command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      # Reachable from this host only. For vehicles on other machines publish "7447:7447"
      # instead (and open TCP 7447 in the firewall for them alone).
      - "127.0.0.1:7447:7447"

  coordinator:
    <<: *swarm
    # --with-recorder: the first tick waits for the recorder too, so it misses no step.
    command:
      - coordinator
      - --mission
      - /missions/paper.yaml
      - --run-id
      - compose
      - --connect
      - tcp/router:7447
      - --with-recorder

  link-emulator:
    <<: *swarm
    command:
      - link-emulator
      - --mission
      - /missions/paper.yaml
      - --run-id
      - compose
      - --connect
      - tcp/router:7447

  recorder:
    <<: *swarm
    volumes:
      - ./mission_files:/missions:ro
      - ./runs:/runs
    # The live Foxglove server (swarm run --live) listens on the compose network; its port is
    # published on this host's loopback only: ws://127.0.0.1:8765.
    ports:
      - "127.0.0.1:8765:8765"
    command:
      - record
      - --mission
      - /missions/paper.yaml
      - --run-id
      - compose
      - --connect
      - tcp/router:7447
      - --out
      - /runs/compose
      - --live
      - --live-host
      - 0.0.0.0
      - --live-port
      - "8765"

  auv1:
    <<: *swarm
    command:
      - agent
      - --mission
      - /missions/paper.yaml
      - --id
      - auv1
      - --run-id
      - compose
      - --connect
      - tcp/router:7447

  auv2:
    <<: *swarm
    command:
      - agent
      - --mission
      - /missions/paper.yaml
      - --id
      - auv2
      - --run-id
      - compose
      - --connect
      - tcp/router:7447

  auv3:
    <<: *swarm
    command:
      - agent
      - --mission
      - /missions/paper.yaml
      - --id
      - auv3
      - --run-id
      - compose
      - --connect
      - tcp/router:7447
