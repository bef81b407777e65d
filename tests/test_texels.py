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


def test_samples_gathered_by_rows_or_strided_are_the_whole_samples_slices():
    # The bake's workers take rows, the deviation pilot every n-th sample: the same samples, to
    # the bit, as the whole arrays, for a mesh whose rows hold from none to many samples, and
    # for a subset of its faces (the mesh's face ids kept).
    torus = shapes.bumpy_torus(faces=2000)
    mesh = Mesh(
        torus.positions, torus.faces, uvs=np.column_stack([torus.positions[:, 0], torus.positions[:, 1]]) * 0.2 + 0.5
    )
    for faces in (None, np.arange(1, 2000, 3)):
        samples = texel_samples(mesh, size_px=96, samples=4, faces=faces)
        assert samples.count == len(samples.face) > 0 and samples.row_start[0] == 0
        for a, b in ((0, 96), (0, 1), (17, 40), (95, 96)):
            texel, face, barycentric = samples.rows(a, b)
            part = slice(samples.row_start[a], samples.row_start[b])
            assert np.array_equal(texel, samples.texel[part]) and np.array_equal(face, samples.face[part])
            assert np.array_equal(barycentric, samples.barycentric[part])
            assert np.all(texel // 96 >= a) and np.all(texel // 96 < b)
        for stride in (1, 7, 128):
            face, barycentric = samples.every(stride)
            assert np.array_equal(face, samples.face[::stride])
            assert np.array_equal(barycentric, samples.barycentric[::stride])
        covered = np.zeros(96 * 96, bool)
        covered[samples.texel] = True
        assert np.array_equal(samples.covered, covered.reshape(96, 96))
        if faces is not None:
            assert set(np.unique(samples.face)) <= set(faces.tolist())
