"""Batched entropic (fused) Gromov-Wasserstein: many small problems solved in one vectorised loop.

The algorithm is the paper's Algorithm 1 (Peyré et al. 2016, POT's ``entropic_gromov_wasserstein``
with ``solver="PGD"``): start from the product coupling, then repeat

    G = 2 * (constC - C_s T (2 C_t)^T)          (the square-loss GW gradient, POT's ``gwggrad``)
    T = Sinkhorn(p, q, G, epsilon)

with ``constC = (C_s^2 p) 1^T + 1 (C_t^2 q)^T``. The fused variant adds a cross-task linear cost:
``G = alpha * G + (1 - alpha) * L`` (POT's ``entropic_fused_gromov_wasserstein``).

Differences from one POT call per problem, both deliberate:

* Sinkhorn runs in the log domain, so a small epsilon cannot underflow the kernel into a plan with
  zero-mass columns (POT's GW hard-codes the plain-domain Sinkhorn);
* every problem carries diagnostics (outer iterations, convergence, marginal error, finiteness)
  so that the caller can reject a bad plan instead of silently using it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GWSettings:
    """Solver knobs: the values are params ``cpa`` (``pipeline.config.CPAConfig`` documents their ranges)."""

    epsilon: float
    max_iter: int
    tol: float
    sinkhorn_max_iter: int
    sinkhorn_tol: float  # relative row-marginal violation
    marginal_tol: float  # relative marginal violation above which a plan is rejected

    @classmethod
    def from_config(cls, cpa, **overrides) -> "GWSettings":
        """The solver fields of a ``CPAConfig``, with explicit ``overrides``."""
        return cls(**{f: overrides.get(f, getattr(cpa, f)) for f in cls.__dataclass_fields__})


@dataclass
class GWResult:
    """Plans ``(B, M, N)`` and per-problem diagnostics ``(B,)``."""

    plans: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    marginal_error: np.ndarray  # max relative violation of either marginal (inf if non-finite)
    finite: np.ndarray
    valid: np.ndarray  # finite and marginal: the only plans a caller may use


def _logsumexp(x: np.ndarray, axis: int) -> np.ndarray:
    peak = np.max(x, axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    return np.squeeze(peak, axis=axis) + np.log(np.sum(np.exp(x - peak), axis=axis))


def sinkhorn_log_batch(p: np.ndarray, q: np.ndarray, cost: np.ndarray, epsilon: float, max_iter: int,
                       tol: float, g_init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Entropic OT plans of a batch of costs ``(B, M, N)`` with marginals p ``(M,)``, q ``(N,)``.

    Log-domain potentials: ``T = exp((f_i + g_j - C_ij) / epsilon)``; stops per batch when the
    relative row-marginal violation ``max |T 1 - p| / p`` (columns are exact after each g
    update) is below ``tol`` for every problem. ``g_init`` warm-starts the column potentials;
    returns the plans and the final column potentials.
    """
    log_kernel = -cost / epsilon
    log_p, log_q = np.log(p), np.log(q)
    f = np.zeros(cost.shape[:2])
    g = np.zeros((cost.shape[0], cost.shape[2])) if g_init is None else g_init
    for it in range(max_iter):
        f = log_p - _logsumexp(log_kernel + g[:, None, :], axis=2)
        g = log_q - _logsumexp(log_kernel + f[:, :, None], axis=1)
        if it % 10 == 9:
            rows = np.exp(log_kernel + f[:, :, None] + g[:, None, :]).sum(axis=2)
            if np.max(np.abs(rows - p) / p) < tol:
                break
    return np.exp(log_kernel + f[:, :, None] + g[:, None, :]), g


def scale_costs(costs: np.ndarray) -> np.ndarray:
    """Divide each ``(B, n, n)`` (or ``(B, n, m)``) matrix by its maximum so entries lie in [0, 1].

    Raw Meta-World segment distances are in the tens: the GW gradient then dwarfs any sane epsilon
    and the kernel underflows (POT returns an all-zero plan). A zero matrix stays zero.
    """
    peak = costs.reshape(len(costs), -1).max(axis=1)
    return costs / np.where(peak > 0, peak, 1.0)[:, None, None]


def entropic_gw_batch(cost_source: np.ndarray, cost_target: np.ndarray, settings: GWSettings,
                      linear_cost: np.ndarray | None = None, alpha: float = 1.0) -> GWResult:
    """Solve B entropic (fused when ``linear_cost`` is given) GW problems with uniform marginals.

    ``cost_source (B, M, M)``, ``cost_target (B, N, N)`` are symmetric intra-task costs,
    ``linear_cost (B, M, N)`` the cross-task cost of the fused variant weighted by ``1 - alpha``.
    Converged problems are frozen, so each problem follows its own POT iteration. Sinkhorn starts
    cold every outer step (as POT's does): the outer map is then deterministic, and warm starts
    measured here left inexact-inner noise above ``tol`` so the outer loop never settled.
    """
    batch, m, n = len(cost_source), cost_source.shape[1], cost_target.shape[1]
    p, q = np.full(m, 1.0 / m), np.full(n, 1.0 / n)
    const = (cost_source**2 @ p)[:, :, None] + (cost_target**2 @ q)[:, None, :]
    plans = np.broadcast_to(np.outer(p, q), (batch, m, n)).copy()
    active = np.ones(batch, dtype=bool)
    iterations = np.zeros(batch, dtype=np.int64)
    for _ in range(settings.max_iter):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        grad = 2.0 * (const[idx] - cost_source[idx] @ plans[idx] @ (2.0 * cost_target[idx]).transpose(0, 2, 1))
        if linear_cost is not None:
            grad = alpha * grad + (1.0 - alpha) * linear_cost[idx]
        new, _ = sinkhorn_log_batch(p, q, grad, settings.epsilon, settings.sinkhorn_max_iter, settings.sinkhorn_tol)
        change = np.sqrt(((new - plans[idx]) ** 2).sum(axis=(1, 2)))
        plans[idx] = new
        iterations[idx] += 1
        active[idx[change < settings.tol]] = False
    return _diagnose(plans, iterations, ~active, p, q, settings.marginal_tol)


def _diagnose(plans: np.ndarray, iterations: np.ndarray, converged: np.ndarray, p: np.ndarray,
              q: np.ndarray, marginal_tol: float) -> GWResult:
    finite = np.isfinite(plans).all(axis=(1, 2))
    safe = np.where(np.isfinite(plans), plans, 0.0)
    rows = (np.abs(safe.sum(axis=2) - p) / p).max(axis=1)
    cols = (np.abs(safe.sum(axis=1) - q) / q).max(axis=1)
    error = np.where(finite, np.maximum(rows, cols), np.inf)
    return GWResult(plans=safe, iterations=iterations, converged=converged, marginal_error=error,
                    finite=finite, valid=finite & (error <= marginal_tol))


def pot_gw_one_by_one(cost_source: np.ndarray, cost_target: np.ndarray, settings: GWSettings,
                      linear_cost: np.ndarray | None = None, alpha: float = 1.0) -> GWResult:
    """The reference: one POT call per problem (plain-domain Sinkhorn inside, as POT hard-codes it)."""
    import ot

    plans, iterations = [], []
    for b in range(len(cost_source)):
        kwargs = dict(epsilon=settings.epsilon, max_iter=settings.max_iter, tol=settings.tol,
                      symmetric=True, log=True, numItermax=settings.sinkhorn_max_iter,
                      stopThr=settings.sinkhorn_tol)
        if linear_cost is None:
            plan, log = ot.gromov.entropic_gromov_wasserstein(cost_source[b], cost_target[b], **kwargs)
        else:
            plan, log = ot.gromov.entropic_fused_gromov_wasserstein(
                linear_cost[b], cost_source[b], cost_target[b], alpha=alpha, **kwargs)
        plans.append(plan)
        iterations.append(10 * len(log["err"]))
    m, n = cost_source.shape[1], cost_target.shape[1]
    plans = np.stack(plans)
    p, q = np.full(m, 1.0 / m), np.full(n, 1.0 / n)
    converged = np.array(iterations) < settings.max_iter
    return _diagnose(plans, np.array(iterations), converged, p, q, settings.marginal_tol)
