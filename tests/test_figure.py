"""Pictures are drawn in the map frame: on a map whose origin has a yaw, a cell lands where its centre is."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scanbot.gridmap import GridMap  # noqa: E402
from scanbot.plan.figure import draw_map, map_rgb  # noqa: E402


def _pixel(fig, ax, x, y) -> np.ndarray:
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3] / 255.0
    px, py = ax.transData.transform((x, y))
    return img[int(round(img.shape[0] - py)), int(round(px))]


def test_yawed_map_puts_a_cell_under_its_map_frame_position():
    occ = np.zeros((40, 60), dtype=np.int8)  # all free
    occ[30:33, 8:11] = 100                   # one occupied block, far from the origin
    grid = GridMap(occ, 0.05, origin_x_m=2.0, origin_y_m=-1.0, origin_yaw_rad=math.radians(35))
    fig, ax = plt.subplots(figsize=(6, 6), dpi=100)
    draw_map(ax, grid, map_rgb(grid))
    x, y = grid.cell_to_world(9, 31)       # the centre of the block, in the map frame
    assert np.allclose(_pixel(fig, ax, x, y), 0.08, atol=0.05)  # drawn black there
    # where the block would be if the yaw were ignored, the map is free (white)
    u, v = (9 + 0.5) * 0.05 + 2.0, (31 + 0.5) * 0.05 - 1.0
    assert np.allclose(_pixel(fig, ax, u, v), 1.0, atol=0.05)
    # the view holds the whole (turned) map
    corners = np.array(grid.cell_to_world(np.r_[0, 59, 0, 59], np.r_[0, 0, 39, 39])).T
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert (corners[:, 0] >= x0).all() and (corners[:, 0] <= x1).all()
    assert (corners[:, 1] >= y0).all() and (corners[:, 1] <= y1).all()
    plt.close(fig)


def test_plan_figure_of_a_yawed_map_marks_viewpoints_on_their_cells(tmp_path):
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.figure import save_plan_figure
    from scanbot.plan.planner import plan

    occ = np.full((60, 80), 100, dtype=np.int8)
    occ[5:55, 5:75] = 0
    grid = GridMap(occ, 0.05, origin_x_m=-1.0, origin_y_m=0.5, origin_yaw_rad=math.radians(-20))
    p = plan(grid, PlanConfig(candidate_spacing_m=0.2))
    # every viewpoint lies on a free cell of the yawed map
    ix, iy = grid.world_to_cell(p.xy_m[:, 0], p.xy_m[:, 1])
    assert grid.free[iy, ix].all()
    out = save_plan_figure(grid, p, tmp_path / "plan.png")
    assert out.stat().st_size > 10_000
