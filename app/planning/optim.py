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
        evaluate: ``x (B, n) -> (f (B,), c (B, E), g (B, I))`` or ``(f, c, g, report (B, R))``:
            the objective, the equality residuals, the inequality values (``>= 0`` when
            satisfied) and optionally per-start quantities the caller wants reported with every
            iterate (for example the two factors of the objective), computed together so shared
            work (kinematics, model evaluations) happens once per point. ``E`` or ``I`` may be 0.
        lo, hi: ``(n,)`` or ``(B, n)`` bounds; ``lo == hi`` pins a variable.
    """

    evaluate: Callable[[torch.Tensor], tuple[torch.Tensor, ...]]
    lo: torch.Tensor
    hi: torch.Tensor


@dataclass(frozen=True)
class LBFGSConfig:
    """Inner solver settings.

    Attributes:
        history: L-BFGS memory (pairs).
        max_iterations: iterations per call.
        armijo_c1: sufficient-decrease constant.
        max_backtracks: halvings of a start's step before its line search has failed.
        trials_per_iteration: function evaluations per iteration; a start whose step is not
            accepted within them stays where it is and goes on halving its step in the next
            iteration (so one slow start does not make every start pay for its backtracking).
        grad_tol: a start stops once its projected gradient norm is below this.
        initial_step: the first trial step of an iteration with curvature history.
        first_step: the length (in the variables' units) of the first trial step of an
            iteration without history (a steepest-descent step), at most the gradient's own
            length: 1 for a solve from far away, small for one that starts close to its answer
            (the planner's restoration step).
    """

    history: int = 8
    max_iterations: int = 20
    armijo_c1: float = 1e-4
    max_backtracks: int = 8
    trials_per_iteration: int = 2
    grad_tol: float = 1e-6
    initial_step: float = 1.0
    first_step: float = 1.0


@dataclass(frozen=True)
class ALConfig:
    """Outer (augmented Lagrangian) settings.

    Every start runs every outer iteration (there is no batch-wide early stop), so each start's
    path is independent of the other starts in the batch: a start solved alone or in any batch
    ends at the same point.
    """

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
        report: ``(B, R)`` the problem's reported quantities at ``x``, or None.
        evaluations: function (and gradient) evaluations so far.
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
    report: torch.Tensor | None = None
    evaluations: int = 0
    done: bool = False


def _clamp(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    return torch.maximum(torch.minimum(x, hi), lo)


Aux = tuple[torch.Tensor, ...]


def _value_and_grad(
    fun: Callable[[torch.Tensor], tuple[torch.Tensor, Aux]], x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, Aux]:
    with torch.enable_grad():
        xr = x.detach().requires_grad_(True)
        f, aux = fun(xr)
        (g,) = torch.autograd.grad(f.sum(), xr)
    return f.detach(), g.detach(), tuple(a.detach() for a in aux)


def _lbfgs(
    fun: Callable[[torch.Tensor], tuple[torch.Tensor, Aux]],
    x0: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    config: LBFGSConfig,
) -> Iterator[tuple[torch.Tensor, torch.Tensor, Aux, int]]:
    """:func:`projected_lbfgs` for a ``fun`` that also returns per-start auxiliary tensors
    (batch first); yields ``(x, f, aux, evaluations)`` with ``aux`` at ``x``."""
    lo = lo.expand_as(x0)
    hi = hi.expand_as(x0)
    x = _clamp(x0.detach(), lo, hi)
    f, g, aux = _value_and_grad(fun, x)
    evaluations = 1
    B, n = x.shape
    m = config.history
    rows = torch.arange(B)
    slots = torch.arange(m)
    S = x.new_zeros(B, m, n)
    Y = x.new_zeros(B, m, n)
    rho = x.new_zeros(B, m)
    count = torch.zeros(B, dtype=torch.long)
    active = torch.ones(B, dtype=torch.bool)
    # Per start: the step of its pending line search and how often it has been halved.
    step = torch.full((B,), config.initial_step, dtype=x.dtype)
    halvings = torch.zeros(B, dtype=torch.long)
    pending = torch.zeros(B, dtype=torch.bool)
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
        # Two-loop recursion on the free subspace, batched over starts with ragged histories
        # (the pairs masked to the free variables once, the invalid ones weighted 0).
        fm = free.to(x.dtype)[:, None, :]
        Sf, Yf = S * fm, Y * fm
        rho_v = rho * (count[:, None] > slots).to(x.dtype)
        q = gf.clone()
        alpha = [None] * m
        for j in reversed(range(m)):
            a = rho_v[:, j] * (Sf[:, j] * q).sum(1)
            alpha[j] = a
            q = q - a[:, None] * Yf[:, j]
        last = (count - 1).clamp(min=0)
        s_last = Sf[rows, last]
        y_last = Yf[rows, last]
        gamma = (s_last * y_last).sum(1) / ((y_last * y_last).sum(1) + eps)
        gamma = torch.where(count > 0, gamma, torch.ones_like(gamma))
        r = q * gamma[:, None]
        for j in range(m):
            b = rho_v[:, j] * (Yf[:, j] * r).sum(1)
            r = r + Sf[:, j] * (alpha[j] - b)[:, None]
        d = -r * free
        descent = (d * gf).sum(1)
        bad = descent >= 0
        if bool(bad.any()):
            d[bad] = -gf[bad]
        # A new line search starts at the full step (a unit-ish move without history); a
        # pending one goes on from its halved step.
        first = torch.where(
            count == 0,
            torch.clamp(config.first_step / (gnorm + eps), max=1.0),
            torch.full_like(step, config.initial_step),
        )
        step = torch.where(pending, step, first)
        halvings = torch.where(pending, halvings, torch.zeros_like(halvings))
        accepted = ~active
        x_new, f_new, g_new, aux_new = x, f, g, list(aux)
        for _ in range(config.trials_per_iteration):
            trial_x = _clamp(x + step[:, None] * d, lo, hi)
            tf, tg, taux = _value_and_grad(fun, trial_x)
            evaluations += 1
            armijo = tf <= f + config.armijo_c1 * (g * (trial_x - x)).sum(1)
            ok = armijo & ~accepted & torch.isfinite(tf)
            # The accepted rows take the trial's values (one select per tensor).
            x_new = torch.where(ok[:, None], trial_x, x_new)
            f_new = torch.where(ok, tf, f_new)
            g_new = torch.where(ok[:, None], tg, g_new)
            aux_new = [
                torch.where(ok.view(-1, *([1] * (a.ndim - 1))), a_trial, a)
                for a, a_trial in zip(aux_new, taux, strict=True)
            ]
            accepted = accepted | ok
            if bool(accepted.all()):
                break
            halve = ~accepted
            step = torch.where(halve, step * 0.5, step)
            halvings = halvings + halve.to(halvings.dtype)
        # A start whose line search ran out of halvings drops its history (next step is
        # steepest descent); one whose steepest-descent search also fails has converged as far
        # as it can. Others not accepted yet go on next iteration.
        failed = active & ~accepted & (halvings >= config.max_backtracks)
        active = active & ~(failed & (count == 0))
        count = torch.where(failed, torch.zeros_like(count), count)
        pending = active & ~accepted & ~failed
        s = x_new - x
        y = g_new - g
        sy = (s * y).sum(1)
        store = active & accepted & (sy > 1e-10)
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
        x, f, g, aux = x_new, f_new, g_new, tuple(aux_new)
        yielded = True
        yield x, f, aux, evaluations
    if not yielded:
        yield x, f, aux, evaluations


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
    for x, f, _, _ in _lbfgs(lambda z: (fun(z), ()), x0, lo, hi, config):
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


def _split(out: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
    """``(f, c, g, report)`` from an ``evaluate`` result (``report`` an empty ``(B, 0)``)."""
    f, c, g = out[0], out[1], out[2]
    report = out[3] if len(out) > 3 else f.new_zeros(f.shape[0], 0)
    return f, c, g, report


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

    Every evaluation of the problem computes the merit's gradient too; the objective,
    constraint values and report of an iterate come from the evaluation that accepted it (no
    evaluation is repeated). The last yielded iterate repeats the final state with
    ``done=True``.
    """
    x = x0.detach().clone()
    B = x.shape[0]
    with torch.no_grad():
        _, c, g, _ = _split(problem.evaluate(x))
    lam_c = torch.zeros_like(c)
    lam_g = torch.zeros_like(g)
    mu = torch.full((B,), config.mu_initial, dtype=x.dtype)
    prev_violation = _max_violation(c, g)
    iteration = 0
    evaluations = 1
    last: ALIterate | None = None

    for outer in range(config.outer_iterations):
        lc, lg, mu_k = lam_c.clone(), lam_g.clone(), mu.clone()

        def merit(z: torch.Tensor, lc=lc, lg=lg, mu_k=mu_k) -> tuple[torch.Tensor, Aux]:
            f, c_z, g_z, report = _split(problem.evaluate(z))
            value = f
            if c_z.shape[1]:
                value = value + al_penalty(c_z, lc, mu_k, inequality=False)
            if g_z.shape[1]:
                value = value + al_penalty(g_z, lg, mu_k, inequality=True)
            return value, (f, c_z, g_z, report)

        x_start = x
        used = 0
        for inner, (x, m_val, (obj, c, g, report), n_eval) in enumerate(
            _lbfgs(merit, x_start, problem.lo, problem.hi, config.inner)
        ):
            used = n_eval
            violation = _max_violation(c, g)
            feasible = violation <= config.tolerance
            iteration += 1
            last = ALIterate(
                outer=outer,
                inner=inner,
                iteration=iteration,
                x=x.detach().clone(),
                objective=obj,
                merit=m_val,
                max_violation=violation,
                feasible=feasible,
                best_index=_best(obj, feasible, violation),
                report=report if report.shape[1] else None,
                evaluations=evaluations + n_eval,
            )
            yield last
        evaluations += used
        # Multiplier and penalty updates, per start, from the values at the inner solution.
        with torch.no_grad():
            lam_c = lam_c + mu[:, None] * c
            lam_g = torch.clamp(lam_g - mu[:, None] * g, min=0.0)
            violation = _max_violation(c, g)
            grow = violation > config.violation_shrink * prev_violation
            mu = torch.where(grow, torch.clamp(mu * config.mu_growth, max=config.mu_max), mu)
            prev_violation = violation

    assert last is not None
    yield replace(last, done=True)
