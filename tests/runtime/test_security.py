"""Authentication, access control and TLS (``swarm.runtime.security``) over real Zenoh sessions on loopback.

An in-process router opened with ``router_config_entries`` enforces the rules; every other party
is a client session logging in with ``client_config_entries``. Negative checks never rely on a
bare timeout: each one waits until a legitimate control message sent *after* the forged ones has
arrived, then a further ``SETTLE_S``, so that a leak would have had every chance to show.
"""

from __future__ import annotations

import queue
import shutil
import stat
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pydantic
import pytest
import zenoh

from swarm.mission.security import SecurityError, SecuritySpec, TlsSpec
from swarm.runtime.bus import BusConfig, free_loopback_port, open_session
from swarm.runtime.security import (
    access_control,
    client_config_entries,
    create_credentials,
    grants,
    principals,
    read_credentials,
    router_config_entries,
    tls_endpoint,
)
from swarm.wire.keys import LAUNCHER_ID, Keys

AGENTS = ["auv1", "auv2", "auv3"]
HEAD = "auv1"
SETTLE_S = 0.6
"""How long a negative check waits after its control message arrived."""
DEADLINE_S = 5.0
"""How long a positive check may take before it fails (it takes milliseconds)."""


class Inbox:
    """A subscriber whose callback only enqueues (key, payload); never calls Zenoh."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._queue: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.seen: list[tuple[str, bytes]] = []
        self.subscriber = session.declare_subscriber(
            key_expr, lambda s: self._queue.put((str(s.key_expr), s.payload.to_bytes()))
        )

    def drain(self) -> list[tuple[str, bytes]]:
        while True:
            try:
                self.seen.append(self._queue.get_nowait())
            except queue.Empty:
                return self.seen

    def payloads(self) -> set[bytes]:
        return {payload for _, payload in self.drain()}

    def has(self, payload: bytes) -> bool:
        return payload in self.payloads()


def deliver(put: object, key: str, payload: bytes, *inboxes: Inbox) -> None:
    """Put ``payload`` on ``key`` (``put`` is a session or a declared publisher) until every one
    of ``inboxes`` has it: a subscription takes a moment to reach the router, so the first puts
    may miss it (and one inbox may have it while another's subscription is still on its way)."""
    deadline = time.monotonic() + DEADLINE_S
    while not all(inbox.has(payload) for inbox in inboxes):
        assert time.monotonic() < deadline, f"{payload!r} on {key} never arrived"
        if isinstance(put, zenoh.Session):
            put.put(key, payload)
        else:
            put.put(payload)  # type: ignore[attr-defined]
        time.sleep(0.02)


@dataclass
class SecureBus:
    """An enforcing router (the launcher's session) and helpers to open clients against it."""

    spec: SecuritySpec
    keys: Keys
    endpoint: str
    router: zenoh.Session
    sessions: list[zenoh.Session] = field(default_factory=list)

    def client(self, user: str) -> zenoh.Session:
        session = open_session(self.client_config(client_config_entries(self.spec, user)))
        self.sessions.append(session)
        return session

    def client_config(self, extra: dict[str, object], endpoint: str | None = None) -> BusConfig:
        return BusConfig(mode="client", connect=[endpoint or self.endpoint], extra=extra)

    def close(self) -> None:
        for session in reversed(self.sessions):
            session.close()
        self.router.close()


def assert_refused(config: BusConfig, why: str) -> None:
    try:
        session = open_session(config)
    except zenoh.ZError:
        return
    session.close()
    pytest.fail(f"{why}: the session opened")


def open_secure_bus(spec: SecuritySpec, run_id: str) -> SecureBus:
    keys = Keys(run_id)
    endpoint = tls_endpoint(f"tcp/127.0.0.1:{free_loopback_port()}", spec)
    router = open_session(
        BusConfig(mode="router", listen=[endpoint], extra=router_config_entries(spec, keys, AGENTS, HEAD))
    )
    return SecureBus(spec, keys, endpoint, router)


@pytest.fixture
def credentials(tmp_path: Path) -> Path:
    path = tmp_path / "creds.txt"
    create_credentials(path, principals(AGENTS))
    return path


@pytest.fixture
def bus(credentials: Path) -> Iterator[SecureBus]:
    secure = open_secure_bus(SecuritySpec(enabled=True, credentials_file=credentials), "sec-test")
    try:
        yield secure
    finally:
        secure.close()


# ---- legitimate flows --------------------------------------------------------------------------
def test_legitimate_flows_reach_their_subscribers(bus: SecureBus) -> None:
    keys = bus.keys
    coordinator, emulator = bus.client("coordinator"), bus.client("emulator")
    auv1, auv2, recorder = bus.client("auv1"), bus.client("auv2"), bus.client("recorder")
    command = Inbox(auv1, keys.command("auv1"))
    broadcasts = Inbox(emulator, keys.tx())
    deliveries = Inbox(auv2, keys.rx("auv2"))
    tick = Inbox(auv2, keys.tick)
    everything = Inbox(recorder, keys.all)
    launcher_telemetry = Inbox(bus.router, keys.telemetry())

    # Each until the recorder has it too: its subscription to everything may reach the router
    # after the first puts (seen once in CI, under load: the recorder lacked the first command).
    deliver(coordinator, keys.command("auv1"), b"command", command, everything)
    deliver(auv2, keys.tx("auv2"), b"broadcast", broadcasts, everything)
    deliver(emulator, keys.rx("auv2"), b"delivery", deliveries, everything)
    deliver(coordinator, keys.tick, b"tick", tick, everything)
    deliver(auv2, keys.telemetry("auv2"), b"telemetry", launcher_telemetry, everything)
    deliver(bus.router, keys.recorder_summary, b"summary", everything)  # the launcher's hand-over
    assert {b"command", b"broadcast", b"delivery", b"tick", b"telemetry"} <= everything.payloads()


def test_declared_publishers_hear_of_the_subscribers(bus: SecureBus) -> None:
    """A declared publisher only sends once it has heard of a matching subscription. One declared
    before the subscriber exists (an agent that starts before the emulator) hears of it through
    ``declare_subscriber`` on egress for its user, on a key expression that includes the
    subscriber's: the emulator's ``truth/*``, the recorder's ``swarm/<run>/**``. Without that
    rule this test fails: the puts never leave auv2."""
    keys = bus.keys
    emulator, recorder = bus.client("emulator"), bus.client("recorder")
    auv2, auv3 = bus.client("auv2"), bus.client("auv3")
    truth = auv2.declare_publisher(keys.truth("auv2"))
    telemetry = auv2.declare_publisher(keys.telemetry("auv2"))  # only the recorder listens
    truths, everything = Inbox(emulator, keys.truth()), Inbox(recorder, keys.all)
    # The router knows both subscriptions (auv3's plain puts get through) before auv2 puts.
    deliver(auv3, keys.truth("auv3"), b"ready", truths)
    deliver(auv3, keys.telemetry("auv3"), b"ready", everything)

    deliver(truth, keys.truth("auv2"), b"declared truth", truths)
    deliver(telemetry, keys.telemetry("auv2"), b"declared telemetry", everything)
    truth.undeclare()
    telemetry.undeclare()


def _tokens(session: zenoh.Session, key_expr: str) -> set[str]:
    return {str(r.ok.key_expr) for r in session.liveliness().get(key_expr) if r.ok}


def _until_shown(session: zenoh.Session, key_expr: str, key: str, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while key not in _tokens(session, key_expr):
        assert time.monotonic() < deadline, f"{what} never showed"
        time.sleep(0.02)


def test_liveliness_only_on_each_principals_own_token(bus: SecureBus) -> None:
    keys = bus.keys
    coordinator, emulator, auv3 = bus.client("coordinator"), bus.client("emulator"), bus.client("auv3")
    forged = auv3.liveliness().declare_token(keys.alive("emulator", "emulator"))  # impersonation
    own = auv3.liveliness().declare_token(keys.alive("agent", "auv3"))
    _until_shown(coordinator, keys.alive(), keys.alive("agent", "auv3"), "auv3's own token")
    time.sleep(SETTLE_S)
    assert keys.alive("emulator", "emulator") not in _tokens(coordinator, keys.alive())

    real = emulator.liveliness().declare_token(keys.alive("emulator", "emulator"))
    _until_shown(coordinator, keys.alive(), keys.alive("emulator", "emulator"), "the emulator's token")
    # The token an agent holds while it prepares: its own, not another's.
    forged_starting = auv3.liveliness().declare_token(keys.starting("agent", "auv1"))
    own_starting = auv3.liveliness().declare_token(keys.starting("agent", "auv3"))
    _until_shown(coordinator, keys.starting(), keys.starting("agent", "auv3"), "auv3's own starting token")
    time.sleep(SETTLE_S)
    assert keys.starting("agent", "auv1") not in _tokens(coordinator, keys.starting())
    for token in (forged, own, real, forged_starting, own_starting):
        token.undeclare()


# ---- intruders ---------------------------------------------------------------------------------
def test_no_or_wrong_credentials_cannot_open_a_session(bus: SecureBus) -> None:
    password = read_credentials(bus.spec.credentials_file)["auv1"]  # type: ignore[arg-type]
    attempts: dict[str, dict[str, object]] = {
        "none": {},
        "wrong password": {"transport/auth/usrpwd/user": "auv1", "transport/auth/usrpwd/password": "guess"},
        "unknown user": {"transport/auth/usrpwd/user": "mallory", "transport/auth/usrpwd/password": password},
    }
    for name, extra in attempts.items():
        assert_refused(bus.client_config(extra), name)
    bus.client("auv1").close()  # while the right password works


def test_intruder_with_auv3_credentials_cannot_forge(bus: SecureBus) -> None:
    keys = bus.keys
    coordinator, emulator = bus.client("coordinator"), bus.client("emulator")
    auv1, auv2, recorder = bus.client("auv1"), bus.client("auv2"), bus.client("recorder")
    intruder = bus.client("auv3")
    command = Inbox(auv1, keys.command("auv1"))
    deliveries = Inbox(auv1, keys.rx("auv1"))
    broadcasts = Inbox(emulator, keys.tx())
    everything = Inbox(recorder, keys.all)
    # Routes are in place before the forgeries are sent.
    deliver(coordinator, keys.command("auv1"), b"ready", command)
    deliver(emulator, keys.rx("auv1"), b"ready", deliveries)
    deliver(auv2, keys.tx("auv2"), b"ready", broadcasts)

    intruder.put(keys.command("auv1"), b"forged command")
    intruder.put(keys.tx("auv2"), b"forged broadcast")
    intruder.put(keys.rx("auv1"), b"forged delivery")
    intruder.put(keys.tick, b"forged tick")
    intruder.declare_publisher(keys.command("auv1")).put(b"forged command")
    # The intruder's own lawful put arrives: its session works, and its puts reach the router.
    deliver(intruder, keys.telemetry("auv3"), b"auv3 telemetry", everything)
    deliver(coordinator, keys.command("auv1"), b"control", command)
    deliver(emulator, keys.rx("auv1"), b"control", deliveries)
    deliver(auv2, keys.tx("auv2"), b"control", broadcasts)
    time.sleep(SETTLE_S)

    forged = {b"forged command", b"forged broadcast", b"forged delivery", b"forged tick"}
    assert command.payloads() == {b"ready", b"control"}
    assert deliveries.payloads() == {b"ready", b"control"}
    assert broadcasts.payloads() == {b"ready", b"control"}
    assert not forged & everything.payloads()
    assert {key for key, _ in everything.drain()} >= {keys.telemetry("auv3"), keys.command("auv1")}


def test_intruder_with_auv3_credentials_cannot_eavesdrop(bus: SecureBus) -> None:
    keys = bus.keys
    coordinator, emulator, auv1 = bus.client("coordinator"), bus.client("emulator"), bus.client("auv1")
    intruder = bus.client("auv3")
    stolen = [
        Inbox(intruder, keys.rx("auv1")),
        Inbox(intruder, keys.rx()),  # wider than any rule of auv3's: refused outright
        Inbox(intruder, keys.command("auv1")),
        Inbox(intruder, keys.all),
    ]
    own = Inbox(intruder, keys.rx("auv3"))  # declared last: once it works, the others were handled
    deliver(emulator, keys.rx("auv3"), b"for auv3", own)

    deliveries, command = Inbox(auv1, keys.rx("auv1")), Inbox(auv1, keys.command("auv1"))
    deliver(emulator, keys.rx("auv1"), b"secret delivery", deliveries)
    deliver(coordinator, keys.command("auv1"), b"secret command", command)
    deliver(emulator, keys.rx("auv3"), b"control", own)
    time.sleep(SETTLE_S)

    for inbox in stolen:
        # The refused subscriptions see only what the session's one lawful subscription brings
        # in (a session hands each sample it receives to all of its matching subscribers).
        assert {key for key, _ in inbox.drain()} <= {keys.rx("auv3")}
        assert not {b"secret delivery", b"secret command"} & inbox.payloads()
    assert own.payloads() == {b"for auv3", b"control"}


# ---- credentials files -------------------------------------------------------------------------
def test_create_credentials_writes_a_private_file_and_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "creds.txt"
    users = principals(["auv1", "auv2"])
    assert users == ["coordinator", "emulator", "recorder", "launcher", "auv1", "auv2"]
    create_credentials(path, users)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    first = read_credentials(path)
    assert list(first) == users
    assert len(set(first.values())) == len(users) and all(len(p) >= 24 for p in first.values())

    with pytest.raises(SecurityError, match="already exists"):
        create_credentials(path, users)
    assert read_credentials(path) == first
    create_credentials(path, users, overwrite=True)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    second = read_credentials(path)
    assert list(second) == users and all(second[u] != first[u] for u in users)


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ("coordinator:abc\nemulator\n", 2, "expected 'user:password'"),
        ("coordinator:abc\n\nauv1:\n", 3, "expected 'user:password'"),
        (":abc\n", 1, "expected 'user:password'"),
        ("auv1:abc\nauv2:def\nauv1:ghi\n", 3, "appears twice"),
        ("auv 1:abc\n", 1, "whitespace"),
    ],
)
def test_bad_credentials_files_name_the_file_and_line(
    tmp_path: Path, text: str, line: int, what: str
) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(SecurityError) as raised:
        read_credentials(path)
    assert str(path) in str(raised.value)
    assert f"line {line}:" in str(raised.value)
    assert what in str(raised.value)


def test_missing_or_incomplete_credentials(tmp_path: Path) -> None:
    missing = tmp_path / "nope.txt"
    with pytest.raises(SecurityError, match="not found") as raised:
        read_credentials(missing)
    assert str(missing) in str(raised.value)
    empty = tmp_path / "empty.txt"
    empty.write_text("\n\n")
    with pytest.raises(SecurityError, match="no 'user:password'"):
        read_credentials(empty)

    partial = tmp_path / "partial.txt"
    create_credentials(partial, principals(["auv1"]))
    spec = SecuritySpec(enabled=True, credentials_file=partial)
    with pytest.raises(SecurityError, match="auv2"):
        router_config_entries(spec, Keys("r"), ["auv1", "auv2"], "auv1")
    with pytest.raises(SecurityError, match="auv2"):
        client_config_entries(spec, "auv2")


# ---- the settings and the rules themselves -----------------------------------------------------
def test_security_spec() -> None:
    assert SecuritySpec() == SecuritySpec(enabled=False, credentials_file=None, tls=None)
    assert router_config_entries(SecuritySpec(), Keys("r"), AGENTS, HEAD) == {}
    assert client_config_entries(SecuritySpec(), "auv1") == {}
    assert tls_endpoint("tcp/127.0.0.1:7447", SecuritySpec()) == "tcp/127.0.0.1:7447"
    with pytest.raises(pydantic.ValidationError, match="credentials_file"):
        SecuritySpec(enabled=True)
    with pytest.raises(pydantic.ValidationError):
        SecuritySpec.model_validate({"enabled": False, "password": "x"})  # unknown keys are refused
    tls = TlsSpec(ca_file=Path("ca.pem"), cert_file=Path("r.pem"), key_file=Path("r.key"))
    spec = SecuritySpec(enabled=True, credentials_file=Path("c.txt"), tls=tls)
    assert tls_endpoint("tcp/127.0.0.1:7447", spec) == "tls/127.0.0.1:7447"
    with pytest.raises(pydantic.ValidationError, match="plain TCP"):
        SecuritySpec(tls=tls)  # TLS without authentication would silently not happen
    loaded = SecuritySpec.model_validate(
        {
            "enabled": True,
            "credentials_file": "c.txt",
            "tls": {"ca_file": "ca.pem", "cert_file": "r.pem", "key_file": "r.key", "mutual": True},
        }
    )
    assert loaded.tls is not None and loaded.tls.mutual and loaded.credentials_file == Path("c.txt")


def test_access_control_shape() -> None:
    keys = Keys("r")
    acl = access_control(keys, AGENTS, HEAD)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    assert all(rule["permission"] == "allow" for rule in rules.values())
    puts = {
        user: set(rules[f"{user}-publish"]["key_exprs"]) for user in principals(AGENTS)
    }  # ingress put, i.e. who may say what
    speakers = {k: {u for u, ks in puts.items() if k in ks} for k in set().union(*puts.values())}
    assert speakers[keys.command(HEAD)] == {"coordinator"}
    assert speakers[keys.tick] == {"coordinator"}
    assert keys.command("auv2") not in speakers  # only the head is commanded
    for agent in AGENTS:
        assert speakers[keys.rx(agent)] == {"emulator"}
        for key in (keys.tx(agent), keys.truth(agent), keys.telemetry(agent), keys.done(agent)):
            assert speakers[key] == {agent}
        assert speakers[keys.stats("agent", agent)] == {agent}
        assert set(rules[f"{agent}-subscribe"]["key_exprs"]) == {
            keys.rx(agent),
            keys.command(agent),
            keys.tick,
        }
    with pytest.raises(SecurityError, match="head"):
        access_control(keys, AGENTS, "auv9")
    with pytest.raises(SecurityError, match="collide"):
        access_control(keys, ["auv1", "recorder"], "auv1")


def test_the_launcher_may_hand_the_summary_to_the_recorder() -> None:
    keys = Keys("r")
    table = grants(keys, AGENTS, HEAD)
    assert keys.recorder_summary in table[LAUNCHER_ID].publish
    assert all(keys.recorder_summary not in table[p].publish for p in table if p != LAUNCHER_ID)


# ---- TLS ---------------------------------------------------------------------------------------
def _openssl(*args: str | Path) -> None:
    subprocess.run(["openssl", *map(str, args)], check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def certificates(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A throwaway CA, a router certificate for 127.0.0.1 signed by it, and an unrelated CA."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    d = tmp_path_factory.mktemp("tls")
    for ca in ("ca", "other"):
        _openssl(
            "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
            "-subj", f"/CN=swarm test {ca}", "-keyout", d / f"{ca}.key", "-out", d / f"{ca}.pem",
        )  # fmt: skip
    _openssl(
        "req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=swarm router",
        "-keyout", d / "router.key", "-out", d / "router.csr",
    )  # fmt: skip
    (d / "san.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    _openssl(
        "x509", "-req", "-in", d / "router.csr", "-CA", d / "ca.pem", "-CAkey", d / "ca.key",
        "-CAcreateserial", "-days", "2", "-extfile", d / "san.cnf", "-out", d / "router.pem",
    )  # fmt: skip
    return {name: d / f"{name}" for name in ("ca.pem", "other.pem", "router.pem", "router.key")}


@pytest.mark.parametrize("mutual", [False, True], ids=["tls", "mtls"])
def test_tls_router_accepts_only_clients_that_trust_its_ca(
    credentials: Path, certificates: dict[str, Path], mutual: bool
) -> None:
    tls = TlsSpec(
        ca_file=certificates["ca.pem"],
        cert_file=certificates["router.pem"],
        key_file=certificates["router.key"],
        mutual=mutual,
    )
    spec = SecuritySpec(enabled=True, credentials_file=credentials, tls=tls)
    secure = open_secure_bus(spec, "sec-tls")
    try:
        assert secure.endpoint.startswith("tls/127.0.0.1:")
        coordinator, auv1 = secure.client("coordinator"), secure.client("auv1")
        command = Inbox(auv1, secure.keys.command("auv1"))
        deliver(coordinator, secure.keys.command("auv1"), b"over tls", command)

        untrusting = spec.model_copy(
            update={"tls": tls.model_copy(update={"ca_file": certificates["other.pem"]})}
        )
        assert_refused(secure.client_config(client_config_entries(untrusting, "auv2")), "other CA")
        plain = {k: v for k, v in client_config_entries(spec, "auv2").items() if "/tls/" not in k}
        assert_refused(secure.client_config(plain, secure.endpoint.replace("tls/", "tcp/")), "plain TCP")
        if mutual:
            no_certificate = {
                k: v
                for k, v in client_config_entries(spec, "auv2").items()
                if not k.endswith(("connect_certificate", "connect_private_key", "enable_mtls"))
            }
            assert_refused(secure.client_config(no_certificate), "no client certificate")
    finally:
        secure.close()
