"""Separate hosts for the tests, made of Linux network namespaces, and the host tools they need.

:class:`Hosts` gives each host a network namespace of its own with one address, joined by
veth pairs to a bridge that lives in a namespace of its own too: the hosts reach one another
and nothing else, and nothing is added to the machine's own network.  Every namespace is
named ``smdobt-<pid>-...`` after the process that made it, and all of them are removed when
the test ends, passed or failed; the namespaces a killed test left behind (its pid gone) are
removed by the next one.

A test that needs a tool this host lacks (root, ``ip``, ``openssl``) skips, saying which,
unless ``SMDOB_REQUIRE_HOST_TOOLS=1`` (CI sets it in ``.ci/run``): tests that need host tools
then fail instead of skipping, so that a machine without them cannot pass unseen.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess

import pytest

REQUIRE_HOST_TOOLS = "SMDOB_REQUIRE_HOST_TOOLS"
PREFIX = "smdobt-"
SUBNET = "10.75.35"  # inside the namespaces only: it cannot meet any address of the machine's


def need(reason: str) -> None:
    """This test cannot run here, for ``reason``: skip, or fail where host tools are required."""
    if os.environ.get(REQUIRE_HOST_TOOLS) == "1":
        pytest.fail(f"{reason} ({REQUIRE_HOST_TOOLS}=1: tests that need host tools fail instead of skipping)")
    pytest.skip(reason)


def need_tool(name: str, why: str) -> str:
    path = shutil.which(name)
    if path is None:
        need(f"{name} is not installed: {why}")
    return path


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _namespaces() -> list[str]:
    out = _ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def remove_orphans() -> list[str]:
    """The namespaces of test processes that are gone, removed; returns their names."""
    gone = []
    for ns in _namespaces():
        if not ns.startswith(PREFIX):
            continue
        pid = ns[len(PREFIX) :].split("-", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            _ip("netns", "del", ns, check=False)
            gone.append(ns)
    return gone


class Hosts:
    """``Hosts(["plant", "ctl-a", ...])``: one namespace per host, each with the address
    ``address[host]`` on its ``eth0``; ``argv(host, cmd)`` runs ``cmd`` there."""

    def __init__(self, names: list[str]):
        if os.geteuid() != 0:
            need("network namespaces need root")
        need_tool("ip", "network namespaces need iproute2")
        remove_orphans()
        self.tag = f"{PREFIX}{os.getpid()}-{os.urandom(2).hex()}"
        self.switch = f"{self.tag}-sw"
        self.namespace = {name: f"{self.tag}-{name}" for name in names}
        self.address = {name: f"{SUBNET}.{at + 1}" for at, name in enumerate(names)}
        self.made: list[str] = []
        self.procs: list[subprocess.Popen] = []
        try:
            self._make()
        except Exception as exc:
            self.close()
            if isinstance(exc, RuntimeError) and "Operation not permitted" in str(exc):
                need(f"this host does not allow network namespaces here ({exc})")
            raise

    def _make(self) -> None:
        self._add(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for at, (name, ns) in enumerate(self.namespace.items()):
            self._add(ns)
            port = f"p{at}"
            _ip("-n", self.switch, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{self.address[name]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def _add(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.made.append(ns)

    def argv(self, host: str, cmd: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.namespace[host], *cmd]

    def start(self, host: str, cmd: list[str], cwd: pathlib.Path, log: pathlib.Path) -> subprocess.Popen:
        """``cmd`` in ``host``'s namespace, in ``cwd``, its output to ``log``; stopped by :meth:`close`."""
        with open(log, "ab") as out:  # ip netns exec execs the command: the pid is the process's
            p = subprocess.Popen(self.argv(host, cmd), cwd=cwd, stdout=out, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL)  # fmt: skip
        self.procs.append(p)
        return p

    def run(self, host: str, cmd: list[str]) -> str:
        return subprocess.run(self.argv(host, cmd), capture_output=True, text=True, timeout=30, check=True).stdout

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                pass
        for ns in reversed(self.made):
            _ip("netns", "del", ns, check=False)
        self.made.clear()

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def certificates(d: pathlib.Path, names: dict[str, list[str]]) -> pathlib.Path:
    """A throwaway CA (``d/ca.pem``) and for each ``stem`` of ``names`` a key and a certificate
    (``d/<stem>.key``, ``d/<stem>.pem``) whose subjectAltName lists ``names[stem]``
    (``DNS:localhost``, ``IP:10.75.35.1``), for both server and client use, made with openssl
    as the README shows."""
    need_tool("openssl", "cannot make test certificates")
    d.mkdir(parents=True, exist_ok=True)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    steps = [["req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=smdob test CA"]]
    for stem, alt in names.items():
        (d / f"{stem}.cnf").write_text(f"subjectAltName={','.join(alt)}\nextendedKeyUsage=serverAuth,clientAuth\n")
        steps += [
            ["req", *ec, "-keyout", f"{stem}.key", "-out", f"{stem}.csr", "-subj", f"/CN={alt[0].split(':', 1)[1]}"],
            ["x509", "-req", "-in", f"{stem}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", f"{stem}.pem", "-days", "2", "-extfile", f"{stem}.cnf"],
        ]  # fmt: skip
    for step in steps:
        subprocess.run(["openssl", *step], cwd=d, check=True, capture_output=True)
    return d
