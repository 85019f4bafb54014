"""Planning methods, registered by name. Each is ``fn(grid, region, config, progress) -> Tour``:
viewpoint cells in visit order. ``scanbot.plan.planner.plan`` adds the A* legs and the shared metrics."""

from scanbot.plan.methods.bcd import plan_bcd
from scanbot.plan.methods.contour import plan_contour
from scanbot.plan.methods.gkvm import plan_gkvm
from scanbot.plan.methods.grid import plan_grid
from scanbot.plan.methods.nbv import plan_nbv
from scanbot.plan.methods.scanbot import plan_scanbot

METHODS = {
    "scanbot": plan_scanbot,
    "bcd": plan_bcd,
    "contour": plan_contour,
    "grid": plan_grid,
    "gkvm": plan_gkvm,
    "nbv": plan_nbv,
}
