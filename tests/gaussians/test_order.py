"""radiant.gaussians.order: Morton order of Gaussian centres."""

import numpy as np
import pytest
import torch

from radiant.gaussians import morton_codes, spatial_order


def test_codes_interleave_x_y_z_bits() -> None:
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=np.float64)
    assert morton_codes(corners, bits=1).tolist() == list(range(8))  # x | y << 1 | z << 2
    # with 2 bits per axis the point (3, 0, 0) of a 4-wide box is x = 0b11 -> bits 0 and 3; y = 0b10 -> bit 4
    box = np.array([[0, 0, 0], [3, 3, 3], [3, 0, 0], [0, 2, 0]], dtype=np.float64)
    assert morton_codes(box, bits=2).tolist() == [0, 63, 0b1001, 0b10000]


def test_spatial_order_is_a_permutation_that_keeps_a_window_in_few_runs() -> None:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 100, 20000), rng.uniform(0, 100, 20000), rng.uniform(0, 2, 20000)])
    perm = spatial_order(torch.from_numpy(pts).float())
    assert perm.dtype == torch.int64 and sorted(perm.tolist()) == list(range(20000))
    ordered = pts[perm.numpy()]
    inside = (ordered[:, 0] > 30) & (ordered[:, 0] < 50) & (ordered[:, 1] > 40) & (ordered[:, 1] < 60)
    runs = int(np.count_nonzero(np.diff(inside.astype(np.int8)) == 1)) + int(inside[0])
    scattered = int(np.count_nonzero(np.diff(inside[rng.permutation(20000)].astype(np.int8)) == 1))
    assert inside.sum() > 500
    assert runs < scattered / 10 and runs < inside.sum() / 10  # a few runs of consecutive rows


def test_degenerate_and_bad_inputs() -> None:
    assert spatial_order(torch.zeros(0, 3)).tolist() == []
    assert spatial_order(torch.ones(5, 3)).tolist() == [0, 1, 2, 3, 4]  # all in one spot: ties by index
    flat = torch.tensor([[2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # zero-extent axes
    assert spatial_order(flat).tolist() == [1, 2, 0]
    thin = torch.tensor([[0.0, 0.0, 0.1], [10.0, 0.0, 0.0], [0.2, 0.0, 0.0]])  # height holds only low bits
    assert spatial_order(thin).tolist() == [0, 2, 1]
    with pytest.raises(ValueError, match="finite"):
        spatial_order(torch.tensor([[float("nan"), 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        morton_codes(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="bits"):
        morton_codes(np.zeros((3, 3)), bits=22)
