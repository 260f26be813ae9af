# System 1 of the paper (Table I): 3 regions, each edge server one RTX 4090.
#   Region 1: Instance #1 (2x RTX 4090)
#   Region 2: Instance #1 (2x RTX 4090) & Instance #4 (RTX 3090 Ti)
#   Region 3: Instance #2 (V100) & Instance #3 (RTX 2080 Ti)
# Every GPU is one device. Instance #2 has eight V100s, but the paper simulates each
# region's devices by whole instances and trains one 3DGS model per device, so Instance #2
# is ONE device of the V100 class (a single-GPU 3DGS job; the other seven GPUs idle).
#
# Cost coefficients (units: seconds, bytes, bytes/s; k = number of images of a device):
#   rtx4090 is the base profile. Its numbers are an ASSUMED stand-in of the right order for
#   1152x864 images (3DGS training with a step count that grows with the image count, SfM
#   initialisation with known poses, ~1.5 MB of Gaussians per image); they are not
#   measurements. Replace them with a measured profile: `radiant profile --scene DIR --out
#   profiles.json`, then `profiles: profiles.json` here and `rtx4090: {derive: host, speed: S}`.
#   The other classes are the base scaled by a relative speed (times / speed, bytes unchanged).
#   Speeds relative to the RTX 4090 are APPROXIMATIONS: no public table of 3DGS training
#   throughput for exactly these four GPUs was available to us. They sit between the ratios of
#   the vendors' FP32 throughput and memory bandwidth (4090: 82.6 TFLOPS, 1008 GB/s;
#   3090 Ti: 40 TFLOPS, 1008 GB/s; V100 SXM2: 15.7 TFLOPS, 900 GB/s; 2080 Ti: 13.4 TFLOPS,
#   616 GB/s; TechPowerUp GPU database) and follow the ordering of the paper's Fig. 2a
#   (4090 fastest, 2080 Ti slowest); 3DGS training is largely memory- and atomics-bound, so
#   bandwidth weighs more than FLOPS.
#   max_images follow VRAM (24 GB, 24 GB, 32 GB, 11 GB).
# Bandwidths: 5G uplinks in the range measured by the paper's ref. [18] (Ghoshal et al.,
#   "An in-depth study of uplink performance of 5G mmWave networks", SIGCOMM 5G-MeMU 2022):
#   commercial mmWave uplink of tens of Mbit/s, rarely above ~100 Mbit/s. Devices use
#   30-80 Mbit/s (3.75e6-10e6 B/s), edge -> cloud 100 Mbit/s (12.5e6 B/s). These are chosen
#   figures in that range, not numbers copied from [18].
# Edge positions are fractions of the cameras' ground bounding box (position_frac: [u, v]),
#   so the file fits any extent of the synthetic aerial scene; placed irregularly, like the
#   paper's "randomly and uniformly distributed" edge servers.
arp: {step: auto, threshold: 0.05, max_iterations: 500}
cloud:
  fusion: aggregate
  epochs: 10
  aggregate_s: [20.0, 0.6]          # cloud retraining over all |C| synthetic views (assumed)
classes:
  rtx4090:
    train_s: [60.0, 9.0, 0.01]
    init_s: [10.0, 0.6, 0.002]
    model_bytes: [2.0e6, 1.5e6]
    max_images: 550
  rtx3090ti: {derive: rtx4090, speed: 0.55, max_images: 550}
  v100: {derive: rtx4090, speed: 0.42, max_images: 750}
  rtx2080ti: {derive: rtx4090, speed: 0.36, max_images: 250}
edges:
  - name: region1
    position_frac: [0.22, 0.30]
    uplink: 12.5e6
    aggregate_s: [20.0, 1.2]        # edge RTX 4090: 10 epochs over its region's views (assumed)
    devices:
      - {name: inst1-gpu0, class: rtx4090, uplink: 7.5e6}
      - {name: inst1-gpu1, class: rtx4090, uplink: 7.5e6}
  - name: region2
    position_frac: [0.78, 0.38]
    uplink: 12.5e6
    aggregate_s: [20.0, 1.2]
    devices:
      - {name: inst1b-gpu0, class: rtx4090, uplink: 6.25e6}
      - {name: inst1b-gpu1, class: rtx4090, uplink: 6.25e6}
      - {name: inst4-3090ti, class: rtx3090ti, uplink: 10.0e6}
  - name: region3
    position_frac: [0.45, 0.80]
    uplink: 12.5e6
    aggregate_s: [20.0, 1.2]
    devices:
      - {name: inst2-v100, class: v100, uplink: 5.0e6}
      - {name: inst3-2080ti, class: rtx2080ti, uplink: 3.75e6}
