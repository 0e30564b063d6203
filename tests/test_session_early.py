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


def test_the_session_asked_for_is_the_early_one(monkeypatch):
    opened = []
    real_open = sessions.zenoh.open

    def counting_open(conf):
        opened.append(threading.current_thread().name)
        return real_open(conf)

    monkeypatch.setattr(sessions.zenoh, "open", counting_open)
    ep = _endpoint()
    open_early([ep])
    s = open_session([ep])
    try:
        assert opened == ["zenoh-open"]  # opened once, in the early thread, not again here
        assert not _port_free(ep)  # and it listens where it was told to
        s.declare_publisher("smdob/test/early").put(b"x")
    finally:
        s.close()
    assert sessions._early == {}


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


def test_an_early_failure_is_reported_where_the_session_is_asked_for(tmp_path):
    bad = tmp_path / "broken.json5"
    bad.write_text("{ not json5 ")
    open_early([], [], str(bad))
    with pytest.raises(ValueError, match="broken.json5"):
        open_session([], [], str(bad))


def test_a_process_role_opens_early_from_its_arguments(monkeypatch):
    asked = []
    monkeypatch.setattr(early, "open_early", lambda *a: asked.append(a))
    early.start_session(["controller", "s.json", "--listen", "tcp/a:1", "--connect", "tcp/b:2", "--run", "r",
                         "--connect", "tcp/c:3", "--zenoh-config", "z.json5"])  # fmt: skip
    early.start_session(["recorder", "s.json"])
    early.start_session(["sim", "s.json", "--listen", "tcp/a:1"])  # not a process: nothing
    early.start_session([])
    assert asked == [(["tcp/a:1"], ["tcp/b:2", "tcp/c:3"], "z.json5"), ([], [], None)]


def test_the_command_line_package_imports_nothing_heavy_until_used():
    """What lets ``python -m smdob.cli`` start the session before numpy is imported."""
    code = (
        "import sys, smdob.cli; assert 'numpy' not in sys.modules and 'smdob.cli.entry' not in sys.modules; "
        "from smdob.cli import demo_rate, main; assert 'numpy' in sys.modules; "
        "import smdob.cli as c\ntry:\n c.no_such_name\nexcept AttributeError as e:\n print(e)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "module 'smdob.cli' has no attribute 'no_such_name'"
