"""jaxcable.report.stats: Wilson intervals against SciPy, Newcombe's paired-difference interval
(coverage by Monte Carlo, symmetry, degenerate cases) and the text formats. Pure NumPy; fast."""

import ast
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from jaxcable.report import stats
from jaxcable.report.stats import (
    PairedDifference,
    format_diff,
    format_share,
    paired_difference,
    wilson_interval,
    z_value,
)


def test_module_imports_no_jax_or_scipy():
    tree = ast.parse(Path(stats.__file__).read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add((node.module or "").split(".")[0])
    assert not names & {"jax", "jaxlib", "scipy"}, names


@pytest.mark.parametrize("level", [0.8, 0.95, 0.99])
def test_z_value(level):
    assert z_value(level) == pytest.approx(scipy.stats.norm.ppf(0.5 + level / 2), rel=1e-12)


@pytest.mark.parametrize("level", [0.0, 1.0, -0.1, 1.5])
def test_z_value_rejects_bad_levels(level):
    with pytest.raises(ValueError, match="level"):
        z_value(level)


def _random_kn(count, seed):
    rng = np.random.default_rng(seed)
    n = rng.integers(1, 5000, count)
    k = np.minimum((rng.random(count) * (n + 1)).astype(int), n)
    # Make sure the edges are there.
    k[:20], k[20:40] = 0, n[20:40]
    n[40:50] = 1
    k[40:45], k[45:50] = 0, 1
    return k, n


@pytest.mark.parametrize("level", [0.95, 0.9])
def test_wilson_matches_scipy(level):
    k, n = _random_kn(300, seed=11)
    lo, hi = wilson_interval(k, n, level)
    assert lo.shape == hi.shape == (300,)
    for ki, ni, li, hi_ in zip(k, n, lo, hi, strict=True):
        ci = scipy.stats.binomtest(int(ki), int(ni)).proportion_ci(
            confidence_level=level, method="wilson"
        )
        assert li == pytest.approx(ci.low, abs=1e-12)
        assert hi_ == pytest.approx(ci.high, abs=1e-12)
    assert np.all(lo[k == 0] == 0.0) and np.all(hi[k == n] == 1.0)
    assert np.all((lo <= k / n) & (k / n <= hi))


def test_wilson_scalar_and_empty():
    lo, hi = wilson_interval(7940, 10000)
    assert isinstance(lo, float) and isinstance(hi, float)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (78.6, 80.2)
    assert all(np.isnan(v) for v in wilson_interval(0, 0))
    lo, hi = wilson_interval(np.array([0, 3]), np.array([0, 4]))
    assert np.isnan(lo[0]) and np.isnan(hi[0]) and np.isfinite(lo[1]) and np.isfinite(hi[1])
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


def _pairs(both, only_x, only_y, neither):
    x = np.array([1] * both + [1] * only_x + [0] * only_y + [0] * neither, bool)
    y = np.array([1] * both + [0] * only_x + [1] * only_y + [0] * neither, bool)
    return x, y


def _newcombe_reference(a, b, c, d, level=0.95):
    """Method 10 written out in scalars from the formulas of Newcombe (1998b)."""
    n = a + b + c + d
    z = scipy.stats.norm.ppf(0.5 + level / 2)

    def wilson(k):
        p = k / n
        centre = (2 * n * p + z * z) / (2 * (n + z * z))
        half = z * np.sqrt(z * z + 4 * n * p * (1 - p)) / (2 * (n + z * z))
        return centre - half, centre + half

    p1, p2 = (a + b) / n, (a + c) / n
    (l1, u1), (l2, u2) = wilson(a + b), wilson(a + c)
    marg = (a + b) * (c + d) * (a + c) * (b + d)
    big_a = a * d - b * c
    if marg == 0:
        phi = 0.0
    elif big_a > 0:
        phi = max(big_a - n / 2, 0) / np.sqrt(marg)
    else:
        phi = big_a / np.sqrt(marg)
    dd = p1 - p2
    lo = dd - np.sqrt((p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2)
    hi = dd + np.sqrt((p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1) ** 2)
    return dd, lo, hi


@pytest.mark.parametrize(
    "counts", [(36, 12, 2, 0), (263, 15, 3, 22), (3620, 4318, 3, 2059), (5, 0, 0, 5), (1, 1, 7, 12)]
)
def test_paired_difference_counts_and_formula(counts):
    x, y = _pairs(*counts)
    pd = paired_difference(x, y)
    assert isinstance(pd, PairedDifference)
    assert (pd.both, pd.only_x, pd.only_y, pd.neither, pd.n) == (*counts, sum(counts))
    assert pd.diff == pytest.approx(x.mean() - y.mean(), abs=1e-15)
    dd, lo, hi = _newcombe_reference(*counts)
    assert (pd.diff, pd.lo, pd.hi) == pytest.approx((dd, lo, hi), abs=1e-12)
    assert -1 <= pd.lo <= pd.diff <= pd.hi <= 1


def test_paired_difference_symmetry():
    rng = np.random.default_rng(3)
    for _ in range(50):
        n = int(rng.integers(1, 300))
        x, y = rng.random(n) < rng.random(), rng.random(n) < rng.random()
        pxy, pyx = paired_difference(x, y), paired_difference(y, x)
        assert pyx.diff == pytest.approx(-pxy.diff, abs=1e-15)
        assert pyx.lo == pytest.approx(-pxy.hi, abs=1e-12)
        assert pyx.hi == pytest.approx(-pxy.lo, abs=1e-12)
        assert (pyx.only_x, pyx.only_y) == (pxy.only_y, pxy.only_x)


@pytest.mark.parametrize("value", [True, False])
def test_paired_difference_all_equal(value):
    x = np.full(200, value)
    pd = paired_difference(x, x.copy())
    assert pd.diff == 0.0 and np.isfinite(pd.lo) and np.isfinite(pd.hi)
    assert pd.lo < 0 < pd.hi
    mixed = np.arange(200) % 3 == 0  # x == y, not constant
    pd = paired_difference(mixed, mixed.copy())
    assert pd.diff == 0.0 and pd.lo < 0 < pd.hi


def test_paired_difference_empty_and_mask():
    pd = paired_difference(np.zeros(0, bool), np.zeros(0, bool))
    assert pd.n == 0 and np.isnan(pd.diff) and np.isnan(pd.lo) and np.isnan(pd.hi)
    x, y = _pairs(36, 12, 2, 0)
    assert np.isnan(paired_difference(x, y, mask=np.zeros(x.shape, bool)).lo)
    # The mask selects the states: the same as taking them out.
    rng = np.random.default_rng(5)
    x, y, m = (rng.random(500) < 0.5 for _ in range(3))
    assert paired_difference(x, y, mask=m) == paired_difference(x[m], y[m])
    with pytest.raises(ValueError, match="shape"):
        paired_difference(x, y[:-1])
    with pytest.raises(ValueError, match="boolean"):
        paired_difference(x.astype(float), y)


def test_paired_difference_leading_axes():
    rng = np.random.default_rng(6)
    x, y = rng.random((3, 100)) < 0.6, rng.random((3, 100)) < 0.4
    pd = paired_difference(x, y)
    assert pd.lo.shape == (3,)
    for i in range(3):
        one = paired_difference(x[i], y[i])
        assert (pd.diff[i], pd.lo[i], pd.hi[i], pd.only_x[i]) == pytest.approx(
            (one.diff, one.lo, one.hi, one.only_x)
        )


@pytest.mark.parametrize(
    "probs",
    [
        (0.50, 0.15, 0.10, 0.25),  # correlated outcomes, difference 0.05
        (0.30, 0.35, 0.02, 0.33),  # a large difference (0.33) with few discordant y
        (0.70, 0.08, 0.08, 0.14),  # no difference
    ],
)
def test_paired_difference_coverage(probs):
    """2000 seeded replications of n = 400 pairs with known cell probabilities (both, only_x,
    only_y, neither): the 95 % interval covers the true difference 93-97 % of the time."""
    p11, p10, p01, _ = probs
    true = p10 - p01
    u = np.random.default_rng(2026).random((2000, 400))
    x = u < p11 + p10
    y = (u < p11) | ((u >= p11 + p10) & (u < p11 + p10 + p01))
    pd = paired_difference(x, y)
    covered = np.mean((pd.lo <= true) & (true <= pd.hi))
    assert 0.93 <= covered <= 0.97, covered


def test_formats():
    assert format_share(7940, 10000) == "79.4 % [78.6, 80.2]"
    assert format_share(0, 10) == "0.0 % [0.0, 27.8]"
    assert format_share(0, 0) == "n/a"
    x, y = _pairs(3620, 4318, 3, 2059)
    assert format_diff(paired_difference(x, y)) == "+43.1 points [42.2, 44.1]"
    assert format_diff(paired_difference(y, x)) == "-43.1 points [-44.1, -42.2]"
    same = np.arange(100) % 2 == 0
    assert format_diff(paired_difference(same, same)).startswith("+0.0 points [-")
    assert format_diff(paired_difference(np.zeros(0, bool), np.zeros(0, bool))) == "n/a"
