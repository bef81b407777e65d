"""Tokens of text mesh formats, for the numba scanners of the OFF and STL readers.

Numbers are recognised here and parsed by numpy's C parser afterwards, so every value a
scanner accepts rounds exactly as numpy (and trimesh) would round it.
"""

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba

__all__ = ["is_word", "is_number", "NAN", "INF", "INFINITY"]

_PLUS, _MINUS, _DOT = 43, 45, 46
NAN = np.frombuffer(b"nan", np.uint8)
INF = np.frombuffer(b"inf", np.uint8)
INFINITY = np.frombuffer(b"infinity", np.uint8)


@numba.njit(cache=True)
def is_word(data: NDArray[np.uint8], s: int, e: int, word: NDArray[np.uint8]) -> bool:
    """Whether data[s:e] spells `word` (lower case), in any case."""
    if e - s != word.shape[0]:
        return False
    for j in range(e - s):
        if data[s + j] | 32 != word[j]:
            return False
    return True


@numba.njit(cache=True)
def is_number(data: NDArray[np.uint8], s: int, e: int) -> bool:
    """Whether data[s:e] is a decimal float, nan, inf or infinity, signed or not: a subset of
    what numpy's parser takes, so a buffer of such tokens parses whole."""
    p = s
    if p < e and (data[p] == _PLUS or data[p] == _MINUS):
        p += 1
    if is_word(data, p, e, NAN) or is_word(data, p, e, INF) or is_word(data, p, e, INFINITY):
        return True
    digits = 0
    while p < e and 48 <= data[p] <= 57:
        p += 1
        digits += 1
    if p < e and data[p] == _DOT:
        p += 1
        while p < e and 48 <= data[p] <= 57:
            p += 1
            digits += 1
    if digits == 0:
        return False
    if p < e and data[p] | 32 == 101:  # e or E
        p += 1
        if p < e and (data[p] == _PLUS or data[p] == _MINUS):
            p += 1
        exponent = 0
        while p < e and 48 <= data[p] <= 57:
            p += 1
            exponent += 1
        if exponent == 0:
            return False
    return p == e
