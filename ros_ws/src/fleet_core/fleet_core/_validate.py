"""Boundary validation helpers: shapes are checked once, where data enters."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ShapeError

Vec3 = tuple[float, float, float]


def as_vector(value: Any, name: str, size: int = 3) -> NDArray[np.float64]:
    """Return ``value`` as a finite float64 vector of length ``size``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: expected {size} numbers, got {value!r}") from exc
    if arr.shape != (size,):
        raise ShapeError(f"{name}: expected shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name}: entries must be finite, got {arr.tolist()}")
    return arr


def as_matrix(value: Any, name: str, rows: int, cols: int) -> NDArray[np.float64]:
    """Return ``value`` as a finite float64 matrix of shape ``(rows, cols)``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: expected a {rows}x{cols} matrix, got {value!r}") from exc
    if arr.shape != (rows, cols):
        raise ShapeError(f"{name}: expected shape ({rows}, {cols}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name}: entries must be finite")
    return arr


def as_vec3(value: Any, name: str) -> Vec3:
    """Return ``value`` as a tuple of three Python floats (the kernels' format)."""
    arr = as_vector(value, name, 3)
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def as_finite(value: Any, name: str) -> float:
    """Return ``value`` as a finite Python float."""
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(out):
        raise ShapeError(f"{name}: must be finite, got {out}")
    return out
