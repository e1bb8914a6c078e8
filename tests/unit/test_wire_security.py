"""A zenoh configuration that cannot work is refused before a session opens, naming the file and
the setting (``firmware_sim.wire.security`` through ``transport.build_config``); the shipped
``config/zenoh`` files pass with certificates made by ``firmware_sim.wire.certs``.

No session is opened here: ``build_config`` only builds and checks.
"""

import json
from pathlib import Path
from typing import Any

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from benchmarks._firmware_run import SecuredLink, secured_link
from firmware_sim.wire import certs, security
from firmware_sim.wire.errors import WireConfigError
from firmware_sim.wire.transport import build_config, endpoints, local_connect_endpoint

TLS_LISTEN = ["tls/127.0.0.1:7447"]


@pytest.fixture(scope="module")
def link(tmp_path_factory: pytest.TempPathFactory) -> SecuredLink:
    return secured_link(tmp_path_factory.mktemp("secured"), names=["fcsim-gcs-1"])


def tls_block(link: SecuredLink, name: str = "fcsim-fc-1") -> dict[str, Any]:
    folder = link.certs
    return {
        "root_ca_certificate": str(folder / "ca.pem"),
        "listen_private_key": str(folder / f"{name}.key"),
        "listen_certificate": str(folder / f"{name}.pem"),
        "connect_private_key": str(folder / f"{name}.key"),
        "connect_certificate": str(folder / f"{name}.pem"),
        "enable_mtls": True,
    }


def write(tmp_path: Path, config: dict[str, Any], name: str = "zenoh.json5") -> str:
    path = tmp_path / name
    path.write_text(json.dumps(config))
    return str(path)


def tls_config(link: SecuredLink, **tls_changes: Any) -> dict[str, Any]:
    tls = tls_block(link)
    for name, value in tls_changes.items():
        if value is None:
            tls.pop(name)
        else:
            tls[name] = value
    return {"transport": {"link": {"protocols": ["tls"], "tls": tls}}}


def refused(config_file: str, *parts: str, **options: Any) -> str:
    with pytest.raises(WireConfigError) as caught:
        build_config(options.pop("listen", TLS_LISTEN), config_file=config_file, **options)
    message = str(caught.value)
    assert config_file in message, f"the file is not named: {message}"
    for part in parts:
        assert part in message, f"{part!r} not in: {message}"
    return message


def test_the_shipped_configurations_pass_and_their_certificate_names_resolve_beside_them(
    link: SecuredLink,
) -> None:
    for path, role in ((link.firmware, "fc"), (link.plant, "plant")):
        config = build_config(config_file=str(path), vehicle="1")
        tls = security.config_value(config, security.TLS)
        assert tls["listen_certificate"] == str(link.certs / f"fcsim-{role}-1.pem"), tls
        assert tls["enable_mtls"] is True
        # No endpoint in the file: the defaults on loopback take its protocol, tls/.
        listen, connect = endpoints(config)
        assert listen == ["tls/127.0.0.1:0"], listen
        assert connect == [], connect
        assert security.config_value(config, "access_control/enabled") is True
    plant = build_config(config_file=str(link.plant), default_connect=["tcp/127.0.0.1:7447"])
    assert endpoints(plant)[1] == ["tls/127.0.0.1:7447"], "the default connect is not tls/"


def test_a_missing_certificate_file_is_refused_naming_the_setting(
    link: SecuredLink, tmp_path: Path
) -> None:
    missing = str(tmp_path / "nope.pem")
    path = write(tmp_path, tls_config(link, listen_certificate=missing))
    refused(path, "transport/link/tls/listen_certificate", missing, "does not exist")


def test_a_key_that_is_no_pem_key_an_encrypted_key_or_the_wrong_key_is_refused(
    link: SecuredLink, tmp_path: Path
) -> None:
    garbage = tmp_path / "garbage.key"
    garbage.write_text("not a key\n")
    path = write(tmp_path, tls_config(link, listen_private_key=str(garbage)), "garbage.json5")
    refused(path, "transport/link/tls/listen_private_key", "holds no PEM private key")

    encrypted = tmp_path / "encrypted.key"
    plain_key = serialization.load_pem_private_key(
        (link.certs / "fcsim-fc-1.key").read_bytes(), password=None
    )
    encrypted.write_bytes(
        plain_key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.BestAvailableEncryption(b"secret"),
        )
    )
    path = write(tmp_path, tls_config(link, connect_private_key=str(encrypted)), "enc.json5")
    refused(path, "transport/link/tls/connect_private_key", "encrypted")

    other = str(link.certs / "fcsim-plant-1.key")
    path = write(tmp_path, tls_config(link, connect_private_key=other), "wrong.json5")
    refused(path, "transport/link/tls/connect_private_key", other, "does not match")


def test_a_certificate_file_without_a_certificate_is_refused(
    link: SecuredLink, tmp_path: Path
) -> None:
    key_as_ca = str(link.certs / "ca.key")
    path = write(tmp_path, tls_config(link, root_ca_certificate=key_as_ca))
    refused(path, "transport/link/tls/root_ca_certificate", "no PEM certificate")


def test_a_tls_endpoint_without_certificates_or_ca_is_refused(
    link: SecuredLink, tmp_path: Path
) -> None:
    path = write(tmp_path, {"transport": {"link": {"protocols": ["tls"]}}})
    refused(path, "transport/link/tls/listen_private_key", "tls/127.0.0.1:7447")
    no_ca = write(tmp_path, tls_config(link, root_ca_certificate=None), "no-ca.json5")
    refused(no_ca, "transport/link/tls/root_ca_certificate", "not set", connect=TLS_LISTEN)


def test_mutual_tls_without_a_connect_certificate_is_refused(
    link: SecuredLink, tmp_path: Path
) -> None:
    path = write(tmp_path, tls_config(link, connect_private_key=None, connect_certificate=None))
    refused(path, "connect_certificate", "enable_mtls is true")


def test_half_a_key_pair_is_refused(link: SecuredLink, tmp_path: Path) -> None:
    path = write(tmp_path, tls_config(link, connect_private_key=None))
    refused(path, "transport/link/tls/connect_private_key", "connect_certificate is")


def test_a_plain_endpoint_beside_tls_is_refused(link: SecuredLink, tmp_path: Path) -> None:
    plain = ["tcp/127.0.0.1:7447"]
    refused(str(link.firmware), "transport/link/protocols", "tcp/127.0.0.1:7447", listen=plain)
    unrestricted = tls_config(link)
    del unrestricted["transport"]["link"]["protocols"]
    path = write(tmp_path, unrestricted)
    refused(path, "tcp/127.0.0.1:7448", "is not a tls/ endpoint", listen=["tcp/127.0.0.1:7448"])


def test_user_password_settings_that_cannot_work_are_refused(
    link: SecuredLink, tmp_path: Path
) -> None:
    path = write(tmp_path, {"transport": {"auth": {"usrpwd": {"user": "fcsim-fc-1"}}}})
    # zenoh refuses this pair itself while parsing, naming no setting: the hint names it.
    message = refused(path, "transport/auth/usrpwd", "user and password", listen=["tcp/1.2.3.4:5"])
    assert "fcsim-fc-1" not in message, f"the config (secrets and all) is printed: {message}"

    dictionary = tmp_path / "missing-dictionary.txt"
    usrpwd = {"user": "fcsim-fc-1", "password": "p", "dictionary_file": str(dictionary)}
    path = write(tmp_path, {"transport": {"auth": {"usrpwd": usrpwd}}}, "dict.json5")
    setting = "transport/auth/usrpwd/dictionary_file"
    refused(path, setting, "does not exist", listen=["tcp/127.0.0.1:1"])

    usrpwd = {"user": "fcsim-fc-1", "password": "p"}
    path = write(tmp_path, {"transport": {"auth": {"usrpwd": usrpwd}}}, "nodict.json5")
    refused(path, "transport/auth/usrpwd/dictionary_file", "listens on", listen=["tcp/127.0.0.1:1"])

    dictionary.write_text("fcsim-fc-1:p\nno colon here\n")
    usrpwd = {"dictionary_file": str(dictionary)}
    path = write(tmp_path, {"transport": {"auth": {"usrpwd": usrpwd}}}, "badline.json5")
    refused(path, "dictionary_file", "line 2", listen=["tcp/127.0.0.1:1"])


def acl_config(link: SecuredLink, **changes: Any) -> dict[str, Any]:
    config = tls_config(link)
    config["access_control"] = {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "r",
                "permission": "allow",
                "messages": ["put"],
                "flows": ["egress"],
                "key_exprs": ["fcsim/v1/1/fc/motors"],
            },
        ],
        "subjects": [{"id": "plant", "cert_common_names": ["fcsim-plant-1"]}],
        "policies": [{"rules": ["r"], "subjects": ["plant"]}],
    } | changes
    return config


def test_access_control_that_cannot_match_or_allow_anything_is_refused(
    link: SecuredLink, tmp_path: Path
) -> None:
    build_config(TLS_LISTEN, config_file=write(tmp_path, acl_config(link)), vehicle="1")

    dangling = acl_config(link, policies=[{"rules": ["r"], "subjects": ["nobody"]}])
    refused(write(tmp_path, dangling, "a.json5"), "access_control/policies[0]/subjects", "'nobody'")

    no_allow = acl_config(link, policies=[])
    refused(write(tmp_path, no_allow, "b.json5"), "access_control/policies", "nothing could flow")

    config = acl_config(link)
    config["transport"]["link"]["tls"]["enable_mtls"] = False
    refused(write(tmp_path, config, "c.json5"), "cert_common_names", "enable_mtls")

    usernames = acl_config(link, subjects=[{"id": "plant", "usernames": ["fcsim-plant-1"]}])
    refused(write(tmp_path, usernames, "d.json5"), "subjects[0]/usernames", "dictionary_file")

    bad_key = acl_config(link)
    bad_key["access_control"]["rules"][0]["key_exprs"] = ["fcsim//motors"]
    # zenoh refuses this one itself while parsing, naming the file's line and the expression.
    refused(write(tmp_path, bad_key, "e.json5"), "Invalid Key Expr `fcsim//motors`")


def test_an_access_control_for_another_vehicle_is_refused(link: SecuredLink) -> None:
    refused(str(link.plant), "access_control/rules", "vehicle '2'", "fcsim/v1/2/**", vehicle="2")


def test_certificates_name_the_hosts_and_identities_asked_for(tmp_path: Path) -> None:
    written = certs.make_all(tmp_path, ["7"], ["fcsim-gcs-7"], hosts=["flight.example", "10.0.0.2"])
    assert [path.name for path in written] == [
        "ca.pem", "fcsim-fc-7.pem", "fcsim-plant-7.pem", "fcsim-gcs-7.pem",
    ]  # fmt: skip
    plant = x509.load_pem_x509_certificate((tmp_path / "fcsim-plant-7.pem").read_bytes())
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    assert plant.subject.rfc4514_string() == "CN=fcsim-plant-7"
    assert plant.issuer == ca.subject
    plant.verify_directly_issued_by(ca)  # raises unless the CA's key signed it
    names = plant.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert names.get_values_for_type(x509.DNSName) == ["flight.example"]
    assert [str(a) for a in names.get_values_for_type(x509.IPAddress)] == ["10.0.0.2"]
    usage = plant.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(usage) == [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    assert not plant.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert (tmp_path / "fcsim-plant-7.key").stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "ca.key").stat().st_mode & 0o777 == 0o600


def test_a_child_reaches_a_listener_on_all_interfaces_through_loopback() -> None:
    assert local_connect_endpoint("tls/0.0.0.0:7447") == "tls/127.0.0.1:7447"
    assert local_connect_endpoint("tcp/[::]:7447") == "tcp/[::1]:7447"
    assert local_connect_endpoint("tls/192.0.2.10:7447") == "tls/192.0.2.10:7447"
