"""Small argument checks shared by the package: bad input must fail loudly, naming the argument.

These run once, at a public boundary (a constructor, ``EKFSLAM.predict``/``update``, a model
function called by a learner). Internal calls use the unchecked kernels (``motion.odometry_step_unchecked``,
``measurement.observe_unchecked``, …), so the filter's inner loop does not pay for them again.
"""

from __future__ import annotations

import math
import numbers
import re

import numpy as np

_NUMERIC_KINDS = "iuf"          # numpy dtype kinds accepted as real numbers (not bool, complex, str, object)


def finite_scalar(value, name: str) -> float:
    """Return ``value`` as a float, or raise naming ``name`` if it is not a finite real number."""
    if isinstance(value, float):                      # the common case (float and np.float64), cheaply
        if math.isfinite(value):
            return float(value)
        raise ValueError(f"{name} must be finite, got {value}")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    if isinstance(value, np.ndarray) and value.dtype.kind not in _NUMERIC_KINDS:
        raise TypeError(f"{name} must be a real number, got an array of dtype {value.dtype}")
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 0 and arr.shape != (1,):
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}")
    out = float(arr.reshape(()))
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def nonnegative_scalar(value, name: str) -> float:
    out = finite_scalar(value, name)
    if out < 0:
        raise ValueError(f"{name} must be >= 0, got {out}")
    return out


def positive_scalar(value, name: str) -> float:
    out = finite_scalar(value, name)
    if out <= 0:
        raise ValueError(f"{name} must be > 0, got {out}")
    return out


def open_probability(value, name: str) -> float:
    """A probability strictly inside (0, 1): a χ² gate at 0 or 1 would accept nothing or everything."""
    out = finite_scalar(value, name)
    if not 0.0 < out < 1.0:
        raise ValueError(f"{name} must lie in (0, 1), got {out}")
    return out


def positive_int(value, name: str) -> int:
    """An integer ≥ 1 (not a bool, not a float that happens to be whole)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def boolean(value, name: str) -> bool:
    """A flag must be a real ``bool`` (``joseph='no'`` would otherwise be truthy)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
    return bool(value)


def finite_array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``value`` as a new float array of exactly ``shape`` with finite real entries, else raise.

    Strings, bools and complex numbers are rejected even where numpy would convert them silently.
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _NUMERIC_KINDS:
            raise TypeError(f"{name} must hold real numbers, got an array of dtype {value.dtype}")
    else:
        items = np.asarray(value, dtype=object).reshape(-1) if not isinstance(value, (str, bytes)) else [value]
        for v in items:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
                raise TypeError(f"{name} must hold real numbers with shape {shape}, found "
                                f"{type(v).__name__} {v!r}")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be numeric with shape {shape}: {exc}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def covariance(value, name: str, size: int, strict: bool = False) -> np.ndarray:
    """Return a symmetric positive semi-definite (``strict``: definite) ``size``x``size`` matrix, else raise."""
    arr = finite_array(value, name, (size, size))
    with np.errstate(over="ignore", invalid="ignore"):
        sym = 0.5 * (arr + arr.T)
        scale = max(1.0, float(np.max(np.abs(arr)))) if size else 1.0
        # the filter squares and sums such entries: a matrix near the float limit would overflow there
        if not (np.all(np.isfinite(sym)) and np.isfinite(scale * scale * size * 16.0)):
            raise ValueError(f"{name} is too large to compute with (entries up to {scale:.3g} overflow)")
    if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-12 * scale):
        raise ValueError(f"{name} must be symmetric")
    eig_min = float(np.min(np.linalg.eigvalsh(arr))) if size else 0.0
    if strict and eig_min <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {eig_min:.3g})")
    if eig_min < -1e-12 * scale:
        raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {eig_min:.3g})")
    return sym


def marker_id(value) -> int:
    """A marker id must be an integer (not a bool, not a float)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"marker_id must be an integer, got {type(value).__name__} {value!r}")
    return int(value)


def measurement_cov(Q) -> np.ndarray:
    """``Q`` must be a symmetric positive-definite 2x2 matrix."""
    if isinstance(Q, np.ndarray) and Q.dtype == np.float64 and Q.shape == (2, 2):
        # every update passes one: a clearly valid Q in floats (what covariance() would accept, by a margin)
        (a, b), (c, d) = Q.tolist()
        scale = max(1.0, abs(a), abs(b), abs(c), abs(d))
        if (math.isfinite(a + b + c + d) and math.isfinite(scale * scale * 32.0) and abs(b - c) <= 1e-12 * scale
                and a > 0 and d > 0 and a * d - b * c > 1e-6 * (a * d)):
            return 0.5 * (Q + Q.T)
    return covariance(Q, "Q", 2, strict=True)


# ------------------------------------------------------------------ numbers read from text (files, arguments)
#: the range of a signed 64-bit integer: what an integer column of a data file may hold at most
INT64_RANGE = (-(2 ** 63), 2 ** 63 - 1)
# ASCII digits only: Python's int()/float() also take "1_0" (as 10), full-width and other Unicode digits
INT_TEXT = re.compile(r"[+-]?[0-9]+", re.ASCII)
REAL_TEXT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
_NON_FINITE = {"nan", "inf", "infinity"}


def _bounded(v, text: str, where: str, lo, hi, unit: str):
    if lo is not None and v < lo or hi is not None and v > hi:
        lo_s, hi_s = ("" if b is None else str(b) if isinstance(b, int) else f"{b:g}" for b in (lo, hi))
        raise ValueError(f"{where} is {text}, outside the plausible range {lo_s}..{hi_s}{' ' + unit if unit else ''}")
    return v


def parse_int(text: str, where: str, lo: int | None = INT64_RANGE[0], hi: int | None = INT64_RANGE[1],
              unit: str = "") -> int:
    """An integer written in ASCII digits (``1_0``, ``6.5``, ``1e3`` are not), within ``lo..hi`` (default:
    int64, so it fits a numpy column). ``ValueError`` starting with ``where`` (file, row and column)."""
    s = str(text).strip()
    if not INT_TEXT.fullmatch(s):
        raise ValueError(f"{where}: {str(text)!r} is not an integer")
    v = int(s)
    if not INT64_RANGE[0] <= v <= INT64_RANGE[1]:
        raise ValueError(f"{where} is {s}, too large for a 64-bit integer")
    return _bounded(v, s, where, lo, hi, unit)


def parse_real(text: str, where: str, lo: float | None = None, hi: float | None = None, unit: str = "") -> float:
    """A finite decimal number (``1.5``, ``-2e-3``; not ``1_0``, ``nan``, ``inf``, ``0x10``, ``1e999``), within
    ``lo..hi`` when given. ``ValueError`` starting with ``where`` (file, row and column)."""
    s = str(text).strip()
    if not REAL_TEXT.fullmatch(s):
        if s.lower().lstrip("+-") in _NON_FINITE:
            raise ValueError(f"{where} is {str(text)!r} (NaN or infinite)")
        raise ValueError(f"{where}: {str(text)!r} is not a number")
    v = float(s)
    if not math.isfinite(v):
        raise ValueError(f"{where} is {s}, too large for a float (infinite)")
    return _bounded(v, s, where, lo, hi, unit)
