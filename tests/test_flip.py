"""bake.flip against flip-evaluator itself, on noise, render-like discs, tiny and odd shapes.

flip_error repeats the library's float32 operations in its order, with the same C library's powf,
expf and sqrtf, so the maps are expected equal to the last bit, not merely close: every
comparison below asserts a difference of exactly 0 (what was measured on every case) and prints
the largest difference it saw.
"""

import flip_evaluator
import numpy as np
import pytest
from numpy.typing import NDArray

import bake.flip
from bake.flip import PIXELS_PER_DEGREE, flip_error


def library_flip(reference: NDArray[np.floating], test: NDArray[np.floating]) -> NDArray[np.float32]:
    error = flip_evaluator.evaluate(
        np.ascontiguousarray(reference, dtype=np.float32),
        np.ascontiguousarray(test, dtype=np.float32),
        "LDR",
        inputsRGB=False,
        applyMagma=False,
        computeMeanError=False,
    )[0]
    return np.asarray(error, dtype=np.float32).reshape(reference.shape[:2])


def shaded_discs(height: int, width: int, shift: float = 0.0) -> NDArray[np.float32]:
    """A render-like frame: two diffusely shaded discs (orange, blue) on black, the first moved
    right and the second down by `shift` of the frame, so edges and smooth gradients differ."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    yy, xx = yy / height, xx / width
    image = np.zeros((height, width, 3), np.float32)
    for cx, cy, colour in ((0.3 + shift, 0.5, (0.9, 0.6, 0.3)), (0.7, 0.5 + shift, (0.2, 0.5, 0.9))):
        d2 = (xx - cx) ** 2 + (yy - cy) ** 2
        inside = d2 < 0.2**2
        shade = np.sqrt(np.clip(1 - d2 / 0.04, 0, 1))
        image[inside] = (shade[..., None] * np.array(colour, np.float32))[inside]
    return image


def _noise(height: int, width: int, seed: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    rng = np.random.default_rng(seed)
    return rng.random((height, width, 3), dtype=np.float32), rng.random((height, width, 3), dtype=np.float32)


def _one_channel(channel: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    rng = np.random.default_rng(10 + channel)
    reference = rng.random((40, 30, 3), dtype=np.float32)
    test = reference.copy()
    test[..., channel] = rng.random((40, 30), dtype=np.float32)
    return reference, test


def _out_of_range() -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Values below 0, above 1 and NaN: both clamp them (the library's clamp sends NaN to 0)."""
    rng = np.random.default_rng(3)
    reference = rng.normal(0.5, 0.7, (33, 21, 3)).astype(np.float32)
    test = reference + rng.normal(0.0, 0.1, reference.shape).astype(np.float32)
    reference.flat[[5, 400, 1000]] = np.nan
    return reference, test


CASES = {
    "noise 64x80": lambda: _noise(64, 80, seed=0),
    "discs 200x256": lambda: (shaded_discs(200, 256), shaded_discs(200, 256, 0.01)),
    "1x1": lambda: _noise(1, 1, seed=1),
    "2x3": lambda: _noise(2, 3, seed=2),
    "17x5, narrower than the filters": lambda: _noise(17, 5, seed=3),
    "3x140, a strip": lambda: (shaded_discs(3, 140), shaded_discs(3, 140, 0.05)),
    "only red differs": lambda: _one_channel(0),
    "only green differs": lambda: _one_channel(1),
    "only blue differs": lambda: _one_channel(2),
    "out of [0, 1] and NaN": _out_of_range,
}


@pytest.mark.parametrize("case", CASES)
def test_same_error_map_as_flip_evaluator(case):
    reference, test = CASES[case]()
    ours, theirs = flip_error(reference, test), library_flip(reference, test)
    worst = float(np.abs(ours.astype(np.float64) - theirs).max())
    mean_gap = abs(float(ours.mean(dtype=np.float64)) - float(theirs.mean(dtype=np.float64)))
    print(f"{case}: mean FLIP {theirs.mean():.4f}, max |diff| {worst:.3g}, mean diff {mean_gap:.3g}")
    assert ours.shape == theirs.shape and ours.dtype == np.float32
    assert worst == 0.0 and mean_gap == 0.0, f"max |diff| {worst:.3g}, mean diff {mean_gap:.3g}"


def test_identical_images_give_zero_everywhere():
    image = shaded_discs(50, 60)
    error = flip_error(image, image.copy())
    print(f"max error {error.max():.3g}")
    assert not error.any() and not library_flip(image, image).any()


def test_float64_and_strided_inputs_give_the_float32_result():
    reference, test = shaded_discs(48, 64), shaded_discs(48, 64, 0.02)
    wide = np.zeros((48, 128, 3))
    wide[:, ::2] = test  # every other column: a strided view
    assert np.array_equal(flip_error(reference.astype(np.float64), wide[:, ::2]), flip_error(reference, test))


def test_the_same_bits_whatever_the_thread_and_band_split(monkeypatch):
    reference, test = _noise(150, 70, seed=4)
    test[40:90] = reference[40:90]  # some rows agree, so the halos between bands matter
    two = flip_error(reference, test, threads=2)
    one = flip_error(reference, test, threads=1)
    monkeypatch.setattr(bake.flip, "ROWS_PER_BAND", 3)  # bands narrower than the filters' halo
    thin = flip_error(reference, test, threads=2)
    assert np.array_equal(one, two) and np.array_equal(one, thin)
    assert np.array_equal(one, library_flip(reference, test))


def test_filters_are_the_papers_at_67_pixels_per_degree():
    spatial, feature, _ = bake.flip._tables(PIXELS_PER_DEGREE)
    # CSF: 3 standard deviations of the widest Gaussian (b = 0.04 deg^2): 9.05 px -> radius 10;
    # features: 3 sigma, sigma = 0.041 deg = 2.75 px -> radius 9.
    assert PIXELS_PER_DEGREE == pytest.approx(0.7 * 3840 / 0.7 * np.pi / 180, rel=1e-6)
    assert spatial.shape == (4, 21) and feature.shape == (3, 19)
    # float32 sums of 19-21 weights: within a few ulps of their targets.
    assert spatial[:2].sum(axis=1) == pytest.approx([1, 1], abs=1e-6)
    cz = spatial[2].sum() ** 2 + spatial[3].sum() ** 2  # the 2-D sum of g1 g1 + g2 g2
    assert cz == pytest.approx(1, abs=1e-6)
    for weights in feature[1:]:
        assert weights[weights > 0].sum() == pytest.approx(1, abs=1e-6)
        assert weights[weights < 0].sum() == pytest.approx(-1, abs=1e-6)


@pytest.mark.parametrize(
    ("reference", "test", "message"),
    [
        (np.zeros((4, 4, 3)), np.zeros((4, 5, 3)), "expected the reference's shape"),
        (np.zeros((4, 4)), np.zeros((4, 4)), r"expected an \(H, W, 3\) RGB image"),
        (np.zeros((4, 4, 3)), np.zeros((4, 4, 4)), r"test: expected an \(H, W, 3\) RGB image"),
    ],
)
def test_refuses_mismatched_or_non_rgb_images(reference, test, message):
    with pytest.raises(ValueError, match=message):
        flip_error(reference, test)


def test_empty_image_gives_an_empty_map():
    assert flip_error(np.zeros((0, 7, 3)), np.zeros((0, 7, 3))).shape == (0, 7)
