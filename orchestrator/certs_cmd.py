"""``gather3d certs``: create a deployment's TLS CA and host certificates, or add hosts to an existing one.

``gather3d certs --out DIR --host NAME[,ADDR...] [--host ...] [--days N] [--force]``
makes ``DIR/ca.pem`` and ``DIR/ca-key.pem`` the first time (later runs reuse
them) and, for each ``--host``, ``DIR/NAME/{ca.pem,cert.pem,key.pem}``: a
certificate for every name and address listed (the ones other machines dial:
``tls/NAME:7447``), good for both ends of mutual TLS (see
:mod:`transport.tls`). A host that already has files is refused unless
``--force``; nothing is written when any check fails. It prints what it wrote
and which folder goes to which machine; ``deploy/README.md`` has the rest.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from transport.tls import CA_CERT, CA_KEY, HOST_CERT, HOST_KEY, CertsResult, create_certs, parse_host


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "certs",
        help="create a TLS CA and per-host certificates for a multi-machine deployment",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the deployment's certificate directory")
    p.add_argument(
        "--host",
        action="append",
        required=True,
        metavar="NAME[,ADDR...]",
        help="a host: its name, then more DNS names or IP addresses it is dialled by (repeatable)",
    )
    p.add_argument("--days", type=int, default=365, metavar="N", help="host certificates' validity (%(default)s)")
    p.add_argument("--force", action="store_true", help="replace the files of hosts that already have some")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    hosts = [parse_host(text) for text in args.host]
    result = create_certs(args.out, hosts, days=args.days, force=args.force)
    print(report(result))
    return 0


def report(result: CertsResult) -> str:
    """What was written, and which files go to which machine, for a person."""
    out = result.out
    lines = []
    if result.ca_created:
        lines.append(f"new CA: {out / CA_CERT} (valid until {result.ca_not_after:%Y-%m-%d})")
    else:
        lines.append(f"reused the CA in {out} (valid until {result.ca_not_after:%Y-%m-%d})")
    lines.append(f"  {out / CA_KEY} signs hosts added later: keep it on this machine only, never copy it")
    for files in result.hosts:
        names = ",".join((CA_CERT, HOST_CERT, HOST_KEY))
        lines.append(
            f"host {files.host.name}: {files.folder}/{{{names}}} for {files.host.describe()}"
            f" (valid until {files.not_after:%Y-%m-%d})"
        )
    first = result.hosts[0].host.name
    lines += [
        "next steps:",
        "  copy each host's folder to that host only, keeping key.pem private (mode 0600), e.g.",
        f"    scp -rp {out / first} {first}:gather3d-tls",
        "  on each host, point deploy/router-secure.json5 and deploy/client-secure.json5 at that folder",
        "  dial a router by a name or address listed for it above, e.g. tls/" + _dial_name(result) + ":7447",
        f"  to add a host later: gather3d certs --out {out} --host NAME[,ADDR...]",
        "  see deploy/README.md",
    ]
    return "\n".join(lines)


def _dial_name(result: CertsResult) -> str:
    host = result.hosts[0].host
    if host.dns_names:
        return host.dns_names[0]
    address = str(host.ip_addresses[0])
    return f"[{address}]" if ":" in address else address
