"""The Ray runner: every device, edge and the cloud as a Ray actor on the node that offers its resource.

:class:`~radiant.runtime.role_actor.RoleActor` is a thin shell over the plain role of
``runtime.roles`` (no role logic lives in either module). Placement is by custom resources, one
unit each, named exactly ``radiant:cloud``, ``radiant:edge:<edge name>`` and
``radiant:device:<device name>`` (the names of the system file). A call returns a Ray object reference; references are passed to further calls
directly, so Ray starts each call when its inputs exist and moves models between nodes as Ray
objects. The driver records every cross-tier message in the one transport when it arrives.

Failures: a device or edge actor whose process dies is restarted by Ray (``retries`` times) and
its call retried; the restarted role picks up from its run folder (a device from its last
checkpoint, an edge from the device models it had received).

Security: a local instance binds to 127.0.0.1 only; Ray's token authentication is on by default
in this Ray version (see docs/cluster.md).
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import numpy as np

from radiant.errors import RunFailure
from radiant.plan.system import System
from radiant.runtime.cluster import (
    NodeWatch,
    Placement,
    fusion_leases,
    placements,
    probe_head,
    resource_name,
    system_roles,
    too_few_cpus,
)
from radiant.runtime.config import RunConfig
from radiant.runtime.messages import Message, RegionAssignment, RegionPlan
from radiant.runtime.pipeline import Log
from radiant.runtime.role_actor import RoleActor, wire_in, wire_out
from radiant.runtime.roles import Initializer
from radiant.runtime.runner import Handle, RoleSetup
from radiant.runtime.settings import role_threads
from radiant.runtime.transport import Sent, Transport

LOOPBACK = "127.0.0.1"
# A local Ray instance must listen on loopback only. ray.init() resolves a node IP of 127.0.0.1 to
# the machine's outward address unless Ray treats the host as a local-only (OSX/Windows-style)
# one; this is the switch, read when ray is first imported (workers inherit it).
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"



@contextmanager
def kept_sigterm_handler() -> Iterator[None]:
    """Keep the Python SIGTERM handler across ``ray.init``: Ray's driver installs a handler that exits
    with status 15 and then a native failure-signal handler that turns SIGTERM into a stack dump and
    an exit with no clean-up, where the ``radiant`` command's handler
    (``radiant.cli.terminate_as_interrupt``) ends it as Ctrl-C does."""
    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main else None
    try:
        yield
    except SystemExit as exc:
        # ray.init's own first step is a Python handler that exits with the signal's number: a
        # SIGTERM while it starts goes to the handler it was meant for
        if exc.code == signal.SIGTERM and callable(previous):
            previous(signal.SIGTERM, None)
        raise
    finally:
        if callable(previous):
            signal.signal(signal.SIGTERM, previous)


NODE_CHECK_S = 20.0
"""How often a cluster run checks that every role with unfinished work still has a node."""


class PlacementError(ValueError):
    """Roles that no node of the cluster can host (a ValueError: the command says it in one line)."""


class RayRunner:
    """Roles as Ray actors; handles are object references (see module docstring)."""

    def __init__(self, config: RunConfig, log: Log, initializer: Initializer | None = None) -> None:
        self.cfg = config
        self.log = log
        self.initializer = initializer
        self.actors: dict[str, Any] = {}
        self._tiers: dict[str, str] = {}
        self._pending: list[tuple[str, str, Any]] = []
        self._delivered: dict[tuple[str, str], Message] = {}
        self._started_ray = False
        self._nodes: dict[str, str] = {}
        self._watchers: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._cancelled = False
        # object reference (its id: holding the reference would keep its object in Ray's store) ->
        # the role whose call it is, to name it in its errors
        self._role_of: dict[str, str] = {}
        # calls not known to be finished (id -> reference), cancelled before an interruption kills
        # the actors; finished ones are dropped at the next call, so their objects are not held
        self._in_flight: dict[str, Any] = {}
        self._in_flight_lock = threading.Lock()
        self._leases: dict[str, int] = {}  # edge -> the CPUs it holds while it fuses (cluster.fusion_leases)

    # ------------------------------------------------------------------ start
    def _init_ray(self, system: System) -> None:
        import ray

        if ray.is_initialized():
            return
        if self.cfg.address:
            probe_head(self.cfg.address)
            with kept_sigterm_handler():
                ray.init(address=self.cfg.address, include_dashboard=False, log_to_driver=False)
            return
        needed = {r: 1.0 for _, r in system_roles(system).values()}
        # address "local": a new instance of this run's own, where ray.init() without an address joins
        # the last cluster started on this machine (a `ray start --head` of the user's, read from
        # /tmp/ray/ray_current_cluster, or RAY_ADDRESS) and then refuses num_cpus
        with kept_sigterm_handler():
            ray.init(address="local", num_cpus=os.cpu_count() or 1, resources=needed, _node_ip_address=LOOPBACK,
                     include_dashboard=False, log_to_driver=False)
        self._started_ray = True
        ip = ray.util.get_node_ip_address()
        if ip != LOOPBACK:
            ray.shutdown()
            raise RuntimeError(f"the local Ray instance would listen on {ip}, not {LOOPBACK} only: ray was imported "
                               f"before {LOCAL_ONLY_ENV}=0 was set (set it in the environment)")

    def check_placement(self, system: System) -> None:
        """A cluster given by ``--address`` is asked before any work (the calibration, minutes on a
        real scene, ran before a dead address or a missing node was found): it answers, and a node
        offers every role's resource and each device's CPUs. A local instance is made to fit."""
        import ray

        if not self.cfg.address:
            return
        self._init_ray(system)
        threads = int(role_threads(self.cfg) or 1)
        self._placed(system, ray.nodes(), {d.name: threads for e in system.edges for d in e.devices})

    @staticmethod
    def _placed(system: System, nodes: list[dict[str, Any]], threads: Mapping[str, int]) -> list[Placement]:
        """The placements of ``system``'s roles on ``nodes``; PlacementError where one has no node."""
        found = placements(system, nodes)
        missing = [p for p in found if not p.nodes]
        if missing:
            raise PlacementError("no node of the Ray cluster offers the resource of: "
                                 + ", ".join(f"{p.role} ({p.resource})" for p in missing)
                                 + "; start those nodes with `ray start --resources ...` (radiant cluster commands)")
        if short := too_few_cpus(found, nodes, threads):
            raise PlacementError("a device's node has fewer CPUs than the threads it trains with (its actor would "
                                 "wait for them forever): " + "; ".join(short)
                                 + "; give a smaller --threads, or start the node with more --num-cpus")
        return found

    def start(self, setup: RoleSetup, transport: Transport) -> None:
        import ray

        self.transport = transport
        self._init_ray(setup.cloud.system)
        nodes = ray.nodes()
        threads = {name: int(cfg.train.num_threads or 1) for name, cfg in setup.devices.items()}
        found = self._placed(setup.cloud.system, nodes, threads)
        for name, cfg in setup.devices.items():
            self._create(name, "device", cfg, num_cpus=threads[name], initializer=self.initializer)
        self._leases = fusion_leases(found, nodes, {n: int(c.aggregation.num_threads or 1)
                                                     for n, c in setup.edges.items()})
        self._fusion_actors(setup)
        # the edges and the cloud up before the plan (it asks them): their start-up (a process each,
        # its imports) is the set-up's, not the planning's host time (8-13 s of it on a 2-core host,
        # against ARP's 0.1-1.5 s). The devices start as their CPUs free up, after the plan
        fusion = [*setup.edges, "cloud"]
        try:
            for name, node in zip(fusion, ray.get([self.actors[n].node.remote() for n in fusion]), strict=True):
                with self._lock:
                    self._nodes[name] = node
        except ray.exceptions.RayError as exc:
            raise role_failure("an edge or the cloud", exc) from None
        if self.cfg.address:  # a local instance's nodes are this process's: they do not leave
            t = threading.Thread(target=self._watch_nodes, args=(NodeWatch(setup.cloud.system),),
                                 name="watch-nodes", daemon=True)
            t.start()
            self._watchers.append(t)

    def _watch_nodes(self, watch: NodeWatch) -> None:
        """Say when a role with unfinished work has no node left to run on, and when one joins."""
        import ray

        while not self._cancelled:
            time.sleep(NODE_CHECK_S)
            with self._in_flight_lock:
                held = list(self._in_flight.values())
            try:
                _done, waiting = ray.wait(held, num_returns=len(held), timeout=0, fetch_local=False) if held \
                    else ([], [])
                lines = watch.check(ray.nodes(), {self._role_of.get(r.hex(), "") for r in waiting})
            except Exception:  # the driver shutting down: nothing left to watch
                return
            for line in lines:
                self.log(line)

    def _create(self, name: str, tier: str, config: Any, *, num_cpus: float, initializer: Initializer | None = None,
                restarts: int | None = None) -> None:
        import ray

        retries = self.cfg.retries if restarts is None else restarts
        actor_cls = ray.remote(RoleActor)
        self.actors[name] = actor_cls.options(  # type: ignore[attr-defined]
            resources={resource_name(tier, name): 1}, num_cpus=num_cpus, max_restarts=retries,
            max_task_retries=retries, name=None).remote(tier, config, initializer)
        self._tiers[name] = tier

    def _fusion_actors(self, setup: RoleSetup) -> None:
        # edges and the cloud hold no CPU reservation: a device's reservation is what a waiting
        # device queues behind, and an edge waits for its devices most of its life. An edge that
        # shares its node with devices holds CPUs for its fusion only (self._leases)
        for name, cfg in setup.edges.items():
            self._create(name, "edge", cfg, num_cpus=0)
        self._create("cloud", "cloud", setup.cloud, num_cpus=0)

    def restart_fusion(self, setup: RoleSetup, transport: Transport, plan: RegionPlan,
                       assignments: Mapping[str, RegionAssignment]) -> None:
        import ray

        for name in [*setup.edges, "cloud"]:
            if name in self.actors:
                ray.kill(self.actors.pop(name), no_restart=True)
        self.transport = transport
        self._delivered = {}
        self._pending = []
        self._fusion_actors(setup)
        self.get(self.call("cloud", "adopt_plan", plan.encode()))
        for edge, a in assignments.items():
            self.get(self.call(edge, "assign", self.send("cloud", edge, a)))

    # ------------------------------------------------------------------ calls
    def plan(self, camera_xy: np.ndarray) -> RegionPlan:
        edges = {n: a for n, a in self.actors.items() if self._tiers[n] == "edge"}
        ref = self.actors["cloud"].plan.remote(np.asarray(camera_xy), edges, self.transport.nodes, self.transport.links)
        self._role_of[ref.hex()] = "cloud"
        self._track(ref)
        data, sent = self.get(ref)
        self.transport.log.extend(Sent(**s) for s in sent)
        return RegionPlan.decode(data)

    def call(self, role: str, method: str, *args: Handle) -> Handle:
        wired = [wire_out(a) for a in args]
        if method == "fuse" and role in self._leases:  # an edge beside devices fuses on CPUs it holds
            ref = self.actors[role].call_holding.remote(self._leases[role], method, *wired)
        else:
            ref = self.actors[role].call.remote(method, *wired)
        self._role_of[ref.hex()] = role
        self._track(ref)
        if self._tiers[role] == "device" and method == "run":
            self._watch_device(role, ref)
        return ref

    def _track(self, ref: Any) -> None:
        import ray

        with self._in_flight_lock:
            if self._in_flight:
                held = list(self._in_flight.values())
                done, _ = ray.wait(held, num_returns=len(held), timeout=0, fetch_local=False)
                for r in done:
                    self._in_flight.pop(r.hex(), None)
            self._in_flight[ref.hex()] = ref

    def _watch_device(self, name: str, ref: Any) -> None:
        """Log a device's end and free its CPU reservation (the next waiting device starts)."""
        import ray

        def watch() -> None:
            try:
                ray.get(ref)
                self.log(f"device {name}: done on node {self._node(name)}")
            except Exception as exc:
                if not self._cancelled:  # (after cancel_all every unfinished device dies: not its failure)
                    self.log(f"device {name}: failed {self.cfg.retries_text()}: {_short(exc)}")
            actor = self.actors.get(name)
            if actor is not None:
                ray.kill(actor, no_restart=True)

        t = threading.Thread(target=watch, name=f"watch-{name}", daemon=True)
        t.start()
        self._watchers.append(t)

    def _node(self, name: str) -> str:
        import ray

        with self._lock:
            if name not in self._nodes:
                try:
                    self._nodes[name] = ray.get(self.actors[name].node.remote(), timeout=60)
                except Exception:
                    return "unknown"
            return self._nodes[name]

    def send(self, sender: str, receiver: str, message: Handle) -> Handle:
        if isinstance(message, Message):  # a value the driver holds: record it now
            data = message.encode()
            self._delivered[(sender, receiver)] = self.transport.carry(sender, receiver, data)
            return data
        self._pending.append((sender, receiver, message))
        return message

    def get(self, handle: Handle) -> Any:
        import ray

        try:
            value = ray.get(handle) if isinstance(handle, ray.ObjectRef) else handle
        except ray.exceptions.RayError as exc:
            raise role_failure(self._role_of.get(handle.hex(), "a role"), exc) from None
        if isinstance(value, list):
            return [wire_in(v) for v in value]
        return wire_in(value)

    def error(self, handle: Handle) -> str | None:
        import ray

        try:
            ray.get(handle)
        except Exception as exc:
            return _short(exc)
        return None

    def flush(self) -> None:
        import ray

        pending, self._pending = self._pending, []
        for sender, receiver, ref in pending:
            try:
                data = ray.get(ref)
            except Exception:
                continue  # a failed role: the pipeline reports it by name
            self._delivered[(sender, receiver)] = self.transport.carry(sender, receiver, data)

    def delivered(self, sender: str, receiver: str) -> Message | None:
        return self._delivered.get((sender, receiver))

    def fusion_cpus(self) -> dict[str, int]:
        return dict(self._leases)

    def node_ids(self) -> dict[str, str]:
        for name in self.actors:
            self._node(name)
        return dict(self._nodes)

    def cancel_all(self) -> None:
        import ray

        self._cancelled = True
        # Cancelled first, an unfinished call is not retried when its actor is killed below: else
        # Ray's driver prints "Task RoleActor.call failed ... so the task will be retried" for each
        # (a call that is running still runs until the kill; Ray does not interrupt actor calls)
        with self._in_flight_lock:
            refs, self._in_flight = list(self._in_flight.values()), {}
        for ref in refs:
            try:
                ray.cancel(ref)
            except Exception:
                pass
        for actor in self.actors.values():
            try:
                ray.kill(actor, no_restart=True)
            except Exception:
                pass

    def shutdown(self) -> None:
        import ray

        self.cancel_all()
        self.actors = {}
        if self._started_ray and ray.is_initialized():
            ray.shutdown()


def role_failure(role: str, exc: BaseException) -> BaseException:
    """What the driver raises for a Ray error of ``role``'s call: the role's own exception where it
    is one that names bad input (``ValueError``, ``OSError``: a scene, a system file, a folder), as
    the local runner raises it; else a :class:`~radiant.errors.RunFailure` naming the role and the
    cause in one line (an exception of the role's code, or its process that died: an actor whose
    start failed, a node lost). Ray's own exception would print the remote traceback."""
    import ray

    cause = exc.cause if isinstance(exc, ray.exceptions.RayTaskError) else None
    if isinstance(cause, ValueError | OSError) and not isinstance(cause, ray.exceptions.RayError):
        return cause
    return RunFailure(f"{role} failed: {_short(exc if cause is None else cause)}")


def _short(exc: BaseException) -> str:
    import ray

    if isinstance(exc, ray.exceptions.ActorDiedError):
        # Ray's one long line (its guesses at the cause: OOM killer, ray stop, a crash) says no more
        kind = re.search(r"Worker exit type: (\w+)", str(exc))
        return (f"its process died (Ray's ActorDiedError{', exit type ' + kind.group(1) if kind else ''}: "
                "killed, crashed, or out of memory; the worker's log is under /tmp/ray/session_latest/logs)")
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[-1] if text else ''}"
