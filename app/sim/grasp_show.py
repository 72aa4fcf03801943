"""``pnp grasp show``: draw a library object's partial-view cloud with grasp candidates scored by
the grasp model (and samples of its prior) to a PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.errors import InputError

__all__ = ["show_object_grasps"]


def show_object_grasps(
    name: str,
    out: Path,
    *,
    weights: Path,
    seed: int = 0,
    n: int = 200,
    n_best: int = 12,
) -> dict:
    """Render library object ``name`` upright on the table, sample ``n`` candidates from its
    cloud, score them and draw the cloud, the ``n_best`` best candidates (palm origin and
    approach, coloured by predicted success) and 12 prior samples to ``out`` (PNG).

    Returns a summary dict (object, counts, best/mean predicted success, output path).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from app.objects.library import PRESETS, build_object
    from app.planning.grasp_model import GraspModel
    from app.sim.grasp_candidates import random_camera, render_object_cloud, sample_candidates

    if name not in PRESETS:
        raise InputError("name", f"unknown object {name!r}; valid: {', '.join(sorted(PRESETS))}")
    if n < 1:
        raise InputError("candidates", f"must be >= 1, got {n}")
    model = GraspModel.load(Path(weights))
    rng = np.random.default_rng(seed)
    obj = build_object(PRESETS[name])
    yaw = rng.uniform(-np.pi, np.pi)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:2, 3] = (0.6, 0.0)
    visual = obj.visual.copy()
    visual.apply_transform(T)
    T_cam = random_camera(np.asarray(visual.bounds).mean(axis=0), rng)
    cloud = render_object_cloud(visual, T_cam, rng)
    cands = sample_candidates(cloud, n, rng)
    scorer = model.for_object(cloud)
    with torch.no_grad():
        theta = scorer.theta_from_world(
            torch.as_tensor(cands.T_world_palm), torch.as_tensor(cands.preshape)
        )
        p = scorer.success(theta).double().numpy()
        T_prior, _ = scorer.world_from_theta(scorer.sample(12, seed=seed).double())
    T_prior = T_prior.numpy()
    order = np.argsort(-p)[:n_best]

    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    sub = cloud[rng.choice(len(cloud), min(len(cloud), 2000), replace=False)]
    ax.scatter(sub[:, 0], sub[:, 1], sub[:, 2], s=1, c="0.5", alpha=0.5)
    cmap = plt.get_cmap("viridis")
    for i in order:
        o, a = cands.T_world_palm[i, :3, 3], cands.T_world_palm[i, :3, 2]
        ax.quiver(*o, *(0.06 * a), color=cmap(p[i]), linewidth=1.5)
        ax.scatter(*o, color=cmap(p[i]), s=12)
    for Tp in T_prior:
        o, a = Tp[:3, 3], Tp[:3, 2]
        ax.quiver(*o, *(0.04 * a), color="tab:red", linewidth=0.8, alpha=0.7)
    centre = cloud.mean(axis=0)
    r = 0.18
    ax.set(
        xlim=(centre[0] - r, centre[0] + r),
        ylim=(centre[1] - r, centre[1] + r),
        zlim=(0.0, 2 * r),
        xlabel="x [m]",
        ylabel="y [m]",
        zlabel="z [m]",
        title=f"{name}: best {len(order)} of {n} candidates (colour = P), prior (red)",
    )
    ax.title.set_fontsize(9)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.hist(p, bins=20, range=(0, 1), color="tab:blue")
    ax2.set(xlabel="predicted success", ylabel="candidates", title="scores of all candidates")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return {
        "object": name,
        "n_points": len(cloud),
        "n_candidates": n,
        "best_success": float(p.max()),
        "mean_success": float(p.mean()),
        "out": str(out),
    }
