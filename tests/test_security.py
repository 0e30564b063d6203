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
        if access_control:
            conf = make_config(["tcp/127.0.0.1:7447"], [], str(path))  # zenoh reads it back as written
            assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
            assert json.loads(conf.get_json("mode")) == "peer"
