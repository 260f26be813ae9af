"""`python -m radiant.bench plan`: its figures, each timing a median and minimum of its runs."""

from __future__ import annotations

import json
from pathlib import Path

from radiant.bench.plan import bench_scale


def test_the_scale_case_reports_the_median_and_minimum_of_its_runs(tmp_path: Path) -> None:
    r = bench_scale(2_000, 4, 8, seed=0, repeats=3)
    assert r["repeats"] == 3 and 0 < r["min_seconds"] <= r["seconds"] and 0 <= r["min_cpu_seconds"] <= r["cpu_seconds"]
    assert r["cameras"] == 2_000 and r["final_imbalance"] >= 0


def test_the_quick_benchmark_writes_its_figures(tmp_path: Path) -> None:
    from radiant.bench.plan import main

    assert main(["--quick", "--json", str(tmp_path / "plan.json")]) == 0
    doc = json.loads((tmp_path / "plan.json").read_text())
    (case,) = doc["scale"]
    assert case["cameras"] == 100_000 and case["repeats"] == 1 and case["target_s"] == 2.0
    assert doc["systems"] and all(r["radiant_latency_s"] > 0 for r in doc["systems"])
