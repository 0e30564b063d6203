"""``smdob plan``: a run spread over hosts, in files (the run itself: tests/test_hosts.py)."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

from hosts import certificates

from smdob.cli.entry import main

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
ADDRESS = {"plant": "192.0.2.1", "ctl-a": "192.0.2.2", "ctl-b": "192.0.2.3", "rec": "192.0.2.4"}
LAYOUT = {"plant": ["plant"], "ctl-a": ["controller-1", "controller-2"], "ctl-b": ["controller-3", "controller-4"],
          "rec": ["recorder"]}  # fmt: skip
WHERE = [a for host, names in LAYOUT.items() for a in ("--host", f"{','.join(names)}={ADDRESS[host]}")]


def test_a_plan_puts_each_process_on_its_host_with_its_files_only_there(tmp_path):
    assert main(["plan", str(PAPER), "--out", str(tmp_path), *WHERE, "--run", "demo"]) == 0
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["run"] == "demo" and info["access_control"] and not info["tls"]
    names = [n for ns in LAYOUT.values() for n in ns]
    assert list(info["processes"]) == ["plant", *names[1:5], "recorder"]
    for host, names in LAYOUT.items():
        address = ADDRESS[host]
        assert info["hosts"][address]["processes"] == names
        files = {p.name for p in (tmp_path / address).iterdir()}
        assert files == {"scenario.json", "credentials.txt", "reports", "state", *(f"{n}.json5" for n in names)}
        for at, name in enumerate(names):
            spec = info["processes"][name]
            assert spec["host"] == address and spec["listen"] == [f"tcp/{address}:{7447 + at}"]
            config = json.loads((tmp_path / address / f"{name}.json5").read_text())
            assert config["listen"]["endpoints"] == spec["listen"]
            assert config["connect"]["endpoints"] == spec["connect"]
            assert config["transport"]["auth"]["usrpwd"] == {
                "user": name, "password": config["transport"]["auth"]["usrpwd"]["password"],
                "dictionary_file": "credentials.txt",
            }  # fmt: skip
            assert config["id"] == spec["zid"] and config["access_control"]["default_permission"] == "deny"
            assert spec["command"][:2] == ["smdob", spec["role"]] and f"{name}.json5" in spec["command"]
    # one side of each pair connects: each to every process listed before it
    listed = list(info["processes"].values())
    for at, spec in enumerate(listed):
        assert spec["connect"] == [p["listen"][0] for p in listed[:at]]
        assert spec["restart"][: len(spec["command"])] == spec["command"]
        later = [a for p in listed[at + 1 :] for a in ("--connect", p["listen"][0])]
        assert spec["restart"][len(spec["command"]) :][-len(later) or None :] == later
    # nothing of this machine in the files: no loopback, no path of the folder they were written in
    text = "".join(p.read_text() for p in tmp_path.glob("*/*.json5")) + json.dumps(info["processes"])
    assert "127.0.0.1" not in text and "localhost" not in text and str(tmp_path) not in text


def _plan(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "smdob.cli", "plan", str(PAPER), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def test_a_bad_host_list_is_one_line(tmp_path):
    out = ["--out", str(tmp_path)]
    for args, said in (
        (["--host", "plant=192.0.2.1"], "no host for controller-1"),
        ([*WHERE, "--host", "monitor=192.0.2.9"], "'monitor' is not a process of this run"),
        ([*WHERE, "--host", "plant=192.0.2.9"], "plant already runs on 192.0.2.1"),
        (["--host", "plant"], "expected PROCESS[,PROCESS...]=ADDRESS"),
        (["--host", "plant=.."], "expected PROCESS[,PROCESS...]=ADDRESS"),  # a host folder outside --out
        ([*WHERE, "--port", "70000"], "--port 70000"),
        ([*WHERE, "--run", "a b"], "--run: run id 'a b'"),
    ):
        r = _plan(*out, *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and said in r.stderr, (args, r.stderr)


def test_tls_gives_each_host_its_own_certificate_and_refuses_one_that_names_another(tmp_path):
    certs = certificates(tmp_path / "certs", {a: [f"IP:{a}"] for a in ADDRESS.values()})
    assert _plan("--out", str(tmp_path / "ok"), *WHERE, "--tls", str(certs)).returncode == 0
    info = json.loads((tmp_path / "ok" / "run.json").read_text())
    assert all(p["listen"][0].startswith(f"tls/{p['host']}:") for p in info["processes"].values())
    for address in ADDRESS.values():
        host = tmp_path / "ok" / address
        assert (host / "node.pem").read_bytes() == (certs / f"{address}.pem").read_bytes()
        assert (host / "node.key").stat().st_mode & 0o077 == 0
        config = json.loads(next(host.glob("*.json5")).read_text())
        assert config["transport"]["link"]["tls"]["listen_certificate"] == "node.pem"
    wrong = ADDRESS["ctl-a"]
    (certs / f"{wrong}.pem").write_bytes((certs / f"{ADDRESS['plant']}.pem").read_bytes())
    r = _plan("--out", str(tmp_path / "bad"), *WHERE, "--tls", str(certs))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"{wrong}.pem does not name {wrong} (its subjectAltName: {ADDRESS['plant']})" in r.stderr
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())  # no half-written plan
    (certs / f"{wrong}.key").unlink()
    r = _plan("--out", str(tmp_path / "bad"), *WHERE, "--tls", str(certs))
    assert r.returncode == 2 and f"missing {wrong}.key" in r.stderr, r.stderr


def test_tls_alone_writes_no_credentials(tmp_path):
    certs = certificates(tmp_path / "certs", {a: [f"IP:{a}"] for a in ADDRESS.values()})
    r = _plan("--out", str(tmp_path / "p"), *WHERE, "--tls", str(certs), "--access-control", "off")
    assert r.returncode == 0, r.stderr
    for address in ADDRESS.values():
        host = tmp_path / "p" / address
        assert not (host / "credentials.txt").exists()
        for config in host.glob("*.json5"):
            cfg = json.loads(config.read_text())
            assert "auth" not in cfg["transport"] and "access_control" not in cfg and "id" not in cfg
            assert cfg["transport"]["link"]["tls"]["root_ca_certificate"] == "ca.pem"
    # what to copy where and what to run there is printed
    assert f"{tmp_path / 'p' / ADDRESS['ctl-b']}/" in r.stdout
    assert "# controller-4, listens on tls/192.0.2.3:7448" in r.stdout
