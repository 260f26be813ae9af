"""The report's browser check: headless Chromium passes a whole page and fails a missing image or a console error."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytestmark = pytest.mark.skipif(shutil.which("chromium") is None, reason="needs the chromium package")


def _page(tmp_path: Path, body: str) -> Path:
    Image.fromarray(np.full((8, 12, 3), 200, dtype=np.uint8)).save(tmp_path / "ok.png")
    p = tmp_path / "page.html"
    p.write_text(f'<!DOCTYPE html><html><head><meta charset="utf-8"><link rel="icon" href="data:,"></head>'
                 f"<body>{body}</body></html>")
    return p


def test_whole_page_passes_and_screenshot_is_written(tmp_path: Path) -> None:
    from radiant.experiments.browser_check import check_page

    shot = tmp_path / "shot.png"
    assert check_page(_page(tmp_path, '<img src="ok.png"><p>fine</p>'), shot) == []
    assert Image.open(shot).size[0] > 100


def test_missing_image_and_console_error_fail(tmp_path: Path) -> None:
    from radiant.experiments.browser_check import check_page, main

    problems = check_page(_page(tmp_path, '<img src="ok.png"><img src="gone.png">'))
    assert any("gone.png" in p for p in problems)
    page = _page(tmp_path, '<script>console.error("broken figure")</script>')
    assert any("broken figure" in p for p in check_page(page))
    assert main([str(page)]) == 1
