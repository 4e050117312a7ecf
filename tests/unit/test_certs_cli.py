"""``gather3d certs`` and :mod:`transport.tls` without sockets: the files, their contents, the refusals.

Bad input is one line on stderr and exit status 2, with nothing written; a
host that already has files is refused unless ``--force``; a later run reuses
the CA. :func:`tls_settings` names the Zenoh keys and refuses bad files.
"""

from __future__ import annotations

import ipaddress
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from gather3d.errors import ConfigError
from orchestrator.cli import main
from transport.tls import create_certs, parse_host, tls_settings


def refused(capsys: pytest.CaptureFixture[str], argv: list[str], *, says: str) -> None:
    """``main(argv)`` exits 2 with one stderr line naming the problem (``says``), no traceback."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith("gather3d certs: error: ")
    assert says in err
    assert "Traceback" not in err


def load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_certs_writes_a_ca_and_a_host_folder_with_private_keys_0600(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "certs"
    assert main(["certs", "--out", str(out), "--host", "robots-1.lab,10.0.0.5", "--host", "world", "--days", "30"]) == 0
    printed = capsys.readouterr().out
    assert "new CA" in printed
    assert "scp -rp" in printed
    assert f"{out}/robots-1.lab/{{ca.pem,cert.pem,key.pem}}" in printed
    assert mode(out / "ca-key.pem") == 0o600
    assert mode(out / "robots-1.lab" / "key.pem") == 0o600
    assert mode(out / "robots-1.lab" / "cert.pem") == 0o644
    ca = load(out / "ca.pem")
    assert (out / "world" / "ca.pem").read_bytes() == (out / "ca.pem").read_bytes()
    cert = load(out / "robots-1.lab" / "cert.pem")
    cert.verify_directly_issued_by(ca)
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "robots-1.lab"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["robots-1.lab"]
    assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("10.0.0.5")]
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert ca.extensions.get_extension_for_class(x509.KeyUsage).value.key_cert_sign
    assert 29 <= (cert.not_valid_after_utc - cert.not_valid_before_utc).days <= 30


def test_a_host_added_later_is_signed_by_the_same_ca(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "certs"
    assert main(["certs", "--out", str(out), "--host", "a"]) == 0
    ca_before = (out / "ca.pem").read_bytes()
    assert main(["certs", "--out", str(out), "--host", "b"]) == 0
    assert "reused the CA" in capsys.readouterr().out
    assert (out / "ca.pem").read_bytes() == ca_before
    load(out / "b" / "cert.pem").verify_directly_issued_by(load(out / "ca.pem"))


@pytest.mark.parametrize(
    ("host", "says"),
    [
        ("bad_name", "'bad_name' is neither a DNS name"),
        ("a,,b", "no empty entries"),
        ("::1,a", "put a name first"),
        ("a,10.0.0.1,10.0.0.1", "'10.0.0.1' is given twice"),
        ("a" * 64, "is neither a DNS name"),
    ],
)
def test_a_bad_host_is_refused_in_one_line_and_nothing_is_written(
    host: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "certs"
    refused(capsys, ["certs", "--out", str(out), "--host", "good", f"--host={host}"], says=says)
    assert not out.exists()


def test_an_existing_host_is_refused_without_force_and_replaced_with_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "certs"
    assert main(["certs", "--out", str(out), "--host", "a"]) == 0
    cert_before = (out / "a" / "cert.pem").read_bytes()
    refused(capsys, ["certs", "--out", str(out), "--host", "b", "--host", "a"], says="use --force to replace")
    assert (out / "a" / "cert.pem").read_bytes() == cert_before
    assert not (out / "b").exists()
    assert main(["certs", "--out", str(out), "--host", "a", "--force"]) == 0
    assert (out / "a" / "cert.pem").read_bytes() != cert_before
    assert mode(out / "a" / "key.pem") == 0o600


def test_other_refusals_name_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "certs"
    refused(capsys, ["certs", "--out", str(out), "--host", "a", "--days", "0"], says="--days 0")
    refused(capsys, ["certs", "--out", str(out), "--host", "a", "--host", "A"], says="--host a is given twice")
    assert main(["certs", "--out", str(out), "--host", "a", "--days", "10"]) == 0
    refused(capsys, ["certs", "--out", str(out), "--host", "b", "--days", "5000"], says="the CA in")
    (out / "ca-key.pem").unlink()
    refused(capsys, ["certs", "--out", str(out), "--host", "b"], says="without ca-key.pem")
    refused(capsys, ["certs", "--out", str(out / "ca.pem"), "--host", "b"], says="is not a directory")
    with pytest.raises(SystemExit) as exc:
        main(["certs", "--out", str(out), "--host", "b", "--days", "many"])
    assert exc.value.code == 2


def test_tls_settings_name_zenohs_keys_for_each_side(tmp_path: Path) -> None:
    create_certs(tmp_path, [parse_host("localhost,127.0.0.1")])
    d = tmp_path / "localhost"
    ca, cert, key = d / "ca.pem", d / "cert.pem", d / "key.pem"
    tls = "transport/link/tls/"
    assert tls_settings(ca=ca, cert=cert, key=key, mtls=True, side="listen") == {
        tls + "root_ca_certificate": str(ca),
        tls + "enable_mtls": True,
        tls + "listen_certificate": str(cert),
        tls + "listen_private_key": str(key),
    }
    assert tls_settings(ca=ca, cert=cert, key=key, mtls=True, side="connect") == {
        tls + "root_ca_certificate": str(ca),
        tls + "enable_mtls": True,
        tls + "connect_certificate": str(cert),
        tls + "connect_private_key": str(key),
    }
    assert tls_settings(ca=ca, cert=None, key=None, mtls=False, side="connect") == {
        tls + "root_ca_certificate": str(ca),
        tls + "enable_mtls": False,
    }


def test_tls_settings_refuse_missing_or_mismatched_files(tmp_path: Path) -> None:
    create_certs(tmp_path, [parse_host("a"), parse_host("b")])
    a, b = tmp_path / "a", tmp_path / "b"
    with pytest.raises(ConfigError, match="does not exist"):
        tls_settings(ca=tmp_path / "nope.pem", cert=None, key=None, mtls=False, side="connect")
    with pytest.raises(ConfigError, match="not a PEM certificate"):
        tls_settings(ca=a / "key.pem", cert=None, key=None, mtls=False, side="connect")
    with pytest.raises(ConfigError, match="is a directory"):
        tls_settings(ca=a, cert=None, key=None, mtls=False, side="connect")
    with pytest.raises(ConfigError, match="a TLS listener needs"):
        tls_settings(ca=a / "ca.pem", cert=None, key=None, mtls=False, side="listen")
    with pytest.raises(ConfigError, match="mutual TLS needs"):
        tls_settings(ca=a / "ca.pem", cert=None, key=None, mtls=True, side="connect")
    with pytest.raises(ConfigError, match="is not the private key of"):
        tls_settings(ca=a / "ca.pem", cert=a / "cert.pem", key=b / "key.pem", mtls=True, side="listen")
    with pytest.raises(ConfigError, match="not an unencrypted PEM private key"):
        tls_settings(ca=a / "ca.pem", cert=a / "cert.pem", key=a / "cert.pem", mtls=True, side="listen")
    with pytest.raises(ConfigError, match="side must be"):
        tls_settings(ca=a / "ca.pem", cert=None, key=None, mtls=False, side="both")  # type: ignore[arg-type]
