"""Who may say what on the bus: authentication, access control and TLS for a run.

This module owns the security settings of a mission (``SecuritySpec``, the ``security:``
section), the credentials file (one ``user:password`` line per process principal, as Zenoh's
usrpwd ``dictionary_file`` expects), and the Zenoh configuration that enforces the key layout of
``swarm.wire.keys`` in the launcher's router:

- every process logs in as its own principal (``coordinator``, ``emulator``, ``recorder``,
  ``launcher``, one per agent id), by user/password;
- the router's ``access_control`` denies by default and allows each principal only the keys the
  layout gives it: only the coordinator commands the head and drives the clock, only agent K
  speaks as K, only the emulator delivers acoustic receptions, and agent K hears only its own
  receptions, its own commands and the clock;
- optionally the link is TLS (the router's certificate, signed by a CA the clients trust; with
  ``mutual`` the clients present certificates too). The user supplies the certificates.

What it does not cover: anything put inside the router's own session (the launcher's) never goes
through the rules, and a holder of a principal's password *is* that principal. See
``docs/security.md``.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

from swarm.mission.security import SecurityError, SecuritySpec
from swarm.runtime.bus import LOOPBACK, BusConfig
from swarm.wire.keys import COORDINATOR_ID, EMULATOR_ID, LAUNCHER_ID, RECORDER_ID, Keys

SERVICE_PRINCIPALS: tuple[str, ...] = (COORDINATOR_ID, EMULATOR_ID, RECORDER_ID, LAUNCHER_ID)
"""The runtime's own processes, each logging in under its process id."""

PASSWORD_BYTES = 24
"""Random bytes per generated password (URL-safe base64: 32 characters)."""


# ---- principals and credentials ----------------------------------------------------------------
def principals(agent_ids: Sequence[str]) -> list[str]:
    """Every user of a run: the service processes, then the agents in the given order."""
    overlap = set(SERVICE_PRINCIPALS) & set(agent_ids)
    if overlap:
        raise SecurityError(f"agent ids {sorted(overlap)} collide with the runtime's own principals")
    if len(set(agent_ids)) != len(agent_ids):
        raise SecurityError(f"agent ids are not unique: {list(agent_ids)}")
    return [*SERVICE_PRINCIPALS, *agent_ids]


def _check_user(user: str, where: str) -> None:
    if not user or ":" in user or user != user.strip() or any(c.isspace() for c in user):
        raise SecurityError(f"{where}: user name {user!r} is empty or holds ':' or whitespace")


def create_credentials(path: Path, users: Sequence[str], *, overwrite: bool = False) -> None:
    """Write a fresh random password for every user to ``path`` (mode 0600).

    Refuses to replace an existing file unless ``overwrite``: the running processes of another
    run may still be using it.
    """
    path = Path(path)
    for user in users:
        _check_user(user, str(path))
    if len(set(users)) != len(users):
        raise SecurityError(f"{path}: users are not unique: {list(users)}")
    text = "".join(f"{user}:{secrets.token_urlsafe(PASSWORD_BYTES)}\n" for user in users)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise SecurityError(f"{path}: already exists; pass overwrite to replace it") from None
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        os.fchmod(handle.fileno(), 0o600)  # O_CREAT's mode does not apply to an existing file
        handle.write(text)


def read_credentials(path: Path) -> dict[str, str]:
    """``user → password`` from a credentials file, checked the way Zenoh will read it.

    One ``user:password`` per line (the password is everything after the first ``:``), blank
    lines skipped. There are no comments: Zenoh reads the same file as its usrpwd dictionary.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SecurityError(f"{path}: credentials file not found (swarm credentials makes one)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SecurityError(f"{path}: cannot read the credentials file: {exc}") from None
    credentials: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        where = f"{path}, line {number}"
        user, sep, password = (part.strip() for part in line.partition(":"))
        if not sep or not user or not password:
            raise SecurityError(f"{where}: expected 'user:password' with neither empty")
        _check_user(user, where)
        if user in credentials:
            raise SecurityError(f"{where}: user {user!r} appears twice")
        credentials[user] = password
    if not credentials:
        raise SecurityError(f"{path}: the credentials file holds no 'user:password' line")
    return credentials


# ---- access control ----------------------------------------------------------------------------
class Grant(NamedTuple):
    """What one principal may do on the bus, beyond what every principal may (liveliness)."""

    publish: tuple[str, ...]
    """Keys it may put on (ingress ``put``)."""
    subscribe: tuple[str, ...]
    """Key expressions it may subscribe to (ingress ``declare_subscriber``), and receive on
    (egress ``put``); a subscription must be included in one of them, not merely overlap."""
    tokens: tuple[str, ...]
    """Its own liveliness keys, the only ones it may declare a token on: ``alive/<role>/<id>``,
    and for an agent the one it holds while it prepares (``Keys.starting``)."""


def grants(keys: Keys, agent_ids: Sequence[str], head: str) -> dict[str, Grant]:
    """principal → its ``Grant``, following the key layout of ``swarm.wire.keys``."""
    table = {
        COORDINATOR_ID: Grant(
            (keys.tick, keys.command(head), keys.stats("coordinator", COORDINATOR_ID)),
            (keys.done(), keys.truth()),  # truth: which agents started a step (hung-agent detection)
            (keys.alive("coordinator", COORDINATOR_ID),),
        ),
        EMULATOR_ID: Grant(
            (*(keys.rx(a) for a in agent_ids), keys.stats("emulator", EMULATOR_ID)),
            (keys.tick, keys.tx(), keys.truth()),
            (keys.alive("emulator", EMULATOR_ID),),
        ),
        RECORDER_ID: Grant(  # records the whole run, says nothing but its own stats
            (keys.stats("recorder", RECORDER_ID),),
            (keys.all,),
            (keys.alive("recorder", RECORDER_ID),),
        ),
        # when the launcher hosts the router its session bypasses the rules; these apply with --router
        LAUNCHER_ID: Grant(
            (keys.recorder_summary,),
            (keys.telemetry(), f"{keys.prefix}/stats/**"),
            (keys.alive("launcher", LAUNCHER_ID),),
        ),
    }
    for a in agent_ids:
        table[a] = Grant(
            (keys.tx(a), keys.truth(a), keys.telemetry(a), keys.done(a), keys.stats("agent", a)),
            (keys.rx(a), keys.command(a), keys.tick),
            (keys.alive("agent", a), keys.starting("agent", a)),
        )
    return table


def _rule(rule_id: str, messages: Sequence[str], flow: str, key_exprs: Iterable[str]) -> dict:
    return {
        "id": rule_id,
        "permission": "allow",
        "messages": list(messages),
        "flows": [flow],
        "key_exprs": sorted(set(key_exprs)),
    }


def access_control(keys: Keys, agent_ids: Sequence[str], head: str) -> dict:
    """The router's ``access_control`` config: deny by default, allow the layout of ``swarm.wire.keys``.

    Flows are seen from the router: ``ingress`` is what a client sends in, ``egress`` what the
    router sends out to a client. A put from A to B takes A's ``put`` on ingress and B's ``put``
    on egress; B's subscription takes B's ``declare_subscriber`` on ingress, under a rule key
    expression that includes the subscription's (a wider one is refused, silently).

    Every principal may also:

    - query and subscribe to liveliness under ``alive/**``, and hear of the tokens there;
    - hear of the run's subscriptions (``declare_subscriber`` on egress, under ``swarm/<run>/**``):
      a *declared publisher* that exists before its subscribers only learns of them this way, and
      without it never sends. This tells a principal which keys are subscribed to, never what
      is said on them.
    """
    if head not in agent_ids:
        raise SecurityError(f"head {head!r} is not one of the agents {list(agent_ids)}")
    principals(agent_ids)  # refuses ids that collide with the service principals
    alive = f"{keys.prefix}/alive/**"
    common = [
        _rule(
            "everyone-liveliness-in",
            ["liveliness_query", "declare_liveliness_subscriber"],
            "ingress",
            [alive],
        ),
        _rule("everyone-liveliness-out", ["liveliness_token"], "egress", [alive]),
        _rule("everyone-hear-of-subscribers", ["declare_subscriber"], "egress", [keys.all]),
    ]
    rules = list(common)
    subjects: list[dict] = []
    policies: list[dict] = []
    for user, grant in grants(keys, agent_ids, head).items():
        own = [
            _rule(f"{user}-publish", ["put"], "ingress", grant.publish),
            _rule(f"{user}-subscribe", ["declare_subscriber"], "ingress", grant.subscribe),
            _rule(f"{user}-receive", ["put"], "egress", grant.subscribe),
            _rule(f"{user}-alive", ["liveliness_token"], "ingress", grant.tokens),
        ]
        rules.extend(own)
        subjects.append({"id": f"user-{user}", "usernames": [user]})
        policies.append(
            {
                "id": f"policy-{user}",
                "rules": [rule["id"] for rule in (*common, *own)],
                "subjects": [f"user-{user}"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# ---- Zenoh config entries ----------------------------------------------------------------------
def _file(path: Path) -> str:
    """An absolute path, so that processes started elsewhere read the same file."""
    return str(Path(path).resolve())


def tls_endpoint(endpoint: str, spec: SecuritySpec) -> str:
    """``tcp/HOST:PORT`` as ``tls/HOST:PORT`` when the spec asks for TLS; otherwise unchanged."""
    if spec.enabled and spec.tls is not None and endpoint.startswith("tcp/"):
        return "tls/" + endpoint.removeprefix("tcp/")
    return endpoint


def router_config_entries(
    spec: SecuritySpec, keys: Keys, agent_ids: Sequence[str], head: str
) -> dict[str, object]:
    """Config entries (JSON5 path → value) for the launcher's router; empty if security is off.

    Checks the credentials file first, so that a bad one fails here with its line, not in Zenoh,
    and that every principal has a password.
    """
    if not spec.enabled:
        return {}
    path = spec.credentials_path()
    credentials = read_credentials(path)
    missing = [user for user in principals(agent_ids) if user not in credentials]
    if missing:
        raise SecurityError(f"{path}: no password for {missing}")
    entries: dict[str, object] = {
        "transport/auth/usrpwd/dictionary_file": str(path),
        "access_control": access_control(keys, agent_ids, head),
    }
    if spec.tls is not None:
        entries["transport/link/tls/listen_certificate"] = _file(spec.tls.cert_file)
        entries["transport/link/tls/listen_private_key"] = _file(spec.tls.key_file)
        if spec.tls.mutual:
            entries["transport/link/tls/root_ca_certificate"] = _file(spec.tls.ca_file)
            entries["transport/link/tls/enable_mtls"] = True
    return entries


def client_config_entries(spec: SecuritySpec, user: str) -> dict[str, object]:
    """Config entries (JSON5 path → value) for a client logging in as ``user``; empty if off."""
    if not spec.enabled:
        return {}
    path = spec.credentials_path()
    credentials = read_credentials(path)
    if user not in credentials:
        raise SecurityError(f"{path}: no password for {user!r}")
    entries: dict[str, object] = {
        "transport/auth/usrpwd/user": user,
        "transport/auth/usrpwd/password": credentials[user],
    }
    if spec.tls is not None:
        entries["transport/link/tls/root_ca_certificate"] = _file(spec.tls.ca_file)
        if spec.tls.mutual:
            entries["transport/link/tls/enable_mtls"] = True
            entries["transport/link/tls/connect_certificate"] = _file(spec.tls.cert_file)
            entries["transport/link/tls/connect_private_key"] = _file(spec.tls.key_file)
    return entries


def secured_client_config(endpoint: str, spec: SecuritySpec, user: str) -> BusConfig:
    """A client session's configuration to ``endpoint`` as ``user``: plain, or with the spec's
    credentials and TLS."""
    return BusConfig(
        mode="client", connect=[tls_endpoint(endpoint, spec)], extra=client_config_entries(spec, user)
    )


def secured_router_config(
    port: int, spec: SecuritySpec, keys: Keys, agent_ids: Sequence[str], head: str
) -> BusConfig:
    """The launcher's router on 127.0.0.1:``port``, enforcing the rules when the spec says so."""
    listen = tls_endpoint(f"tcp/{LOOPBACK}:{port}", spec)
    return BusConfig(mode="router", listen=[listen], extra=router_config_entries(spec, keys, agent_ids, head))
