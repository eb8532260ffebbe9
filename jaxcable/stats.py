r"""Confidence intervals for the shares a failure study reports (pure NumPy).

A study's shares (clean recoveries, SP reached, ...) are binomial proportions over its states,
and two planning variants are run on *the same* states, so their difference is a difference of
paired proportions. This module gives both intervals and their text:

* :func:`wilson_interval`: the Wilson score interval of a share ``k / n`` (Wilson 1927;
  Newcombe 1998a, method 3);
* :func:`paired_difference`: Newcombe's hybrid score interval for the difference of two paired
  shares (Newcombe 1998b, method 10), from the Wilson intervals of the two shares and the
  correlation of the pairs;
* :func:`z_value`: the two-sided normal quantile of a confidence level;
* :func:`format_share`, :func:`format_diff`: ``"79.4 % [78.6, 80.2]"``,
  ``"+43.2 points [42.3, 44.1]"``.

References:
    E. B. Wilson, "Probable inference, the law of succession, and statistical inference",
    J. Am. Stat. Assoc. 22:209-212 (1927).

    R. G. Newcombe, "Two-sided confidence intervals for the single proportion: comparison of
    seven methods", Statistics in Medicine 17:857-872 (1998a).

    R. G. Newcombe, "Improved confidence intervals for the difference between binomial
    proportions based on paired data", Statistics in Medicine 17:2635-2650 (1998b).

No JAX and no SciPy: the normal quantile comes from :class:`statistics.NormalDist`.
"""

from __future__ import annotations

from statistics import NormalDist
from typing import NamedTuple

import numpy as np

__all__ = [
    "PairedDifference",
    "wilson_interval",
    "paired_difference",
    "z_value",
    "format_share",
    "format_diff",
]


def z_value(level: float = 0.95) -> float:
    r"""The two-sided standard-normal quantile of a confidence level:
    ``z = Phi^-1((1 + level) / 2)`` (1.959964 for 0.95), by :meth:`statistics.NormalDist.inv_cdf`.

    Raises ``ValueError`` unless ``0 < level < 1``.
    """
    level = float(level)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: expected a confidence level in (0, 1), got {level!r}")
    return NormalDist().inv_cdf(0.5 + 0.5 * level)


def wilson_interval(k, n, level: float = 0.95):
    r"""The Wilson score interval ``(lo, hi)`` of a binomial share ``p = k / n``.

    The interval holds the ``pi`` whose score test does not reject at ``level``
    (``|p - pi| <= z sqrt(pi (1 - pi) / n)``), i.e.

    .. math::

        \mathrm{lo}, \mathrm{hi} = \frac{2 n p + z^2 \mp z \sqrt{z^2 + 4 n p (1 - p)}}
                                          {2 (n + z^2)}

    with ``z = z_value(level)`` (Wilson 1927; Newcombe 1998a, method 3, without continuity
    correction). ``lo = 0`` exactly when ``k = 0`` and ``hi = 1`` when ``k = n``.

    Args:
        k: successes (scalars or arrays; broadcast with ``n``), ``0 <= k <= n``.
        n: trials; ``n == 0`` gives ``(nan, nan)``.
        level: the confidence level.

    Returns:
        ``(lo, hi)``: floats for scalar input, else arrays of the broadcast shape.
    """
    z = z_value(level)
    k, n = np.broadcast_arrays(np.asarray(k, float), np.asarray(n, float))
    if np.any(k < 0) or np.any(k > n):
        raise ValueError("k: expected 0 <= k <= n")
    with np.errstate(divide="ignore", invalid="ignore"):
        p = k / n
        denom = 2.0 * (n + z * z)
        centre = (2.0 * n * p + z * z) / denom
        half = z * np.sqrt(z * z + 4.0 * n * p * (1.0 - p)) / denom
    lo = np.where(k == 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    hi = np.where(k == n, 1.0, np.clip(centre + half, 0.0, 1.0))
    lo = np.where(n > 0, lo, np.nan)
    hi = np.where(n > 0, hi, np.nan)
    if lo.ndim == 0:
        return float(lo), float(hi)
    return lo, hi


class PairedDifference(NamedTuple):
    r"""The difference of two paired shares and its interval (:func:`paired_difference`).

    Attributes:
        diff: ``mean(x) - mean(y) = (only_x - only_y) / n``.
        lo, hi: the confidence interval of the difference (NaN when ``n == 0``).
        n: the number of paired states.
        only_x: states where ``x`` holds and ``y`` does not.
        only_y: states where ``y`` holds and ``x`` does not.
        both, neither: states where both / neither hold.
    """

    diff: float
    lo: float
    hi: float
    n: int
    only_x: int
    only_y: int
    both: int
    neither: int


def _scalar(a):
    a = np.asarray(a)
    if a.ndim:
        return a
    return int(a) if np.issubdtype(a.dtype, np.integer) else float(a)


def paired_difference(
    x, y, level: float = 0.95, *, mask=None, phi_correction: bool = True
) -> PairedDifference:
    r"""Newcombe's hybrid score interval (1998b, method 10) for ``mean(x) - mean(y)``, where
    ``x`` and ``y`` are boolean outcomes over the same states (two planning variants of one
    study).

    With the paired counts ``a = both``, ``b = only_x``, ``c = only_y``, ``d = neither``
    (``n = a + b + c + d``), the shares ``p1 = (a + b) / n``, ``p2 = (a + c) / n`` and their
    Wilson intervals ``(l1, u1)``, ``(l2, u2)`` (:func:`wilson_interval`), the difference
    ``D = p1 - p2 = (b - c) / n`` has the interval

    .. math::

        L = D - \sqrt{(p_1 - l_1)^2 - 2 \phi (p_1 - l_1)(u_2 - p_2) + (u_2 - p_2)^2}

        U = D + \sqrt{(p_2 - l_2)^2 - 2 \phi (p_2 - l_2)(u_1 - p_1) + (u_1 - p_1)^2}

    where ``phi`` estimates the correlation of the pairs, from ``A = ad - bc`` and the
    marginals ``M = (a + b)(c + d)(a + c)(b + d)``: ``phi = 0`` when ``M = 0``; otherwise, as
    in Newcombe's method 10, ``phi = max(A - n/2, 0) / sqrt(M)`` when ``A > 0`` and
    ``A / sqrt(M)`` when ``A <= 0`` (``phi_correction=False``: the plain phi coefficient
    ``A / sqrt(M)``). The interval lies in ``[-1, 1]``, always contains ``D``, and swapping
    ``x`` and ``y`` negates it.

    Args:
        x, y: boolean arrays of the same shape (the states along the last axis; leading axes
            give arrays of results).
        level: the confidence level.
        mask: optional boolean array (broadcast to ``x``): the states to use (e.g. the
            simulated ones); the others are ignored.
        phi_correction: apply Newcombe's continuity correction to ``phi`` (default).

    Returns:
        A :class:`PairedDifference` (NaN ``diff``, ``lo``, ``hi`` when no state is used).
    """
    x = np.asarray(x)
    y = np.asarray(y)
    if x.shape != y.shape:
        raise ValueError(f"x, y: expected the same shape, got {x.shape} and {y.shape}")
    if x.dtype != bool or y.dtype != bool:
        raise ValueError("x, y: expected boolean arrays (one outcome per state)")
    use = (
        np.ones(x.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), x.shape)
    )
    a = np.sum(x & y & use, axis=-1)
    b = np.sum(x & ~y & use, axis=-1)
    c = np.sum(~x & y & use, axis=-1)
    d = np.sum(~x & ~y & use, axis=-1)
    n = a + b + c + d
    l1, u1 = (np.asarray(v) for v in wilson_interval(a + b, n, level))
    l2, u2 = (np.asarray(v) for v in wilson_interval(a + c, n, level))
    af, bf, cf, df, nf = (np.asarray(v, float) for v in (a, b, c, d, n))
    with np.errstate(divide="ignore", invalid="ignore"):
        p1 = (af + bf) / nf
        p2 = (af + cf) / nf
        diff = (bf - cf) / nf
        big_a = af * df - bf * cf
        marg = (af + bf) * (cf + df) * (af + cf) * (bf + df)
        if phi_correction:
            big_a = np.where(big_a > 0, np.maximum(big_a - nf / 2.0, 0.0), big_a)
        phi = np.where(marg > 0, big_a / np.sqrt(np.where(marg > 0, marg, 1.0)), 0.0)
        dl1, du1 = p1 - l1, u1 - p1
        dl2, du2 = p2 - l2, u2 - p2
        lo = diff - np.sqrt(np.maximum(dl1**2 - 2.0 * phi * dl1 * du2 + du2**2, 0.0))
        hi = diff + np.sqrt(np.maximum(dl2**2 - 2.0 * phi * dl2 * du1 + du1**2, 0.0))
    lo = np.clip(lo, -1.0, 1.0)
    hi = np.clip(hi, -1.0, 1.0)
    return PairedDifference(
        diff=_scalar(diff),
        lo=_scalar(lo),
        hi=_scalar(hi),
        n=_scalar(n),
        only_x=_scalar(b),
        only_y=_scalar(c),
        both=_scalar(a),
        neither=_scalar(d),
    )


def _pct(value: float) -> float:
    """A share in percent rounded to one decimal, without a negative zero."""
    return round(100.0 * float(value), 1) + 0.0


def format_share(k: int, n: int, level: float = 0.95) -> str:
    r"""A share with its Wilson interval in percent, one decimal: ``"79.4 % [78.6, 80.2]"``
    (``"n/a"`` when ``n == 0``)."""
    if int(n) == 0:
        return "n/a"
    lo, hi = wilson_interval(int(k), int(n), level)
    return f"{_pct(int(k) / int(n)):.1f} % [{_pct(lo):.1f}, {_pct(hi):.1f}]"


def format_diff(pd: PairedDifference) -> str:
    r"""A difference of shares with its interval in percentage points, one decimal and a
    sign: ``"+43.2 points [42.3, 44.1]"`` (``"n/a"`` when no state was paired)."""
    if not np.isfinite(pd.diff):
        return "n/a"
    return f"{_pct(pd.diff):+.1f} points [{_pct(pd.lo):.1f}, {_pct(pd.hi):.1f}]"
