"""zenoh sessions: peer mode on loopback by default, explicit endpoints, no multicast scouting.

``--zenoh-config FILE`` (json5) replaces the defaults with a user's own configuration,
for routers, TLS or other hosts; endpoints given on the command line are then added to it.
The files it names (the user/password dictionary, TLS keys and certificates) are found
relative to its own folder when not absolute, so a host's folder of files works from any
working directory.
"""

from __future__ import annotations

import json
import pathlib

import zenoh


def _ephemeral_low(path: str = "/proc/sys/net/ipv4/ip_local_port_range") -> int:
    """The lowest port the OS hands out for outgoing connections and ``bind(0)``."""
    try:
        with open(path, encoding="ascii") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default; elsewhere the fallback below still applies


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now, chosen below the OS's ephemeral
    range: a port the OS picks (``bind(0)``) is also one it may give to the next outgoing
    connection, and with a run's processes connecting to each other one did, between this
    pick and the listener's bind ("Address already in use")."""
    import random  # the launcher's: a node needs neither (3 ms of its imports, under -X importtime)
    import socket

    pick = random.SystemRandom()  # which free port: not part of any result
    low = _ephemeral_low()
    for _ in range(200 if low > 11000 else 0):
        port = pick.randrange(10000, low)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# zenoh retries a refused connection after 1 s, then 2 and 4 (its defaults).  A restarted
# process whose peers still hold its old session is refused until they notice it gone
# (a few ms after a kill), so the first retry cost it most of a second of its start.
CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}

# In peer mode ``zenoh.open`` returns when it has connected to every peer it knows of, or
# after ``scouting/delay`` (500 ms by default).  A peer told of by gossip that is not
# there (a killed process, a process not up yet) makes it wait the whole delay: 0.52 s of a
# restarted controller's 0.8-1.4 s start in 2 of 3 runs, and most processes' first open.
# The nodes wait for their peers themselves (the ready handshake), so open need not wait
# long: the delay is what a restarted controller's session phase costs when a peer is gone.
OPEN_DELAY_MS = 10

# the configuration's keys that name files (zenoh opens them relative to its working directory)
FILE_KEYS = (
    "transport/auth/usrpwd/dictionary_file",
    *(
        f"transport/link/tls/{k}"
        for k in (
            "root_ca_certificate",
            "listen_private_key",
            "listen_certificate",
            "connect_private_key",
            "connect_certificate",
        )
    ),
)


def make_config(listen: list[str] = (), connect: list[str] = (), config_file: str | None = None) -> zenoh.Config:
    if config_file:
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh reports a bad file as a generic error
            raise ValueError(f"--zenoh-config {config_file}: {exc}") from None
        _files_beside(conf, pathlib.Path(config_file).resolve().parent)
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if conf.get_json("connect/retry") == "null":  # unset: a quick re-join (a restarted process)
        conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    if conf.get_json("scouting/delay") == "null":  # unset: open does not wait for absent peers
        conf.insert_json5("scouting/delay", str(OPEN_DELAY_MS))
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


def _files_beside(conf: zenoh.Config, folder: pathlib.Path) -> None:
    """Every relative file name of :data:`FILE_KEYS` in ``conf`` made absolute from ``folder``."""
    for key in FILE_KEYS:
        if not _has(conf, key):
            continue
        name = json.loads(conf.get_json(key))
        if isinstance(name, str) and name and not pathlib.Path(name).is_absolute():
            conf.insert_json5(key, json.dumps(str(folder / name)))


def open_session(listen=(), connect=(), config_file=None) -> zenoh.Session:
    return zenoh.open(make_config(listen, connect, config_file))


def _has(conf: zenoh.Config, key: str) -> bool:
    try:
        conf.get_json(key)
        return True
    except Exception:
        return False
