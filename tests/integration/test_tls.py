"""TLS with client certificates (mutual TLS) between real Zenoh sessions, certificates made by ``gather3d certs``' code.

A router-mode session listens on ``tls/127.0.0.1:<free port>`` with mTLS on;
clients with the deployment's certificate do a query round trip through it,
and clients without one, or with another CA's, are refused. The secure deploy
configs (``deploy/*-secure.json5``) are checked the same way, paths moved into
``tmp_path``, including a router linking to another over TLS.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from gather3d.errors import TransportError
from transport.session import SessionSpec, free_loopback_endpoint, open_session, router_spec
from transport.tls import CA_CERT, HOST_CERT, HOST_KEY, create_certs, parse_host, tls_settings

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
HOST = "localhost,127.0.0.1"
KEY = "gather3d/test/tls/echo"
MATCH_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Deployment:
    """A CA directory made by ``create_certs`` and the folder of its one host (``localhost``)."""

    out: Path

    @property
    def host(self) -> Path:
        return self.out / "localhost"


def make_deployment(out: Path, host: str = HOST) -> Deployment:
    create_certs(out, [parse_host(host)])
    return Deployment(out)


def tls_port() -> int:
    return int(free_loopback_endpoint().rsplit(":", 1)[1])


def client_tls(trusted: Path, own: Path | None) -> dict[str, object]:
    """Client settings trusting the CA in folder ``trusted``, presenting the certificate in folder ``own`` if any."""
    cert, key = (None, None) if own is None else (own / HOST_CERT, own / HOST_KEY)
    return tls_settings(ca=trusted / CA_CERT, cert=cert, key=key, mtls=own is not None, side="connect")


@pytest.fixture
def deployment(tmp_path: Path) -> Deployment:
    return make_deployment(tmp_path / "certs")


@pytest.fixture
def mtls_router(deployment: Deployment) -> Iterator[str]:
    """A router-mode session on ``tls/127.0.0.1:<port>`` requiring client certificates; yields its endpoint."""
    endpoint = f"tls/127.0.0.1:{tls_port()}"
    d = deployment.host
    settings = tls_settings(ca=d / CA_CERT, cert=d / HOST_CERT, key=d / HOST_KEY, mtls=True, side="listen")
    session = open_session(router_spec([endpoint], **settings))
    try:
        yield endpoint
    finally:
        session.close()


def open_and_close(spec: SessionSpec) -> None:
    """Open a session and close it at once (a refused one raises TransportError, an accepted one is not left open)."""
    open_session(spec).close()


def round_trip(server: zenoh.Session, client: zenoh.Session, *, key: str = KEY) -> list[bytes]:
    """Replies to one query from ``client`` to a queryable declared on ``server``, once the router has matched them.

    The queryable's declaration travels through the router(s): the querier's
    matching listener says when it has arrived (an event, with a timeout).
    """

    def echo(query: zenoh.Query) -> None:
        payload = b"" if query.payload is None else query.payload.to_bytes()
        query.reply(query.key_expr, b"pong:" + payload)

    queryable = server.declare_queryable(key, echo)
    querier = client.declare_querier(key, timeout=MATCH_TIMEOUT_S)
    matched = threading.Event()
    listener = querier.declare_matching_listener(lambda status: matched.set() if status.matching else None)
    try:
        # Already matched before the listener existed: no change will be notified. (At run time
        # this is a MatchingStatus, as the listener gets; zenoh's stubs say bool.)
        if querier.matching_status.matching:  # type: ignore[attr-defined]
            matched.set()
        assert matched.wait(MATCH_TIMEOUT_S), "the queryable never reached the querier through the router"
        return [r.ok.payload.to_bytes() for r in querier.get(payload=b"ping") if r.ok is not None]
    finally:
        listener.undeclare()
        querier.undeclare()
        queryable.undeclare()


def test_clients_with_the_deployments_certificate_query_each_other_through_an_mtls_router(
    deployment: Deployment, mtls_router: str
) -> None:
    with ExitStack() as stack:
        server = open_session(SessionSpec(connect=(mtls_router,), extra=client_tls(deployment.host, deployment.host)))
        stack.callback(server.close)
        client = open_session(SessionSpec(connect=(mtls_router,), extra=client_tls(deployment.host, deployment.host)))
        stack.callback(client.close)
        assert round_trip(server, client) == [b"pong:ping"]


@pytest.mark.parametrize("case", ["no client certificate", "a certificate of another CA", "trusting another CA"])
def test_an_mtls_router_refuses_clients_outside_the_deployment(
    case: str, deployment: Deployment, mtls_router: str, tmp_path: Path
) -> None:
    other = make_deployment(tmp_path / "other-certs")
    ours = deployment.host
    trusted, own = {
        "no client certificate": (ours, None),
        "a certificate of another CA": (ours, other.host),
        "trusting another CA": (other.host, other.host),
    }[case]
    settings = client_tls(trusted, own)
    with pytest.raises(TransportError, match="cannot open a zenoh client session"):
        open_and_close(SessionSpec(connect=(mtls_router,), extra=settings))


def secure_config(
    tmp_path: Path, name: str, *, folder: Path, replacements: dict[str, str], tag: str | None = None
) -> Path:
    """``deploy/<name>`` with the TLS folder moved to ``folder`` and the other placeholders replaced."""
    text = (REPO / "deploy" / name).read_text(encoding="utf-8").replace("/etc/gather3d/tls/", f"{folder}/")
    for old, new in replacements.items():
        assert old in text, f"{old!r} is no longer in deploy/{name}"
        text = text.replace(old, new)
    path = tmp_path / f"{tag or 'conf'}-{name}"
    path.write_text(text, encoding="utf-8")
    return path


def secure_router_config(tmp_path: Path, deployment: Deployment, port: int, *, tag: str, **extra: str) -> Path:
    users = tmp_path / "zenoh-users.txt"
    users.write_text("world:w-secret\nrobot-0:r-secret\nrouter-b:b-secret\n", encoding="utf-8")
    return secure_config(
        tmp_path,
        "router-secure.json5",
        folder=deployment.host,
        replacements={
            '"tls/0.0.0.0:7447"': json.dumps(f"tls/127.0.0.1:{port}"),
            '"/etc/gather3d/zenoh-users.txt"': json.dumps(str(users)),
            **extra,
        },
        tag=tag,
    )


def secure_client(
    tmp_path: Path, deployment: Deployment, port: int, *, user: str, password: str, host: str = "localhost"
) -> zenoh.Session:
    conf = secure_config(
        tmp_path,
        "client-secure.json5",
        folder=deployment.host,
        replacements={
            "ROUTER_HOST:7447": f"{host}:{port}",
            '"FILL_IN_USER_FROM_CREDENTIALS"': json.dumps(user),
            '"FILL_IN_PASSWORD_FROM_CREDENTIALS"': json.dumps(password),
        },
        tag=user,
    )
    return open_session(SessionSpec(mode="client", config_file=conf))


def test_the_secure_deploy_configs_route_a_query_and_refuse_a_wrong_password(
    deployment: Deployment, tmp_path: Path
) -> None:
    port = tls_port()
    router_conf = secure_router_config(tmp_path, deployment, port, tag="a")
    with ExitStack() as stack:
        router = open_session(SessionSpec(mode="router", config_file=router_conf))
        stack.callback(router.close)
        world = secure_client(tmp_path, deployment, port, user="world", password="w-secret")
        stack.callback(world.close)
        robot = secure_client(tmp_path, deployment, port, user="robot-0", password="r-secret", host="127.0.0.1")
        stack.callback(robot.close)
        assert round_trip(world, robot) == [b"pong:ping"]
        with pytest.raises(TransportError):
            secure_client(tmp_path, deployment, port, user="robot-0", password="wrong").close()


def test_routers_link_over_tls_with_the_linking_routers_own_user(deployment: Deployment, tmp_path: Path) -> None:
    port_a, port_b = tls_port(), tls_port()
    conf_a = secure_router_config(tmp_path, deployment, port_a, tag="a")
    conf_b = secure_router_config(
        tmp_path,
        deployment,
        port_b,
        tag="b",
        **{
            "connect: { endpoints: [] }": f"connect: {{ endpoints: [{json.dumps(f'tls/localhost:{port_a}')}] }}",
            '// user: "FILL_IN_ROUTER_USER"': 'user: "router-b"',
            '// password: "FILL_IN_ROUTER_PASSWORD"': 'password: "b-secret"',
        },
    )
    with ExitStack() as stack:
        router_a = open_session(SessionSpec(mode="router", config_file=conf_a))
        stack.callback(router_a.close)
        router_b = open_session(SessionSpec(mode="router", config_file=conf_b))
        stack.callback(router_b.close)
        world = secure_client(tmp_path, deployment, port_a, user="world", password="w-secret")
        stack.callback(world.close)
        robot = secure_client(tmp_path, deployment, port_b, user="robot-0", password="r-secret")
        stack.callback(robot.close)
        assert round_trip(world, robot) == [b"pong:ping"]
        assert router_a.info.zid() in list(router_b.info.routers_zid())
