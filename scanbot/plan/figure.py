"""plan.png: the map, the covered cells, the numbered viewpoints and the path (as the paper's Fig. 6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanbot.gridmap import GridMap


DROPPED_RGB = (1.0, 0.55, 0.1)
MADE_FREE_RGB = (0.1, 0.75, 0.95)
PAST_OBSTACLE_RGB = (0.85, 0.0, 0.75)


def map_rgb(grid: GridMap, seen: np.ndarray | None = None, cleaning=None) -> np.ndarray:
    """(H, W, 3) float image in grid order: free white, occupied black, unknown grey, seen green;
    with ``cleaning`` (plan.clean.Cleaning), the free cells it dropped orange, the speckle it made free cyan."""
    img = np.full(grid.shape + (3,), 0.78)
    img[grid.free] = 1.0
    img[grid.occupied] = 0.08
    if seen is not None:
        img[seen] = (0.72, 0.90, 0.72)
    if cleaning is not None:
        img[cleaning.dropped] = DROPPED_RGB
        img[cleaning.made_free] = MADE_FREE_RGB

    return img


def draw_map(ax, grid: GridMap, img: np.ndarray, crop_to_known: bool = True) -> None:
    """Draw ``img`` (H, W, 3, in grid order, e.g. ``map_rgb``) on a matplotlib axis in map-frame metres:
    cell (ix, iy) lands on ``grid.cell_to_world(ix, iy)``, turned by the origin's yaw, so that anything
    drawn at map-frame coordinates (viewpoints, poses) sits on its cell. With ``crop_to_known`` the
    view is cropped to the known cells (two cells of margin)."""
    from matplotlib.transforms import Affine2D

    h, w = grid.shape
    res = grid.resolution_m
    im = ax.imshow(img, origin="lower", extent=(0.0, w * res, 0.0, h * res), interpolation="nearest")
    im.set_transform(Affine2D().rotate(grid.origin_yaw_rad).translate(grid.origin_x_m, grid.origin_y_m)
                     + ax.transData)
    known = ~grid.unknown if crop_to_known else np.ones(grid.shape, dtype=bool)
    iy, ix = np.nonzero(known) if known.any() else (np.array([0, h - 1]), np.array([0, w - 1]))
    # the corners of the known cells' bounding box (cell edges, two cells of margin) in the map frame
    u = np.array([ix.min() - 2.5, ix.max() + 2.5])
    v = np.array([iy.min() - 2.5, iy.max() + 2.5])
    uu, vv = np.meshgrid(u, v)
    cx, cy = grid.cell_to_world(uu.ravel(), vv.ravel())
    ax.set_xlim(cx.min(), cx.max())
    ax.set_ylim(cy.min(), cy.max())
    ax.set_aspect("equal")


def draw_on(ax, grid: GridMap, xy: np.ndarray, kinds: list[str], legs: list[np.ndarray],
            seen: np.ndarray | None, title: str, numbers: bool = True, approach=None, cleaning=None,
            past_obstacles: list[int] = ()) -> None:
    """Draw one plan on a matplotlib axis, in map-frame metres (the map turned by its origin's yaw).
    ``grid`` is the map as given; ``cleaning`` (or None) marks what map cleaning changed;
    ``past_obstacles``: the legs that pass an obstacle of the map as given (drawn magenta)."""
    draw_map(ax, grid, map_rgb(grid, seen, cleaning))
    if cleaning is not None and cleaning.cleaned_cells:
        a = grid.resolution_m ** 2
        if cleaning.dropped.any():
            ax.plot([], [], "s", color=DROPPED_RGB, label=f"free, ignored by cleaning ({cleaning.dropped.sum() * a:.1f} m2, "
                    f"{100 * cleaning.dropped_share:.0f} % of the free floor)")
        if cleaning.made_free.any():
            ax.plot([], [], "s", color=MADE_FREE_RGB, label=f"speckle made free ({cleaning.made_free.sum() * a:.2f} m2)")

    for leg in legs:
        ax.plot(leg[:, 0], leg[:, 1], "-", color="#1f5fbf", lw=1.0, alpha=0.9)
    for k, leg in enumerate(legs[i] for i in past_obstacles):
        ax.plot(leg[:, 0], leg[:, 1], "-", color=PAST_OBSTACLE_RGB, lw=2.0, zorder=2,
                label=f"leg past an obstacle of the map ({len(past_obstacles)})" if k == 0 else None)
    if approach is not None and len(approach) > 1:
        ax.plot(approach[:, 0], approach[:, 1], ":", color="#1f5fbf", lw=1.0)
    kinds = np.asarray(kinds)
    if len(xy):
        c = kinds == "cover"
        ax.scatter(xy[c, 0], xy[c, 1], s=16, c="#d62728", zorder=3, label="viewpoint")
        if (~c).any():
            ax.scatter(xy[~c, 0], xy[~c, 1], s=30, c="#ffbf00", marker="D", edgecolors="k",
                       linewidths=0.5, zorder=4, label="Steiner viewpoint")
        ax.scatter(xy[:1, 0], xy[:1, 1], s=70, facecolors="none", edgecolors="#d62728", lw=1.5, zorder=4)
        if numbers and len(xy) <= 400:
            for k, (x, y) in enumerate(xy):
                ax.annotate(str(k), (x, y), xytext=(2, 2), textcoords="offset points", fontsize=5,
                            color="#7a0000", zorder=5)
    ax.set_title(title, fontsize=8)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def save_plan_figure(grid: GridMap, plan, path: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = plan.metrics
    title = (f"{plan.method}: {m['n_viewpoints']} viewpoints ({m['n_steiner']} Steiner), "
             f"coverage {100 * m['coverage']:.1f} %, path {m['path_length_m']:.0f} m, "
             f"est. {m['est_scan_time_s'] / 60:.0f} min")
    known = ~grid.unknown
    iy, ix = np.nonzero(known) if known.any() else (np.array([0, grid.shape[0]]), np.array([0, grid.shape[1]]))
    cx, cy = grid.cell_to_world(np.r_[ix.min(), ix.min(), ix.max(), ix.max()], np.r_[iy.min(), iy.max(), iy.min(), iy.max()])
    aspect = (np.ptp(cy) + 4 * grid.resolution_m) / max(np.ptp(cx) + 4 * grid.resolution_m, grid.resolution_m)
    fig, ax = plt.subplots(figsize=(8, float(np.clip(8 * aspect + 0.8, 3, 12))), dpi=150)
    draw_on(ax, grid, plan.xy_m, [v.kind for v in plan.viewpoints], plan.legs, plan.seen, title,
            approach=plan.approach, cleaning=plan.cleaning,
            past_obstacles=plan.metrics.get("legs_past_obstacles", []))
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("y (m)", fontsize=7)
    ax.legend(loc="upper right", fontsize=6, framealpha=0.8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
