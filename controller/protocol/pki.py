"""The clinic's certificate authority for the bus: one CA, one certificate per identity.

Every process on the Zenoh bus proves who it is with a certificate whose common name (CN)
*is* its identity: ``server``, ``router`` or a rig id (``rig-1``). The access-control lists
(:mod:`.acl`) grant permissions by that common name, so a certificate is both the key to the
bus and the name the rules know. Crypto is the ``cryptography`` library's (ECDSA P-256,
SHA-256); TLS itself is Zenoh's (:mod:`.transport`).

A PKI folder holds::

    ca.pem            the CA certificate (give it to every process)
    ca.key            the CA private key (0600; keep it offline, only ``issue`` needs it)
    <name>.pem        an identity's certificate, signed by the CA
    <name>.key        its private key (0600)
    inventory.json    who was issued what (serial, expiry) and who was revoked

Revoking an identity marks it in the inventory and deletes its files; the ACL is generated
from the inventory, so a revoked rig gets no permission anywhere once the router and the
server reload (Zenoh has no CRL check, so the rig's *name* is what is revoked).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from controller.protocol.keys import check_rig_id

SERVER = "server"
ROUTER = "router"
RESERVED = (SERVER, ROUTER)
#: Names a listening process's certificate answers to unless told otherwise.
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
CA_DAYS = 3650
LEAF_DAYS = 397


class PkiError(ValueError):
    """The PKI folder is missing something, or a request is unsafe."""


@dataclass(frozen=True)
class Identity:
    """The files one process needs on the bus (all paths absolute)."""

    name: str
    ca: Path
    cert: Path
    key: Path

    def check(self) -> Identity:
        """``self`` if every file exists and the key is owner-only, else :class:`PkiError`."""
        for path in (self.ca, self.cert, self.key):
            if not path.is_file():
                raise PkiError(f"{self.name}: {path} is missing (run `rehab pki issue`)")
        if os.name == "posix" and self.key.stat().st_mode & 0o077:
            raise PkiError(f"{self.name}: {self.key} must be readable by its owner only (0600)")
        return self


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` created owner-only (0600) from the start."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def check_identity(name: str) -> str:
    """``name`` if it is ``server``, ``router`` or a valid rig id, else ``ValueError``."""
    return name if name in RESERVED else check_rig_id(name)


class Pki:
    """A PKI folder (see the module docstring)."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root).resolve()
        self.ca_cert = self.root / "ca.pem"
        self.ca_key = self.root / "ca.key"
        self.inventory_path = self.root / "inventory.json"

    # ------------------------------------------------------------------ CA

    def exists(self) -> bool:
        return self.ca_cert.is_file()

    def init(
        self, *, clinic: str = "rehab clinic", days: int = CA_DAYS, force: bool = False
    ) -> Path:
        """Create the CA (a new key and a self-signed certificate); ``PkiError`` if one
        exists unless ``force`` (which also forgets every issued identity)."""
        if self.exists() and not force:
            raise PkiError(f"a CA already exists in {self.root} (use --force to replace it)")
        self.root.mkdir(parents=True, exist_ok=True)
        os.chmod(self.root, 0o700)
        key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{clinic} bus CA")])
        now = _now()
        cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=False,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    key_cert_sign=True,
                    crl_sign=True,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
            .sign(key, hashes.SHA256())
        )
        write_private(self.ca_key, _key_pem(key))
        self.ca_cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        self._save({"issued": {}, "revoked": {}})
        return self.ca_cert

    def _load_ca(self) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
        if not self.exists() or not self.ca_key.is_file():
            raise PkiError(f"no CA in {self.root} (run `rehab pki init`)")
        cert = x509.load_pem_x509_certificate(self.ca_cert.read_bytes())
        key = serialization.load_pem_private_key(self.ca_key.read_bytes(), password=None)
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise PkiError(f"{self.ca_key} is not an EC private key")
        return cert, key

    # ------------------------------------------------------------------ inventory

    def inventory(self) -> dict[str, Any]:
        """``{"issued": {name: {...}}, "revoked": {name: {...}}}``."""
        if not self.inventory_path.is_file():
            return {"issued": {}, "revoked": {}}
        data: dict[str, Any] = json.loads(self.inventory_path.read_text())
        data.setdefault("issued", {})
        data.setdefault("revoked", {})
        return data

    def _save(self, data: dict[str, Any]) -> None:
        tmp = self.inventory_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
        tmp.replace(self.inventory_path)

    def rigs(self) -> list[str]:
        """Rig ids holding a certificate that is not revoked (the ACL's rig list)."""
        inv = self.inventory()
        return sorted(n for n in inv["issued"] if n not in RESERVED and n not in inv["revoked"])

    # ------------------------------------------------------------------ identities

    def identity(self, name: str) -> Identity:
        """The file paths of ``name`` (not checked; see :meth:`Identity.check`)."""
        check_identity(name)
        return Identity(name, self.ca_cert, self.root / f"{name}.pem", self.root / f"{name}.key")

    def issue(
        self, name: str, *, hosts: Sequence[str] = DEFAULT_HOSTS, days: int = LEAF_DAYS
    ) -> Identity:
        """A new key and certificate for ``name`` (CN = ``name``), valid for TLS client and
        server use with ``hosts`` (DNS names or IP addresses) as its subject alternative
        names. Re-issuing replaces the files (rotation); a revoked name is refused."""
        check_identity(name)
        inv = self.inventory()
        if name in inv["revoked"]:
            raise PkiError(
                f"{name} was revoked; enrol the rig under a new id or rotate the CA "
                "(see docs/deploy.md)"
            )
        ca_cert, ca_key = self._load_ca()
        key = ec.generate_private_key(ec.SECP256R1())
        sans: list[x509.GeneralName] = []
        for host in dict.fromkeys([*hosts, name]):
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                sans.append(x509.DNSName(host))
        now = _now()
        serial = x509.random_serial_number()
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(serial)
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        ident = self.identity(name)
        write_private(ident.key, _key_pem(key))
        ident.cert.write_bytes(
            cert.public_bytes(serialization.Encoding.PEM)
            + ca_cert.public_bytes(serialization.Encoding.PEM)
        )
        inv["issued"][name] = {
            "serial": format(serial, "x"),
            "not_after": cert.not_valid_after_utc.isoformat(),
            "hosts": list(hosts),
        }
        self._save(inv)
        return ident

    def revoke(self, name: str, reason: str = "") -> None:
        """Revoke ``name``: it leaves the ACL's rig list and its files are deleted."""
        check_identity(name)
        inv = self.inventory()
        entry = inv["issued"].pop(name, None)
        if entry is None and name not in inv["revoked"]:
            raise PkiError(f"{name} was never issued a certificate here")
        inv["revoked"][name] = {
            **(entry or {}),
            "revoked_at": _now().isoformat(),
            "reason": reason[:200],
        }
        self._save(inv)
        ident = self.identity(name)
        for path in (ident.cert, ident.key):
            path.unlink(missing_ok=True)


def common_name(cert_pem: bytes) -> str:
    """The common name of the first certificate in ``cert_pem``."""
    cert = x509.load_pem_x509_certificate(cert_pem)
    values = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(values[0].value) if values else ""
