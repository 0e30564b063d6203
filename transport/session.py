"""zenoh sessions: peer mode on loopback by default, explicit endpoints, no multicast scouting.

``--zenoh-config FILE`` (json5) replaces the defaults with a user's own configuration,
for routers, TLS or other hosts; endpoints given on the command line are then added to it.
"""
from __future__ import annotations

import json
import socket

import zenoh


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_config(listen: list[str] = (), connect: list[str] = (), config_file: str | None = None) -> zenoh.Config:
    if config_file:
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except Exception as exc:      # zenoh reports a bad file as a generic error
            raise ValueError(f"--zenoh-config {config_file}: {exc}") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def open_session(listen=(), connect=(), config_file=None) -> zenoh.Session:
    return zenoh.open(make_config(listen, connect, config_file))
