"""The one check of a zenoh configuration's security settings, before a session opens.

zenoh itself refuses some bad settings when a session opens (a TLS listener without a key,
a key that does not match its certificate), each with a message from deep inside it, but not
others: a TLS connector whose key file is missing, a CA file that does not exist or a plain
``tcp/`` connect endpoint beside ``protocols: ["tls"]`` open a session that retries in the
background forever and never talks to anyone. ``check_security`` refuses all of those, and the
settings that contradict each other, with a message naming the config file and the setting;
``transport.build_config`` calls it, so ``firmware-sim``, ``plant-sim`` and the tests share it.

``resolve_relative_files`` makes the file settings of a config file relative to the file's
own folder (zenoh would take them relative to the working folder), so that the shipped
``config/zenoh/*.json5`` work from anywhere and a test can copy them beside its certificates.

What the wheel supports (eclipse-zenoh 1.x, measured; docs/security.md): ``tls/`` endpoints,
mutual TLS, user/password authentication, and access control whose subjects match by
certificate common name on both ends of a link, but by username only on the accepting end
(user/password authentication is one way: the acceptor checks the opener against its
dictionary and the opener learns nothing of the acceptor).

Must not import: anything of the project but ``firmware_sim.wire``; numpy is not needed.
"""

import json
import ssl
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Final

import zenoh

from firmware_sim.wire.errors import WireConfigError
from firmware_sim.wire.keys import vehicle_key_expression

TLS: Final = "transport/link/tls"
USRPWD: Final = "transport/auth/usrpwd"
PROTOCOLS: Final = "transport/link/protocols"
ACCESS_CONTROL: Final = "access_control"

TLS_CERTIFICATES: Final = ("root_ca_certificate", "listen_certificate", "connect_certificate")
TLS_KEYS: Final = ("listen_private_key", "connect_private_key")
TLS_PAIRS: Final = (
    ("listen_private_key", "listen_certificate"),
    ("connect_private_key", "connect_certificate"),
)
FILE_SETTINGS: Final = (
    *(f"{TLS}/{name}" for name in (*TLS_CERTIFICATES, *TLS_KEYS)),
    f"{USRPWD}/dictionary_file",
)
"""Every setting that names a file."""

_PEM_CERTIFICATE: Final = "-----BEGIN CERTIFICATE-----"
_PEM_KEYS: Final = ("-----BEGIN PRIVATE KEY-----", "-----BEGIN RSA PRIVATE KEY-----",
                    "-----BEGIN EC PRIVATE KEY-----")  # fmt: skip
"""PKCS#8, PKCS#1 and SEC1: what rustls loads (measured); an encrypted key it does not."""


def config_value(config: zenoh.Config, key: str) -> Any:
    """The value of ``key`` in ``config`` (None where unset)."""
    return json.loads(config.get_json(key))


def set_config_value(config: zenoh.Config, key: str, value: Any) -> None:
    """Set ``key`` of ``config`` to ``value`` (any JSON value)."""
    config.insert_json5(key, json.dumps(value))


def scheme(endpoint: str) -> str:
    """The protocol of an endpoint, e.g. ``tls`` of ``tls/127.0.0.1:7447``."""
    return endpoint.split("/", 1)[0]


def resolve_relative_files(config: zenoh.Config, config_file: str) -> None:
    """Make every relative file setting of ``config`` relative to ``config_file``'s folder."""
    folder = Path(config_file).resolve().parent
    for setting in FILE_SETTINGS:
        value = config_value(config, setting)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            set_config_value(config, setting, str(folder / value))


def _problem(source: str, setting: str, text: str) -> WireConfigError:
    return WireConfigError(f"zenoh config {source}: {setting}: {text}")


def _read_text(source: str, setting: str, path: str) -> str:
    try:
        return Path(path).read_text(encoding="ascii", errors="replace")
    except FileNotFoundError:
        raise _problem(source, setting, f"file {path} does not exist") from None
    except IsADirectoryError:
        raise _problem(source, setting, f"{path} is a folder, not a file") from None
    except OSError as error:
        raise _problem(source, setting, f"cannot read {path}: {error.strerror}") from None


def _check_tls_files(source: str, tls: Mapping[str, Any]) -> None:
    for name in TLS_CERTIFICATES:
        if tls.get(name):
            text = _read_text(source, f"{TLS}/{name}", tls[name])
            if _PEM_CERTIFICATE not in text:
                raise _problem(
                    source,
                    f"{TLS}/{name}",
                    f"{tls[name]} holds no PEM certificate ({_PEM_CERTIFICATE})",
                )
    for name in TLS_KEYS:
        if tls.get(name):
            text = _read_text(source, f"{TLS}/{name}", tls[name])
            if "ENCRYPTED" in text:
                raise _problem(
                    source,
                    f"{TLS}/{name}",
                    f"{tls[name]} is encrypted; zenoh needs a plain PEM key",
                )
            if not any(marker in text for marker in _PEM_KEYS):
                raise _problem(
                    source,
                    f"{TLS}/{name}",
                    f"{tls[name]} holds no PEM private key (PKCS#8, PKCS#1 RSA or SEC1 EC)",
                )
    for key_name, certificate_name in TLS_PAIRS:
        key, certificate = tls.get(key_name), tls.get(certificate_name)
        if bool(key) != bool(certificate):
            missing = certificate_name if key else key_name
            given = key_name if key else certificate_name
            raise _problem(
                source, f"{TLS}/{missing}", f"not set, but {given} is: set both or neither"
            )
        if key and certificate:
            context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
            try:
                context.load_cert_chain(certificate, key, password=lambda: b"")
            except ssl.SSLError as error:
                raise _problem(
                    source,
                    f"{TLS}/{key_name}",
                    f"{key} does not match the certificate {certificate} of {certificate_name} "
                    f"({error.reason or error})",
                ) from None
    ca = tls.get("root_ca_certificate")
    if ca:
        try:
            ssl.create_default_context(cafile=ca)
        except ssl.SSLError as error:
            raise _problem(
                source, f"{TLS}/root_ca_certificate", f"{ca} is not a usable CA ({error.reason})"
            ) from None


def _check_tls(
    source: str, mode: str, tls: Mapping[str, Any], listen: list[str], connect: list[str]
) -> None:
    configured = any(tls.get(name) for name in (*TLS_CERTIFICATES, *TLS_KEYS))
    tls_listen = [endpoint for endpoint in listen if scheme(endpoint) == "tls"]
    tls_connect = [endpoint for endpoint in connect if scheme(endpoint) == "tls"]
    _check_tls_files(source, tls)
    if tls_listen and not (tls.get("listen_private_key") and tls.get("listen_certificate")):
        raise _problem(
            source,
            f"{TLS}/listen_private_key, listen_certificate",
            f"not set, but this process listens on {tls_listen[0]}",
        )
    if (tls_listen or tls_connect or configured) and not tls.get("root_ca_certificate"):
        raise _problem(
            source,
            f"{TLS}/root_ca_certificate",
            "not set: peers would be checked against the public web roots instead of your CA",
        )
    # In peer mode a process may open links to any peer it learns of (gossip), and then the
    # acceptor asks for its certificate.
    opens = bool(connect) or mode == "peer"
    if tls.get("enable_mtls") and opens and not tls.get("connect_certificate"):
        raise _problem(
            source,
            f"{TLS}/connect_private_key, connect_certificate",
            f"not set, but enable_mtls is true and this {mode} opens links: the peer it "
            "connects to would refuse it",
        )
    if configured:
        plain = [endpoint for endpoint in (*listen, *connect) if scheme(endpoint) != "tls"]
        if plain:
            raise _problem(
                source,
                "listen/connect endpoints",
                f"{plain[0]} is not a tls/ endpoint, but {TLS} is configured: that link would "
                'not be TLS (use tls/ endpoints; transport/link/protocols: ["tls"] makes the '
                "defaults tls/ too)",
            )


def _check_usrpwd(source: str, usrpwd: Mapping[str, Any], listen: list[str], opens: bool) -> None:
    user, password, dictionary = (usrpwd.get(k) for k in ("user", "password", "dictionary_file"))
    if not (user or password or dictionary):
        return
    if bool(user) != bool(password):
        missing = "password" if user else "user"
        raise _problem(source, f"{USRPWD}/{missing}", "not set, but the other is: set both")
    if dictionary:
        text = _read_text(source, f"{USRPWD}/dictionary_file", dictionary)
        for number, line in enumerate(text.splitlines(), start=1):
            if line.strip() and ":" not in line:
                raise _problem(
                    source,
                    f"{USRPWD}/dictionary_file",
                    f"{dictionary} line {number} is not user:password",
                )
    elif listen:
        raise _problem(
            source,
            f"{USRPWD}/dictionary_file",
            f"not set, but this process listens on {listen[0]}: the accepting side checks "
            "the opener's user and password against it, and refuses every link without it",
        )
    if opens and not user:
        raise _problem(
            source,
            f"{USRPWD}/user, password",
            "not set, but this process opens links: the accepting side would refuse it",
        )


def _ids(source: str, entries: Iterable[Mapping[str, Any]], kind: str) -> set[str]:
    seen: set[str] = set()
    for index, entry in enumerate(entries):
        identifier = entry.get("id")
        if not identifier:
            raise _problem(source, f"{ACCESS_CONTROL}/{kind}[{index}]/id", "missing")
        if identifier in seen:
            raise _problem(source, f"{ACCESS_CONTROL}/{kind}", f"id {identifier!r} is used twice")
        seen.add(identifier)
    return seen


def _check_access_control(
    source: str, acl: Mapping[str, Any], tls: Mapping[str, Any], usrpwd: Mapping[str, Any],
    vehicle: str | None,
) -> None:  # fmt: skip
    if not acl.get("enabled"):
        return
    rules = list(acl.get("rules") or [])
    subjects = list(acl.get("subjects") or [])
    policies = list(acl.get("policies") or [])
    rule_ids = _ids(source, rules, "rules")
    subject_ids = _ids(source, subjects, "subjects")
    for index, policy in enumerate(policies):
        for kind, known in (("rules", rule_ids), ("subjects", subject_ids)):
            for name in policy.get(kind) or []:
                if name not in known:
                    raise _problem(
                        source,
                        f"{ACCESS_CONTROL}/policies[{index}]/{kind}",
                        f"{name!r} is not the id of any of {kind} ({sorted(known)})",
                    )
    for index, subject in enumerate(subjects):
        if subject.get("cert_common_names") and not tls.get("root_ca_certificate"):
            raise _problem(
                source,
                f"{ACCESS_CONTROL}/subjects[{index}]/cert_common_names",
                f"set, but {TLS} is not: no peer would present a certificate to match",
            )
        if subject.get("cert_common_names") and not tls.get("enable_mtls"):
            raise _problem(
                source,
                f"{ACCESS_CONTROL}/subjects[{index}]/cert_common_names",
                f"set, but {TLS}/enable_mtls is not true: a peer that connects here would "
                "present no certificate, so its common name is unknown",
            )
        if subject.get("usernames") and not usrpwd.get("dictionary_file"):
            raise _problem(
                source,
                f"{ACCESS_CONTROL}/subjects[{index}]/usernames",
                f"set, but {USRPWD}/dictionary_file is not: no peer's username would be "
                "checked (only the accepting side of a link learns the username)",
            )
    allowing = [
        rule for rule in rules if rule.get("permission") == "allow" and rule.get("id") in
        {name for policy in policies for name in policy.get("rules") or []}
    ]  # fmt: skip
    if acl.get("default_permission", "deny") == "deny" and not allowing:
        raise _problem(
            source,
            f"{ACCESS_CONTROL}/policies",
            "access control is on, denies by default and no policy applies an allow rule: "
            "nothing could flow",
        )
    if vehicle is not None and allowing:
        own = zenoh.KeyExpr(vehicle_key_expression(vehicle))
        expressions = [
            expression for rule in allowing for expression in rule.get("key_exprs") or []
        ]
        # An expression with a wildcard for the vehicle (an instance's query on every
        # vehicle's plant info) names no vehicle; the others say whose file this is.
        specific = [e for e in expressions if not any("*" in c for c in e.split("/")[:3])]
        if not any(own.intersects(zenoh.KeyExpr(e)) for e in specific or expressions):
            raise _problem(
                source,
                f"{ACCESS_CONTROL}/rules",
                f"no allow rule names a key of vehicle {vehicle!r} ({own}): is this the "
                "configuration of another vehicle?",
            )


def check_security(
    config: zenoh.Config,
    source: str,
    listen: list[str],
    connect: list[str],
    *,
    vehicle: str | None = None,
) -> None:
    """Refuse a configuration whose TLS, user/password or access-control settings cannot work.

    ``listen`` and ``connect`` are the endpoints the session will use, ``source`` names where
    the config came from (the file), and ``vehicle`` (if given) is the vehicle the process
    serves: an access control that allows none of its keys is refused. Raises
    WireConfigError naming ``source`` and the setting.
    """
    mode = str(config_value(config, "mode"))
    protocols = config_value(config, PROTOCOLS)
    if protocols:
        for endpoint in (*listen, *connect):
            if scheme(endpoint) not in protocols:
                raise _problem(
                    source,
                    PROTOCOLS,
                    f"allows only {protocols}, but endpoint {endpoint} is {scheme(endpoint)}/",
                )
    tls = config_value(config, TLS) or {}
    usrpwd = config_value(config, USRPWD) or {}
    _check_tls(source, mode, tls, listen, connect)
    _check_usrpwd(source, usrpwd, listen, opens=bool(connect))
    _check_access_control(source, config_value(config, ACCESS_CONTROL) or {}, tls, usrpwd, vehicle)


def default_scheme(config: zenoh.Config) -> str:
    """The protocol a default endpoint gets: the first of ``transport/link/protocols`` when
    that is set without ``tcp``, else ``tcp``."""
    protocols = config_value(config, PROTOCOLS)
    if protocols and "tcp" not in protocols:
        return str(protocols[0])
    return "tcp"


def with_scheme(endpoint: str, new_scheme: str) -> str:
    """``endpoint`` with its protocol replaced, e.g. ``tcp/127.0.0.1:0`` to ``tls/...``."""
    return f"{new_scheme}/{endpoint.split('/', 1)[1]}"
