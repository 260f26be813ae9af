"""radiant.figures.save_figure: one atomic figure writer for every layer."""

from __future__ import annotations

from pathlib import Path

import pytest
from PIL import Image

from radiant.figures import save_figure


def test_save_figure_writes_a_png_at_the_dpi_and_replaces_the_old_file(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = tmp_path / "sub" / "fig.png"
    path.parent.mkdir()
    path.write_bytes(b"old")
    fig, ax = plt.subplots(figsize=(2, 1))
    ax.plot([0, 1], [0, 1])
    assert save_figure(fig, path, dpi=50) == path
    small = Image.open(path).size
    save_figure(fig, path, dpi=100)
    large = Image.open(path).size
    plt.close(fig)
    assert large[0] > 1.8 * small[0]  # the dpi is honoured (tight box: not exactly 2x)
    assert sorted(p.name for p in path.parent.iterdir()) == ["fig.png"]


def test_failed_save_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    class Broken:
        def savefig(self, fname: str | Path, *, dpi: float, bbox_inches: str) -> None:
            Path(fname).write_bytes(b"half")
            raise RuntimeError("renderer failed")

    path = tmp_path / "fig.png"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="renderer failed"):
        save_figure(Broken(), path)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]
