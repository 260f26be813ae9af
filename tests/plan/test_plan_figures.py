"""radiant.plan.figures: the camera image that stands in for markers on large plans."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image
from plan_testlib import system_doc

from radiant.plan import make_plan, parse_system
from radiant.plan.figures import RASTER_CAMERAS, camera_image, plot_plan

RED, BLUE = (1.0, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0, 1.0)


def test_camera_image_colours_exactly_the_pixels_holding_a_camera() -> None:
    xy = np.array([[0.05, 0.05], [0.95, 0.05], [0.95, 0.95], [0.55, 0.45]])
    img = camera_image(xy, [np.array([0, 1]), np.array([2, 3])], [RED, BLUE], (0.0, 0.0, 1.0, 1.0), pixels=10)
    assert img.shape == (10, 10, 4)
    assert tuple(img[0, 0]) == RED and tuple(img[0, 9]) == RED  # row 0 is miny
    assert tuple(img[9, 9]) == BLUE and tuple(img[4, 5]) == BLUE
    assert int((img[..., 3] > 0).sum()) == 4  # every other pixel transparent


def test_camera_image_keeps_the_bounds_aspect_and_the_later_group_on_a_shared_pixel() -> None:
    xy = np.array([[0.0, 0.0], [0.01, 0.01], [4.0, 1.0]])
    img = camera_image(xy, [np.array([0]), np.array([1, 2])], [RED, BLUE], (0.0, 0.0, 4.0, 1.0), pixels=40)
    assert img.shape == (10, 40, 4)
    assert tuple(img[0, 0]) == BLUE  # cameras 0 and 1 share a pixel: the later group overdraws
    assert tuple(img[9, 39]) == BLUE  # a camera on the max bound lands in the last pixel


def test_a_plan_over_the_raster_threshold_draws_every_region(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-200, 200, (RASTER_CAMERAS + 1000, 2))
    edges = [{"name": f"e{i}", "position_frac": [0.25 + 0.5 * (i % 2), 0.25 + 0.5 * (i // 2)], "uplink": 1e7,
              "devices": [{"name": f"d{i}", "class": "fast", "uplink": 1e6}]} for i in range(4)]
    doc = system_doc(edges, {"fast": {"train_s": [5.0, 2.0], "init_s": [1.0], "model_bytes": [1e5]}})
    plan = make_plan(xy, parse_system(doc, "four.yaml"), "even")
    path = tmp_path / "plan.png"
    plot_plan(plan, xy, path)
    px = np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3)
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    for m in range(len(plan.edges)):  # each region's cameras in its colour (far more pixels than its edge marker)
        c = (np.array(cmap(m)[:3]) * 255).round()
        assert (np.abs(px - c).max(axis=1) <= 2).sum() > 1000, f"region {m}'s cameras are not drawn"
