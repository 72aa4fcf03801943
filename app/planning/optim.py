"""Batched constrained optimisation: an augmented Lagrangian around projected L-BFGS.

Layering (after theseus): *costs* are small pure functions of the decision variables, a
:class:`ConstrainedProblem` bundles an objective with equality (``c(x) = 0``) and inequality
(``g(x) >= 0``) constraints, and the optimiser minimises it for a batch of independent starts.

* Inner solve: projected L-BFGS on the box ``lo <= x <= hi`` (bounds are handled exactly by
  projection; the gradient is masked on active bounds), with a vectorised Armijo backtracking
  line search along the projected path. Every start has its own history, step and termination.
* Outer loop: the Powell-Hestenes-Rockafellar augmented Lagrangian; multipliers are updated per
  start and the penalty grows per start only where constraint violation did not shrink enough.

Everything is batch-first: ``x`` is ``(B, n)``; objective values ``(B,)``; equality residuals
``(B, E)``; inequality values ``(B, I)``. The solver is a generator so a caller can stream every
iterate and stop (cancel) at any point.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import torch

__all__ = [
    "ALConfig",
    "ALIterate",
    "ConstrainedProblem",
    "LBFGSConfig",
    "al_penalty",
    "projected_lbfgs",
    "solve_augmented_lagrangian",
]


@dataclass(frozen=True)
class ConstrainedProblem:
    """``min f(x)  s.t.  c(x) = 0,  g(x) >= 0,  lo <= x <= hi`` for a batch of starts.

    Attributes:
        evaluate: ``x (B, n) -> (f (B,), c (B, E), g (B, I))``: the objective, the equality
            residuals and the inequality values (``>= 0`` when satisfied), computed together so
            shared work (kinematics, model evaluations) happens once per point. ``E`` or ``I``
            may be 0.
        lo, hi: ``(n,)`` or ``(B, n)`` bounds; ``lo == hi`` pins a variable.
    """

    evaluate: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
    lo: torch.Tensor
    hi: torch.Tensor


@dataclass(frozen=True)
class LBFGSConfig:
    """Inner solver settings."""

    history: int = 8
    max_iterations: int = 20
    armijo_c1: float = 1e-4
    max_backtracks: int = 8
    grad_tol: float = 1e-6
    initial_step: float = 1.0


@dataclass(frozen=True)
class ALConfig:
    """Outer (augmented Lagrangian) settings."""

    outer_iterations: int = 6
    inner: LBFGSConfig = LBFGSConfig()
    mu_initial: float = 10.0
    mu_growth: float = 5.0
    mu_max: float = 1e5
    violation_shrink: float = 0.25  # grow mu where violation did not fall below this fraction
    tolerance: float = 1e-4  # feasibility tolerance on every constraint


@dataclass
class ALIterate:
    """One inner iterate of the augmented Lagrangian solve (all tensors detached).

    Attributes:
        outer, inner: iteration counters; ``iteration`` counts inner iterations in total.
        x: ``(B, n)`` current variables.
        objective: ``(B,)`` objective ``f(x)``.
        merit: ``(B,)`` augmented Lagrangian value being minimised.
        max_violation: ``(B,)`` worst constraint violation (0 when feasible).
        feasible: ``(B,)`` bool, ``max_violation <= tolerance``.
        best_index: index of the best start so far (feasible first, then lowest objective).
        done: the final iterate.
    """

    outer: int
    inner: int
    iteration: int
    x: torch.Tensor
    objective: torch.Tensor
    merit: torch.Tensor
    max_violation: torch.Tensor
    feasible: torch.Tensor
    best_index: int
    done: bool = False


def _clamp(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    return torch.maximum(torch.minimum(x, hi), lo)


def _value_and_grad(
    fun: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.enable_grad():
        xr = x.detach().requires_grad_(True)
        f = fun(xr)
        (g,) = torch.autograd.grad(f.sum(), xr)
    return f.detach(), g.detach()


def projected_lbfgs(
    fun: Callable[[torch.Tensor], torch.Tensor],
    x0: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    config: LBFGSConfig = LBFGSConfig(),
) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """Minimise ``fun`` (``(B, n) -> (B,)``, separable over the batch) on a box.

    Yields ``(x (B, n), f (B,))`` after every iteration (at least once); the last yield is the
    result. Starts stop moving once their projected gradient is below ``grad_tol`` or their line
    search fails.
    """
    lo = lo.expand_as(x0)
    hi = hi.expand_as(x0)
    x = _clamp(x0.detach(), lo, hi)
    f, g = _value_and_grad(fun, x)
    B, n = x.shape
    m = config.history
    S = x.new_zeros(B, m, n)
    Y = x.new_zeros(B, m, n)
    rho = x.new_zeros(B, m)
    count = torch.zeros(B, dtype=torch.long)
    active = torch.ones(B, dtype=torch.bool)
    eps = 1e-12
    yielded = False
    for _ in range(config.max_iterations):
        # Free variables: not pinned at a bound by the gradient.
        at_lo = (x <= lo + 1e-10) & (g > 0)
        at_hi = (x >= hi - 1e-10) & (g < 0)
        free = ~(at_lo | at_hi)
        gf = g * free
        gnorm = gf.norm(dim=1)
        active = active & (gnorm > config.grad_tol)
        if not bool(active.any()):
            break
        # Two-loop recursion on the free subspace, batched over starts with ragged histories.
        q = gf.clone()
        alpha = x.new_zeros(B, m)
        order = list(range(m))
        for j in reversed(order):
            valid = (count > j).to(x.dtype)
            a = rho[:, j] * (S[:, j] * free * q).sum(1) * valid
            alpha[:, j] = a
            q = q - a[:, None] * Y[:, j] * free
        last = (count - 1).clamp(min=0)
        s_last = S[torch.arange(B), last] * free
        y_last = Y[torch.arange(B), last] * free
        gamma = (s_last * y_last).sum(1) / ((y_last * y_last).sum(1) + eps)
        gamma = torch.where(count > 0, gamma, torch.ones_like(gamma))
        r = q * gamma[:, None]
        for j in order:
            valid = (count > j).to(x.dtype)
            b = rho[:, j] * (Y[:, j] * free * r).sum(1) * valid
            r = r + S[:, j] * free * (alpha[:, j] - b)[:, None]
        d = -r * free
        descent = (d * gf).sum(1)
        bad = descent >= 0
        if bool(bad.any()):
            d[bad] = -gf[bad]
        # First step without history: scale to a unit-ish move.
        step = torch.full((B,), config.initial_step, dtype=x.dtype)
        fresh = count == 0
        step = torch.where(fresh, torch.clamp(1.0 / (gnorm + eps), max=1.0), step)
        accepted = ~active
        x_new = x.clone()
        f_new = f.clone()
        g_new = g.clone()
        for _ in range(config.max_backtracks):
            trial_x = _clamp(x + step[:, None] * d, lo, hi)
            tf, tg = _value_and_grad(fun, trial_x)
            armijo = tf <= f + config.armijo_c1 * (g * (trial_x - x)).sum(1)
            ok = armijo & ~accepted & torch.isfinite(tf)
            x_new[ok] = trial_x[ok]
            f_new[ok] = tf[ok]
            g_new[ok] = tg[ok]
            accepted = accepted | ok
            if bool(accepted.all()):
                break
            step = torch.where(accepted, step, step * 0.5)
        # A failed line search drops the start's history (next step is steepest descent); a
        # start whose steepest-descent step also fails has converged as far as it can.
        failed = active & ~accepted
        active = active & ~(failed & (count == 0))
        count = torch.where(failed, torch.zeros_like(count), count)
        s = x_new - x
        y = g_new - g
        sy = (s * y).sum(1)
        store = active & (sy > 1e-10)
        if bool(store.any()):
            idx = torch.nonzero(store).squeeze(1)
            # Histories are ordered oldest first; a full one drops its oldest entry.
            full = idx[count[idx] >= m]
            if full.numel():
                S[full] = torch.roll(S[full], -1, dims=1)
                Y[full] = torch.roll(Y[full], -1, dims=1)
                rho[full] = torch.roll(rho[full], -1, dims=1)
            pos = torch.clamp(count[idx], max=m - 1)
            S[idx, pos] = s[idx]
            Y[idx, pos] = y[idx]
            rho[idx, pos] = 1.0 / sy[idx]
            count[idx] = torch.clamp(count[idx] + 1, max=m)
        x, f, g = x_new, f_new, g_new
        yielded = True
        yield x, f
    if not yielded:
        yield x, f


def al_penalty(
    values: torch.Tensor, lam: torch.Tensor, mu: torch.Tensor, inequality: bool
) -> torch.Tensor:
    """PHR augmented-Lagrangian term summed over constraints.

    Args:
        values: ``(B, K)`` residuals ``c`` (equality) or values ``g`` (inequality, ``g >= 0``).
        lam: ``(B, K)`` multipliers (``>= 0`` for inequalities).
        mu: ``(B,)`` penalty weights.
    Returns:
        ``(B,)``.
    """
    mu_ = mu[:, None]
    if not inequality:
        return (lam * values + 0.5 * mu_ * values**2).sum(1)
    # psi(g) = -lam g + mu/2 g^2 where g < lam/mu, else -lam^2 / (2 mu)
    shifted = torch.clamp(lam / mu_ - values, min=0.0)
    return (0.5 * mu_ * shifted**2 - lam**2 / (2 * mu_)).sum(1)


def _evaluate(problem: ConstrainedProblem, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
    with torch.no_grad():
        return problem.evaluate(x)


def _max_violation(c: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    parts = [c.abs(), torch.clamp(-g, min=0.0)]
    allv = torch.cat(parts, dim=1)
    if allv.shape[1] == 0:
        return allv.new_zeros(allv.shape[0])
    return allv.max(dim=1).values


def _best(objective: torch.Tensor, feasible: torch.Tensor, violation: torch.Tensor) -> int:
    if bool(feasible.any()):
        masked = torch.where(feasible, objective, torch.full_like(objective, float("inf")))
        return int(torch.argmin(masked))
    return int(torch.argmin(violation))


def solve_augmented_lagrangian(
    problem: ConstrainedProblem, x0: torch.Tensor, config: ALConfig = ALConfig()
) -> Iterator[ALIterate]:
    """Solve ``problem`` from the batch of starts ``x0 (B, n)``; yields every inner iterate.

    The last yielded iterate repeats the final state with ``done=True``.
    """
    x = x0.detach().clone()
    B = x.shape[0]
    _, c, g = _evaluate(problem, x)
    lam_c = torch.zeros_like(c)
    lam_g = torch.zeros_like(g)
    mu = torch.full((B,), config.mu_initial, dtype=x.dtype)
    prev_violation = _max_violation(c, g)
    iteration = 0
    last: ALIterate | None = None

    for outer in range(config.outer_iterations):
        lc, lg, mu_k = lam_c.clone(), lam_g.clone(), mu.clone()

        def merit(z: torch.Tensor, lc=lc, lg=lg, mu_k=mu_k) -> torch.Tensor:
            f, c_z, g_z = problem.evaluate(z)
            value = f
            if c_z.shape[1]:
                value = value + al_penalty(c_z, lc, mu_k, inequality=False)
            if g_z.shape[1]:
                value = value + al_penalty(g_z, lg, mu_k, inequality=True)
            return value

        x_start = x
        for inner, (x, m_val) in enumerate(
            projected_lbfgs(merit, x_start, problem.lo, problem.hi, config.inner)
        ):
            obj, c, g = _evaluate(problem, x)
            violation = _max_violation(c, g)
            feasible = violation <= config.tolerance
            iteration += 1
            last = ALIterate(
                outer=outer,
                inner=inner,
                iteration=iteration,
                x=x.detach().clone(),
                objective=obj.detach(),
                merit=m_val.detach(),
                max_violation=violation.detach(),
                feasible=feasible,
                best_index=_best(obj, feasible, violation),
            )
            yield last
        # Multiplier and penalty updates, per start.
        _, c, g = _evaluate(problem, x)
        with torch.no_grad():
            lam_c = lam_c + mu[:, None] * c
            lam_g = torch.clamp(lam_g - mu[:, None] * g, min=0.0)
            violation = _max_violation(c, g)
            grow = violation > config.violation_shrink * prev_violation
            mu = torch.where(grow, torch.clamp(mu * config.mu_growth, max=config.mu_max), mu)
            prev_violation = violation
            if bool((violation <= config.tolerance).all()) and outer > 0:
                break

    assert last is not None
    yield replace(last, done=True)
