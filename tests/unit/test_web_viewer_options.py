"""The web viewer's addresses and the refusals of its flags (one line, exit 2, nothing written)."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from gather3d.errors import ConfigError
from observer.web_viewer import check_ports_free, web_address
from orchestrator import cli


def test_the_printed_address_names_the_page_and_its_data_on_a_host_a_browser_can_reach() -> None:
    local = web_address(bind="127.0.0.1", web_port=9090)
    assert local.grpc_port == 9091
    assert local.page_url == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9091%2Fproxy"
    # Every interface (a container): the browser on the host opens the loopback address.
    assert web_address(bind="0.0.0.0", web_port=8000, grpc_port=8500).grpc_url == "rerun+http://127.0.0.1:8500/proxy"
    assert web_address(bind="::1", web_port=8000).page_url.startswith("http://[::1]:8000/?url=rerun%2Bhttp%3A%2F%2F%5B")


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"bind": "localhost", "web_port": 9090}, "not an IP address"),
        ({"bind": "127.0.0.1", "web_port": 0}, "port 0: out of range"),
        ({"bind": "127.0.0.1", "web_port": 65535}, "gRPC port 65536: out of range"),
        ({"bind": "127.0.0.1", "web_port": 9000, "grpc_port": 9000}, "two ports, both are 9000"),
    ],
)
def test_bad_addresses_are_refused(kwargs: dict[str, object], says: str) -> None:
    with pytest.raises(ConfigError, match=says):
        web_address(**kwargs)  # type: ignore[arg-type]


def test_a_port_in_use_is_refused_and_a_free_one_is_not() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ConfigError, match=f"port {port} on 127.0.0.1 is in use"):
            check_ports_free(web_address(bind="127.0.0.1", web_port=port - 1 if port > 1 else 2, grpc_port=port))
    check_ports_free(web_address(bind="127.0.0.1", web_port=port, grpc_port=port + 1 if port < 65535 else 1))


def test_run_refuses_a_web_viewer_it_cannot_serve_before_writing_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    assert cli.main(["run", "--engine", "sim", "--web-viewer", "--out", str(out)]) == 2
    assert cli.main(["run", "--no-observer", "--web-viewer", "--out", str(out)]) == 2
    assert cli.main(["run", "--web-grpc-port", "9999", "--out", str(out)]) == 2
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert cli.main(["run", "-n", "3", "--web-viewer", str(port), "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "gather3d run: error: --web-viewer: zenoh engine only (drop --engine sim)",
        "gather3d run: error: --web-viewer: the observer serves it, and --no-observer has none",
        "gather3d run: error: --web-grpc-port: only with --web-viewer",
        f"gather3d run: error: web viewer: port {port} on 127.0.0.1 is in use: choose another port",
    ]
    assert not out.exists()


def test_view_takes_web_options_only_with_web(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["view", str(tmp_path), "--port", "9000"]) == 2
    assert cli.main(["view", str(tmp_path), "--web", "--print-command"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "gather3d view: error: --port: only with --web",
        "gather3d view: error: --web and --print-command: choose one",
    ]
