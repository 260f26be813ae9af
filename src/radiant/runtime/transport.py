"""The one transport every cross-tier message goes through: byte accounting, emulated transfer
time and the privacy audit.

A message's emulated transfer time is ``bytes / bandwidth + latency`` for the link it travels
(device -> edge: the device's uplink; edge -> cloud: the edge's uplink; downlinks, when not
given, are treated as the same link). What is counted is the message's encoded size
(``runtime.messages``): a send encodes, and the receiver gets the decoded copy, in process too.

The privacy audit checks, over everything sent, that no payload holding pixels crossed a tier and
that the cloud never received device-level camera assignments. Both properties are the message
type's declaration *or* what an inspection of the decoded payload finds, so a new message type
cannot smuggle pixels by calling itself something else.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import torch
from shapely.geometry.base import BaseGeometry

from radiant.gaussians import GaussianModel
from radiant.runtime.messages import Message, decode_message

TIERS = ("device", "edge", "cloud")
M = TypeVar("M", bound=Message)


@dataclass(frozen=True)
class Link:
    """One direction of a network link: bandwidth in bytes/s, latency in s."""

    bandwidth: float
    latency: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ValueError(f"link bandwidth must be a positive number of bytes/s, got {self.bandwidth}")
        if not (np.isfinite(self.latency) and self.latency >= 0):
            raise ValueError(f"link latency must be >= 0 s, got {self.latency}")

    def transfer_s(self, nbytes: int) -> float:
        return nbytes / self.bandwidth + self.latency


@dataclass(frozen=True)
class Sent:
    """What the transport recorded about one message (the payload itself is not kept)."""

    kind: str
    sender: str
    receiver: str
    sender_tier: str
    receiver_tier: str
    nbytes: int  # the encoded size: what travels
    transfer_s: float  # emulated
    host_s: float  # measured: encode + decode + inspection in process
    device_assignment: bool  # declared by the message type, or found in the decoded payload
    pixels: bool  # declared by the message type, or found in the decoded payload

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def looks_like_pixels(a: np.ndarray | torch.Tensor) -> bool:
    """An image-shaped array: [..., H, W, 1|3|4] with H, W > 4, or a 2-D 8-bit array larger than 16×16."""
    shape = tuple(a.shape)
    if len(shape) >= 3 and shape[-1] in (1, 3, 4) and shape[-2] > 4 and shape[-3] > 4:
        return True
    dtype = str(a.dtype)
    return len(shape) == 2 and dtype in ("uint8", "torch.uint8") and shape[0] > 16 and shape[1] > 16


def find_pixels(obj: Any, depth: int = 0) -> bool:
    """True if a decoded payload holds image pixels anywhere (Gaussian models excepted: their
    parameter tensors are validated as a model, whatever shape an image would have)."""
    if depth > 8 or obj is None or isinstance(obj, GaussianModel | BaseGeometry | str | bytes | int | float):
        return False
    if isinstance(obj, torch.Tensor | np.ndarray):
        return looks_like_pixels(obj)
    if isinstance(obj, Mapping):
        return any(find_pixels(v, depth + 1) for v in obj.values())
    if isinstance(obj, list | tuple | set | frozenset):
        return any(find_pixels(v, depth + 1) for v in obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return any(find_pixels(getattr(obj, f.name), depth + 1) for f in dataclasses.fields(obj))
    return False


def find_device_assignment(obj: Any, depth: int = 0) -> bool:
    """True if a decoded payload names which cameras a device holds: a value with both a
    ``device`` name and ``cameras``, or a mapping whose ``devices`` entries list cameras (as
    plan.json's do)."""
    if depth > 8 or obj is None:
        return False
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        names = {f.name for f in dataclasses.fields(obj)}
        if {"device", "cameras"} <= names and getattr(obj, "device", None) and len(getattr(obj, "cameras", ())):
            return True
        return any(find_device_assignment(getattr(obj, f), depth + 1) for f in names
                   if isinstance(getattr(obj, f), Mapping | list | tuple))
    if isinstance(obj, Mapping):
        if {"device", "cameras"} <= set(obj) and obj["device"] and obj["cameras"]:
            return True
        return any(find_device_assignment(v, depth + 1) for v in obj.values() if isinstance(v, Mapping | list | tuple))
    if isinstance(obj, list | tuple):
        return any(find_device_assignment(v, depth + 1) for v in obj)
    return False


@dataclass
class PrivacyAudit:
    ok: bool
    messages: int
    violations: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"ok": self.ok, "messages": self.messages, "violations": list(self.violations)}


class Transport:
    """Carries payloads between named nodes and records every send.

    ``nodes`` maps node name -> tier (``device``, ``edge``, ``cloud``); ``links`` maps
    ``(sender, receiver)`` -> :class:`Link`. A send over a pair with no link in either
    direction is an error (it would be an untracked channel).
    """

    def __init__(self, nodes: Mapping[str, str], links: Mapping[tuple[str, str], Link]) -> None:
        bad = {n: t for n, t in nodes.items() if t not in TIERS}
        if bad:
            raise ValueError(f"transport: unknown tier(s) {bad}")
        self.nodes = dict(nodes)
        self.links = dict(links)
        self.log: list[Sent] = []

    def link(self, sender: str, receiver: str) -> Link:
        if (sender, receiver) in self.links:
            return self.links[(sender, receiver)]
        if (receiver, sender) in self.links:
            return self.links[(receiver, sender)]
        raise ValueError(f"transport: no link between {sender!r} and {receiver!r}")

    def send(self, sender: str, receiver: str, message: M) -> M:
        """Encode ``message``, count its bytes, decode it on the receiving side and return the
        decoded copy: the receiver never shares an object with the sender, in process too."""
        return self.carry(sender, receiver, message.encode(), type(message))

    def carry(self, sender: str, receiver: str, data: bytes | bytearray | memoryview,
              expect: type[M] | None = None) -> M:
        """Record and decode a message that is already encoded (as a distributed executor passes it)."""
        t0 = time.perf_counter()
        for n in (sender, receiver):
            if n not in self.nodes:
                raise ValueError(f"transport: unknown node {n!r}")
        link = self.link(sender, receiver)
        decoded = expect.decode(data) if expect is not None else decode_message(data)
        nbytes = memoryview(data).nbytes
        cls = type(decoded)
        sent = Sent(kind=cls.KIND, sender=sender, receiver=receiver,
                    sender_tier=self.nodes[sender], receiver_tier=self.nodes[receiver],
                    nbytes=nbytes, transfer_s=link.transfer_s(nbytes), host_s=0.0,
                    device_assignment=cls.DEVICE_LEVEL or find_device_assignment(decoded),
                    pixels=cls.CARRIES_PIXELS or find_pixels(decoded))
        self.log.append(dataclasses.replace(sent, host_s=time.perf_counter() - t0))
        return decoded  # type: ignore[return-value]

    def messages(self, kind: str | None = None, sender: str | None = None, receiver: str | None = None) -> list[Sent]:
        return [m for m in self.log if (kind is None or m.kind == kind) and (sender is None or m.sender == sender)
                and (receiver is None or m.receiver == receiver)]

    def bytes_sent(self, sender: str | None = None, receiver: str | None = None) -> int:
        return sum(m.nbytes for m in self.messages(sender=sender, receiver=receiver))

    def audit(self) -> PrivacyAudit:
        violations = []
        for i, m in enumerate(self.log):
            crosses = m.sender_tier != m.receiver_tier
            if crosses and m.pixels:
                violations.append(f"message {i}: {m.kind} from {m.sender} ({m.sender_tier}) to {m.receiver} "
                                  f"({m.receiver_tier}) carries images")
            if m.receiver_tier == "cloud" and m.device_assignment:
                violations.append(f"message {i}: {m.kind} from {m.sender} gave the cloud device-level camera assignments")
        return PrivacyAudit(not violations, len(self.log), violations)

    def summary(self) -> list[dict]:
        return [m.as_dict() for m in self.log]
