"""The system file (``SYSTEM.yaml``): hardware of the cloud-edge-device hierarchy.

Units: seconds, bytes, bytes per second, scene units for positions. Layout::

    arp: {step: auto, threshold: 0.05, max_iterations: 500}
    cloud: {fusion: aggregate, epochs: 10, aggregate_s: [c0, c1]}   # fusion: aggregate or merge; aggregate_s optional
    profiles: profiles.json          # optional, relative to this file (``radiant profile``)
    classes:
      rtx4090: {train_s: [..], init_s: [..], model_bytes: [..], max_images: 900}
      rtx2080ti: {derive: rtx4090, speed: 0.35, max_images: 300}   # a scaled class
    edges:
      - name: e0
        position: [x, y]             # or position_frac: [u, v] of the cameras' bounding box
        uplink: 12.5e6
        aggregate_s: [c0, c1]        # or {from_class: rtx4090}
        devices:
          - {name: e0-d0, class: rtx4090, uplink: 6.25e6}

Every error is a :class:`SystemFileError` (a ValueError) naming the file and the field.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from radiant.plan._validate import (
    _DERIVE_KEYS,
    PlanFileError,
    _err,
    _int_cap,
    _mapping,
    _number,
    _parse_class,
    _poly,
    _speed,
    read_text_file,
)
from radiant.plan.costs import ZERO, DeviceClass, Polynomial
from radiant.plan.profiles import load_profiles
from radiant.plan.strict_yaml import parse_strict_yaml

#: Errors in a system file (an alias: system and profiles files share one error type).
SystemFileError = PlanFileError

#: An edge farther than this many scene extents outside the cameras' bounding box is an error.
FAR_OUTSIDE_EXTENTS = 1.0



@dataclass(frozen=True)
class ArpSettings:
    step: float | None = None  # d; None = automatic from the camera spacing
    threshold: float = 0.05  # stop when max|T^m - mean| <= threshold * mean
    max_iterations: int = 500


@dataclass(frozen=True)
class CloudSettings:
    fusion: str = "aggregate"  # "aggregate", "merge" or "merge-footprint" (the same words as the code and the CLI)
    epochs: int = 10
    aggregate_s: Polynomial = ZERO  # cloud aggregation time as a function of all cameras


@dataclass(frozen=True)
class Device:
    name: str
    cls: DeviceClass
    uplink: float  # B^n, device -> edge, bytes/s


@dataclass(frozen=True)
class Edge:
    name: str
    uplink: float  # B^m, edge -> cloud, bytes/s
    aggregate_s: Polynomial  # F_m
    devices: tuple[Device, ...]
    position: tuple[float, float] | None = None  # absolute ground position
    position_frac: tuple[float, float] | None = None  # fraction of the cameras' bounding box

    def resolve_position(self, lo: npt.NDArray[np.float64], hi: npt.NDArray[np.float64]) -> tuple[float, float]:
        if self.position is not None:
            return self.position
        assert self.position_frac is not None
        u, v = self.position_frac
        return (float(lo[0] + u * (hi[0] - lo[0])), float(lo[1] + v * (hi[1] - lo[1])))


@dataclass(frozen=True)
class System:
    arp: ArpSettings
    cloud: CloudSettings
    classes: Mapping[str, DeviceClass]
    edges: tuple[Edge, ...]
    source: str = "<system>"  # file name used in error messages

    def edge_positions(self, camera_xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Edge ground positions, shape (M, 2), resolved against the cameras (N, 2).

        Raises :class:`SystemFileError` for edges far outside the scene or two edges at
        the same position (their Voronoi regions would be undefined).
        """
        xy = np.asarray(camera_xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] == 0:
            raise ValueError("need at least one camera ground position to place the edges")
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
        if extent <= 0.0:  # all cameras at one point: give the box a unit side
            extent = 1.0
        # position_frac on a degenerate (line-like) box: widen the thin axis to the extent
        centre = (lo + hi) / 2
        flo = np.where(hi - lo < 1e-6 * extent, centre - extent / 2, lo)
        fhi = np.where(hi - lo < 1e-6 * extent, centre + extent / 2, hi)
        out = np.array([e.resolve_position(flo, fhi) for e in self.edges], dtype=np.float64)
        for i, (edge, p) in enumerate(zip(self.edges, out, strict=True)):
            outside = np.maximum(np.maximum(lo - p, p - hi), 0.0)
            if float(np.max(outside)) > FAR_OUTSIDE_EXTENTS * extent:
                raise SystemFileError(
                    f"{self.source}: edges[{i}] ({edge.name}).position {p.tolist()} is far outside the "
                    f"scene (cameras span x {lo[0]:.3g}..{hi[0]:.3g}, y {lo[1]:.3g}..{hi[1]:.3g})")
        for i in range(len(out)):
            for j in range(i):
                if np.allclose(out[i], out[j], rtol=0, atol=1e-9 * extent):
                    raise SystemFileError(
                        f"{self.source}: edges[{i}] ({self.edges[i].name}) and edges[{j}] "
                        f"({self.edges[j].name}) have the same position")
        return out

    @property
    def devices(self) -> list[Device]:
        return [d for e in self.edges for d in e.devices]

    def unpriced_fusions(self) -> list[str]:
        """The edges, and the cloud where it aggregates, whose file gives no aggregation cost (no
        ``aggregate_s``, or all zero): the plan prices their fusion at 0 s. A calibrated profile
        measures it (``radiant plan --calibrate``, ``radiant run``'s default)."""
        def free(p: Polynomial) -> bool:
            return not any(p.coeffs)

        names = [e.name for e in self.edges if free(e.aggregate_s)]
        return names + (["cloud"] if self.cloud.fusion == "aggregate" and free(self.cloud.aggregate_s) else [])

    def unpriced_note(self) -> str | None:
        """The line that says so (:meth:`unpriced_fusions`), or None where every fusion has a price."""
        unpriced = self.unpriced_fusions()
        if not unpriced:
            return None
        return (f"{self.source} gives no aggregate_s for {', '.join(unpriced)}: the plan prices "
                f"{'that fusion' if len(unpriced) == 1 else 'those fusions'} at 0 s")


# ----------------------------------------------------------------------------- parsing


def _resolve_classes(src: str, raw: Mapping[str, Any], base: Mapping[str, DeviceClass]) -> dict[str, DeviceClass]:
    """Plain classes parse directly; ``{derive: NAME, speed: S}`` classes scale NAME."""
    out: dict[str, DeviceClass] = dict(base)
    pending: dict[str, Mapping[str, Any]] = {}
    for name, spec in raw.items():
        name = str(name)
        spec = _mapping(src, f"classes.{name}", spec)
        if "derive" in spec:
            unknown = set(spec) - _DERIVE_KEYS
            if unknown:
                raise _err(src, f"classes.{name}", f"unknown keys {sorted(unknown)} for a derived class")
            pending[name] = spec
        else:
            out[name] = _parse_class(src, name, spec)

    def resolve(name: str, stack: tuple[str, ...]) -> DeviceClass:
        if name in out and name not in pending:
            return out[name]
        if name not in pending:
            raise _err(src, f"classes.{stack[-1]}.derive", f"unknown class {name!r}")
        if name in stack:
            raise _err(src, f"classes.{name}.derive", f"derivation cycle {' -> '.join(stack + (name,))}")
        spec = pending[name]
        parent = resolve(str(spec["derive"]), stack + (name,))
        if "speed" not in spec:
            raise _err(src, f"classes.{name}", "a derived class needs speed")
        speed = _speed(src, f"classes.{name}.speed", spec["speed"])
        max_g = spec.get("max_gaussians")
        cls = parent.derive(
            name, speed,
            max_images=_int_cap(src, f"classes.{name}.max_images", spec.get("max_images")),
            max_gaussians=None if max_g is None else _number(src, f"classes.{name}.max_gaussians", max_g,
                                                              positive=True, allow_zero=False),
        )
        out[name] = cls
        del pending[name]
        return cls

    for name in list(pending):
        if name in pending:
            resolve(name, ())
    return out


#: What an edge or device may be called: its name is a folder and a file name of the run
#: (``devices/NAME/``, ``edge_models/NAME.ply``), so one that held ``/`` or ``..`` wrote outside it.
ROLE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
#: The cloud's own name in a run (its node, its messages).
RESERVED_NAMES = frozenset({"cloud"})


def _role_name(src: str, where: str, value: Any) -> str:
    if not isinstance(value, str):
        raise _err(src, where, f"must be a string (got {value!r})")
    if not ROLE_NAME.fullmatch(value):
        raise _err(src, where, f"{value!r} is not a usable name: letters, digits, '.', '_' and '-', "
                               "starting with a letter or digit, at most 100 characters (it names files of the run)")
    if value in RESERVED_NAMES:
        raise _err(src, where, f"{value!r} is the cloud's name in a run: choose another")
    return value


def parse_system(data: Any, source: str = "<system>", base_dir: Path | None = None) -> System:
    """Validate a parsed system document; ``base_dir`` resolves the ``profiles`` path."""
    src = source
    doc = _mapping(src, "top level", data)
    unknown = set(doc) - {"arp", "cloud", "classes", "edges", "profiles"}
    if unknown:
        raise _err(src, "top level", f"unknown keys {sorted(unknown)}")

    arp_raw = _mapping(src, "arp", doc.get("arp"))
    step_raw = arp_raw.get("step", "auto")
    step = None if step_raw in (None, "auto") else _number(src, "arp.step", step_raw, positive=True, allow_zero=False)
    threshold = _number(src, "arp.threshold", arp_raw.get("threshold", 0.05), positive=True, allow_zero=False)
    max_it = _number(src, "arp.max_iterations", arp_raw.get("max_iterations", 500), positive=True)
    if max_it != int(max_it):
        raise _err(src, "arp.max_iterations", f"must be an integer (got {max_it})")
    unknown = set(arp_raw) - {"step", "threshold", "max_iterations"}
    if unknown:
        raise _err(src, "arp", f"unknown keys {sorted(unknown)}")
    arp = ArpSettings(step=step, threshold=threshold, max_iterations=int(max_it))

    cloud_raw = _mapping(src, "cloud", doc.get("cloud"))
    if "aggregation" in cloud_raw:
        raise _err(src, "cloud.aggregation", "is now called cloud.fusion, with the values aggregate or merge "
                                             "(aggregate was called retrain)")
    unknown = set(cloud_raw) - {"fusion", "epochs", "aggregate_s"}
    if unknown:
        raise _err(src, "cloud", f"unknown keys {sorted(unknown)}")
    fusion = str(cloud_raw.get("fusion", "aggregate"))
    if fusion not in ("aggregate", "merge", "merge-footprint"):
        raise _err(src, "cloud.fusion", f"must be 'aggregate', 'merge' or 'merge-footprint' (got {fusion!r})")
    epochs = _number(src, "cloud.epochs", cloud_raw.get("epochs", 10), positive=True)
    if epochs != int(epochs):
        raise _err(src, "cloud.epochs", f"must be an integer (got {epochs})")
    cloud = CloudSettings(fusion, int(epochs),
                          _poly(src, "cloud.aggregate_s", cloud_raw.get("aggregate_s", [0.0])))

    base: dict[str, DeviceClass] = {}
    if doc.get("profiles") is not None:
        ppath = Path(str(doc["profiles"]))
        if not ppath.is_absolute() and base_dir is not None:
            ppath = base_dir / ppath
        try:
            base = dict(load_profiles(ppath).classes)
        except FileNotFoundError:
            raise _err(src, "profiles", f"profiles file {ppath} not found") from None
    classes = _resolve_classes(src, _mapping(src, "classes", doc.get("classes")), base)
    if not classes:
        raise _err(src, "classes", "no device classes defined")

    edges_raw = doc.get("edges")
    if not isinstance(edges_raw, list) or not edges_raw:
        raise _err(src, "edges", "must be a non-empty list of edges")
    edges: list[Edge] = []
    names: dict[str, str] = {}
    for i, e in enumerate(edges_raw):
        where = f"edges[{i}]"
        e = _mapping(src, where, e)
        unknown = set(e) - {"name", "position", "position_frac", "uplink", "aggregate_s", "devices"}
        if unknown:
            raise _err(src, where, f"unknown keys {sorted(unknown)}")
        if "name" not in e:
            raise _err(src, where, "missing name")
        ename = _role_name(src, f"{where}.name", e["name"])
        if ename in names:
            raise _err(src, f"{where}.name", f"duplicate name {ename!r} (also {names[ename]})")
        names[ename] = where
        where = f"{where} ({ename})"
        pos = frac = None
        if ("position" in e) == ("position_frac" in e):
            raise _err(src, where, "give exactly one of position: [x, y] and position_frac: [u, v]")
        key = "position" if "position" in e else "position_frac"
        val = e[key]
        if not isinstance(val, Sequence) or isinstance(val, str) or len(val) != 2:
            raise _err(src, f"{where}.{key}", f"must be a list [x, y] (got {val!r})")
        xy = (_number(src, f"{where}.{key}[0]", val[0]), _number(src, f"{where}.{key}[1]", val[1]))
        if key == "position":
            pos = xy
        else:
            frac = xy
        if "uplink" not in e:
            raise _err(src, where, "missing uplink (edge -> cloud bandwidth, bytes/s)")
        uplink = _number(src, f"{where}.uplink", e["uplink"], positive=True, allow_zero=False)
        agg_raw = e.get("aggregate_s", [0.0])
        if isinstance(agg_raw, Mapping):
            if set(agg_raw) != {"from_class"}:
                raise _err(src, f"{where}.aggregate_s", "must be a coefficient list or {from_class: NAME}")
            cname = str(agg_raw["from_class"])
            if cname not in classes:
                raise _err(src, f"{where}.aggregate_s.from_class", f"unknown class {cname!r}")
            class_agg = classes[cname].aggregate_s
            if class_agg is None:
                raise _err(src, f"{where}.aggregate_s.from_class",
                           f"class {cname!r} has no aggregate_s (only profiled classes carry one)")
            agg = class_agg
        else:
            agg = _poly(src, f"{where}.aggregate_s", agg_raw)
        devs_raw = e.get("devices")
        if not isinstance(devs_raw, list) or not devs_raw:
            raise _err(src, f"{where}.devices", "an edge needs at least one device")
        devices: list[Device] = []
        for j, d in enumerate(devs_raw):
            dwhere = f"{where}.devices[{j}]"
            d = _mapping(src, dwhere, d)
            unknown = set(d) - {"name", "class", "uplink"}
            if unknown:
                raise _err(src, dwhere, f"unknown keys {sorted(unknown)}")
            for k in ("name", "class", "uplink"):
                if k not in d:
                    raise _err(src, dwhere, f"missing {k}")
            dname = _role_name(src, f"{dwhere}.name", d["name"])
            if dname in names:
                raise _err(src, f"{dwhere}.name", f"duplicate name {dname!r} (also {names[dname]})")
            names[dname] = dwhere
            cname = str(d["class"])
            if cname not in classes:
                raise _err(src, f"{dwhere}.class", f"unknown class {cname!r} (known: {sorted(classes)})")
            duplink = _number(src, f"{dwhere}.uplink", d["uplink"], positive=True, allow_zero=False)
            devices.append(Device(dname, classes[cname], duplink))
        edges.append(Edge(ename, uplink, agg, tuple(devices), pos, frac))
    return System(arp, cloud, classes, tuple(edges), src)


SHIPPED_SYSTEMS = ("system1", "system2")


def resolve_system_path(text: str | Path) -> Path:
    """A system file path, or the name of a shipped one (``system1``, ``system2``, ``.yaml`` optional)."""
    p = Path(text)
    if p.exists():
        return p
    name = str(text).removesuffix(".yaml")
    if name in SHIPPED_SYSTEMS:
        from importlib.resources import files

        return Path(str(files("radiant") / "systems" / f"{name}.yaml"))
    raise ValueError(f"system file {text} not found (give a path, or the name of a shipped one: "
                     f"{', '.join(SHIPPED_SYSTEMS)})")


def load_system(path: str | Path) -> System:
    """Read and validate a system file (YAML)."""
    p = Path(path)
    try:
        text = read_text_file(p, "system file", "YAML")
    except FileNotFoundError:
        raise SystemFileError(f"{p}: system file not found") from None
    return parse_system(parse_strict_yaml(text, p), source=str(p), base_dir=p.parent)
