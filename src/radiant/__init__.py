"""Radiant: hierarchical cloud-edge-device 3D Gaussian Splatting for large scenes."""

import os

#: libgomp's spin count before a waiting OpenMP thread sleeps (``GOMP_SPINCOUNT``), set when the
#: user has set neither it nor ``OMP_WAIT_POLICY`` (before torch or the native kernel load libgomp,
#: which reads them once). Why a short spin and neither default (docs/train.md, "Threads on a busy
#: machine"): libgomp's own (300,000 spins) made a training step 30x slower on a loaded 2-core host;
#: passive waiting (0) costs a futex wake-up at each of a step's ~20 barriers, 25-30 % of a small
#: two-thread step on an idle one. A few microseconds of spinning keep both.
OMP_SPIN_COUNT = "1000"

if "OMP_WAIT_POLICY" not in os.environ:
    os.environ.setdefault("GOMP_SPINCOUNT", OMP_SPIN_COUNT)

__version__ = "0.1.0"
