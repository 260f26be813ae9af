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
