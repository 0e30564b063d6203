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
        except Exception as exc:  # zenoh reports a bad file as a generic error
            raise ValueError(f"--zenoh-config {config_file}: {exc}") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    for key, extra in (("listen/endpoints", listen), ("connect/endpoints", connect)):
        if extra:
            have = _endpoints(conf, key) if config_file else []  # the defaults are replaced
            conf.insert_json5(key, json.dumps(have + [e for e in extra if e not in have]))
    return conf


def _endpoints(conf: zenoh.Config, key: str) -> list[str]:
    """The endpoints a configuration already has under ``key`` (added to, not replaced)."""
    try:
        value = json.loads(conf.get_json(key))
    except Exception:  # absent from the configuration
        return []
    if isinstance(value, dict):  # per-mode maps {peer: [...], ...}: the file's own mode
        value = value.get(json.loads(conf.get_json("mode")) if _has(conf, "mode") else "peer", [])
    return [e for e in value if isinstance(e, str)] if isinstance(value, list) else []


def open_session(listen=(), connect=(), config_file=None) -> zenoh.Session:
    return zenoh.open(make_config(listen, connect, config_file))


def _has(conf: zenoh.Config, key: str) -> bool:
    try:
        conf.get_json(key)
        return True
    except Exception:
        return False
