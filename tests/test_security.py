"""The generated zenoh configurations keep the session defaults a configuration file would
otherwise replace: peer mode and no multicast scouting (a run must not discover another)."""

from __future__ import annotations

import json
import pathlib

import pytest

from smdob.nodes.plan import plan
from smdob.scenario import load
from smdob.wiring import flows
from transport.session import make_config

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


@pytest.mark.parametrize("access_control", [True, False])
def test_generated_configurations_are_peers_without_multicast_scouting(tmp_path, access_control):
    from transport.security import generate

    sc = load(PAPER)
    info = plan(sc, "t", [[0], [1], [2], [3]], lockstep=False)
    tls = None
    if not access_control:  # TLS alone: the files must exist, their content is not read here
        tls = tmp_path / "tls"
        tls.mkdir()
        for f in ("ca.pem", "node.key", "node.pem"):
            (tls / f).write_text("x")
    paths = generate("t", info["processes"], flows(sc.graph, sc.estimated, "t", info["processes"]), tmp_path,
                     access_control=access_control, tls_dir=tls)  # fmt: skip
    assert sorted(paths) == sorted(info["processes"])
    for path in paths.values():
        cfg = json.loads(path.read_text())
        assert cfg["mode"] == "peer" and cfg["scouting"]["multicast"]["enabled"] is False
        assert cfg["scouting"]["gossip"]["autoconnect"] == {"peer": ["router"]}  # the plan joins every pair
        if access_control:
            conf = make_config(["tcp/127.0.0.1:7447"], [], str(path))  # zenoh reads it back as written
            assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
            assert json.loads(conf.get_json("mode")) == "peer"
            assert json.loads(conf.get_json("scouting/gossip/autoconnect"))["peer"] == ["router"]


def test_open_waits_at_most_the_short_scouting_delay_unless_a_configuration_says(tmp_path):
    """A peer gossiped about but gone (a killed controller) held ``zenoh.open`` for zenoh's
    whole 500 ms scouting delay; the project's sessions wait 50 ms, and a configuration
    file that sets its own delay keeps it."""
    from transport.session import OPEN_DELAY_MS

    assert json.loads(make_config(["tcp/127.0.0.1:7447"], []).get_json("scouting/delay")) == OPEN_DELAY_MS == 10
    own = tmp_path / "zenoh.json5"
    own.write_text('{ mode: "peer", scouting: { delay: 300, multicast: { enabled: false } } }')
    assert json.loads(make_config([], [], str(own)).get_json("scouting/delay")) == 300
    plain = tmp_path / "plain.json5"
    plain.write_text('{ mode: "peer" }')
    assert json.loads(make_config([], [], str(plain)).get_json("scouting/delay")) == OPEN_DELAY_MS


def test_a_configuration_finds_its_files_beside_it_from_any_working_directory(tmp_path, monkeypatch):
    """A host's folder (smdob plan) names its dictionary and certificates by bare names: they
    are read from the configuration's own folder, whatever the working directory; absolute
    names stay as written."""
    host = tmp_path / "host"
    host.mkdir()
    (host / "zenoh.json5").write_text(json.dumps({
        "mode": "peer",
        "transport": {
            "auth": {"usrpwd": {"user": "a", "password": "b", "dictionary_file": "credentials.txt"}},
            "link": {"tls": {"root_ca_certificate": "/elsewhere/ca.pem", "listen_certificate": "certs/node.pem"}},
        },
    }))  # fmt: skip
    monkeypatch.chdir(tmp_path)
    conf = make_config([], [], "host/zenoh.json5")
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == str(host / "credentials.txt")
    assert json.loads(conf.get_json("transport/link/tls/listen_certificate")) == str(host / "certs" / "node.pem")
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == "/elsewhere/ca.pem"
