"""``rehab pki``: the clinic's certificate authority on the command line, and the bundles of
files it writes for one process (its identity, for the router also its ``zenohd``
configuration with the access-control lists). The authority itself is
:mod:`controller.protocol.pki`; the bus configuration :mod:`controller.protocol.transport`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from controller.protocol.pki import (
    CA_DAYS,
    DEFAULT_HOSTS,
    LEAF_DAYS,
    RESERVED,
    ROUTER,
    SERVER,
    Identity,
    Pki,
    PkiError,
    write_private,
)
from controller.protocol.transport import bus_settings, config_document


def bundle(
    pki: Pki,
    name: str,
    out: Path | str,
    *,
    mount: str = "/pki",
    listen: Sequence[str] = ("tls/0.0.0.0:7447",),
) -> list[Path]:
    """Copy what the process ``name`` needs into ``out`` (never the CA key): ``ca.pem``, its
    certificate and key (0600); for the server and the router also ``inventory.json`` (the
    ACL's rig list); for the router also ``router.json5``, the ``zenohd -c`` configuration
    (TLS and ACL) with paths as the container sees them under ``mount``."""
    ident = pki.identity(name).check()
    target = Path(out)
    target.mkdir(parents=True, exist_ok=True)
    os.chmod(target, 0o700)
    written = [target / "ca.pem", target / ident.cert.name, target / ident.key.name]
    written[0].write_bytes(ident.ca.read_bytes())
    written[1].write_bytes(ident.cert.read_bytes())
    write_private(written[2], ident.key.read_bytes())
    if name in RESERVED:
        written.append(target / pki.inventory_path.name)
        written[-1].write_text(pki.inventory_path.read_text())
    if name == ROUTER:
        inside = Identity(name, Path(mount) / "ca.pem", Path(mount) / ident.cert.name,
                          Path(mount) / ident.key.name)  # fmt: skip
        settings = bus_settings("router", listen, identity=inside, rigs=pki.rigs())
        written.append(target / "router.json5")
        written[-1].write_text(json.dumps(config_document(settings), indent=2) + "\n")
    return written


DEFAULT_DIR = "var/pki"


def _cmd(args: argparse.Namespace) -> int:
    pki = Pki(args.dir)
    try:
        if args.pki_command == "init":
            path = pki.init(clinic=args.clinic, days=args.days, force=args.force)
            print(f"CA created: {path} (key {pki.ca_key}, owner-only; keep it offline)")
        elif args.pki_command == "issue":
            names = [*(args.rig or [])]
            names += [SERVER] if args.server else []
            names += [ROUTER] if args.router else []
            if not names:
                raise PkiError("say whom to issue for: --rig ID (repeatable), --server, --router")
            hosts = list(dict.fromkeys([*DEFAULT_HOSTS, *(args.host or [])]))
            for name in names:
                ident = pki.issue(name, hosts=hosts, days=args.days)
                print(f"{name}: {ident.cert} and {ident.key} (0600), names {', '.join(hosts)}")
        elif args.pki_command == "bundle":
            listen = args.listen or ["tls/0.0.0.0:7447"]
            for path in bundle(pki, args.name, args.out, mount=args.mount, listen=listen):
                print(path)
        elif args.pki_command == "revoke":
            pki.revoke(args.rig, args.reason)
            print(
                f"{args.rig} revoked; restart (or reload) the router and the server so the "
                "access-control lists drop it"
            )
        else:  # list
            inv = pki.inventory()
            for name, entry in sorted(inv["issued"].items()):
                print(f"{name:24s} serial {entry['serial'][:16]}…  until {entry['not_after']}")
            for name, entry in sorted(inv["revoked"].items()):
                print(f"{name:24s} REVOKED {entry['revoked_at']}  {entry.get('reason', '')}")
    except ValueError as exc:  # PkiError, or an invalid identity
        print(f"rehab pki: {exc}", file=sys.stderr)
        return 2
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``rehab pki init | issue | revoke | list`` to a ``rehab`` parser."""
    p = sub.add_parser(
        "pki",
        help="the clinic's certificate authority for the Zenoh bus",
        description="Certificates whose common name is the identity (server, router, a rig "
        "id); keys are written owner-only (0600).",
    )
    p.add_argument("--dir", default=DEFAULT_DIR, help=f"PKI folder (default {DEFAULT_DIR})")
    ps = p.add_subparsers(dest="pki_command", required=True)
    q = ps.add_parser("init", help="create the CA")
    q.add_argument("--clinic", default="rehab clinic", help="name in the CA's subject")
    q.add_argument("--days", type=int, default=CA_DAYS)
    q.add_argument("--force", action="store_true", help="replace an existing CA")
    q = ps.add_parser("issue", help="issue a certificate (re-issuing rotates it)")
    q.add_argument("--rig", action="append", help="a rig id (repeatable)")
    q.add_argument("--server", action="store_true", help="the session server")
    q.add_argument("--router", action="store_true", help="the Zenoh router")
    q.add_argument(
        "--host",
        action="append",
        help="a DNS name or IP address the identity listens on, besides localhost "
        "(repeatable; e.g. --host zenoh for the compose router)",
    )
    q.add_argument("--days", type=int, default=LEAF_DAYS)
    q = ps.add_parser("revoke", help="revoke a rig (it leaves the access-control lists)")
    q.add_argument("--rig", required=True)
    q.add_argument("--reason", default="")
    ps.add_parser("list", help="issued and revoked identities")
    q = ps.add_parser(
        "bundle",
        help="copy one identity's files (never the CA key) into a folder to mount or ship; "
        "for the router also its zenohd configuration",
    )
    q.add_argument("name", help="server, router or a rig id")
    q.add_argument("--out", required=True, help="folder to write")
    q.add_argument("--mount", default="/pki", help="where the folder is mounted (router)")
    q.add_argument(
        "--listen",
        action="append",
        default=None,
        help="router endpoint (default tls/0.0.0.0:7447; repeatable)",
    )
    p.set_defaults(func=_cmd)
