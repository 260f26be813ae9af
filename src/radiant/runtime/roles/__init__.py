"""The hierarchy's roles as plain classes: :class:`Device`, :class:`Edge`, :class:`Cloud`.

No Ray here: the Ray executor wraps each role in a thin actor (``runtime.ray_executor``) and calls
the same methods. A role gets its state only through its constructor (a config dataclass) and the
messages of ``runtime.messages``; it returns messages. Nothing else passes between roles.

Privacy by construction: only a :class:`Device` opens images, and only its own, from its own
image folder. :class:`Edge` and :class:`Cloud` have no image access; aggregation trains on
renderings of models. The cloud plans through each edge's completion-time answers and receives
region-level results, never device-level camera assignments.

Work that must survive a crash is kept in the role's ``workdir`` (in the run folder): a device's
finished result, its initial points and its training checkpoints; an edge's assignment and the
device models it received; the cloud's edge models. A role restarted with the same config picks
up from there.

The roles, one module each: :mod:`.device`, :mod:`.edge`, :mod:`.cloud`; what they share
(failure, CPU clock, threads, warm-up, fault injection): :mod:`.common`.
"""

from radiant.runtime.roles.cloud import Cloud, CloudConfig, EdgeOracle
from radiant.runtime.roles.common import Initializer, RoleFailure
from radiant.runtime.roles.device import Device, DeviceConfig
from radiant.runtime.roles.edge import Edge, EdgeConfig

__all__ = ["Cloud", "CloudConfig", "Device", "DeviceConfig", "Edge", "EdgeConfig", "EdgeOracle", "Initializer",
           "RoleFailure"]
