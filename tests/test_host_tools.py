"""tests/hosts.py: what a test that needs host tools does without them, and the namespaces'
clean-up (the runs over them: tests/test_hosts.py)."""

from __future__ import annotations

import subprocess

import pytest
from hosts import PREFIX, REQUIRE_HOST_TOOLS, Hosts, _namespaces, need, remove_orphans


def test_a_missing_tool_skips_unless_host_tools_are_required(monkeypatch):
    monkeypatch.delenv(REQUIRE_HOST_TOOLS, raising=False)
    with pytest.raises(pytest.skip.Exception, match="no such tool"):
        need("no such tool")
    monkeypatch.setenv(REQUIRE_HOST_TOOLS, "1")
    with pytest.raises(pytest.fail.Exception, match="no such tool .*fail instead of skipping"):
        need("no such tool")


def test_the_namespaces_are_removed_when_the_test_fails_and_reach_only_one_another():
    with pytest.raises(RuntimeError, match="the test fails here"):
        with Hosts(["a", "b"]) as hosts:
            made = list(hosts.made)
            assert set(made) <= set(_namespaces()) and len(made) == 3  # the bridge's and two hosts'
            routes = hosts.run("a", ["ip", "-4", "route"])
            assert routes.split() == ["10.75.35.0/24", "dev", "eth0", "proto", "kernel", "scope", "link", "src",
                                      hosts.address["a"]], routes  # fmt: skip
            started = hosts.start("b", ["sleep", "60"], cwd=".", log="/dev/null")
            raise RuntimeError("the test fails here")
    assert not set(made) & set(_namespaces())
    assert started.poll() is not None  # what ran there was stopped


def test_a_dead_tests_namespaces_are_removed_by_the_next():
    dead = subprocess.Popen(["true"])
    dead.wait()
    with Hosts(["a"]) as hosts:  # root and ip, or the test skips (fails under CI)
        mine = list(hosts.made)
        orphan = f"{PREFIX}{dead.pid}-0000-a"
        subprocess.run(["ip", "netns", "add", orphan], check=True)
        remove_orphans()
        assert orphan not in _namespaces() and set(mine) <= set(_namespaces())  # a live test's stay
