"""The hierarchy: device, edge and cloud roles (plain classes), the messages between them, the
transport with byte accounting and bandwidth emulation, the latency clock, the privacy audit, the
pipeline schedule and its two runners (local, Ray)."""

from radiant.runtime.clock import LatencyClock, Stage
from radiant.runtime.config import RunConfig
from radiant.runtime.executor import LocalExecutor, make_executor
from radiant.runtime.messages import (
    CloudResult,
    DeviceResult,
    DeviceTask,
    EdgeResult,
    EdgeSplit,
    Message,
    PlanAnswer,
    PlanQuery,
    RegionAssignment,
    RegionPlan,
    decode_message,
)
from radiant.runtime.pipeline import Pipeline
from radiant.runtime.roles import Cloud, CloudConfig, Device, DeviceConfig, Edge, EdgeConfig
from radiant.runtime.transport import Link, PrivacyAudit, Sent, Transport

__all__ = [
    "Cloud", "CloudConfig", "CloudResult", "Device", "DeviceConfig", "DeviceResult", "DeviceTask", "Edge",
    "EdgeConfig", "EdgeResult", "EdgeSplit", "LatencyClock", "Link", "LocalExecutor", "Message", "Pipeline",
    "PlanAnswer", "PlanQuery", "PrivacyAudit", "RegionAssignment", "RegionPlan", "RunConfig", "Sent", "Stage",
    "Transport", "decode_message", "make_executor",
]
