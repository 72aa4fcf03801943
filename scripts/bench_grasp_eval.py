"""Throughput of grasp-success evaluations for one object (trunk once, head batched).

Usage: python scripts/bench_grasp_eval.py [--model grasp.pt] [--threads 2] [--repeats 10]

Without ``--model`` the default architecture with random weights is timed (throughput does not
depend on the weights). Prints evaluations per second for batches of 1000 and 10000 grasps:
forward only, forward + gradient of log F w.r.t. theta (what the planner does), and the prior.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from app.planning.grasp_model import GraspModel


def _box_cloud(n: int = 3000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dims = np.array([0.16, 0.06, 0.21])
    u = rng.uniform(-0.5, 0.5, size=(n, 3)) * dims
    face = rng.integers(0, 3, size=n)
    u[face == 0, 2] = 0.5 * dims[2]
    u[face == 1, 0] = -0.5 * dims[0]
    u[face == 2, 1] = -0.5 * dims[1]
    return u + np.array([0.6, 0.0, 0.5 * dims[2]])


def _rate(fn, batch: int, repeats: int) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return batch * repeats / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="a saved grasp model (default: random weights)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = GraspModel.load(args.model) if args.model else GraspModel().eval()

    t0 = time.perf_counter()
    scorer = model.for_object(_box_cloud())
    t_obj = time.perf_counter() - t0
    print(f"threads={args.threads}  for_object (frame + voxels + trunk): {t_obj * 1e3:.1f} ms")

    for batch in (1000, 10000):
        theta = scorer.sample(batch, seed=1)

        def forward(theta=theta):
            with torch.no_grad():
                scorer.log_success(theta)

        def with_grad(theta=theta):
            th = theta.clone().requires_grad_(True)
            torch.autograd.grad(scorer.log_success(th).sum(), th)

        def prior_grad(theta=theta):
            th = theta.clone().requires_grad_(True)
            torch.autograd.grad(scorer.log_prior(th).sum(), th)

        print(
            f"B={batch:5d}  log F forward: {_rate(forward, batch, args.repeats):10.0f} evals/s"
            f"   log F + grad: {_rate(with_grad, batch, args.repeats):10.0f} evals/s"
            f"   log prior + grad: {_rate(prior_grad, batch, args.repeats):10.0f} evals/s"
        )


if __name__ == "__main__":
    main()
