"""Access control for a run, generated from the flows its graph needs.

For a local ``smdob run`` every process gets, in ``DIR/security/<name>.json5`` (mode 0600):

- a user name and a random password (zenoh's user/password authentication), checked
  against ``DIR/security/credentials.txt``: a session without valid credentials cannot
  open a link to any process of the run;
- a zenoh id of its own, and an access-control table (``default_permission: deny``)
  whose subjects are the other processes by zenoh id.  Each process allows exactly the
  flows its role and graph row need and denies everything else, in both directions:

  ========================  =================================================================
  process                   may publish (``put``) / is allowed to receive (``put`` in)
  ========================  =================================================================
  plant                     the states of agent j to the controllers whose row names j, the
                            leader's state to those that use it, plant telemetry to the
                            recorder / follower i's command from controller i only
  controller i              its command to the plant, its leader-velocity estimate to the
                            controllers whose row names i, its telemetry to the recorder /
                            the states (and estimates) of its graph row, from the plant (and
                            those neighbours) only
  recorder, ROS 2 bridge    nothing / telemetry only
  ========================  =================================================================

  Subscriptions are allowed the same way (a process may declare a subscriber only on the
  keys it may receive), and the liveliness handshake (``alive``/``ready``) among the run's
  processes.  User/password authentication identifies only the side that connects, so the
  subjects are zenoh ids, which only an authenticated peer can present.

An outsider therefore cannot connect without a password; with a stolen one it still
matches no subject, so every message to or from it is denied, and the processes log it
("did not match any configured ACL subject"; no credentials: "UsrPwd extension - Recv InitSyn.
Expected extension"; a wrong password: "Invalid user").
What this does not protect against: a process of the run that is itself compromised
(it keeps its own rights), and anyone who can read ``DIR/security``.
"""

from __future__ import annotations

import json
import os
import pathlib

from . import keys

LIVELINESS = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
# what the processes log for zenoh: the warnings, every peer the access control does not
# know, and refused authentications
LOG_FILTER = (
    "warn,zenoh::net::routing::interceptor::access_control=info,zenoh_transport::unicast::establishment::accept=debug"
)


WILDCARD = ("recorder", "monitor", "bridge")  # they subscribe to every follower's telemetry with one wildcard


def acl(run: str, name: str, peers: dict[str, dict[str, set]], zids: dict[str, str]) -> dict:
    """The ``access_control`` table of process ``name``, whose flows to and from each peer are
    ``peers[peer]["out"]`` and ``peers[peer]["in"]`` (key expressions)."""
    rules, subjects, policies = [], [], []
    prefix = keys.prefix(run)
    for peer, f in peers.items():
        subjects.append({"id": peer, "zids": [zids[peer]]})
        ids = []
        if f["out"]:
            rules.append(
                {
                    "id": f"put-to-{peer}",
                    "permission": "allow",
                    "flows": ["egress"],
                    "messages": ["put"],
                    "key_exprs": sorted(f["out"]),
                }
            )
            # the peer's subscriptions on what it may receive from us; the recorder
            # subscribes with a wildcard, which must be allowed as written
            wanted = sorted(f["out"]) + (
                [f"{prefix}/agent/*/telemetry", keys.plant_telemetry(run)] if peer in WILDCARD else []
            )
            rules.append(
                {
                    "id": f"sub-by-{peer}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["declare_subscriber"],
                    "key_exprs": wanted,
                }
            )
            ids += [f"put-to-{peer}", f"sub-by-{peer}"]
        if f["in"]:
            mine = sorted(f["in"]) + (
                [f"{prefix}/agent/*/telemetry", keys.plant_telemetry(run)] if name in WILDCARD else []
            )
            rules.append(
                {
                    "id": f"put-from-{peer}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "key_exprs": sorted(f["in"]),
                }
            )
            rules.append(
                {
                    "id": f"sub-to-{peer}",
                    "permission": "allow",
                    "flows": ["egress"],
                    "messages": ["declare_subscriber"],
                    "key_exprs": mine,
                }
            )
            ids += [f"put-from-{peer}", f"sub-to-{peer}"]
        rules.append(
            {
                "id": f"handshake-{peer}",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": LIVELINESS,
                "key_exprs": [f"{prefix}/alive/*", f"{prefix}/ready/*"],
            }
        )
        ids.append(f"handshake-{peer}")
        policies.append({"id": f"policy-{peer}", "rules": ids, "subjects": [peer]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _zid() -> str:
    """A random zenoh id: 16 bytes in hex, no leading zero (zenoh refuses those)."""
    import secrets  # the launcher's: a node process imports this module for LOG_FILTER only

    return f"{secrets.randbelow(15) + 1:x}" + secrets.token_hex(16)[1:]


TLS_FILES = ("ca.pem", "node.key", "node.pem")


def tls_block(tls_dir=None) -> dict:
    """Mutual TLS: the CA (``ca.pem``) and one key and certificate (``node.key``,
    ``node.pem``) that the process presents and checks.  From ``tls_dir`` (absolute paths;
    one certificate for ``localhost`` serves every process of a local run), or with no
    ``tls_dir`` the bare names, found beside the configuration (:mod:`transport.session`)."""
    if tls_dir is None:
        d = None
    else:
        d = pathlib.Path(tls_dir).resolve()
        missing = [f for f in TLS_FILES if not (d / f).is_file()]
        if missing:
            raise ValueError(f"--tls {tls_dir}: missing {', '.join(missing)} (see README: TLS)")
    ca, key, cert = (f if d is None else str(d / f) for f in TLS_FILES)
    return {
        "root_ca_certificate": ca,
        "listen_private_key": key,
        "listen_certificate": cert,
        "enable_mtls": True,
        "connect_private_key": key,
        "connect_certificate": cert,
        "verify_name_on_connect": True,
    }


def configurations(
    run: str, procs: dict, flows: dict, dictionary: str, *, access_control: bool = True, tls: dict | None = None
) -> tuple[dict[str, dict], str]:
    """One zenoh configuration per process of ``procs``, and the text of the credentials file
    they check peers against, which ``dictionary`` names in each (``name:password`` lines).

    ``flows[process][peer]`` holds the keys ``process`` sends to (``"out"``) and receives
    from (``"in"``) ``peer``: what the run's graph needs, worked out by the caller.  Each
    process's spec in ``procs`` gains its ``zid`` (recorded in run.json).  ``tls``
    (:func:`tls_block`) adds mutual TLS; without ``access_control`` only that."""
    import secrets

    passwords = {name: secrets.token_hex(16) for name in procs}
    zids = {name: _zid() for name in procs}
    configs = {}
    for name in procs:
        # the session defaults of transport.session (a configuration file replaces them):
        # peers on the run's own endpoints, no multicast scouting of other runs on the host.
        # No autoconnect to the peers gossip tells of: the run's connect lists already join
        # every pair, one side each, and a gossiped connect racing the planned one for the
        # same pair is refused with an ERROR (a restarted peer is reconnected by the
        # connectors that list its endpoint, which retry until it is back)
        scouting = {"multicast": {"enabled": False}, "gossip": {"autoconnect": {"peer": ["router"]}}}
        config: dict = {"mode": "peer", "scouting": scouting, "transport": {}}
        if access_control:
            procs[name]["zid"] = zids[name]
            config["id"] = zids[name]
            config["transport"]["auth"] = {
                "usrpwd": {"user": name, "password": passwords[name], "dictionary_file": dictionary}
            }
            config["access_control"] = acl(run, name, flows[name], zids)
        if tls is not None:
            config["transport"]["link"] = {"tls": tls}
        configs[name] = config
    return configs, "".join(f"{name}:{pw}\n" for name, pw in passwords.items())


def write_private(path: pathlib.Path, text: str) -> None:
    """``path`` with ``text``, readable by its owner only (mode 0600)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)


def generate(
    run: str, procs: dict, flows: dict, out_dir: pathlib.Path, *, access_control: bool = True, tls_dir=None
) -> dict[str, pathlib.Path]:
    """For a run on one host: the credentials and one zenoh configuration per process
    (:func:`configurations`) in ``out_dir/security`` (mode 0700), every file they name by its
    absolute path; returns the configurations' paths."""
    tls = tls_block(tls_dir) if tls_dir is not None else None
    sec = out_dir / "security"
    sec.mkdir(parents=True, exist_ok=True)
    os.chmod(sec, 0o700)
    credentials = sec / "credentials.txt"
    configs, text = configurations(
        run, procs, flows, str(credentials.resolve()), access_control=access_control, tls=tls
    )
    write_private(credentials, text)
    paths = {}
    for name, config in configs.items():
        paths[name] = sec / f"{name}.json5"
        write_private(paths[name], json.dumps(config, indent=2) + "\n")
    return paths
