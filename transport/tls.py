"""TLS for multi-machine deployments: a deployment's CA and host certificates, and the Zenoh settings using them.

A deployment directory ``OUT`` holds one CA and one folder per host::

    OUT/ca.pem              the CA certificate (public: every host trusts it)
    OUT/ca-key.pem          the CA private key (0600; stays here, signs hosts added later)
    OUT/<host>/ca.pem       a copy of the CA certificate, so the folder is all a host needs
    OUT/<host>/cert.pem     the host's certificate, signed by the CA
    OUT/<host>/key.pem      the host's private key (0600)

Keys are ECDSA P-256 (rustls, under Zenoh's ``tls`` link, takes them in PKCS#8
PEM). A host certificate names the host in its subject common name (what
Zenoh's access control matches as ``cert_common_names``) and lists every
name and address given for it as subjectAltName entries: a client checks the
router's certificate against the host of the endpoint it dials
(``tls/NAME:7447`` needs ``NAME`` in the list, ``tls/10.0.0.5:7447`` needs that
IP). Its extended key usage is both server and client auth, so one
certificate serves a router's listen side, its links to other routers and a
client's connect side (mutual TLS).

:func:`tls_settings` turns those files into the ``transport/link/tls/...``
settings of :class:`transport.session.SessionSpec` ``extra``.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from gather3d.errors import ConfigError

CA_CERT = "ca.pem"
CA_KEY = "ca-key.pem"
HOST_CERT = "cert.pem"
HOST_KEY = "key.pem"
CA_MIN_DAYS = 3650
"""A new CA lives at least this long (or as long as the first hosts' ``days``), so hosts can be added for years."""
MAX_DAYS = 36500

TLS = "transport/link/tls/"
Side = Literal["listen", "connect"]
IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address

_DNS_LABEL = re.compile(r"^(?!-)[a-z0-9-]{1,63}(?<!-)$")
_CLOCK_SKEW = dt.timedelta(minutes=5)


@dataclass(frozen=True, kw_only=True)
class HostSpec:
    """One host to certify: its name (the folder and common name) and every name and address it is dialled by."""

    name: str
    dns_names: tuple[str, ...]
    ip_addresses: tuple[IPAddress, ...]

    def alt_names(self) -> list[x509.GeneralName]:
        """The subjectAltName entries: DNS names first, then IP addresses, in the order given."""
        names: list[x509.GeneralName] = [x509.DNSName(d) for d in self.dns_names]
        return names + [x509.IPAddress(a) for a in self.ip_addresses]

    def describe(self) -> str:
        """``DNS a, b; IP 10.0.0.5`` for people."""
        parts = []
        if self.dns_names:
            parts.append("DNS " + ", ".join(self.dns_names))
        if self.ip_addresses:
            parts.append("IP " + ", ".join(str(a) for a in self.ip_addresses))
        return "; ".join(parts)


@dataclass(frozen=True, kw_only=True)
class HostFiles:
    """What was written for one host."""

    host: HostSpec
    folder: Path
    not_after: dt.datetime


@dataclass(frozen=True, kw_only=True)
class CertsResult:
    """What :func:`create_certs` did: the CA (new or reused) and each host's folder."""

    out: Path
    ca_created: bool
    ca_not_after: dt.datetime
    hosts: tuple[HostFiles, ...]


def parse_host(text: str) -> HostSpec:
    """``NAME[,ADDR...]``: a host name, then more DNS names or IP addresses; raises ConfigError naming the flaw.

    The first entry names the host's folder and certificate, so it must be a
    DNS name or an IPv4 address (an IPv6 address would make a poor folder
    name: give a name first). DNS names are lower-cased; duplicates are refused.
    """
    entries = [e.strip() for e in text.split(",")]
    if not text.strip() or any(not e for e in entries):
        raise ConfigError(f"--host {text!r}: expected NAME[,ADDR...] with no empty entries")
    dns_names: list[str] = []
    ips: list[IPAddress] = []
    for entry in entries:
        ip = _ip_or_none(entry)
        if ip is not None:
            if ip in ips:
                raise ConfigError(f"--host {text!r}: {entry!r} is given twice")
            ips.append(ip)
            continue
        name = entry.lower()
        if not _is_dns_name(name):
            raise ConfigError(
                f"--host {text!r}: {entry!r} is neither a DNS name (letters, digits, '-', dots) nor an IP address"
            )
        if name in dns_names:
            raise ConfigError(f"--host {text!r}: {entry!r} is given twice")
        dns_names.append(name)
    first = entries[0].lower()
    if ":" in first:
        raise ConfigError(
            f"--host {text!r}: the first entry names the host's folder: put a name first, e.g. NAME,{first}"
        )
    return HostSpec(name=first, dns_names=tuple(dns_names), ip_addresses=tuple(ips))


def _ip_or_none(text: str) -> IPAddress | None:
    try:
        return ipaddress.ip_address(text)
    except ValueError:
        return None


def _is_dns_name(name: str) -> bool:
    labels = name.split(".")
    return len(name) <= 253 and all(_DNS_LABEL.match(label) for label in labels) and not name.replace(".", "").isdigit()


def create_certs(out: Path, hosts: Sequence[HostSpec], *, days: int = 365, force: bool = False) -> CertsResult:
    """Create (or reuse) the CA in ``out`` and a certificate for every host; raises ConfigError, writing nothing.

    Every check (a usable CA pair, no host given twice, no existing host files
    unless ``force``, validity within the CA's) runs before the first file is
    written. Private keys are written 0600, each file through a temporary file
    and a rename, so an interrupted run never leaves half a PEM file; a file
    that cannot be written (permissions, a full disk) is a ConfigError naming it.
    """
    if not hosts:
        raise ConfigError("give at least one --host NAME[,ADDR...]")
    if not 1 <= days <= MAX_DAYS:
        raise ConfigError(f"--days {days}: expected 1 to {MAX_DAYS}")
    seen: set[str] = set()
    for h in hosts:
        if h.name in seen:
            raise ConfigError(f"--host {h.name} is given twice")
        seen.add(h.name)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    now = dt.datetime.now(dt.UTC)
    not_after = now + dt.timedelta(days=days)
    existing = _load_ca(out, now=now)
    for h in hosts:
        folder = out / h.name
        if h.name in (CA_CERT, CA_KEY) or (folder.exists() and not folder.is_dir()):
            raise ConfigError(f"--host {h.name}: {folder} is not a host folder (pick another name)")
        present = [p.name for p in (folder / HOST_CERT, folder / HOST_KEY) if p.exists()]
        if present and not force:
            raise ConfigError(f"--host {h.name}: {folder} already holds {', '.join(present)} (use --force to replace)")
    if existing is not None:
        ca_cert, ca_key = existing
        if not_after > ca_cert.not_valid_after_utc:
            raise ConfigError(
                f"--days {days}: the CA in {out} expires on {ca_cert.not_valid_after_utc:%Y-%m-%d}; "
                "give fewer days (or a new --out for a new CA)"
            )
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_cert = _ca_certificate(ca_key, now=now, days=max(days, CA_MIN_DAYS))
        _mkdir(out)
        _write(out / CA_KEY, _key_pem(ca_key), private=True)
        _write(out / CA_CERT, ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
    ca_pem = ca_cert.public_bytes(serialization.Encoding.PEM)
    written = []
    for h in hosts:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _host_certificate(h, key, ca_cert=ca_cert, ca_key=ca_key, now=now, not_after=not_after)
        folder = out / h.name
        _mkdir(folder)
        _write(folder / HOST_KEY, _key_pem(key), private=True)
        _write(folder / HOST_CERT, cert.public_bytes(serialization.Encoding.PEM), private=False)
        _write(folder / CA_CERT, ca_pem, private=False)
        written.append(HostFiles(host=h, folder=folder, not_after=cert.not_valid_after_utc))
    return CertsResult(
        out=out, ca_created=existing is None, ca_not_after=ca_cert.not_valid_after_utc, hosts=tuple(written)
    )


def _load_ca(out: Path, *, now: dt.datetime) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey] | None:
    """The CA pair already in ``out``, None when there is none; ConfigError when only half, or a broken one."""
    cert_path, key_path = out / CA_CERT, out / CA_KEY
    if not cert_path.exists() and not key_path.exists():
        return None
    for path in (cert_path, key_path):
        if not path.exists():
            raise ConfigError(f"{out} holds a CA without {path.name}: restore it, or use a new --out for a new CA")
    cert = _read_cert(cert_path)
    key_bytes = _read(key_path)
    try:
        key = serialization.load_pem_private_key(key_bytes, password=None)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{key_path}: not an unencrypted PEM private key ({exc})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise ConfigError(f"{key_path}: not an ECDSA key (gather3d makes P-256 CAs)")
    if key.public_key() != cert.public_key():
        raise ConfigError(f"{key_path} is not the key of {cert_path}")
    try:
        is_ca = cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    except x509.ExtensionNotFound:
        is_ca = False
    if not is_ca:
        raise ConfigError(f"{cert_path} is not a CA certificate")
    if cert.not_valid_after_utc <= now:
        raise ConfigError(f"the CA {cert_path} expired on {cert.not_valid_after_utc:%Y-%m-%d}: use a new --out")
    return cert, key


def _ca_certificate(key: ec.EllipticCurvePrivateKey, *, now: dt.datetime, days: int) -> x509.Certificate:
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "gather3d"),
            # A random tag: two CAs made in the same second must not share a subject (a
            # verifier picks the issuer by name and would report a bad signature, not an unknown CA).
            x509.NameAttribute(NameOID.COMMON_NAME, f"gather3d CA {now:%Y-%m-%d} {secrets.token_hex(4)}"),
        ]
    )
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    return (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _CLOCK_SKEW)
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(cert_sign=True), critical=True)
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )


def _host_certificate(
    host: HostSpec,
    key: ec.EllipticCurvePrivateKey,
    *,
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    now: dt.datetime,
    not_after: dt.datetime,
) -> x509.Certificate:
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "gather3d"),
            x509.NameAttribute(NameOID.COMMON_NAME, host.name),
        ]
    )
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _CLOCK_SKEW)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(cert_sign=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
        .add_extension(x509.SubjectAlternativeName(host.alt_names()), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False)
        .sign(ca_key, hashes.SHA256())
    )


def _key_usage(*, cert_sign: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=not cert_sign,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=cert_sign,
        crl_sign=cert_sign,
        encipher_only=False,
        decipher_only=False,
    )


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _mkdir(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create {path}: {exc.strerror}") from None


def _write(path: Path, data: bytes, *, private: bool) -> None:
    """Write ``path`` through a temporary file and a rename; a private file is 0600 from its creation on.

    The mode is given to ``open`` (not set afterwards), so a key is never
    readable by others, even for a moment; an OSError becomes a ConfigError.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.unlink(missing_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{path} is a directory, not a PEM file") from None
    except OSError as exc:
        raise ConfigError(f"{path} cannot be read: {exc.strerror}") from None


def _read_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(_read(path))
    except ValueError:
        raise ConfigError(f"{path}: not a PEM certificate") from None


def tls_settings(*, ca: Path, cert: Path | None, key: Path | None, mtls: bool, side: Side) -> dict[str, Any]:
    """The Zenoh ``transport/link/tls/...`` settings for a router's listen side or a client's connect side.

    ``ca`` is the CA every peer's certificate must chain to. ``side="listen"``
    (a router) needs ``cert`` and ``key``; ``side="connect"`` (a client, or a
    router linking to another) needs them when ``mtls`` is on, as the listener
    then asks for them. With ``mtls`` a listener refuses clients without a
    certificate signed by ``ca``. The connecting side checks the listener's
    certificate names the host it dials (Zenoh's ``verify_name_on_connect``,
    left at its default, on). Paths are made absolute (a child process may run
    elsewhere). Raises ConfigError for a missing, unreadable or non-PEM file,
    or a key that is not the certificate's.
    """
    if side not in ("listen", "connect"):
        raise ConfigError(f"tls side must be 'listen' or 'connect', got {side!r}")
    _read_cert(ca)
    if (cert is None) != (key is None):
        raise ConfigError("give both a TLS certificate and its private key, or neither")
    if cert is None or key is None:
        if side == "listen":
            raise ConfigError("a TLS listener needs a certificate and its private key")
        if mtls:
            raise ConfigError("mutual TLS needs this side's certificate and private key")
    settings: dict[str, Any] = {TLS + "root_ca_certificate": str(ca.absolute()), TLS + "enable_mtls": mtls}
    if cert is not None and key is not None:
        _check_pair(cert, key)
        settings[TLS + f"{side}_certificate"] = str(cert.absolute())
        settings[TLS + f"{side}_private_key"] = str(key.absolute())
    return settings


def _check_pair(cert_path: Path, key_path: Path) -> None:
    cert = _read_cert(cert_path)
    try:
        key = serialization.load_pem_private_key(_read(key_path), password=None)
    except (ValueError, TypeError):
        raise ConfigError(f"{key_path}: not an unencrypted PEM private key") from None
    if key.public_key() != cert.public_key():
        raise ConfigError(f"{key_path} is not the private key of {cert_path}")
