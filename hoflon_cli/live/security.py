"""Security of the virtual plant's server: its certificate, the clients it trusts, its user.

A secured virtual plant offers exactly one endpoint, ``Basic256Sha256`` with Sign & Encrypt,
accepts a client only when its certificate is one of the trusted ones (a pinned list, as OPC UA
servers keep a "trusted" folder of application certificates) and, when a user is configured,
only with that user name and password. :func:`certificate_uri` is shared with the client side,
which must present itself under the URI its certificate names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoflon_cli.live import LiveError

__all__ = ["ServerSecurity", "TrustList", "PasswordUsers", "certificate_uri"]


@dataclass(frozen=True)
class ServerSecurity:
    """How the virtual plant's server checks its clients."""

    insecure: bool = False
    """Accept clients without security (and only those)."""
    cert: Path | None = None
    """The server's certificate (its subjectAltName URI becomes the application URI)."""
    key: Path | None = None
    """The server's private key."""
    trust: tuple[Path, ...] = ()
    """Trusted client certificates (files, or folders of .pem/.der files): the others are refused."""
    user: str | None = None
    """When given, clients must log in with this user name …"""
    password: str | None = None
    """… and this password."""

    def check(self) -> None:
        """Raises LiveError when a secured server lacks its certificate, key or trust list."""
        if self.insecure:
            return
        if self.cert is None or self.key is None:
            raise LiveError(
                "a secured plant server needs --cert and --key (and --trust for its clients); "
                "pass --insecure for a localhost demo without security"
            )
        for path in (self.cert, self.key, *self.trust):
            if not Path(path).exists():
                raise LiveError(f"{path}: no such file or folder")

    def trusted(self) -> set[bytes]:
        """The DER bytes of every trusted client certificate."""
        from cryptography import x509
        from cryptography.hazmat.primitives.serialization import Encoding

        files: list[Path] = []
        for path in map(Path, self.trust):
            files += (
                sorted(p for p in path.iterdir() if p.suffix in (".pem", ".der"))
                if path.is_dir()
                else [path]
            )
        out = set()
        for path in files:
            data = path.read_bytes()
            cert = (
                x509.load_pem_x509_certificate(data)
                if data.lstrip().startswith(b"-----")
                else x509.load_der_x509_certificate(data)
            )
            out.add(cert.public_bytes(Encoding.DER))
        return out


def certificate_uri(path: Path) -> str | None:
    """The URI in a certificate's subjectAltName (an OPC UA application's identity), if any."""
    from cryptography import x509

    data = Path(path).read_bytes()
    try:
        cert = (
            x509.load_pem_x509_certificate(data)
            if data.lstrip().startswith(b"-----")
            else x509.load_der_x509_certificate(data)
        )
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    except (ValueError, x509.ExtensionNotFound):
        return None
    uris = san.value.get_values_for_type(x509.UniformResourceIdentifier)
    return uris[0] if uris else None


class TrustList:
    """A certificate validator that accepts exactly the listed client certificates."""

    def __init__(self, trusted: set[bytes]) -> None:
        self.trusted = trusted

    async def __call__(self, cert: Any, app_description: Any) -> None:
        from asyncua import ua
        from asyncua.common.utils import ServiceError
        from cryptography.hazmat.primitives.serialization import Encoding

        if cert is None or cert.public_bytes(Encoding.DER) not in self.trusted:
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)


class PasswordUsers:
    """One user name and password (or anyone, when none is set)."""

    def __init__(self, user: str | None, password: str | None) -> None:
        self.user, self.password = user, password

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> Any:  # fmt: skip
        import hmac

        from asyncua.crypto.permission_rules import User, UserRole

        if self.user is None:
            return User(role=UserRole.User)
        if username == self.user and hmac.compare_digest(
            str(password or ""), str(self.password or "")
        ):
            return User(role=UserRole.User, name=username)
        return None
