"""Polynomial coefficient vectors as the design functions take them (pure)."""
from __future__ import annotations

from typing import Sequence, Union

import numpy as np

from protocol.errors import ConfigError

#: a coefficient vector as the design functions take it: a list or an array
Coeffs = Union[Sequence[float], np.ndarray]


def as_poly(name: str, c: Sequence[float] | np.ndarray) -> np.ndarray:
    """``c`` as a 1-D float array, leading zeros trimmed (descending powers).

    Raises
    ------
    ConfigError
        Not numbers, empty, non-finite, or the zero polynomial (naming ``name``).
    """
    try:
        a = np.atleast_1d(np.asarray(c, dtype=float))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name} (={c!r}) must be a list of real coefficients") from err
    if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} (={c!r}) must be a non-empty list of finite coefficients")
    a = np.trim_zeros(a, "f")
    if a.size == 0:
        raise ConfigError(f"{name} (={c!r}) must not be the zero polynomial")
    return a
