"""The ``security:`` section of a mission: authentication, access control and TLS settings.

Only the settings live here (no transport); ``swarm.runtime.security`` turns them into Zenoh
configurations.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import model_validator

from swarm.strict import Strict


class SecurityError(ValueError):
    """A credentials file or security setting that cannot be used; the message says where."""


class TlsSpec(Strict):
    """TLS on the link between the clients and the launcher's router.

    The user supplies the files (see ``docs/security.md`` for the ``openssl`` commands): nothing
    here generates or checks certificates beyond their existence at connection time.
    """

    ca_file: Path
    """PEM certificate of the CA the clients trust (it signed ``cert_file``)."""
    cert_file: Path
    """PEM certificate of the router (its subject alternative names must cover the address the
    clients connect to, e.g. ``IP:127.0.0.1``); with ``mutual``, also presented by the clients."""
    key_file: Path
    """PEM private key of ``cert_file``."""
    mutual: bool = False
    """mTLS: the router also demands a certificate signed by ``ca_file`` from every client."""


class SecuritySpec(Strict):
    """The ``security:`` section of a mission; off by default (a local simulation needs none)."""

    enabled: bool = False
    """Authenticate every process and enforce the access-control rules in the router."""
    credentials_file: Path | None = None
    """``user:password`` lines, one per principal (``swarm credentials`` writes it)."""
    tls: TlsSpec | None = None
    """Encrypt the links (``tls/`` endpoints instead of ``tcp/``); ``None``: plain TCP."""

    @model_validator(mode="after")
    def _consistent(self) -> SecuritySpec:
        if self.enabled and self.credentials_file is None:
            raise ValueError("security.enabled needs security.credentials_file (swarm credentials makes one)")
        if self.tls is not None and not self.enabled:
            raise ValueError(
                "security.tls is set but security.enabled is false: the links would be plain TCP"
            )
        return self

    def credentials_path(self) -> Path:
        """The credentials file (absolute), for a spec that is enabled."""
        if self.credentials_file is None:
            raise SecurityError("security is not enabled: there is no credentials file")
        return Path(self.credentials_file).resolve()


