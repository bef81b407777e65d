"""Per-pixel LDR-FLIP error (Andersson et al. 2020, "FLIP: A Difference Evaluator for Alternating
Images"): two (H, W, 3) linear RGB images in [0, 1] in, an (H, W) float32 error map in [0, 1] out,
0 where the two agree.

The numbers are flip-evaluator 1.7's, `evaluate(ref, test, "LDR", inputsRGB=False)` at its default
67.02 pixels per degree (0.7 m from a 0.7 m wide, 3840 px monitor). The constants, the filters and
the order of every float32 operation follow the library's `cpp/FLIP.h` (NVlabs/flip), step by step:

1. both images clamped to [0, 1], linear RGB -> XYZ (D65) -> YCxCz;
2. colour: Y, Cx and Cz blurred by the contrast sensitivity filters (a Gaussian each for Y and Cx,
   a sum of two for Cz, each Gaussian separable: the library's separatedConvolutions.pdf), back
   to linear RGB clamped to [0, 1], to CIELab with the Hunt adjustment (a and b times L / 100);
   the HyAB distance to the power 0.7, compressed to [0, 1] (the largest distance, green to
   blue, maps to 1; the first 40 % of it to [0, 0.95]);
3. features: Y / 116 + 16 / 116 filtered by a Gaussian's first derivative (edges) and second
   derivative (points), sigma 0.041 degrees, each sum of positive (negative) weights 1 (-1);
   dF = (max(|edge_ref - edge_test|, |point_ref - point_test|) / sqrt 2) ** 0.5;
4. error = dE ** (1 - dF).

Every 1-D pass clamps its reads to the image (edge pixels repeat), as the library does, so an
image smaller than the filters (1 x 1 included) is fine. Arithmetic is float32 throughout, summed
in the library's order, with the C library's powf, expf and sqrtf as it calls them: the maps agree
with flip-evaluator's to the last bit (every case in tests/test_flip.py, and 2048 x 2048 renders).

Measured on this project's 2-core machine (AMD EPYC, numba's cache warm, another job loading it
at times), wall seconds for a render-like pair of shaded discs, flip-evaluator (on its 2 OpenMP
threads) -> this module: 512 x 512 0.155 -> 0.011, 1400 x 1400 1.04 -> 0.074, 2048 x 2048
2.26 -> 0.167 (CPU 4.3 s -> 0.32 s). The library runs each 1-D pass over whole intermediate
images of 3-float pixels, clamping every tap's index, in scalar SSE2 code; here each thread takes
bands of rows, keeps the horizontal passes of the last 2 r + 1 rows in a ring that stays in cache
for the vertical passes, and every 1-D filter is a SIMD loop along a row. What remains is half
filters, half the per-pixel colour and feature arithmetic (9 powf a pixel; 2048 x 2048 on one
thread: 0.16 s and 0.17 s).
"""

import math
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.parallel import default_threads, even_spans, run_spans

__all__ = ["PIXELS_PER_DEGREE", "flip_error"]

_f32 = np.float32
# A float32 scalar in the kernels: numba types it so, where mypy would see numpy scalars and
# Python floats mixed (math.pow returns float) and could not follow.
_F32 = Any

# The library's default viewing: 0.7 m from a 0.7 m wide monitor of 3840 px, in float32 as it
# computes it (67.020645).
_PI = _f32(3.14159265358979)
PIXELS_PER_DEGREE = float(_f32(0.7) * (_f32(3840.0) / _f32(0.7)) * (_PI / _f32(180.0)))

# The paper's constants: colour exponent qc, compression knee pc and its target pt, the feature
# filter's width in degrees w, the feature exponent qf.
_QC, _PC, _PT, _W, _QF = _f32(0.7), _f32(0.4), _f32(0.95), _f32(0.082), _f32(0.5)

# The contrast sensitivity functions as sums of Gaussians a sqrt(pi / b) exp(-pi^2 x^2 / b)
# (x in degrees): one for Y and for Cx, two for Cz (the paper's Table 1).
_CSF_A1 = (_f32(1.0), _f32(1.0), _f32(34.1))
_CSF_B1 = (_f32(0.0047), _f32(0.0053), _f32(0.04))
_CSF_A2 = (_f32(0.0), _f32(0.0), _f32(13.5))
_CSF_B2 = (_f32(1.0e-5), _f32(1.0e-5), _f32(0.025))

# Linear RGB -> XYZ (D65), each coefficient the float32 quotient the library writes; and back.
_RGB_TO_XYZ = (
    _f32(10135552.0) / _f32(24577794.0),
    _f32(8788810.0) / _f32(24577794.0),
    _f32(4435075.0) / _f32(24577794.0),
    _f32(2613072.0) / _f32(12288897.0),
    _f32(8788810.0) / _f32(12288897.0),
    _f32(887015.0) / _f32(12288897.0),
    _f32(1425312.0) / _f32(73733382.0),
    _f32(8788810.0) / _f32(73733382.0),
    _f32(70074185.0) / _f32(73733382.0),
)
_XYZ_TO_RGB = tuple(
    _f32(c)
    for c in (
        3.241003275, -1.537398934, -0.498615861,
        -0.969224334, 1.875930071, 0.041554224,
        0.055639423, -0.204011202, 1.057148933,
    )
)  # fmt: skip
_WHITE = (_f32(0.950428545), _f32(1.0), _f32(1.088900371))  # D65
_INV_WHITE = (_f32(1.052156925), _f32(1.0), _f32(0.918357670))

# CIELab's f(t): t^(1/3) above (6/29)^3, the line t / (3 (6/29)^2) + 4/29 below.
_DELTA = _f32(6.0) / _f32(29.0)
_DELTA_CUBE = _DELTA * (_DELTA * _DELTA)
_LAB_SLOPE = _f32(1.0) / (_f32(3.0) * (_DELTA * _DELTA))
_LAB_OFFSET = _f32(4.0) / _f32(29.0)

_ZERO, _ONE, _TWO, _HUNDREDTH = _f32(0.0), _f32(1.0), _f32(2.0), _f32(0.01)
_L16, _L116, _A500, _B200 = _f32(16.0), _f32(116.0), _f32(500.0), _f32(200.0)
_ONE_OVER_116, _SIXTEEN_OVER_116 = _f32(1.0) / _f32(116.0), _f32(16.0) / _f32(116.0)
_INV_SQRT2 = _ONE / np.sqrt(_TWO)

# pow's exponents travel in an array, as run-time values: with a constant 0.5 LLVM rewrites
# pow(x, 0.5) as sqrt(x), which differs from powf (and the library) in the last bit for about 1
# value in 1600 (measured); and pow of two constants would be folded by LLVM in double precision.
_THIRD, _POW_QC, _POW_QF, _CMAX, _PCCMAX = range(5)

# Planes of the ring of horizontally filtered rows, per image (7 each, the test's after the
# reference's): Y, Cx, Cz by its two Gaussians (the CSF), then normalised Y by the Gaussian's
# first derivative, its second derivative and the Gaussian itself (the features).
_H_Y, _H_CX, _H_CZ1, _H_CZ2, _H_DX, _H_DDX, _H_G = range(7)
# The vertical passes' sums, per image (8 each): the CSF-filtered Y, Cx, Cz1, Cz2, and the
# derivatives dx, ddx (x-derivative across, Gaussian down), dy, ddy (Gaussian across, derivative down).
_V_Y, _V_CX, _V_CZ1, _V_CZ2, _V_DX, _V_DDX, _V_DY, _V_DDY = range(8)

# Rows a thread filters at a time; each band filters 2 r = 20 rows more horizontally than it
# keeps (its halo), 16 % of 128.
ROWS_PER_BAND = 128


def flip_error(
    reference: NDArray[np.floating], test: NDArray[np.floating], *, threads: int | None = None
) -> NDArray[np.float32]:
    """(H, W) per-pixel LDR-FLIP error of `test` against `reference`, both (H, W, 3) linear RGB.

    Parameters
    ----------
    reference, test : (H, W, 3) float
        Linear RGB (not sRGB); values outside [0, 1] are clamped, as flip-evaluator does.
    threads : int, optional
        Threads to split the rows over (default: every core); the result does not depend on it.

    Returns
    -------
    (H, W) float32
        0 where the images agree, up to 1; what flip-evaluator's `evaluate(reference, test, "LDR",
        inputsRGB=False, applyMagma=False)[0]` returns, at its default 67.02 pixels per degree.
    """
    ref, tst = _as_image(reference, "reference"), _as_image(test, "test")
    if ref.shape != tst.shape:
        raise ValueError(f"test: expected the reference's shape {ref.shape}, found {tst.shape}")
    height, width = ref.shape[:2]
    out = np.zeros((height, width), np.float32)
    if out.size == 0:
        return out
    spatial, feature, constants = _tables(PIXELS_PER_DEGREE)
    threads = default_threads() if threads is None else threads
    run_spans(
        lambda a, b: _flip_rows(ref, tst, a, b, spatial, feature, constants, out),
        even_spans(height, _band_rows(height, threads)),
        threads=threads,
    )
    return out


def _as_image(image: NDArray[np.floating], name: str) -> NDArray[np.float32]:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name}: expected an (H, W, 3) RGB image, found shape {image.shape}")
    return np.ascontiguousarray(image, dtype=np.float32)


def _band_rows(height: int, threads: int) -> int:
    """Rows per band: bands of about ROWS_PER_BAND rows, as many as a multiple of `threads`, so
    the threads end together."""
    bands = threads * max(1, round(height / (threads * ROWS_PER_BAND)))
    return -(-height // bands)


@cache
def _tables(ppd: float) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """The library's filters at `ppd` pixels per degree: (4, 2 r + 1) CSF weights (Y, Cx, and
    Cz's two Gaussians) and (3, 2 f + 1) feature weights (Gaussian, first and second derivative);
    and the float32 constants indexed by _THIRD ... _PCCMAX."""
    ppd32 = _f32(ppd)
    # The widest Gaussian (b = 0.04) out to 3 standard deviations: 10 px at 67 ppd.
    widest = max(*_CSF_B1, *_CSF_B2)
    radius = int(math.ceil(_f32(3.0) * np.sqrt(widest / (_TWO * (_PI * _PI))) * ppd32))
    sigma = _f32(0.5) * _W * ppd32  # 2.75 px at 67 ppd, 3 sigma: 9 px
    spatial = _spatial_filters(ppd32, radius)
    feature = _feature_filter(sigma, int(math.ceil(_f32(3.0) * sigma)))
    constants = np.zeros(5, np.float32)
    constants[_THIRD], constants[_POW_QC], constants[_POW_QF] = _ONE / _f32(3.0), _QC, _QF
    green, blue = np.array([0.0, 1.0, 0.0], np.float32), np.array([0.0, 0.0, 1.0], np.float32)
    constants[_CMAX] = _max_distance(green, blue, constants)
    constants[_PCCMAX] = _PC * constants[_CMAX]
    for array in (spatial, feature, constants):
        array.flags.writeable = False
    return spatial, feature, constants


@numba.njit(nogil=True, cache=True)
def _spatial_filters(ppd: _F32, radius: int) -> NDArray[np.float32]:
    """(4, 2 radius + 1) weights of the CSF Gaussians at pixel offsets -radius .. radius: Y and
    Cx each summing to 1, and Cz's two square-rooted terms, scaled together so the 2-D filter
    g1(x) g1(y) + g2(x) g2(y) they make sums to 1."""
    pi, pi_sq = _PI, _PI * _PI
    weights = np.zeros((4, 2 * radius + 1), np.float32)
    for i in range(2 * radius + 1):
        x = np.float32(i - radius) * (_ONE / ppd)
        x2 = x * x
        for c in range(2):  # Y, Cx: a sqrt(pi / b) exp(-pi^2 x^2 / b), a = 1
            a, b = _CSF_A1[c], _CSF_B1[c]
            weights[c, i] = a * math.sqrt(pi / b) * math.exp(-pi_sq * x2 / b)
        # Cz: the square root of each term's amplitude, one term per 1-D pass.
        a1, b1, a2, b2 = _CSF_A1[2], _CSF_B1[2], _CSF_A2[2], _CSF_B2[2]
        weights[2, i] = math.sqrt(a1 * math.sqrt(pi / b1)) * math.exp(-pi_sq * x2 / b1)
        weights[3, i] = math.sqrt(a2 * math.sqrt(pi / b2)) * math.exp(-pi_sq * x2 / b2)
    sums = np.zeros(4, np.float32)
    for i in range(2 * radius + 1):  # summed in the library's order
        for c in range(4):
            sums[c] += weights[c, i]
    scale_y, scale_cx = _ONE / sums[0], _ONE / sums[1]
    scale_cz = _ONE / math.sqrt(sums[2] * sums[2] + sums[3] * sums[3])
    for i in range(2 * radius + 1):
        weights[0, i] *= scale_y
        weights[1, i] *= scale_cx
        weights[2, i] *= scale_cz
        weights[3, i] *= scale_cz
    return weights


@numba.njit(nogil=True, cache=True)
def _feature_filter(sigma: _F32, radius: int) -> NDArray[np.float32]:
    """(3, 2 radius + 1) weights at pixel offsets -radius .. radius: a Gaussian summing to 1,
    its first and its second derivative, each with positive weights summing to 1 and negative
    ones to -1."""
    weights = np.zeros((3, 2 * radius + 1), np.float32)
    g_sum = d_pos = d_neg = dd_pos = dd_neg = _ZERO
    for i in range(2 * radius + 1):
        x = np.float32(i - radius)
        g = math.exp(-(x * x) / (_TWO * sigma * sigma))
        dg = -x * g
        ddg = (x * x / (sigma * sigma) - _ONE) * g
        g_sum += g
        if dg > _ZERO:
            d_pos += dg
        else:
            d_neg -= dg
        if ddg > _ZERO:
            dd_pos += ddg
        else:
            dd_neg -= ddg
        weights[0, i], weights[1, i], weights[2, i] = g, dg, ddg
    for i in range(2 * radius + 1):
        weights[0, i] /= g_sum
        weights[1, i] /= d_pos if weights[1, i] > _ZERO else d_neg
        weights[2, i] /= dd_pos if weights[2, i] > _ZERO else dd_neg
    return weights


@numba.njit(nogil=True, cache=True)
def _max_distance(green: NDArray[np.float32], blue: NDArray[np.float32], constants: NDArray[np.float32]) -> _F32:
    """cmax: the HyAB distance from pure green to pure blue (Hunt-adjusted), to the power qc. The
    colours come in arrays so that LLVM cannot fold their cube roots at compile time (in double
    precision): powf computes them, as in the library."""
    l1, a1, b1 = _rgb_to_lab_hunt(green[0], green[1], green[2], constants[_THIRD])
    l2, a2, b2 = _rgb_to_lab_hunt(blue[0], blue[1], blue[2], constants[_THIRD])
    return math.pow(_hyab(l1, a1, b1, l2, a2, b2), constants[_POW_QC])


@numba.njit(nogil=True, cache=True)
def _clamp01(v: _F32) -> _F32:
    """min(max(v, 0), 1) as the library's macros compare (NaN -> 0)."""
    v = v if v > _ZERO else _ZERO
    return _ONE if v > _ONE else v


@numba.njit(nogil=True, cache=True)
def _rgb_to_xyz(r: _F32, g: _F32, b: _F32) -> tuple[_F32, _F32, _F32]:
    m = _RGB_TO_XYZ
    return m[0] * r + m[1] * g + m[2] * b, m[3] * r + m[4] * g + m[5] * b, m[6] * r + m[7] * g + m[8] * b


@numba.njit(nogil=True, cache=True)
def _lab_f(t: _F32, third: _F32) -> _F32:
    return math.pow(t, third) if t > _DELTA_CUBE else _LAB_SLOPE * t + _LAB_OFFSET


@numba.njit(nogil=True, cache=True)
def _rgb_to_lab_hunt(r: _F32, g: _F32, b: _F32, third: _F32) -> tuple[_F32, _F32, _F32]:
    """Linear RGB -> CIELab (D65), then the Hunt adjustment: a and b times 0.01 L."""
    x, y, z = _rgb_to_xyz(r, g, b)
    fx = _lab_f(x * _INV_WHITE[0], third)
    fy = _lab_f(y * _INV_WHITE[1], third)
    fz = _lab_f(z * _INV_WHITE[2], third)
    lum = _L116 * fy - _L16
    return lum, _HUNDREDTH * lum * (_A500 * (fx - fy)), _HUNDREDTH * lum * (_B200 * (fy - fz))


@numba.njit(nogil=True, cache=True)
def _ycxcz_to_lab_hunt(y: _F32, cx: _F32, cz: _F32, third: _F32) -> tuple[_F32, _F32, _F32]:
    """A filtered YCxCz colour -> XYZ -> linear RGB clamped to [0, 1] -> Hunt-adjusted CIELab."""
    yy = (y + _L16) / _L116
    x, z = (yy + cx / _A500) * _WHITE[0], (yy - cz / _B200) * _WHITE[2]
    yy = yy * _WHITE[1]
    m = _XYZ_TO_RGB
    r = _clamp01(m[0] * x + m[1] * yy + m[2] * z)
    g = _clamp01(m[3] * x + m[4] * yy + m[5] * z)
    b = _clamp01(m[6] * x + m[7] * yy + m[8] * z)
    return _rgb_to_lab_hunt(r, g, b, third)


@numba.njit(nogil=True, cache=True)
def _hyab(l1: _F32, a1: _F32, b1: _F32, l2: _F32, a2: _F32, b2: _F32) -> _F32:
    """HyAB: city-block distance in L plus Euclidean distance in (a, b)."""
    return abs(l1 - l2) + math.sqrt((a1 - a2) * (a1 - a2) + (b1 - b2) * (b1 - b2))


@numba.njit(nogil=True, cache=True)
def _to_ycxcz_row(image: NDArray[np.float32], row: int, pad: NDArray[np.float32], margin: int) -> None:
    """Row `row` of `image`, clamped to [0, 1], as YCxCz into pad[0:3, margin:margin + W] and its Y
    normalised to [0, 1] into pad[3]; the margins repeat the edge pixels (the clamped reads)."""
    width = image.shape[1]
    for i in range(width):
        r, g, b = _clamp01(image[row, i, 0]), _clamp01(image[row, i, 1]), _clamp01(image[row, i, 2])
        x, y, z = _rgb_to_xyz(r, g, b)
        x, y, z = x * _INV_WHITE[0], y * _INV_WHITE[1], z * _INV_WHITE[2]
        lum = _L116 * y - _L16
        pad[0, margin + i] = lum
        pad[1, margin + i] = _A500 * (x - y)
        pad[2, margin + i] = _B200 * (y - z)
        pad[3, margin + i] = lum * _ONE_OVER_116 + _SIXTEEN_OVER_116
    for c in range(4):
        for i in range(margin):
            pad[c, i] = pad[c, margin]
            pad[c, margin + width + i] = pad[c, margin + width - 1]


@numba.njit(nogil=True, cache=True)
def _filter_row(src: NDArray[np.float32], start: int, weights: NDArray[np.float32], dst: NDArray[np.float32]) -> None:
    """dst[x] = sum over k of weights[k] src[start + x + k], summed from k = 0 up as the library
    sums (float32 addition is not associative); a SIMD loop over x for each k."""
    n = dst.size
    dst[:] = _ZERO
    for k in range(weights.size):
        w = weights[k]
        s = src[start + k : start + k + n]
        for x in range(n):
            dst[x] += w * s[x]


@numba.njit(nogil=True, cache=True)
def _filter_column(
    ring: NDArray[np.float32], plane: int, row: int, height: int, weights: NDArray[np.float32], dst: NDArray[np.float32]
) -> None:
    """dst[x] = sum over k of weights[k] times row row + k - r (clamped to the image) of `plane`
    in the ring, which holds image row i in slot i % slots."""
    radius, slots, n = weights.size // 2, ring.shape[0], dst.size
    dst[:] = _ZERO
    for k in range(weights.size):
        w = weights[k]
        s = ring[min(max(row + k - radius, 0), height - 1) % slots, plane]
        for x in range(n):
            dst[x] += w * s[x]


@numba.njit(nogil=True, cache=True)
def _filter_across(
    image: NDArray[np.float32],
    row: int,
    pad: NDArray[np.float32],
    spatial: NDArray[np.float32],
    feature: NDArray[np.float32],
    planes: NDArray[np.float32],
) -> None:
    """The horizontal passes of one image row into its 7 planes: (7, W) `planes`."""
    margin = (pad.shape[1] - planes.shape[1]) // 2
    _to_ycxcz_row(image, row, pad, margin)
    s, f = margin - spatial.shape[1] // 2, margin - feature.shape[1] // 2
    _filter_row(pad[0], s, spatial[0], planes[_H_Y])
    _filter_row(pad[1], s, spatial[1], planes[_H_CX])
    _filter_row(pad[2], s, spatial[2], planes[_H_CZ1])
    _filter_row(pad[2], s, spatial[3], planes[_H_CZ2])
    _filter_row(pad[3], f, feature[1], planes[_H_DX])
    _filter_row(pad[3], f, feature[2], planes[_H_DDX])
    _filter_row(pad[3], f, feature[0], planes[_H_G])


@numba.njit(nogil=True, cache=True)
def _filter_down(
    ring: NDArray[np.float32],
    first: int,
    row: int,
    height: int,
    spatial: NDArray[np.float32],
    feature: NDArray[np.float32],
    sums: NDArray[np.float32],
) -> None:
    """The vertical passes at one row of the image whose planes start at ring plane `first`,
    into its 8 rows of `sums`."""
    _filter_column(ring, first + _H_Y, row, height, spatial[0], sums[_V_Y])
    _filter_column(ring, first + _H_CX, row, height, spatial[1], sums[_V_CX])
    _filter_column(ring, first + _H_CZ1, row, height, spatial[2], sums[_V_CZ1])
    _filter_column(ring, first + _H_CZ2, row, height, spatial[3], sums[_V_CZ2])
    _filter_column(ring, first + _H_DX, row, height, feature[0], sums[_V_DX])
    _filter_column(ring, first + _H_DDX, row, height, feature[0], sums[_V_DDX])
    _filter_column(ring, first + _H_G, row, height, feature[1], sums[_V_DY])
    _filter_column(ring, first + _H_G, row, height, feature[2], sums[_V_DDY])


@numba.njit(nogil=True, cache=True)
def _error_row(
    ref: NDArray[np.float32], tst: NDArray[np.float32], constants: NDArray[np.float32], out: NDArray[np.float32]
) -> None:
    """One row of FLIP error from the two images' vertical sums (8, W) each."""
    third, qc, qf = constants[_THIRD], constants[_POW_QC], constants[_POW_QF]
    cmax, pccmax = constants[_CMAX], constants[_PCCMAX]
    below, above = _PT / pccmax, _ONE - _PT
    for x in range(out.size):
        l1, a1, b1 = _ycxcz_to_lab_hunt(ref[_V_Y, x], ref[_V_CX, x], ref[_V_CZ1, x] + ref[_V_CZ2, x], third)
        l2, a2, b2 = _ycxcz_to_lab_hunt(tst[_V_Y, x], tst[_V_CX, x], tst[_V_CZ1, x] + tst[_V_CZ2, x], third)
        colour = math.pow(_hyab(l1, a1, b1, l2, a2, b2), qc)
        if colour < pccmax:
            colour = colour * below
        else:
            colour = _PT + ((colour - pccmax) / (cmax - pccmax)) * above
        edge = abs(
            math.sqrt(ref[_V_DX, x] * ref[_V_DX, x] + ref[_V_DY, x] * ref[_V_DY, x])
            - math.sqrt(tst[_V_DX, x] * tst[_V_DX, x] + tst[_V_DY, x] * tst[_V_DY, x])
        )
        point = abs(
            math.sqrt(ref[_V_DDX, x] * ref[_V_DDX, x] + ref[_V_DDY, x] * ref[_V_DDY, x])
            - math.sqrt(tst[_V_DDX, x] * tst[_V_DDX, x] + tst[_V_DDY, x] * tst[_V_DDY, x])
        )
        feature = math.pow(_INV_SQRT2 * (edge if edge > point else point), qf)
        out[x] = math.pow(colour, _ONE - feature)


@numba.njit(nogil=True, cache=True)
def _flip_rows(
    reference: NDArray[np.float32],
    test: NDArray[np.float32],
    start: int,
    stop: int,
    spatial: NDArray[np.float32],
    feature: NDArray[np.float32],
    constants: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    """Rows [start, stop) of the FLIP error map into `out`. The horizontal passes of an image
    row go into a ring of 2 m + 1 rows (m: the wider filter's radius), each computed once per
    band, as soon as the vertical passes of the band's next row need it; a band starts m rows
    early (its halo). Each pixel's sums run in the library's order, so the band split never
    changes a bit."""
    height, width = reference.shape[0], reference.shape[1]
    margin = max(spatial.shape[1], feature.shape[1]) // 2
    slots = 2 * margin + 1
    ring = np.zeros((slots, 14, width), np.float32)
    pad = np.zeros((4, width + 2 * margin), np.float32)
    sums = np.zeros((2, 8, width), np.float32)
    ready = max(0, start - margin)  # the next image row to filter across
    for row in range(start, stop):
        while ready < min(height, row + margin + 1):
            slot = ready % slots
            _filter_across(reference, ready, pad, spatial, feature, ring[slot, 0:7])
            _filter_across(test, ready, pad, spatial, feature, ring[slot, 7:14])
            ready += 1
        _filter_down(ring, 0, row, height, spatial, feature, sums[0])
        _filter_down(ring, 7, row, height, spatial, feature, sums[1])
        _error_row(sums[0], sums[1], constants, out[row])
