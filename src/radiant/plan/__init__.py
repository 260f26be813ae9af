"""Planning: cost model and profiles, RTP, ARP and the even baseline (paper §III-B/C).

Pure numpy/scipy/shapely/pyyaml — importing this package never imports torch.
"""

from radiant._atomic import write_json_atomic
from radiant.plan.arp import (
    ArpResult,
    InfeasibleSystemError,
    camera_spacing,
    check_feasible,
    imbalance,
    run_arp,
)
from radiant.plan.costs import (
    DeviceClass,
    DeviceTimes,
    EdgeTimes,
    FitResult,
    Polynomial,
    device_times,
    fit_polynomial,
)
from radiant.plan.edge import DevicePlan, EdgeOracle, EdgePlan, LocalEdge
from radiant.plan.planner import Plan, RegionTiling, check_system_capacity, make_plan, plan_regions
from radiant.plan.profiles import Profiles, derive_entry, fit_profile, load_profiles
from radiant.plan.rtp import Allocation, edge_times, even_allocate, rtp_allocate, sub_regions
from radiant.plan.system import (
    ArpSettings,
    CloudSettings,
    Device,
    Edge,
    System,
    SystemFileError,
    load_system,
    parse_system,
)

__all__ = [
    "Allocation", "ArpResult", "ArpSettings", "CloudSettings", "Device", "DeviceClass", "DevicePlan",
    "DeviceTimes", "Edge", "EdgeOracle", "EdgePlan", "EdgeTimes", "FitResult", "InfeasibleSystemError",
    "LocalEdge", "Plan", "RegionTiling", "check_feasible", "check_system_capacity", "plan_regions", "Polynomial", "Profiles", "System", "SystemFileError", "camera_spacing", "run_arp",
    "derive_entry", "device_times", "edge_times", "even_allocate", "fit_polynomial", "fit_profile",
    "imbalance", "load_profiles", "load_system", "make_plan", "parse_system", "rtp_allocate", "sub_regions",
    "write_json_atomic",
]
