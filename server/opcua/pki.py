"""The OPC UA gateway's certificates, in <data_dir>/opcua (0700): its own key and
self-signed certificate (made on the first start, kept, 0600; renewed when it expires), and
the client certificates an admin trusts (`armtwin opcua trust FILE`), one DER file each in
trusted/, named by its SHA-256 fingerprint. A client with Basic256Sha256 must present one of
them; with security None (loopback only) a client shows none."""

from __future__ import annotations

import hashlib
import os
import socket
from datetime import UTC, datetime
from pathlib import Path

from asyncua.crypto.cert_gen import setup_self_signed_certificate
from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding
from cryptography.x509.oid import ExtendedKeyUsageOID

from twin.errors import InvalidInput

#: the gateway's application URI (its certificate names it)
APPLICATION_URI = "urn:armtwin:opcua"
KEY, CERTIFICATE, TRUSTED = "server_key.pem", "server_cert.der", "trusted"


def folder(data: Path) -> Path:
    """<data>/opcua, made private (0700) with its trusted/ inside."""
    pki = data / "opcua"
    (pki / TRUSTED).mkdir(parents=True, exist_ok=True)
    for path in (pki, pki / TRUSTED):
        os.chmod(path, 0o700)
    return pki


async def ensure_server_certificate(data: Path) -> tuple[Path, Path]:
    """The gateway's key and certificate (made, or renewed once expired: 0600): paths."""
    pki = folder(data)
    key, certificate = pki / KEY, pki / CERTIFICATE
    await _ensure(key, certificate)
    return key, certificate


async def _ensure(key: Path, certificate: Path) -> None:
    await setup_self_signed_certificate(
        key, certificate, APPLICATION_URI, socket.gethostname(),
        [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH],
        {"commonName": "armtwin OPC UA", "organizationName": "armtwin"})
    for path in (key, certificate):
        os.chmod(path, 0o600)


def fingerprint(certificate: x509.Certificate) -> str:
    """A certificate's SHA-256 over its DER, hex (what `armtwin opcua trust` prints)."""
    return hashlib.sha256(certificate.public_bytes(Encoding.DER)).hexdigest()


def load(path: Path) -> x509.Certificate:
    """A certificate from a DER or PEM file; InvalidInput if it is neither."""
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise InvalidInput(f"{path}: {error.strerror}") from None
    try:
        if raw.lstrip().startswith(b"-----BEGIN"):
            return x509.load_pem_x509_certificate(raw)
        return x509.load_der_x509_certificate(raw)
    except ValueError:
        raise InvalidInput(f"{path} is not a certificate (DER or PEM)") from None


def trust(data: Path, path: Path) -> str:
    """Trust a client's certificate (copied in as DER): its fingerprint."""
    certificate = load(path)
    if certificate.not_valid_after_utc < datetime.now(UTC):
        raise InvalidInput(f"{path}: the certificate expired on "
                           f"{certificate.not_valid_after_utc:%Y-%m-%d}")
    digest = fingerprint(certificate)
    target = folder(data) / TRUSTED / f"{digest}.der"
    target.write_bytes(certificate.public_bytes(Encoding.DER))
    os.chmod(target, 0o600)
    return digest


def untrust(data: Path, digest: str) -> bool:
    """Trust a certificate no more (by its fingerprint): whether it was trusted."""
    target = folder(data) / TRUSTED / f"{digest.lower()}.der"
    if not target.is_file() or not all(c in "0123456789abcdef" for c in digest.lower()):
        return False
    target.unlink()
    return True


def trusted(data: Path) -> dict[str, x509.Certificate]:
    """The trusted clients' certificates by fingerprint (read again at each use: a newly
    trusted one counts at once); files that are no certificate are skipped."""
    found = {}
    for path in sorted((folder(data) / TRUSTED).glob("*.der")):
        try:
            certificate = load(path)
        except InvalidInput:
            continue
        found[fingerprint(certificate)] = certificate
    return found
