"""`radiant cluster commands`: one `ray start` line per machine, each offering its role's resource;
an address, port or CPU count no `ray start` would take is refused, not printed."""

from __future__ import annotations

import json

import pytest

from radiant.cli import main
from radiant.plan import load_system
from radiant.plan.system import resolve_system_path
from radiant.runtime.cluster import resource_name, start_commands


def test_every_role_gets_a_line_offering_its_resource() -> None:
    system = load_system(resolve_system_path("system2"))
    lines = start_commands(system, "10.0.0.5", 6380, device_cpus=2)
    devices = [d for e in system.edges for d in e.devices]
    assert len(lines) == 1 + len(system.edges) + len(devices)
    head = lines[0][1]
    assert "--head" in head and "--node-ip-address=10.0.0.5" in head and "--port=6380" in head
    assert resource_name("cloud", "cloud") in head
    for e in system.edges:
        assert any(resource_name("edge", e.name) in c and "--address=10.0.0.5:6380" in c for _, c in lines)
    for d in devices:
        line = next(c for m, c in lines if m.startswith(f"device {d.name} "))
        assert resource_name("device", d.name) in line and "--num-cpus=2" in line
    assert start_commands(system, "head.example.org")[0][1].count("head.example.org") == 1
    six = start_commands(system, "::1")  # IPv6 too, in brackets where a port follows it
    assert "--node-ip-address=::1 " in six[0][1] and all("--address=[::1]:6379 " in c for _, c in six[1:])


@pytest.mark.parametrize(("options", "message"), [
    (["--head-ip", "999.1.1.1"], "not an IP address or host name"),
    (["--head-ip", "not a host"], "not an IP address or host name"),
    (["--head-ip", "10.0.0.1", "--port", "99999"], "a port is 1..65535"),
    (["--head-ip", "10.0.0.1", "--port", "0"], "a port is 1..65535"),
    (["--device-cpus", "0"], "at least one CPU"),
    (["--device-cpus", "-2"], "at least one CPU"),
])
def test_what_ray_start_would_refuse_is_refused_here(options: list[str], message: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cluster", "commands", "--system", "system1", *options]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "ray start" not in captured.out


def test_the_placeholder_prints_and_json_is_machine_readable(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cluster", "commands", "--system", "system1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["machine"] == "cloud (head)" and "HEAD_IP" in rows[0]["command"]


def _node(nid: str, cpus: float, *resources: str, alive: bool = True) -> dict:
    return {"NodeID": nid, "Alive": alive, "Resources": {"CPU": cpus, **{r: 1.0 for r in resources}}}


def test_a_device_node_with_fewer_cpus_than_its_threads_is_named() -> None:
    """A device actor reserves its training threads' CPUs: on a node with fewer it waited forever,
    and `cluster check` said every role had a node."""
    from radiant.runtime.cluster import placements, too_few_cpus

    system = load_system(resolve_system_path("system1"))
    devices = [d.name for e in system.edges for d in e.devices]
    nodes = [_node("head", 4, resource_name("cloud", "cloud"), *(resource_name("edge", e.name) for e in system.edges))]
    nodes += [_node(f"n-{d}", 1, resource_name("device", d)) for d in devices]
    found = placements(system, nodes)
    assert too_few_cpus(found, nodes, {d: 1 for d in devices}) == []
    short = too_few_cpus(found, nodes, {d: 2 for d in devices})
    assert len(short) == len(devices) and short[0] == f"{devices[0]} needs 2, its node offers 1"


def test_a_role_whose_node_left_is_said_once_and_its_return_too() -> None:
    from radiant.runtime.cluster import NodeWatch

    system = load_system(resolve_system_path("system1"))
    device = system.edges[0].devices[0].name
    there = [_node("n1", 1, resource_name("device", device))]
    gone = [_node("n1", 1, resource_name("device", device), alive=False)]
    watch = NodeWatch(system)
    assert watch.check(there, {device}) == []
    (line,) = watch.check(gone, {device})
    assert line.startswith(f"{device}: no node of the cluster offers radiant:device:{device} now")
    assert watch.check(gone, {device}) == []  # said once
    assert watch.check(gone, set()) == []  # a role with no unfinished call needs no node
    assert watch.check(there, {device}) == [f"{device}: a node offering radiant:device:{device} joined; the run goes on"]


def test_the_run_line_names_the_system_file_as_the_head_reads_it(tmp_path, monkeypatch,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """A relative system path is printed resolved (the line is pasted on the head, in another folder);
    a shipped system's name as given."""
    (tmp_path / "sys.yaml").write_text(resolve_system_path("system1").read_text())
    monkeypatch.chdir(tmp_path)
    assert main(["cluster", "commands", "--system", "sys.yaml", "--head-ip", "10.0.0.1"]) == 0
    assert f"radiant run --scene SCENE --system {tmp_path / 'sys.yaml'} --out RUNDIR" in capsys.readouterr().out
    assert main(["cluster", "commands", "--system", "system1", "--head-ip", "10.0.0.1"]) == 0
    assert "radiant run --scene SCENE --system system1 --out RUNDIR" in capsys.readouterr().out
