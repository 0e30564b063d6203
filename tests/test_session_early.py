"""A process opens its zenoh session while it imports (``transport.session.open_early``):
the session it then asks for is that one, a different one asked for closes it first, and a
failure is met again, and reported, where the session is asked for.  Real zenoh sessions."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading

import pytest

from smdob.cli import early
from transport import session as sessions
from transport.session import free_port, open_early, open_session


@pytest.fixture(autouse=True)
def _nothing_left_open():
    yield
    sessions._claim(None)  # a test that failed midway leaves no early session behind


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def _port_free(endpoint: str) -> bool:
    port = int(endpoint.rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.mark.parametrize("config", [False, True])
def test_the_session_asked_for_is_the_early_one(monkeypatch, tmp_path, config):
    """With a configuration file too: given as a path early and as the parser's string later,
    it is the same session."""
    opened = []
    real_open = sessions.zenoh.open

    def counting_open(conf):
        opened.append(threading.current_thread().name)
        return real_open(conf)

    monkeypatch.setattr(sessions.zenoh, "open", counting_open)
    ep = _endpoint()
    path = None
    if config:
        path = tmp_path / "zenoh.json5"
        path.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } } }')
    open_early([ep], [], path)
    s = open_session([ep], [], str(path) if path else None)
    try:
        assert opened == ["zenoh-open"]  # opened once, in the early thread, not again here
        assert not _port_free(ep)  # and it listens where it was told to
        s.declare_publisher("smdob/test/early").put(b"x")
    finally:
        s.close()
    assert sessions._pending is None


def test_another_session_asked_for_closes_the_early_one_first():
    ep, other = _endpoint(), _endpoint()
    open_early([ep], [other])  # read from arguments that the parser then read otherwise
    s = open_session([ep])  # the same port: the early session must be closed before
    try:
        s.declare_publisher("smdob/test/early").put(b"x")
        assert not _port_free(ep)
    finally:
        s.close()
    assert _port_free(ep)


def test_an_early_failure_is_reported_where_the_session_is_asked_for(tmp_path, monkeypatch):
    tried = []
    real_make_config = sessions.make_config

    def counting_make_config(*args):
        tried.append(threading.current_thread().name)
        return real_make_config(*args)

    monkeypatch.setattr(sessions, "make_config", counting_make_config)
    bad = tmp_path / "broken.json5"
    bad.write_text("{ not json5 ")
    open_early([], [], bad)
    with pytest.raises(ValueError, match="broken.json5"):
        open_session([], [], str(bad))
    assert tried == ["zenoh-open", "MainThread"]  # tried early, then again where it is asked for


def test_a_process_role_opens_early_from_its_arguments(monkeypatch):
    import zenoh

    import transport.session

    asked = []
    monkeypatch.setattr(transport.session, "open_early", lambda *a: asked.append(a))
    monkeypatch.setattr(zenoh, "init_log_from_env_or", lambda _filter: None)  # not this worker's logging
    early.start_session(["controller", "s.json", "--listen", "tcp/a:1", "--connect", "tcp/b:2", "--run", "r",
                         "--connect", "tcp/c:3", "--zenoh-config", "z.json5"])  # fmt: skip
    early.start_session(["recorder", "s.json"])
    early.start_session(["sim", "s.json", "--listen", "tcp/a:1"])  # not a process: nothing
    early.start_session([])
    assert asked == [(["tcp/a:1"], ["tcp/b:2", "tcp/c:3"], "z.json5"), ([], [], None)]


def test_the_command_line_package_imports_nothing_heavy_until_used():
    """What lets ``python -m smdob.cli`` start the session before numpy is imported: the
    package and its early module import neither numpy nor (for a command that is not a
    process) zenoh; a name of the command line imports it on first use, and a name it
    does not lend is refused without importing anything."""
    code = (
        "import sys, smdob.cli, smdob.cli.early\n"
        "smdob.cli.early.start_session(['sim', 'x.toml'])\n"
        "assert not {'numpy', 'zenoh', 'smdob.cli.entry'} & set(sys.modules), sys.modules.keys()\n"
        "try:\n smdob.cli.no_such_name\nexcept AttributeError as e:\n print(e)\n"
        "assert 'numpy' not in sys.modules\n"
        "from smdob.cli import demo_rate, main\n"
        "assert 'numpy' in sys.modules and callable(demo_rate) and 'demo_rate' in dir(smdob.cli)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "module 'smdob.cli' has no attribute 'no_such_name'"
