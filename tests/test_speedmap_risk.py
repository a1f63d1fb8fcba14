"""Risk metrics: mean, VaR, lower-tail CVaR and the risk-adjusted speed of binned speed PMFs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stack.speedmap import risk

EDGES = np.linspace(0.0, 5.0, 11)


def random_pmfs(rng: np.random.Generator, shape: tuple[int, ...], bins: int = 10, sparse: bool = True) -> np.ndarray:
    """Random PMFs, some with empty bins (the awkward case for the partial-bin arithmetic)."""
    p = rng.random(shape + (bins,))
    if sparse:
        p[rng.random(p.shape) < 0.4] = 0.0
        p[..., rng.integers(bins)] += 1e-3
    return p / p.sum(-1, keepdims=True)


def numerical_cvar(pmf: np.ndarray, edges: np.ndarray, alpha: float, n: int = 1_000_000) -> float:
    """Midpoint-rule integral of the quantile function of the piecewise-uniform density."""
    cdf = np.concatenate([[0.0], np.cumsum(pmf)])
    cdf[-1] = 1.0
    tau = (np.arange(n) + 0.5) / n * alpha
    # Quantile: the bin whose CDF interval holds τ (never an empty bin), then linear inside it.
    idx = np.minimum(np.searchsorted(cdf[1:], tau, side="right"), len(pmf) - 1)
    quantile = edges[idx] + (edges[idx + 1] - edges[idx]) * (tau - cdf[idx]) / pmf[idx]
    return float(quantile.mean())


def test_point_mass_gives_its_value() -> None:
    # All mass in bin [2.0, 2.5]: a uniform density there; mean 2.25; CVaR_α = 2.0 + 0.5·α/2.
    pmf = np.zeros(10)
    pmf[4] = 1.0
    assert risk.mean(pmf, EDGES) == pytest.approx(2.25)
    assert risk.cvar(pmf, EDGES, 0.2) == pytest.approx(2.0 + 0.5 * 0.2 / 2)
    assert risk.var(pmf, EDGES, 0.2) == pytest.approx(2.1)
    # A degenerate bin (width → 0) is an exact point mass.
    fine_edges = np.array([0.0, 1.0, 1.0 + 1e-9, 5.0])
    point = np.array([0.0, 1.0, 0.0])
    for alpha in (0.01, 0.5, 1.0):
        assert risk.cvar(point, fine_edges, alpha) == pytest.approx(1.0, abs=1e-8)
        assert risk.var(point, fine_edges, min(alpha, 0.99)) == pytest.approx(1.0, abs=1e-8)
    assert risk.mean(point, fine_edges) == pytest.approx(1.0, abs=1e-8)


def test_alpha_one_gives_mean_and_cvar_below_mean_nondecreasing() -> None:
    rng = np.random.default_rng(0)
    pmf = random_pmfs(rng, (200,))
    mu = risk.mean(pmf, EDGES)
    np.testing.assert_allclose(risk.cvar(pmf, EDGES, 1.0), mu, atol=1e-12)
    previous = np.full(pmf.shape[0], -np.inf)
    for alpha in np.linspace(0.01, 1.0, 40):
        c = risk.cvar(pmf, EDGES, alpha)
        assert np.all(c <= mu + 1e-12)
        assert np.all(c >= previous - 1e-12)
        assert np.all(c >= EDGES[0])
        previous = c


@pytest.mark.parametrize("alpha", [0.03, 0.1, 0.37, 0.5, 0.9, 1.0])
def test_cvar_matches_fine_numerical_integration(alpha: float) -> None:
    rng = np.random.default_rng(int(alpha * 1000))
    edges = np.sort(rng.uniform(0, 5, 9))  # uneven bins too
    edges = np.concatenate([[0.0], edges, [5.0]])
    for pmf in random_pmfs(rng, (5,)):
        expected = numerical_cvar(pmf, edges, alpha)
        assert risk.cvar(pmf, edges, alpha) == pytest.approx(expected, abs=1e-6)


def test_partly_covered_bin_counts_partly() -> None:
    # Half the mass in [0, 0.5], half in [4.5, 5]; α = 0.75 covers the first bin and half the last.
    pmf = np.zeros(10)
    pmf[0] = pmf[9] = 0.5
    expected = (0.5 * 0.25 + 0.25 * (4.5 + 0.5 * 0.5 / 2)) / 0.75
    assert risk.cvar(pmf, EDGES, 0.75) == pytest.approx(expected)
    # Counting whole bins would give the mean (2.5) or the first bin only (0.25): both differ.
    assert abs(expected - 2.5) > 0.5 and abs(expected - 0.25) > 0.5


def test_var_is_the_quantile() -> None:
    pmf = np.zeros(10)
    pmf[0] = 0.25
    pmf[6] = 0.75
    assert risk.var(pmf, EDGES, 0.125) == pytest.approx(0.25)
    # P(S < s) stays at 0.25 over the empty bins [0.5, 3.0]: the max picks the top of that stretch.
    assert risk.var(pmf, EDGES, 0.25) == pytest.approx(3.0)
    assert risk.var(pmf, EDGES, 0.625) == pytest.approx(3.25)


def test_beta_endpoints_and_convex_combination() -> None:
    rng = np.random.default_rng(1)
    pmf = random_pmfs(rng, (3, 4))
    mu, c = risk.mean(pmf, EDGES), risk.cvar(pmf, EDGES, 0.1)
    np.testing.assert_allclose(risk.risk_adjusted(pmf, EDGES, 0.1, 0.0), mu, atol=1e-12)
    np.testing.assert_allclose(risk.risk_adjusted(pmf, EDGES, 0.1, 1.0), c, atol=1e-12)
    np.testing.assert_allclose(risk.risk_adjusted(pmf, EDGES, 0.1, 0.3), 0.3 * c + 0.7 * mu, atol=1e-12)


def test_numpy_and_torch_agree_and_kinds_are_kept() -> None:
    rng = np.random.default_rng(2)
    pmf = random_pmfs(rng, (2, 3, 5))
    tp = torch.from_numpy(pmf)
    for name, args in [("mean", ()), ("var", (0.2,)), ("cvar", (0.2,)), ("risk_adjusted", (0.2, 0.5))]:
        fn = getattr(risk, name)
        out_np = fn(pmf, EDGES, *args)
        out_t = fn(tp, torch.from_numpy(EDGES), *args)
        assert isinstance(out_np, np.ndarray) and isinstance(out_t, torch.Tensor)
        assert out_np.shape == out_t.shape == (2, 3, 5)
        np.testing.assert_allclose(out_t.numpy(), out_np, atol=1e-12)
        # float32 stays float32 (edges given as numpy even for a tensor PMF).
        out32 = fn(tp.float(), EDGES, *args)
        assert out32.dtype == torch.float32
        np.testing.assert_allclose(out32.numpy(), out_np, atol=1e-5)
        assert fn(pmf.astype(np.float32), EDGES, *args).dtype == np.float32


def test_leading_shapes_preserved() -> None:
    rng = np.random.default_rng(3)
    for shape in [(), (7,), (2, 3), (2, 1, 4, 3)]:
        pmf = random_pmfs(rng, shape)
        assert risk.cvar(pmf, EDGES, 0.5).shape == shape
        assert risk.mean(pmf, EDGES).shape == shape
        assert risk.risk_adjusted(torch.from_numpy(pmf), EDGES, 0.5, 0.5).shape == shape


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.01, float("nan"), "x", None, True])
def test_bad_alpha_raises(alpha: object) -> None:
    pmf = np.full(10, 0.1)
    with pytest.raises(ValueError, match="alpha"):
        risk.cvar(pmf, EDGES, alpha)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="alpha"):
        risk.risk_adjusted(pmf, EDGES, alpha, 0.5)  # type: ignore[arg-type]


@pytest.mark.parametrize("beta", [-0.01, 1.5, float("nan"), "y"])
def test_bad_beta_raises(beta: object) -> None:
    with pytest.raises(ValueError, match="beta"):
        risk.risk_adjusted(np.full(10, 0.1), EDGES, 0.5, beta)  # type: ignore[arg-type]


def test_shape_mismatch_raises() -> None:
    with pytest.raises(ValueError, match="bins"):
        risk.mean(np.full(9, 1 / 9), EDGES)
    with pytest.raises(ValueError, match="increasing"):
        risk.mean(np.full(2, 0.5), np.array([0.0, 2.0, 1.0]))
