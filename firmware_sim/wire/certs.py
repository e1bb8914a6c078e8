"""A throwaway certificate authority and certificates for the secured zenoh links.

    python -m firmware_sim.wire.certs config/zenoh/certs --vehicle 1 --host localhost

writes, into the folder given:

* ``ca.pem`` (the CA certificate every process trusts, ``root_ca_certificate``) and ``ca.key``
  (the CA's key: keep it off the vehicles; it signs new certificates, nothing else);
* for each identity, ``<name>.pem`` and ``<name>.key``: by default ``fcsim-fc-<vehicle>`` and
  ``fcsim-plant-<vehicle>`` for every ``--vehicle``, plus each ``--name``. The name is the
  certificate's common name (CN), which is what the access-control subjects of
  ``config/zenoh/*.json5`` match (``cert_common_names``).

Made with the ``openssl`` command-line tool. Python's ``cryptography`` package would do it in
process, but it is not a dependency of the project (nor installed with it), and ``openssl``
is on nearly every machine that runs TLS at all; where it is missing the error says so.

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
import ipaddress
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Final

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


def _openssl() -> str:
    found = shutil.which("openssl")
    if found is None:
        raise WireConfigError(
            "the openssl command is not on PATH: install it (Debian: apt-get install openssl) "
            "or make the CA and certificates with your own tool"
        )
    return found


def _run(command: list[str]) -> None:
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise WireConfigError(
            f"{' '.join(command[:2])} failed (exit {result.returncode}): {result.stderr.strip()}"
        )


def _subject_alt_names(hosts: Sequence[str]) -> str:
    names = []
    for host in hosts:
        try:
            names.append(f"IP:{ipaddress.ip_address(host)}")
        except ValueError:
            names.append(f"DNS:{host}")
    return ",".join(names)


def _new_key(openssl: str, path: Path) -> None:
    _run([openssl, "genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256",
          "-out", str(path)])  # fmt: skip
    path.chmod(0o600)


def make_ca(folder: Path, *, days: int = DEFAULT_DAYS) -> tuple[Path, Path]:
    """A new CA in ``folder``: (``ca.pem``, ``ca.key``)."""
    openssl = _openssl()
    folder.mkdir(parents=True, exist_ok=True)
    certificate, key = folder / f"{CA_NAME}.pem", folder / f"{CA_NAME}.key"
    _new_key(openssl, key)
    _run([openssl, "req", "-x509", "-new", "-key", str(key), "-out", str(certificate),
          "-days", str(days), "-subj", f"/CN={CA_COMMON_NAME}",
          "-addext", "basicConstraints=critical,CA:TRUE",
          "-addext", "keyUsage=critical,keyCertSign,cRLSign"])  # fmt: skip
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
    openssl = _openssl()
    ca_folder = ca_folder or folder
    ca_certificate, ca_key = ca_folder / f"{CA_NAME}.pem", ca_folder / f"{CA_NAME}.key"
    for path in (ca_certificate, ca_key):
        if not path.is_file():
            raise WireConfigError(f"no CA file {path}: make the CA first (make_ca)")
    certificate, key = folder / f"{name}.pem", folder / f"{name}.key"
    _new_key(openssl, key)
    with tempfile.TemporaryDirectory() as scratch:
        request, extensions = Path(scratch) / "request.csr", Path(scratch) / "extensions.cnf"
        extensions.write_text(
            "basicConstraints=critical,CA:FALSE\n"
            "keyUsage=critical,digitalSignature\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
            f"subjectAltName={_subject_alt_names(hosts)}\n"
        )
        _run([openssl, "req", "-new", "-key", str(key), "-out", str(request),
              "-subj", f"/CN={name}"])  # fmt: skip
        serial = str(int.from_bytes(os.urandom(8), "big"))
        _run([openssl, "x509", "-req", "-in", str(request), "-CA", str(ca_certificate),
              "-CAkey", str(ca_key), "-set_serial", serial, "-out", str(certificate),
              "-days", str(days), "-extfile", str(extensions)])  # fmt: skip
    return certificate, key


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
