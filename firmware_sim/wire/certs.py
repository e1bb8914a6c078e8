"""A throwaway certificate authority and certificates for the secured zenoh links.

    python -m firmware_sim.wire.certs config/zenoh/certs --vehicle 1 --host localhost

writes, into the folder given:

* ``ca.pem`` (the CA certificate every process trusts, ``root_ca_certificate``) and ``ca.key``
  (the CA's key: keep it off the vehicles; it signs new certificates, nothing else);
* for each identity, ``<name>.pem`` and ``<name>.key``: by default ``fcsim-fc-<vehicle>`` and
  ``fcsim-plant-<vehicle>`` for every ``--vehicle``, plus each ``--name``. The name is the
  certificate's common name (CN), which is what the access-control subjects of
  ``config/zenoh/*.json5`` match (``cert_common_names``).

Made in process with the ``cryptography`` package (a dependency of the project, installed
with it), not the ``openssl`` command-line tool: a fresh machine with only Python and the
package registry has no guarantee of that tool, and a script that shells out to it depends on
its version's flags.

What zenoh (rustls, webpki) needs, measured with eclipse-zenoh 1.x:

* PEM files; a private key as PKCS#8 (``BEGIN PRIVATE KEY``, what is written here), PKCS#1
  RSA or SEC1 EC all load; an encrypted key does not;
* an end-entity certificate that is not a CA (``basicConstraints CA:FALSE``), signed by the CA;
* the host name or IP address the peers connect to in the certificate's subjectAltName
  (``--host``; a name becomes ``DNS:``, an address ``IP:``): with ``verify_name_on_connect``
  (on by default) a connection to ``tls/127.0.0.1:7447`` is refused when the listener's
  certificate names only ``localhost``, whatever the CN;
* extended key usage serverAuth and clientAuth both: in peer mode a process both accepts and
  opens links, and mutual TLS checks the opener's certificate too.

Keys are ECDSA P-256, written with mode 0600. The certificates are for tests and a first try
(default 30 days): for a fleet, use your own CA and keep the same names.

Must not import: anything of the project but ``firmware_sim.wire``; no zenoh or numpy.
"""

import argparse
import contextlib
import datetime
import ipaddress
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Final

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from firmware_sim.wire.errors import WireConfigError
from firmware_sim.wire.keys import validate_vehicle_id

CA_NAME: Final = "ca"
"""``ca.pem`` and ``ca.key``."""
CA_COMMON_NAME: Final = "fcsim-throwaway-ca"
DEFAULT_HOSTS: Final = ("localhost", "127.0.0.1")
DEFAULT_DAYS: Final = 30


def firmware_name(vehicle: str) -> str:
    """The common name of a vehicle's firmware certificate, e.g. ``fcsim-fc-1``."""
    return f"fcsim-fc-{validate_vehicle_id(vehicle)}"


def plant_name(vehicle: str) -> str:
    """The common name of a vehicle's plant certificate, e.g. ``fcsim-plant-1``."""
    return f"fcsim-plant-{validate_vehicle_id(vehicle)}"


def _subject_alt_names(hosts: Sequence[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def _write_private(path: Path, data: bytes) -> None:
    """Write a key with mode 0600 from its first byte (never readable by others)."""
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "wb") as stream:
        stream.write(data)


def _new_key(path: Path) -> ec.EllipticCurvePrivateKey:
    """A new ECDSA P-256 key, written to ``path`` as unencrypted PKCS#8 PEM."""
    key = ec.generate_private_key(ec.SECP256R1())
    _write_private(
        path,
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        ),
    )
    return key


def _common_name(name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])


def _key_usage(*, certifies: bool) -> x509.KeyUsage:
    """A CA's key signs certificates (and CRLs); an end entity's signs TLS handshakes."""
    return x509.KeyUsage(
        digital_signature=not certifies,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=certifies,
        crl_sign=certifies,
        encipher_only=False,
        decipher_only=False,
    )


def _validity(builder: x509.CertificateBuilder, days: int) -> x509.CertificateBuilder:
    if days < 1:
        raise WireConfigError(f"--days {days}: a certificate must be valid at least 1 day")
    # A minute back, so that a peer whose clock is a little behind already accepts it.
    now = datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=1)
    return builder.not_valid_before(now).not_valid_after(now + datetime.timedelta(days=days))


def make_ca(folder: Path, *, days: int = DEFAULT_DAYS) -> tuple[Path, Path]:
    """A new CA in ``folder``: (``ca.pem``, ``ca.key``)."""
    folder.mkdir(parents=True, exist_ok=True)
    certificate, key_path = folder / f"{CA_NAME}.pem", folder / f"{CA_NAME}.key"
    key = _new_key(key_path)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_common_name(CA_COMMON_NAME))
        .issuer_name(_common_name(CA_COMMON_NAME))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(certifies=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
    )
    signed = _validity(builder, days).sign(key, hashes.SHA256())
    certificate.write_bytes(signed.public_bytes(serialization.Encoding.PEM))
    return certificate, key_path


def _load_ca(ca_folder: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    ca_certificate, ca_key = ca_folder / f"{CA_NAME}.pem", ca_folder / f"{CA_NAME}.key"
    for path in (ca_certificate, ca_key):
        if not path.is_file():
            raise WireConfigError(f"no CA file {path}: make the CA first (make_ca)")
    try:
        certificate = x509.load_pem_x509_certificate(ca_certificate.read_bytes())
        key = serialization.load_pem_private_key(ca_key.read_bytes(), password=None)
    except (ValueError, TypeError) as error:
        raise WireConfigError(f"CA in {ca_folder}: cannot be read: {error}") from error
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise WireConfigError(f"CA key {ca_key}: not an EC key (this tool makes P-256 keys)")
    return certificate, key


def make_certificate(
    folder: Path,
    name: str,
    *,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = DEFAULT_DAYS,
    ca_folder: Path | None = None,
) -> tuple[Path, Path]:
    """A certificate with common name ``name`` signed by the CA of ``ca_folder`` (default
    ``folder``), valid for ``hosts``: (``<name>.pem``, ``<name>.key``) in ``folder``."""
    if not name or "/" in name or name.startswith("."):
        raise WireConfigError(f"certificate name {name!r}: use letters, digits and '-'")
    if not hosts:
        raise WireConfigError(f"certificate {name!r}: give at least one --host")
    ca_certificate, ca_key = _load_ca(ca_folder or folder)
    certificate, key_path = folder / f"{name}.pem", folder / f"{name}.key"
    key = _new_key(key_path)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_common_name(name))
        .issuer_name(ca_certificate.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(certifies=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(_subject_alt_names(hosts)), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
    )
    signed = _validity(builder, days).sign(ca_key, hashes.SHA256())
    certificate.write_bytes(signed.public_bytes(serialization.Encoding.PEM))
    return certificate, key_path


def make_all(
    folder: Path,
    vehicles: Sequence[str] = ("1",),
    names: Sequence[str] = (),
    *,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = DEFAULT_DAYS,
) -> list[Path]:
    """A new CA and the certificates of every vehicle's firmware and plant and of ``names``
    in ``folder``; the certificate files written, CA first."""
    written = [make_ca(folder, days=days)[0]]
    identities = [f(vehicle) for vehicle in vehicles for f in (firmware_name, plant_name)]
    for name in [*identities, *names]:
        written.append(make_certificate(folder, name, hosts=hosts, days=days)[0])
    return written


def main(argv: list[str] | None = None) -> int:
    """Make the CA and certificates; exit status 0, or 2 with the reason."""
    parser = argparse.ArgumentParser(
        prog="python -m firmware_sim.wire.certs",
        description="Make a throwaway CA and certificates for the secured zenoh links.",
    )
    parser.add_argument("folder", type=Path, help="where to write (created if missing)")
    parser.add_argument(
        "--vehicle", action="append", default=None, help="vehicle id (repeatable; default 1)"
    )
    parser.add_argument(
        "--name", action="append", default=[], help="another identity (common name) to make"
    )
    parser.add_argument(
        "--host",
        action="append",
        default=None,
        help="host name or IP address the peers connect to (repeatable; default "
        f"{', '.join(DEFAULT_HOSTS)})",
    )
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity, days")
    arguments = parser.parse_args(argv)
    try:
        vehicles = arguments.vehicle or ["1"]
        for vehicle in vehicles:
            validate_vehicle_id(vehicle)
        written = make_all(
            arguments.folder,
            vehicles,
            arguments.name,
            hosts=arguments.host or DEFAULT_HOSTS,
            days=arguments.days,
        )
    except (WireConfigError, ValueError) as error:
        print(f"certs: {error}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
