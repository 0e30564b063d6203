"""``smdob plan``: a run spread over hosts, each process started by hand on its own.

The run is planned as ``smdob run`` plans one (the same processes, handshake, connect lists
and generated access control: :mod:`smdob.nodes.plan`, :mod:`transport.security`), but every
process listens on its host's address instead of loopback, and what each host needs is
written to a folder of its own, named by its address, to be copied there:

- ``scenario.json``: the scenario, with the command line's overrides;
- ``<process>.json5``: each hosted process's zenoh configuration (its endpoints, user name
  and password, zenoh id, access-control table; with TLS the certificate files), which names
  its files relative to its own folder;
- ``credentials.txt``: the peers' user names and passwords it checks;
- with TLS, ``ca.pem`` and this host's ``node.key`` and ``node.pem`` (from
  ``CERTS/<address>.key`` and ``CERTS/<address>.pem``, a certificate naming the address);
- ``reports/`` and ``state/`` (the snapshots a restarted process resumes from), empty.

``DIR/run.json`` holds the plan, with each process's host, endpoints and command lines (to
start it, and to start it again after a crash), which are run in the host's folder.
"""

from __future__ import annotations

import ipaddress
import json
import os
import pathlib
import re
import shutil

from transport.security import configurations, tls_block, write_private

from ..scenario import Scenario, ScenarioError
from ..wiring import flows, groups_of
from .plan import plan

ADDRESS = re.compile(r"^[A-Za-z0-9.:-]+$")  # an IPv4 or IPv6 address or a DNS name
DEFAULT_PORT = 7447


def parse_hosts(specs: list[str], names: list[str]) -> dict[str, str]:
    """``--host NAME[,NAME...]=ADDRESS`` (repeatable) -> ``{process: address}`` for every one of
    ``names``; a one-line error names what is wrong."""
    hosts: dict[str, str] = {}
    for spec in specs:
        who, sep, address = spec.partition("=")
        if not sep or not who or not ADDRESS.match(address) or set(address) == {"."}:  # "..": a folder outside
            raise ScenarioError(f"--host {spec!r}: expected PROCESS[,PROCESS...]=ADDRESS, e.g. plant=192.0.2.1")
        for name in who.split(","):
            if name not in names:
                raise ScenarioError(f"--host {spec!r}: {name!r} is not a process of this run ({', '.join(names)})")
            if name in hosts:
                raise ScenarioError(f"--host {spec!r}: {name} already runs on {hosts[name]}")
            hosts[name] = address
    missing = [n for n in names if n not in hosts]
    if missing:
        raise ScenarioError(f"--host: no host for {', '.join(missing)} (give --host {missing[0]}=ADDRESS)")
    return hosts


def endpoint(scheme: str, address: str, port: int) -> str:
    """``tcp/192.0.2.1:7447``, ``tls/node-a.example:7447``, ``tcp/[2001:db8::1]:7447``."""
    return f"{scheme}/[{address}]:{port}" if ":" in address else f"{scheme}/{address}:{port}"


def _names_in_certificate(path: pathlib.Path) -> set[str] | None:
    """The DNS names and IP addresses a PEM certificate's subjectAltName gives, or None when
    this Python cannot read certificates (zenoh then checks them at the first connection)."""
    import ssl

    decode = getattr(getattr(ssl, "_ssl", None), "_test_decode_cert", None)
    if decode is None:
        return None
    try:
        cert = decode(str(path))
    except (OSError, ValueError, ssl.SSLError) as exc:
        raise ScenarioError(f"--tls: {path.name}: not a PEM certificate ({exc})") from None
    names = set()
    for kind, value in cert.get("subjectAltName", ()):
        if kind == "DNS":
            names.add(value.lower())
        elif kind == "IP Address":
            names.add(str(ipaddress.ip_address(value.strip())))
    return names


def _host_certificate(certs: pathlib.Path, address: str) -> tuple[pathlib.Path, pathlib.Path]:
    """``CERTS/<address>.key`` and ``.pem``, checked to exist and to name ``address``."""
    key, cert = certs / f"{address}.key", certs / f"{address}.pem"
    missing = [p.name for p in (certs / "ca.pem", key, cert) if not p.is_file()]
    if missing:
        raise ScenarioError(f"--tls {certs}: missing {', '.join(missing)} (README: a run spread over hosts)")
    names = _names_in_certificate(cert)
    try:
        wanted = str(ipaddress.ip_address(address))
    except ValueError:
        wanted = address.lower()
    if names is not None and wanted not in names:
        raise ScenarioError(
            f"--tls {certs}: {cert.name} does not name {address} (its subjectAltName: "
            f"{', '.join(sorted(names)) or 'none'}); processes connecting to {address} would refuse it"
        )
    return key, cert


def spread(
    sc: Scenario,
    run: str,
    host_specs: list[str],
    out_dir: pathlib.Path,
    *,
    port: int = DEFAULT_PORT,
    access_control: bool = True,
    certs=None,
    ready_timeout: float = 60.0,
) -> dict:
    """Plan ``sc`` as run ``run`` over the hosts ``host_specs`` give, write ``out_dir/run.json``
    and one folder per host; returns the plan."""
    if not 1 <= port <= 65535:
        raise ScenarioError(f"--port {port}: expected a TCP port, 1 to 65535")
    certs = None if certs is None else pathlib.Path(certs)
    names = ["plant", *(f"controller-{i + 1}" for i in range(sc.n)), "recorder"]  # plan()'s, in its order
    hosts = parse_hosts(host_specs, names)
    scheme = "tls" if certs is not None else "tcp"
    listen, used = {}, {}
    for name in names:  # each host's processes on consecutive ports, in plan order
        at = used[hosts[name]] = used.get(hosts[name], port - 1) + 1
        if at > 65535:
            raise ScenarioError(f"--port {port}: {hosts[name]}'s processes run past port 65535")
        listen[name] = endpoint(scheme, hosts[name], at)
    info = plan(sc, run, groups_of(sc.n, 1), False, tls=certs is not None, listen=listen)
    procs = info["processes"]
    for name, spec in procs.items():
        spec["host"] = hosts[name]
    tls = tls_block() if certs is not None else None
    configs, credentials = configurations(
        run, procs, flows(sc.graph, sc.estimated, run, procs), "credentials.txt", access_control=access_control, tls=tls
    )
    info.update(access_control=access_control, tls=certs is not None, zenoh_config=None)
    addresses = list(dict.fromkeys(hosts.values()))
    tls_files = {a: _host_certificate(certs, a) for a in addresses} if certs is not None else {}  # all, before writing
    info["hosts"] = {}
    for address in addresses:
        folder = out_dir / address
        here = [n for n in procs if hosts[n] == address]
        info["hosts"][address] = {"folder": address, "processes": here}
        for sub in ("reports", "state"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        (folder / "scenario.json").write_text(json.dumps(sc.raw, indent=2) + "\n", encoding="utf-8")
        if access_control:
            write_private(folder / "credentials.txt", credentials)
        if certs is not None:
            key, cert = tls_files[address]
            shutil.copyfile(certs / "ca.pem", folder / "ca.pem")
            shutil.copyfile(cert, folder / "node.pem")
            write_private(folder / "node.key", key.read_text(encoding="utf-8"))
        for name in here:
            config = dict(configs[name])
            config["listen"] = {"endpoints": procs[name]["listen"]}
            config["connect"] = {"endpoints": procs[name]["connect"]}
            write_private(folder / f"{name}.json5", json.dumps(config, indent=2) + "\n")
    later = {name: [ep for other in list(procs)[at + 1 :] for ep in procs[other]["listen"]] for at, name in
             enumerate(procs)}  # fmt: skip
    for name, spec in procs.items():
        spec["command"] = command(name, spec, run, ready_timeout)
        spec["restart"] = [*spec["command"], *restart_arguments(name, spec, later[name])]
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / "run.json.tmp"
    tmp.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, out_dir / "run.json")
    return info


def command(name: str, spec: dict, run: str, ready_timeout: float) -> list[str]:
    """The command that starts process ``name``, run in its host's folder."""
    argv = ["smdob", spec["role"], "scenario.json", "--run", run, "--zenoh-config", f"{name}.json5"]
    argv += ["--expect", ",".join(spec["expect"]), "--ready-timeout", f"{ready_timeout:g}"]
    argv += ["--report", f"reports/{name}.json"]
    if spec["role"] == "controller":
        argv += ["--agent", ",".join(map(str, spec["agents"])), "--snapshot", f"state/{name}-snapshot.bin"]
    elif spec["role"] == "plant":
        argv += ["--snapshot", "state/plant-snapshot.bin", "--started", "state/plant-started.json"]
    else:
        argv += ["--output", "recording.msgpack"]
    return argv


def restart_arguments(name: str, spec: dict, later: list[str]) -> list[str]:
    """What a restart adds to the command: the snapshot to resume from (not the recorder's: it
    appends to its recording), and a connection to each process listed after it, whose own
    connectors would find it only at their next retry (up to a second apart)."""
    extra = [] if spec["role"] == "recorder" else ["--resume", f"state/{name}-snapshot.bin"]
    return extra + [arg for ep in later for arg in ("--connect", ep)]


def describe(info: dict, out_dir: pathlib.Path) -> str:
    """What to copy where and what to run there, for the terminal."""
    lines = [f"run {info['run']}: copy each folder of {out_dir}/ to its host, and there, in that folder, run:"]
    for address, host in info["hosts"].items():
        lines.append(f"  {address} ({out_dir / host['folder']}/):")
        for name in host["processes"]:
            spec = info["processes"][name]
            lines.append(f"    {' '.join(spec['command'])}    # {name}, listens on {spec['listen'][0]}")
    lines.append("each listens on the port shown; the processes listed after it connect there. To restart one: "
                 f"{out_dir}/run.json, processes.<name>.restart")  # fmt: skip
    return "\n".join(lines)
