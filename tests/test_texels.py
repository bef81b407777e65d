"""Texel samples: every texel claimed once, overlaps counted."""

import numpy as np

from bake.mesh import (
    Mesh,
)
from bake.texels import texel_samples
from fixtures import shapes


def test_texels_of_a_tiled_square_are_each_claimed_exactly_once():
    # 32 x 32 quads, each split in two, tile [0, 1]^2; texel centres fall on shared edges.
    grid = shapes.plane(cells=32)
    samples = texel_samples(grid, size_px=64, samples=1)
    assert len(samples.texel) == 64 * 64 and len(np.unique(samples.texel)) == 64 * 64
    assert samples.overlapping == 0
    ss = texel_samples(grid, size_px=64, samples=4)
    assert len(ss.texel) == 4 * 64 * 64 and np.bincount(ss.texel).max() == 4
    # Barycentrics rebuild the texel centre.
    uv = (grid.uvs[grid.faces[samples.face]] * samples.barycentric[:, :, None]).sum(axis=1)
    row, col = np.divmod(samples.texel, 64)
    assert np.allclose(uv, np.stack([(col + 0.5) / 64, 1 - (row + 0.5) / 64], axis=1), atol=1e-12)


def test_texels_overlap_is_counted_and_given_to_the_first_face():
    stacked = shapes.plane(cells=1)
    twice = Mesh(stacked.positions, np.concatenate([stacked.faces, stacked.faces]), stacked.uvs)
    samples = texel_samples(twice, size_px=16)
    assert samples.overlapping == 256 and samples.face.max() == 1
