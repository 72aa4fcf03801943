import torch

from app.planning.optim import (
    ALConfig,
    ConstrainedProblem,
    LBFGSConfig,
    al_penalty,
    projected_lbfgs,
    solve_augmented_lagrangian,
)

F64 = torch.float64


def _rosenbrock(x: torch.Tensor) -> torch.Tensor:
    return (1 - x[:, 0]) ** 2 + 100 * (x[:, 1] - x[:, 0] ** 2) ** 2


def test_projected_lbfgs_finds_rosenbrock_minimum_for_every_start():
    x0 = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [1.5, 2.0], [-0.5, -0.5]], dtype=F64)
    lo = torch.tensor([-2.0, -2.0], dtype=F64)
    hi = torch.tensor([2.0, 3.0], dtype=F64)
    *_, (x, f) = projected_lbfgs(_rosenbrock, x0, lo, hi, LBFGSConfig(max_iterations=200))
    assert torch.allclose(x, torch.ones_like(x), atol=1e-3), x
    assert (f < 1e-6).all()


def test_projected_lbfgs_respects_bounds_and_stops_on_the_active_bound():
    # Unconstrained minimum at (1, 1) lies outside the box x0 <= 0.5.
    lo = torch.tensor([-2.0, -2.0], dtype=F64)
    hi = torch.tensor([0.5, 2.0], dtype=F64)
    x0 = torch.tensor([[-1.0, 1.0], [0.2, -1.0]], dtype=F64)
    iterates = list(projected_lbfgs(_rosenbrock, x0, lo, hi, LBFGSConfig(max_iterations=200)))
    for x, _ in iterates:
        assert (x <= hi + 1e-12).all() and (x >= lo - 1e-12).all()
    x, _ = iterates[-1]
    # Constrained optimum: x0 = 0.5, x1 = 0.25.
    assert torch.allclose(x, torch.tensor([[0.5, 0.25]] * 2, dtype=F64), atol=1e-3), x


def test_augmented_lagrangian_equality_and_inequality():
    # min (x - 2)^2 + (y - 2)^2  s.t.  x + y = 1,  x >= 0.8  ->  (0.8, 0.2)
    problem = ConstrainedProblem(
        evaluate=lambda z: (
            (z[:, 0] - 2) ** 2 + (z[:, 1] - 2) ** 2,
            (z[:, 0] + z[:, 1] - 1)[:, None],
            (z[:, 0] - 0.8)[:, None],
        ),
        lo=torch.tensor([-5.0, -5.0], dtype=F64),
        hi=torch.tensor([5.0, 5.0], dtype=F64),
    )
    x0 = torch.tensor([[0.0, 0.0], [3.0, -2.0], [-4.0, 4.0]], dtype=F64)
    iterates = list(solve_augmented_lagrangian(problem, x0, ALConfig(outer_iterations=10)))
    final = iterates[-1]
    assert final.done and not any(it.done for it in iterates[:-1])
    assert torch.equal(final.x, iterates[-2].x)
    assert final.feasible.all(), final.max_violation
    assert torch.allclose(final.x, torch.tensor([[0.8, 0.2]] * 3, dtype=F64), atol=1e-3), final.x
    # Iterations are counted and the best start is reported.
    assert final.iteration == len(iterates) - 1 == iterates[-2].iteration
    assert 0 <= final.best_index < 3


def test_al_penalty_gradient_matches_finite_differences():
    torch.manual_seed(0)
    v = torch.randn(4, 3, dtype=F64, requires_grad=True)
    lam = torch.rand(4, 3, dtype=F64)
    mu = torch.rand(4, dtype=F64) + 0.5
    for ineq in (False, True):
        assert torch.autograd.gradcheck(
            lambda t, ineq=ineq: al_penalty(t, lam, mu, inequality=ineq), (v,)
        )


def test_infeasible_start_is_reported_infeasible():
    # x^2 + 1 = 0 has no solution: the solver must not report feasibility.
    problem = ConstrainedProblem(
        evaluate=lambda z: (z[:, 0] ** 2, (z[:, 0] ** 2 + 1.0)[:, None], z.new_zeros(len(z), 0)),
        lo=torch.tensor([-1.0], dtype=F64),
        hi=torch.tensor([1.0], dtype=F64),
    )
    final = list(solve_augmented_lagrangian(problem, torch.tensor([[0.5]], dtype=F64)))[-1]
    assert not final.feasible.any()
    assert final.max_violation.item() >= 1.0 - 1e-9


def _ring_problem() -> ConstrainedProblem:
    # min (x - 2)^2 + y^2  s.t.  x^2 + y^2 = 1 (a ring),  y >= -0.5; report x + y.
    return ConstrainedProblem(
        evaluate=lambda z: (
            (z[:, 0] - 2) ** 2 + z[:, 1] ** 2,
            (z[:, 0] ** 2 + z[:, 1] ** 2 - 1)[:, None],
            (z[:, 1] + 0.5)[:, None],
            (z[:, 0] + z[:, 1])[:, None],
        ),
        lo=torch.tensor([-3.0, -3.0], dtype=F64),
        hi=torch.tensor([3.0, 3.0], dtype=F64),
    )


def test_iterates_carry_the_values_of_their_own_point():
    problem = _ring_problem()
    x0 = torch.tensor([[0.1, 2.0], [-2.0, -1.0], [2.5, 0.3]], dtype=F64)
    iterates = list(solve_augmented_lagrangian(problem, x0, ALConfig(outer_iterations=4)))
    for it in iterates:
        f, c, g, report = problem.evaluate(it.x)
        assert torch.allclose(it.objective, f, atol=1e-12)
        assert torch.allclose(it.report, report, atol=1e-12)
        viol = torch.cat([c.abs(), (-g).clamp(min=0)], 1).amax(1)
        assert torch.allclose(it.max_violation, viol, atol=1e-12)
    final = iterates[-1]
    assert final.feasible.all()
    assert torch.allclose(final.x, torch.tensor([[1.0, 0.0]] * 3, dtype=F64), atol=1e-3)
    # One evaluation per accepted iterate at most twice over (trials), plus one per outer start.
    assert final.evaluations <= 2 * final.iteration + 4 + 1


def test_every_start_follows_the_same_path_alone_or_in_a_batch():
    problem = _ring_problem()
    x0 = torch.tensor([[0.1, 2.0], [-2.0, -1.0], [2.5, 0.3], [0.0, -2.5]], dtype=F64)
    cfg = ALConfig(outer_iterations=3, inner=LBFGSConfig(max_iterations=7, trials_per_iteration=1))
    batch = list(solve_augmented_lagrangian(problem, x0, cfg))[-1].x
    for i in range(x0.shape[0]):
        alone = list(solve_augmented_lagrangian(problem, x0[i : i + 1], cfg))[-1].x
        assert torch.allclose(alone[0], batch[i], rtol=0, atol=1e-12), i


def test_a_line_search_spread_over_iterations_still_converges():
    # One trial per iteration: a rejected step is halved in the next iteration, not this one.
    x0 = torch.tensor([[-1.2, 1.0], [1.5, 2.0]], dtype=F64)
    lo = torch.tensor([-2.0, -2.0], dtype=F64)
    hi = torch.tensor([2.0, 3.0], dtype=F64)
    cfg = LBFGSConfig(max_iterations=400, trials_per_iteration=1)
    *_, (x, f) = projected_lbfgs(_rosenbrock, x0, lo, hi, cfg)
    assert torch.allclose(x, torch.ones_like(x), atol=1e-3), x
    assert (f < 1e-6).all()
