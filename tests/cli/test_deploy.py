"""Deployment: the container files, and a run of separate hosts without Docker.

- ``docker-compose.yml`` against the CLI itself: every service but the router runs a real
  ``swarm`` subcommand with flags that exist (parsed by the click command typer builds), every
  AUV of the mission has its service, and all share one run id and the router's endpoint; the
  file is one that Compose v1 accepts too (no top-level ``name:``), and passes ``SWARM_SET`` (the
  ``--set`` overrides) to every swarm process.
- ``docker-compose.local.yml``: the override that swaps the project's own ``swarm router`` in
  for ``eclipse/zenoh``, and nothing else.
- ``Dockerfile`` and ``.dockerignore``: what the image is built from (its base a build argument,
  ``python:3.11-slim`` by default), and that the compiler and apt's lists leave in the layer that
  brought them.
- The images really built and the mission really flown under compose: ``tests/containers/e2e.sh``
  (a CI step of its own after the acceptance runs, in a Docker engine of its own).
- The multi-host proof (acceptance): every process of the paper mission's first 20 s in a Linux
  network namespace of its own, joined by veth pairs to a bridge on a private link
  (10.77.0.0/24, inside the namespaces only, no default route), with the compose services'
  subcommands and flags, matches a loopback ``swarm run`` of the same mission to 1e-6 m; where
  ``swarm record`` exists, the recorder runs on a host of its own and its recording replays to
  the same states.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import pytest
import typer
import yaml

import swarm.cli
from swarm.mission import Mission, load_mission
from swarm.results import load_run
from tests.support.missions import MissionFile, paper_data
from tests.support.repo import PAPER, REPO_ROOT
from tests.support.runs import STATE_COLUMNS

COMPOSE = REPO_ROOT / "docker-compose.yml"
LOCAL_OVERRIDE = REPO_ROOT / "docker-compose.local.yml"
DOCKERFILE = REPO_ROOT / "Dockerfile"
DOCKERIGNORE = REPO_ROOT / ".dockerignore"
ROUTER_SERVICE = "router"
ROUTER_PORT = 7447
ENDPOINT = f"tcp/{ROUTER_SERVICE}:{ROUTER_PORT}"
RECORDER_PENDING = (
    "`swarm record` does not exist yet (the MCAP recorder is being added); "
    "its service and the coordinator's --with-recorder are checked once it lands"
)


# ---- docker-compose.yml against the CLI ---------------------------------------------------------


def load_compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


SWARM_SERVICES = sorted(name for name in load_compose()["services"] if name != ROUTER_SERVICE)


@pytest.fixture(scope="module")
def compose() -> dict:
    return load_compose()


@pytest.fixture(scope="module")
def cli() -> Any:
    """The click group typer builds from ``swarm.cli.app`` (typer may vendor its own click)."""
    group = typer.main.get_command(swarm.cli.app)
    assert hasattr(group, "commands"), f"{group!r}: expected a group of subcommands"
    return group


def options(command: Any) -> list[Any]:
    return [param for param in command.params if param.param_type_name == "option"]


def option_names(command: Any) -> set[str]:
    return {flag for param in options(command) for flag in (*param.opts, *param.secondary_opts)}


def parse(cli: Any, argv: list[str]) -> tuple[str, dict[str, object]]:
    """The subcommand of ``argv`` and its options' values by flag (``--run-id`` → ...), parsed by
    the click command that ``swarm`` itself runs: an unknown flag or a missing value fails here."""
    assert argv and argv[0] in cli.commands, f"{argv[:1]}: not a swarm subcommand ({sorted(cli.commands)})"
    command = cli.commands[argv[0]]
    known = option_names(command)
    unknown = [a.split("=")[0] for a in argv[1:] if a.startswith("-") and a.split("=")[0] not in known]
    assert not unknown, f"swarm {argv[0]} has no option(s) {unknown}; it has {sorted(known)}"
    with command.make_context(f"swarm {argv[0]}", list(argv[1:])) as ctx:
        values = dict(ctx.params)
    by_flag: dict[str, object] = {}
    for param in options(command):
        for flag in param.opts:
            by_flag[flag] = values.get(param.name)
    return argv[0], by_flag


def mounts(service: dict) -> list[tuple[Path, PurePosixPath, bool]]:
    """(host path, container path, read-only) of every bind mount of a service (short syntax)."""
    found = []
    for volume in service.get("volumes", []):
        assert isinstance(volume, str), f"use the short volume syntax: {volume!r}"
        source, target, *mode = volume.split(":")
        assert source.startswith("."), f"{volume}: bind-mount a path of the repository"
        found.append((REPO_ROOT / source, PurePosixPath(target), "ro" in mode))
    return found


def host_path(service: dict, container_path: str) -> tuple[Path, bool]:
    """The host path a container path of a service maps to, and whether the mount is read-only."""
    path = PurePosixPath(container_path)
    for source, target, read_only in mounts(service):
        if path == target or target in path.parents:
            return source / path.relative_to(target), read_only
    volumes = service.get("volumes")
    raise AssertionError(f"{container_path}: not on any volume mounted in the service ({volumes})")


def service_command(compose: dict, name: str) -> list[str]:
    command = compose["services"][name].get("command")
    assert isinstance(command, list) and all(isinstance(a, str) for a in command), (
        f"{name}: command must be a list of strings, got {command!r}"
    )
    return command


def test_router_service_is_zenohd_without_multicast_scouting(compose: dict) -> None:
    router = compose["services"][ROUTER_SERVICE]
    assert router["image"].startswith("eclipse/zenoh:"), router["image"]
    command = router["command"]
    # zenohd 1.x's own flags (zenohd/src/main.rs: -l/--listen ENDPOINT, --no-multicast-scouting).
    flags = [a for a in command if a.startswith("-")]
    assert set(flags) <= {"-l", "--listen", "--no-multicast-scouting"}, flags
    assert "--no-multicast-scouting" in command
    listen = command[command.index("-l" if "-l" in command else "--listen") + 1]
    assert listen == f"tcp/0.0.0.0:{ROUTER_PORT}"
    published = [str(p) for p in router.get("ports", [])]
    assert published == [f"127.0.0.1:{ROUTER_PORT}:{ROUTER_PORT}"], "publish on loopback by default"


@pytest.mark.parametrize("name", SWARM_SERVICES)
def test_service_runs_a_real_swarm_subcommand(compose: dict, cli: Any, name: str) -> None:
    service = compose["services"][name]
    command = service_command(compose, name)
    if command[0] == "record" and "record" not in cli.commands:
        pytest.skip(RECORDER_PENDING)
    if "--with-recorder" in command and "record" not in cli.commands:
        pytest.skip(RECORDER_PENDING)
    # The image built from this repository's Dockerfile, whose entrypoint is `swarm`.
    assert service.get("build") in (".", {"context": "."}), f"{name}: build: ."
    assert "entrypoint" not in service, f"{name}: keep the image's `swarm` entrypoint"
    subcommand, flags = parse(cli, command)
    assert flags["--connect"] == ENDPOINT, f"{name}: connects to {flags['--connect']}"
    assert ROUTER_SERVICE in service.get("depends_on", []), f"{name}: depends_on {ROUTER_SERVICE}"
    mission_file, _ = host_path(service, str(flags["--mission"]))
    assert mission_file.is_file(), f"{name}: {flags['--mission']} is {mission_file}, which does not exist"
    assert mission_file.resolve() == PAPER.resolve(), f"{name}: runs {mission_file}, not the paper mission"
    assert "--realtime" not in command, f"{name}: lockstep, like `swarm run` by default"
    if subcommand == "agent":
        assert flags["--id"] == name, f"service {name} runs --id {flags['--id']}"
    if subcommand == "coordinator":
        assert flags["--with-recorder"] is True, "the coordinator must wait for the recorder"
    if subcommand == "record":
        out, read_only = host_path(service, str(flags["--out"]))
        assert not read_only, f"{name}: --out {flags['--out']} is on a read-only mount"
        assert REPO_ROOT / "runs" in out.parents, f"{name}: results go to {out}, not under ./runs"


def test_every_auv_has_a_service_and_all_share_one_run(
    compose: dict, cli: Any, paper_mission: Mission
) -> None:
    mission = paper_mission
    by_subcommand: dict[str, list[str]] = {}
    run_ids, endpoints = set(), set()
    for name in SWARM_SERVICES:
        command = service_command(compose, name)
        if command[0] not in cli.commands:
            assert command[0] == "record", f"{name}: swarm has no subcommand {command[0]!r}"
            # Not parseable until it exists: read its flags by hand.
            run_ids.add(command[command.index("--run-id") + 1])
            endpoints.add(command[command.index("--connect") + 1])
            by_subcommand.setdefault("record", []).append(name)
            continue
        subcommand, flags = parse(cli, [a for a in command if a != "--with-recorder"])
        by_subcommand.setdefault(subcommand, []).append(str(flags.get("--id", name)))
        run_ids.add(flags["--run-id"])
        endpoints.add(flags["--connect"])
    assert sorted(by_subcommand.get("agent", [])) == sorted(mission.chain_order())
    for role in ("coordinator", "link-emulator", "record"):
        assert len(by_subcommand.get(role, [])) == 1, f"one {role} service, got {by_subcommand.get(role)}"
    assert len(run_ids) == 1 and "local" not in run_ids, f"one shared, explicit --run-id: {run_ids}"
    assert endpoints == {ENDPOINT}


def test_compose_runs_what_the_launcher_runs(compose: dict, cli: Any, paper_mission: Mission) -> None:
    """The same processes, subcommands and flags as `swarm run` starts on one machine (its
    ``process_commands``): nothing compose-only, and no process that a local run lacks."""
    import inspect

    from swarm.runtime.launcher import process_commands

    mission = paper_mission
    args = (Path("/missions/paper.yaml"), mission, "compose", ENDPOINT, False)
    recorded = "record_to" in inspect.signature(process_commands).parameters
    if recorded:  # the launcher that starts a recorder as well (with --live, as compose's)
        live = {}
        if "recorder_flags" in inspect.signature(process_commands).parameters:
            from swarm.runtime.live import LiveSettings

            live = {"recorder_flags": LiveSettings().flags()}
        launcher = process_commands(*args, record_to=Path("/runs/compose"), **live)
    else:
        launcher = process_commands(*args)
    local: dict[tuple[str, str | None], set[str]] = {}
    for argv in launcher.values():
        argv = argv[argv.index("swarm.cli") + 1 :]
        local[(argv[0], argv[argv.index("--id") + 1] if "--id" in argv else None)] = {
            a for a in argv if a.startswith("--")
        }
    services: dict[tuple[str, str | None], set[str]] = {}
    for name in SWARM_SERVICES:
        command = service_command(compose, name)
        key = (command[0], command[command.index("--id") + 1] if "--id" in command else None)
        assert key not in services, f"two services run swarm {' '.join(k for k in key if k)}"
        services[key] = {a for a in command if a.startswith("--")}
    if not recorded:  # a launcher from before the recorder: compose has it already
        services.pop(("record", None), None)
        local[("coordinator", None)].add("--with-recorder")
    assert set(services) == set(local), f"compose runs {sorted(services)}, `swarm run` runs {sorted(local)}"
    for key, flags in services.items():
        extra = flags - local[key]
        assert not extra, f"swarm {key[0]}: flags {sorted(extra)} that a local run does not use"


def test_compose_file_is_one_compose_v1_accepts_too(compose: dict) -> None:
    """Compose v1 (Debian's docker-compose 1.29) refuses a top-level ``name:``; only ``services``
    and ``x-`` extension fields at the top."""
    assert "name" not in compose, "Compose v1 refuses a top-level name: (use -p NAME)"
    assert set(compose) - {"services"} <= {key for key in compose if key.startswith("x-")}, sorted(compose)


@pytest.mark.parametrize("name", SWARM_SERVICES)
def test_every_swarm_service_passes_the_set_overrides_through(compose: dict, name: str) -> None:
    """``SWARM_SET="duration_s=15" docker compose up``: the same overrides for every process,
    taken from the shell that runs compose (no value in the file: unset unless the shell sets it),
    read by every ``--set`` of the CLI."""
    from swarm.cli import SET_ENVIRONMENT_VARIABLE, SetOption

    assert SetOption.envvar == SET_ENVIRONMENT_VARIABLE
    environment = compose["services"][name].get("environment")
    assert isinstance(environment, list) and SET_ENVIRONMENT_VARIABLE in environment, (
        f"{name}: environment must pass {SET_ENVIRONMENT_VARIABLE} through (a bare name), got {environment!r}"
    )
    command = service_command(compose, name)
    assert "--set" not in command, f"{name}: overrides come from {SET_ENVIRONMENT_VARIABLE}"


def test_local_override_runs_the_projects_own_router(compose: dict, cli: Any) -> None:
    """``-f docker-compose.yml -f docker-compose.local.yml``: the router is ``swarm router`` from
    the project's image, listening where zenohd did; every other service is left as it is."""
    override = yaml.safe_load(LOCAL_OVERRIDE.read_text())
    assert set(override) == {"services"} and set(override["services"]) == {ROUTER_SERVICE}, override
    router = override["services"][ROUTER_SERVICE]
    swarm_image = {compose["services"][name]["image"] for name in SWARM_SERVICES}
    assert len(swarm_image) == 1 and router["image"] in swarm_image, router["image"]
    assert router.get("build") in (".", {"context": "."}), "build: . (compose builds the image for it)"
    assert "entrypoint" not in router, "keep the image's `swarm` entrypoint"
    command = router["command"]
    assert isinstance(command, list) and command[0] == "router", command
    _, flags = parse(cli, command)
    assert flags["--listen"] in ([f"tcp/0.0.0.0:{ROUTER_PORT}"], (f"tcp/0.0.0.0:{ROUTER_PORT}",)), flags
    # what the override does not say is the base file's: the loopback-only port, init
    assert "ports" not in router and compose["services"][ROUTER_SERVICE].get("init") is True


def compose_tools() -> list[tuple[str, list[str]]]:
    tools = []
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0:
        tools.append(("v2", [docker, "compose"]))
    v1 = shutil.which("docker-compose")
    if v1 and subprocess.run([v1, "version"], capture_output=True).returncode == 0:
        tools.append(("v1", [v1]))
    return tools


@pytest.mark.parametrize("files", [[COMPOSE], [COMPOSE, LOCAL_OVERRIDE]], ids=["compose", "compose+local"])
def test_compose_files_pass_docker_compose_config(files: list[Path]) -> None:
    """Where Docker Compose v2 (`docker compose`) or v1 (`docker-compose`) is installed: their
    own validation of the file, and of the file with the local override (no engine needed)."""
    tools = compose_tools()
    if not tools:
        pytest.skip("neither Compose v2 (`docker compose`) nor v1 (`docker-compose`) is installed here")
    for version, tool in tools:
        argv = [*tool, *(a for f in files for a in ("-f", str(f))), "config", "--quiet"]
        result = subprocess.run(argv, capture_output=True, text=True, cwd=REPO_ROOT)
        assert result.returncode == 0, f"Compose {version}: {result.stderr}"


# ---- Dockerfile ---------------------------------------------------------------------------------


def dockerfile_instructions() -> list[tuple[str, str]]:
    text = DOCKERFILE.read_text().replace("\\\n", " ")
    lines = [line.strip() for line in text.splitlines()]
    return [
        (line.split(None, 1)[0].upper(), line.split(None, 1)[1] if " " in line else "")
        for line in lines
        if line and not line.startswith("#")
    ]


def dockerignore_pattern(pattern: str) -> re.Pattern[str]:
    """A .dockerignore line as Docker reads it: anchored at the context's root, ``*`` within one
    path element, ``**`` across any number of them."""
    regex = ""
    for chunk in re.split(r"(\*\*/?|\*|\?)", pattern.strip("/")):
        if chunk.startswith("**"):
            regex += "(?:.*/)?" if chunk.endswith("/") else ".*"
        elif chunk == "*":
            regex += "[^/]*"
        elif chunk == "?":
            regex += "[^/]"
        else:
            regex += re.escape(chunk)
    return re.compile(regex)


def dockerignored(relative: str) -> bool:
    """Whether .dockerignore keeps ``relative`` (or a folder it is in) out of the build context."""
    lines = [line.strip() for line in DOCKERIGNORE.read_text().splitlines()]
    patterns = [dockerignore_pattern(line) for line in lines if line and not line.startswith("#")]
    assert not any(line.startswith("!") for line in lines), "no exceptions: keep the test's reading simple"
    parts = PurePosixPath(relative).parts
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    return any(p.fullmatch(prefix) for p in patterns for prefix in prefixes)


def test_dockerfile_installs_the_package_only_with_swarm_as_entrypoint() -> None:
    instructions = dockerfile_instructions()
    # the base is a build argument, python:3.11-slim unless told
    assert instructions[0] == ("ARG", "BASE=python:3.11-slim"), instructions[0]
    assert instructions[1] == ("FROM", "${BASE}"), instructions[1]
    assert [op for op, _ in instructions].count("FROM") == 1
    assert ("ENTRYPOINT", '["swarm"]') in instructions
    installs = [arg for op, arg in instructions if op == "RUN" and "pip install" in arg]
    assert len(installs) == 1 and re.search(r"pip install \.(\s|$)", installs[0]), installs
    assert "[dev]" not in installs[0] and " -e " not in installs[0], "no dev extras, no editable install"
    # Whatever the install needs is copied in, and nothing copied is excluded by .dockerignore.
    import tomllib

    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
    packages = project["tool"]["setuptools"]["packages"]["find"]["include"]
    needed = {"pyproject.toml", project["project"]["readme"], *(p.rstrip("*") for p in packages)}
    copied: set[str] = set()
    for op, arg in instructions:
        if op == "COPY":
            *sources, _dest = arg.split()
            for source in sources:
                assert (REPO_ROOT / source).exists(), f"COPY {source}: not in the repository"
                assert not dockerignored(source), f"COPY {source}: excluded by .dockerignore"
                copied.add(source.rstrip("/"))
    assert needed <= copied, f"not copied into the image: {needed - copied}"
    # app, as a process (swarm.cli.main), behind the entry that starts the fork server early
    assert project["project"]["scripts"]["swarm"] == "swarm.entry:main"


def test_dockerfile_leaves_no_compiler_and_no_apt_lists_behind() -> None:
    """``swarm compile`` needs a C compiler at build time: it is installed, used and purged in one
    RUN, which also empties apt's lists and caches, so that no layer of the image keeps them."""
    runs = [arg for op, arg in dockerfile_instructions() if op == "RUN"]
    installs = [arg for arg in runs if "apt-get install" in arg]
    assert installs, "the compiler comes from apt"
    for arg in installs:
        assert "--no-install-recommends" in arg, arg
        assert "apt-get update" in arg, "update and install in one layer"
        assert re.search(r"rm -rf /var/lib/apt/lists/\*", arg), "apt's lists removed in the same layer"
        if "gcc" in arg:
            assert "swarm compile" in arg, "compile in the layer that has the compiler"
            purge = arg[arg.index("apt-get purge") :] if "apt-get purge" in arg else ""
            assert "gcc" in purge and arg.index("swarm compile") < arg.index("apt-get purge"), (
                "purge the compiler after compiling, in the same RUN"
            )


def test_extra_ca_certificates_come_from_the_build_context_and_are_never_committed() -> None:
    """docker/ca-certificates/: the host's certificates are copied in for a build (a proxy that
    intercepts TLS); the folder is in the build context, its certificates are gitignored, and the
    install step drops them from the trust store again."""
    instructions = dockerfile_instructions()
    copies = [
        arg
        for op, arg in instructions
        if op == "COPY" and arg.split()[0].rstrip("/") == "docker/ca-certificates"
    ]
    assert len(copies) == 1, copies
    target = copies[0].split()[-1]
    run = next(arg for op, arg in instructions if op == "RUN" and "pip install" in arg)
    assert "update-ca-certificates" in run and f"rm -rf {target}" in run, run
    assert not dockerignored("docker/ca-certificates/host.crt")
    ignored = subprocess.run(
        ["git", "check-ignore", "-q", "docker/ca-certificates/host.crt"], cwd=REPO_ROOT, capture_output=True
    )
    if ignored.returncode == 128:
        pytest.skip(f"not a git checkout: {ignored.stderr.decode().strip()}")
    assert ignored.returncode == 0, "docker/ca-certificates/*.crt must be gitignored"
    kept = subprocess.run(
        ["git", "check-ignore", "-q", "docker/ca-certificates/README.md"], cwd=REPO_ROOT, capture_output=True
    )
    assert kept.returncode == 1, "the folder's README is committed (so that COPY finds the folder)"


def test_dockerignore_keeps_the_context_small() -> None:
    for path in (".venv", "runs", ".git", ".pytest_cache", ".ruff_cache", ".hypothesis", "x.egg-info"):
        assert dockerignored(path), f".dockerignore should exclude {path}"
    for path in ("__pycache__", "swarm/__pycache__", "agents/__pycache__/model.cpython-311.pyc"):
        assert dockerignored(path), f".dockerignore should exclude {path}"
    assert dockerignored("docker-compose.local.yml"), ".dockerignore should exclude docker-compose.local.yml"
    kept = ("swarm", "agents", "link_emulator", "mission_files", "pyproject.toml", "README.md")
    kept += ("docker/ca-certificates",)
    for path in kept:
        assert not dockerignored(path), f".dockerignore must keep {path}"


# ---- several hosts: network namespaces ----------------------------------------------------------

SUBNET = "10.77.0"
ROUTER_ADDRESS = f"{SUBNET}.1"
NETNS_DURATION_S = 20.0
RUN_TIMEOUT_S = 1800.0

COLLECTOR = '''
"""The test's telemetry collector: every telemetry and stats message of a run, one JSON line each."""
import argparse, json, queue, signal, threading

from swarm import wire
from swarm.runtime.bus import client_config, open_session
from swarm.wire.keys import Keys

parser = argparse.ArgumentParser()
parser.add_argument("--connect", required=True)
parser.add_argument("--run-id", required=True)
parser.add_argument("--out", required=True)
parser.add_argument("--agents", required=True)
parser.add_argument("--steps", type=int, required=True)
args = parser.parse_args()
keys = Keys(args.run_id)
stop = threading.Event()
for sig in (signal.SIGTERM, signal.SIGINT):
    signal.signal(sig, lambda *_: stop.set())
inbox = queue.Queue()
session = open_session(client_config(args.connect))
subscribers = [
    session.declare_subscriber(key, lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes())))
    for key in (keys.telemetry(), keys.stats())
]
print("ready", flush=True)
rows = {agent: 0 for agent in args.agents.split(",")}
emulator_stats = False
with open(args.out, "w") as out:
    while not stop.is_set() and not (min(rows.values()) >= args.steps and emulator_stats):
        try:
            key, payload = inbox.get(timeout=0.2)
        except queue.Empty:
            continue
        message = wire.decode(payload)
        if isinstance(message, wire.Telemetry):
            record = {"key": key, "sender": message.sender, "step": message.step, "row": message.row}
            rows[message.sender] = rows.get(message.sender, 0) + 1
        else:
            record = {"key": key, "sender": message.sender, "stats": message.stats}
            emulator_stats = emulator_stats or key.endswith("/stats/emulator/" + message.sender)
        out.write(json.dumps(record) + "\\n")
        out.flush()
for subscriber in subscribers:
    subscriber.undeclare()
session.close()
'''

CONNECT_PROBE = """
import socket, sys, time
deadline = time.monotonic() + float(sys.argv[3])
while True:
    try:
        socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=1).close()
        break
    except OSError:
        if time.monotonic() > deadline:
            sys.exit("nothing listens on %s:%s" % (sys.argv[1], sys.argv[2]))
        time.sleep(0.1)
"""


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and result.returncode:
        raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.strip()}")
    return result


def netns_unavailable() -> str | None:
    """Why this machine cannot run the namespace test, or None."""
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2 is not installed; .ci/run installs it)"
    probe = f"swprobe{os.getpid()}"
    added = ip("netns", "add", probe, check=False)
    if added.returncode:
        return f"the kernel refused `ip netns add`: {added.stderr.strip()}"
    try:
        for what in (["veth0", "type", "veth", "peer", "name", "veth1"], ["br0", "type", "bridge"]):
            made = ip("-n", probe, "link", "add", *what, check=False)
            if made.returncode:
                return f"the kernel refused `ip link add {' '.join(what)}`: {made.stderr.strip()}"
    finally:
        ip("netns", "del", probe, check=False)
    return None


class PrivateLan:
    """One network namespace per host, each with loopback and one veth into a bridge that lives in a
    namespace of its own: a switched LAN on SUBNET.0/24 that exists only inside the namespaces."""

    def __init__(self, tag: str, hosts: list[str]) -> None:
        self.tag = tag
        self.bridge = f"sw{tag}-lan"
        self.hosts = {host: f"sw{tag}-{host}" for host in hosts}
        self.address = {host: f"{SUBNET}.{i + 1}" for i, host in enumerate(hosts)}

    def __enter__(self) -> PrivateLan:
        try:
            for ns in (self.bridge, *self.hosts.values()):
                ip("netns", "add", ns)
                ip("-n", ns, "link", "set", "lo", "up")
                # IPv4 only on the link: no IPv6 link-local chatter on the bridge.
                subprocess.run(
                    ["ip", "netns", "exec", ns, "sysctl", "-q", "-w", "net.ipv6.conf.all.disable_ipv6=1",
                     "net.ipv6.conf.default.disable_ipv6=1"],
                    capture_output=True,
                )  # fmt: skip
            ip("-n", self.bridge, "link", "add", "br0", "type", "bridge")
            ip("-n", self.bridge, "link", "set", "br0", "up")
            for i, (host, ns) in enumerate(self.hosts.items()):
                port = f"port{i}"
                veth = ["eth0", "type", "veth", "peer", "name", port, "netns", self.bridge]
                ip("-n", ns, "link", "add", *veth)
                ip("-n", self.bridge, "link", "set", port, "master", "br0")
                ip("-n", self.bridge, "link", "set", port, "up")
                ip("-n", ns, "addr", "add", f"{self.address[host]}/24", "dev", "eth0")
                ip("-n", ns, "link", "set", "eth0", "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for ns in (*self.hosts.values(), self.bridge):
            ip("netns", "del", ns, check=False)

    def routes(self, host: str) -> str:
        return ip("-n", self.hosts[host], "route", "show").stdout


class Processes:
    """Processes started in namespaces, each with its own log; stopped by pid (SIGTERM, SIGKILL)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, ns: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - the child's, closed below
        try:
            proc = subprocess.Popen(
                ["ip", "netns", "exec", ns, *argv],
                stdout=log,
                stderr=subprocess.STDOUT,
                cwd=REPO_ROOT,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                start_new_session=True,
            )
        finally:
            log.close()
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def logs(self) -> str:
        return "\n".join(f"--- {name} ---\n{self.log(name)[-3000:]}" for name in self.procs)

    def wait_for_line(self, name: str, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.log(name):
            if self.procs[name].poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"{name} never printed {text!r}\n{self.logs()}")
            time.sleep(0.05)

    def namespaces(self) -> dict[str, str]:
        identify = {n: ip("netns", "identify", str(p.pid), check=False) for n, p in self.procs.items()}
        return {n: result.stdout.strip() for n, result in identify.items()}

    def failed(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() not in (None, 0)}

    def stop_all(self, grace_s: float = 10.0) -> dict[str, int]:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return {name: proc.returncode for name, proc in self.procs.items()}


def read_collected(path: Path) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict], dict[str, list]]:
    """Per agent: each column over steps; each process's stats; per agent: the steps received."""
    rows: dict[str, dict[int, dict]] = {}
    stats: dict[str, dict] = {}
    for line in path.read_text().splitlines():
        record = json.loads(line)
        if "row" in record:
            rows.setdefault(record["sender"], {})[record["step"]] = record["row"]
        else:
            stats[record["key"].split("/stats/", 1)[1]] = record["stats"]
    steps = {agent: sorted(by_step) for agent, by_step in rows.items()}
    columns = {
        agent: {c: np.array([by_step[k][c] for k in steps[agent]]) for c in by_step[steps[agent][0]]}
        for agent, by_step in rows.items()
    }
    return columns, stats, steps


def states_match(run: dict[str, dict[str, np.ndarray]], reference: dict, agents: list, what: str) -> None:
    for agent in agents:
        for column in STATE_COLUMNS:
            np.testing.assert_allclose(
                run[agent][column],
                reference[agent][column],
                rtol=0,
                atol=1e-6,
                err_msg=f"{agent}.{column}: {what} vs loopback",
            )
        np.testing.assert_array_equal(run[agent]["status"], reference[agent]["status"])


@pytest.mark.acceptance
def test_paper_mission_across_network_namespaces_matches_loopback(
    tmp_path: Path, mission_file: MissionFile
) -> None:
    """Each process of the run on a host of its own (a network namespace), on a private LAN,
    joined only through a router at 10.77.0.1:7447, with the same subcommands and flags as the
    compose services: the same trajectories as a loopback `swarm run` of the same mission."""
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)
    data = paper_data()
    data["duration_s"] = NETNS_DURATION_S
    data["name"] = "paper_20s"
    mission_path = mission_file(data, "paper_20s.yaml")
    mission = load_mission(mission_path)
    agents = mission.chain_order()
    commands = typer.main.get_command(swarm.cli.app).commands
    with_recorder = "record" in commands
    tag = uuid.uuid4().hex[:6]
    run_id = f"netns-{tag}"
    # The router's host also runs the test's collector; every other process has a host of its own.
    hosts = ["router", "coordinator", "emulator", *(["recorder"] if with_recorder else []), *agents]
    py = sys.executable
    swarm_cli = [py, "-m", "swarm.cli"]
    endpoint = f"tcp/{ROUTER_ADDRESS}:{ROUTER_PORT}"
    common = ["--mission", str(mission_path), "--run-id", run_id, "--connect", endpoint]
    collected = tmp_path / "collected.jsonl"
    collector = tmp_path / "collector.py"
    collector.write_text(COLLECTOR)
    recording = tmp_path / "recording"
    started = time.monotonic()
    with PrivateLan(tag, hosts) as lan:
        assert lan.address["router"] == ROUTER_ADDRESS
        for host in hosts:  # one route each, the LAN's own: nothing leads out of it
            routes = lan.routes(host).strip().splitlines()
            assert len(routes) == 1 and routes[0].startswith(f"{SUBNET}.0/24 dev eth0 "), routes
        procs = Processes(tmp_path / "logs")
        try:
            procs.start("router", lan.hosts["router"], [*swarm_cli, "router", "--listen", endpoint])
            # From another host: the LAN works and the router listens.
            probe_argv = [py, "-c", CONNECT_PROBE, ROUTER_ADDRESS, str(ROUTER_PORT), "30"]
            probe = subprocess.run(
                ["ip", "netns", "exec", lan.hosts[agents[-1]], *probe_argv], capture_output=True, text=True
            )
            assert probe.returncode == 0, f"{probe.stderr}\n{procs.logs()}"
            collector_argv = [py, str(collector), "--connect", endpoint, "--run-id", run_id]
            collector_argv += ["--out", str(collected), "--agents", ",".join(agents)]
            collector_argv += ["--steps", str(mission.n_steps)]
            procs.start("collector", lan.hosts["router"], collector_argv)
            procs.wait_for_line("collector", "ready", 60)
            if with_recorder:
                recorder_argv = [*swarm_cli, "record", *common, "--out", str(recording)]
                procs.start("recorder", lan.hosts["recorder"], recorder_argv)
            procs.start("link_emulator", lan.hosts["emulator"], [*swarm_cli, "link-emulator", *common])
            for agent in agents:
                procs.start(agent, lan.hosts[agent], [*swarm_cli, "agent", "--id", agent, *common])
            coordinator_argv = [*swarm_cli, "coordinator", *common]
            coordinator_argv += ["--with-recorder"] if with_recorder else []
            coordinator = procs.start("coordinator", lan.hosts["coordinator"], coordinator_argv)
            # Every process is where it was put (`ip netns exec` joins the namespace, then execs).
            expected_ns = {"router": "router", "collector": "router", "link_emulator": "emulator"}
            expected = {n: lan.hosts[expected_ns.get(n, n)] for n in procs.procs}
            where = procs.namespaces()
            while where != expected and time.monotonic() < started + 120:
                time.sleep(0.1)
                where = procs.namespaces()
            assert where == expected, where
            deadline = time.monotonic() + RUN_TIMEOUT_S
            while coordinator.poll() is None:
                assert not procs.failed(), f"failed: {procs.failed()}\n{procs.logs()}"
                assert time.monotonic() < deadline, f"no end after {RUN_TIMEOUT_S} s\n{procs.logs()}"
                time.sleep(0.5)
            # The agents and the emulator end on the stop tick; the recorder and the collector
            # once every process's counters are in.
            for name, proc in procs.procs.items():
                if name != "router":
                    try:
                        proc.wait(timeout=60)
                    except subprocess.TimeoutExpired:
                        pass
            netns_wall_s = time.monotonic() - started
        finally:
            codes = procs.stop_all()
    assert all(code == 0 for name, code in codes.items() if name != "router"), f"{codes}\n{procs.logs()}"
    assert not any(ns in ip("netns", "list").stdout for ns in lan.hosts.values()), "namespaces left behind"

    columns, stats, steps = read_collected(collected)
    for agent in agents:
        assert steps.get(agent) == list(range(mission.n_steps)), f"{agent}: steps {steps.get(agent)}"

    # The same mission on one machine, over loopback.
    reference_dir = tmp_path / "loopback"
    loopback = subprocess.run(
        [*swarm_cli, "run", str(mission_path), "--out", str(reference_dir), "--no-plots"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert loopback.returncode == 0, loopback.stderr[-3000:]
    reference = load_run(reference_dir).agents
    states_match(columns, reference, agents, "namespaces")
    # The channel saw the same thing: every link's counters.
    summary = json.loads((reference_dir / "summary.json").read_text())
    netns_links = stats["emulator/emulator"]["links"]
    for link, counters in summary["links"].items():
        for counter in ("sent", "delivered", "dropped_range", "dropped_loss"):
            assert netns_links[link][counter] == counters[counter], (link, counter)
    recorded = "recorder not run: no `swarm record`"
    if with_recorder:
        assert (recording / "run.mcap").is_file(), f"the recorder wrote no run.mcap\n{procs.log('recorder')}"
        recorded = "run.mcap written"
        if "replay" in commands:
            replay_dir = tmp_path / "replay"
            replay = subprocess.run(
                [*swarm_cli, "replay", str(recording / "run.mcap"), "--out", str(replay_dir), "--no-plots"],
                cwd=REPO_ROOT,
                capture_output=True,
                text=True,
            )
            assert replay.returncode == 0, replay.stderr[-3000:]
            states_match(load_run(replay_dir).agents, reference, agents, "the recording")
            recorded = "run.mcap replays to the same states"
    print(
        f"\nnetns run: {mission.n_steps} steps, {len(hosts)} hosts, {netns_wall_s:.0f} s; loopback run "
        f"{summary['wall_s']:.0f} s; states equal to 1e-6 m; {recorded}"
    )
