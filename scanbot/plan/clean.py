"""Map cleaning: the documented step that turns a real robot's map into the map a plan is made on.

Real SLAM maps carry noise that a surveyor ignores but a set cover chases: single occupied or grey
pixels in open floor, free pixels inside shelves drawn as speckle, one-cell gaps in walls, and fans of
free rays that the laser sprayed through doors, glass and gaps into space the robot never entered.
Four steps, in this order (docs/formats.md, "Map cleaning"):

1. **Speckle to free.** (a) An unknown speck: an 8-connected group of unknown cells that fits in a
   ``speck_m`` x ``speck_m`` box (two cells at least) and whose every neighbour is free (a cell nobody
   looked at, inside floor that was seen all round) becomes free. (b) Occupied speckle: the small
   pieces of non-free cells (8-connected, fitting in the box, off the map border) are grouped into
   clusters, two pieces in one cluster when they lie within ``sliver`` cells of each other (so a shelf
   drawn as speckle stays one obstacle); walls and other large pieces join no cluster, so a speck
   beside a door jamb does not narrow the door. A cluster of no more cells than the box holds is
   isolated speckle in open floor and becomes free (two specks a hand apart in a doorway too); anything
   larger stays a (small) obstacle. (c) Pieces no wider than the robot (``robot_radius_m``), clustered
   the same way: a cluster with fewer cells than the robot's footprint becomes free when freeing it
   alone joins two drivable regions (4-connected reachable cells) that it keeps apart. Specks a doorway
   collects (people walking through it) do not shut a room to a robot that would find the door open;
   a wall is no such piece, and an obstacle in open floor joins nothing.
2. **Glimpses off.** A free cell from which more than ``glimpse_share`` (one half by default) of
   ``GLIMPSE_RAYS`` directions run into unknown space within the scan range (the first cell that is
   not free decides: occupied, unknown the image draws as a wall's grey (GridMap.grey_evidence), or
   unknown within half ``WALL_GAP_M`` of either, the blur and the gaps of a dotted wall, is a wall;
   other unknown is open) is space the laser glimpsed through a door or glass, a spray fan, not
   floor: it becomes unknown. Floor bounded by walls keeps every cell, and so does floor beside one
   straight frontier (space the map never closed: at most half the directions are open there); a
   strip between two frontiers narrower than about the scan range, or the tip of a convex corner of
   frontiers, goes. A larger share keeps the part of a fan nearest its door; 1 keeps all. The test
   repeats on the new edge until no cell is a glimpse, peeling a solid fan back to its mouth; what the
   later rounds took stays off only where it lies deeper than ``FAN_DEPTH_M`` behind its mouth.
3. **Slivers off.** The free space is opened (eroded, then dilated) with a disk ``sliver`` cells
   across, the largest odd number of cells not wider than ``sliver_m`` (3 at least). Free parts
   narrower than the disk go: slivers, the thin rays of spray fans, free pixels between speckle of
   an obstacle, and one- or two-cell gaps in walls (the disk is an odd number of cells across, so it
   never touches a gap in a single cell). A spray fan behind a gap narrower than the disk is cut off
   from the floor and is then no target (targets need a reachable cell in their free component).
   The dropped cells become unknown: they block sight, as the wall they belong to does.
4. **Diagonal leaks closed.** Where two free cells touch only at a corner between two non-free cells
   (a wall drawn as a staircase of single cells, with free space on both sides), both become unknown:
   free space on the two sides of a wall is not one 8-connected component, so space the laser sprayed
   behind a diagonal wall is no target of the floor in front of it. Repeated until none is left.

The default ``sliver_m`` is the robot radius: half the robot's width is the narrowest space worth a
scan's attention (a camera on the robot cannot look into a slot narrower than that from a useful
angle), and it sits well below the robot's own width, so no space the robot can enter is lost.
Disks of that size only clip the single corner cell of a right-angled room corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy import ndimage

from scanbot.gridmap import FREE, UNKNOWN, GridMap


@dataclass(frozen=True)
class Cleaning:
    """What cleaning did. Masks are (H, W) bool in grid order."""

    grid: GridMap               # the cleaned map
    made_free: np.ndarray       # non-free cells (speckle) that became free
    dropped: np.ndarray         # free cells that became unknown (glimpses, slivers, fans, gaps)
    glimpsed: np.ndarray        # of them, the cells dropped as glimpses (step 2)
    speck_m: float
    sliver_cells: int
    fans: np.ndarray | None = None       # of the glimpses, the fans peeled back to their mouths (glass, doors)
    given_free_cells: int = 0            # free cells of the map as given

    @property
    def dropped_share(self) -> float:
        """The share of the map's free cells (as given) that cleaning dropped."""
        return float(self.dropped.sum() / max(int(self.given_free_cells), 1))

    @property
    def glimpsed_share(self) -> float:
        return float(self.glimpsed.sum() / max(int(self.given_free_cells), 1))

    @property
    def cleaned_cells(self) -> int:
        return int(self.made_free.sum() + self.dropped.sum())

    def summary(self) -> dict:
        a = self.grid.resolution_m ** 2
        return {"speck_m": self.speck_m, "sliver_cells": self.sliver_cells,
                "sliver_m": self.sliver_cells * self.grid.resolution_m,
                "specks_made_free_cells": int(self.made_free.sum()),
                "free_dropped_cells": int(self.dropped.sum()),
                "glimpse_cells": int(self.glimpsed.sum()),
                "fan_cells": int(self.fans.sum()) if self.fans is not None else 0,
                "dropped_share_of_free": round(self.dropped_share, 5),
                "cleaned_cells": self.cleaned_cells,
                "cleaned_area_m2": self.cleaned_cells * a}


def disk(diameter_cells: int) -> np.ndarray:
    """(d, d) bool disk of an odd diameter d: the cells whose centres lie within d / 2 of the middle."""
    r = diameter_cells // 2
    oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
    return ox * ox + oy * oy <= (diameter_cells / 2.0) ** 2


def sliver_cells(sliver_m: float, resolution_m: float) -> int:
    """The largest odd number of cells not wider than ``sliver_m``, at least 3."""
    n = int(math.floor(sliver_m / resolution_m + 1e-9))
    if n % 2 == 0:
        n -= 1
    return max(n, 3)


WALL_GAP_M = 0.3
"""A gap in a wall no wider than this is no opening (glimpse test): a wall that the laser grazed comes out
dotted, with unknown between its dots; doors and windows are wider."""
FAN_DEPTH_M = 2.0
"""Free space peeled after the first round of the glimpse test is a fan when it lies deeper than this
behind its mouth onto the floor that is left (area over the mouth's length). Measured on the nine real
maps of ../shared/data/real_maps (docs/formats.md, "Map cleaning"): the pieces peeled along a wide
front (a probability map's sparsely crossed floor) are 0.18-0.98 m deep, the one fan behind a door
(jsk_eng2_1f's hall) 5.7 m; on the 12 lidar-simulated office floors the window fans are 3.2-35.6 m
deep and the two other pieces over 1 m2 0.28 and 0.62 m."""
MAX_GLIMPSE_ROUNDS = 1000
"""The glimpse test repeats until no cell is a glimpse (at most this often)."""

GLIMPSE_RAYS = 64
"""Directions looked along from each free cell by ``glimpses``."""


def glimpses(free: np.ndarray, occupied: np.ndarray, unknown: np.ndarray, range_cells: float,
             share: float = 0.5, evidence: np.ndarray | None = None, crossed: np.ndarray | None = None,
             wall_gap_cells: float = 2.0, rounds: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(glimpses, those of the first round), (H, W) bool: free cells from which more than ``share`` of
    ``GLIMPSE_RAYS`` directions run into unknown space within ``range_cells``: space the laser glimpsed
    through a door or glass, not floor.

    Along a ray the first cell that is not free decides: a wall is an occupied cell, an unknown cell the
    image draws darker than its unknown background (``evidence``, GridMap.wall_evidence: a wall a
    probability map or an anti-aliased drawing draws mid-grey), or an unknown cell within half
    ``wall_gap_cells`` of either (the blur of such a wall, the gaps of a dotted one); other unknown is
    open. A ray goes on through unknown cells the image draws lighter than its background (``crossed``,
    GridMap.free_evidence: floor the laser crossed too few times to call free). A ray that stays in free
    space decides nothing. Cells outside the image are open.

    With ``rounds`` > 1 the test repeats, up to that often or until no cell is a glimpse, on the free
    cells that touch the cells the last round found: those are the edge of the unknown now, so a fan is
    peeled from its open edge back to its mouth, where the floor behind keeps more than half the rays."""
    seed = occupied if evidence is None else occupied | (unknown & evidence)
    near_wall = ndimage.distance_transform_edt(~seed) <= wall_gap_cells / 2.0 + 0.5 if seed.any() \
        else np.zeros_like(free)
    crossed = np.zeros_like(free) if crossed is None else crossed & unknown
    free = free.copy()
    wall = seed | (~free & ~crossed & near_wall)  # a free cell peeled beside a wall is that wall's
    ang = np.arange(GLIMPSE_RAYS) * (2 * np.pi / GLIMPSE_RAYS)
    cos, sin = np.cos(ang), np.sin(ang)
    # a ray ends open in a cell that is neither passable nor wall, or off the image, and (stepping half a
    # cell) always right after a passable cell: in an 8-neighbour of one. A free cell farther than the
    # range (plus a cell's rounding) from every such end cannot be a glimpse, and is not traced
    passable = free | crossed
    eight = np.ones((3, 3), dtype=bool)
    ends = ndimage.binary_dilation(np.pad(passable, 1, constant_values=False), structure=eight) & \
        np.pad(~passable & ~wall, 1, constant_values=True)
    todo = free & (ndimage.distance_transform_edt(~ends)[1:-1, 1:-1] <= range_cells + 2.0) if ends.any() \
        else np.zeros_like(free)
    first = _glimpses(todo, passable, wall, cos, sin, float(range_cells), float(share))
    found = first.copy()
    if rounds > 1 and first.any():
        free &= ~first
        passable &= ~first
        wall |= first & near_wall
        ys, xs = np.nonzero(first)
        # the next rounds test the free cells that touch the cells just peeled: the new edge
        _peel(ys.astype(np.int64), xs.astype(np.int64), free, passable, wall, near_wall, found, cos, sin,
              float(range_cells), float(share), int(rounds))
    return found, first


@nb.njit(cache=True)
def _is_glimpse(y, x, free, wall, cos, sin, steps, need):
    h, w = free.shape
    n_ray = cos.shape[0]
    open_ = 0
    for k in range(n_ray):
        if open_ > need or open_ + n_ray - k <= need:
            break  # decided either way
        for s in range(1, steps + 1):
            t = 0.5 * s
            cx = int(np.floor(x + 0.5 + t * cos[k]))
            cy = int(np.floor(y + 0.5 + t * sin[k]))
            if cx < 0 or cy < 0 or cx >= w or cy >= h:
                open_ += 1
                break
            if not free[cy, cx]:
                if not wall[cy, cx]:
                    open_ += 1
                break
    return open_ > need


@nb.njit(cache=True, parallel=True)
def _glimpses(todo, free, wall, cos, sin, range_cells, share):
    h, w = free.shape
    out = np.zeros((h, w), dtype=np.bool_)
    need = share * cos.shape[0]  # a glimpse has more open directions than this
    steps = int(range_cells * 2.0)
    for y in nb.prange(h):
        for x in range(w):
            if todo[y, x]:
                out[y, x] = _is_glimpse(y, x, free, wall, cos, sin, steps, need)
    return out


@nb.njit(cache=True)
def _peel(ys, xs, free, passable, wall, near_wall, found, cos, sin, range_cells, share, rounds):
    """The later rounds of ``glimpses`` on cell lists: from the cells (ys, xs) the first round took (already
    off ``free`` and ``passable``), test the free cells touching the last round's, until none is a glimpse
    or ``rounds`` are done. Marks what it takes in ``found`` (and off ``free``, ``passable``)."""
    h, w = free.shape
    need = share * cos.shape[0]
    steps = int(range_cells * 2.0)
    queued = np.zeros((h, w), dtype=np.bool_)
    cur_y, cur_x = ys, xs
    for _ in range(rounds - 1):
        ny = np.empty(8 * cur_y.shape[0], dtype=np.int64)
        nx = np.empty(8 * cur_y.shape[0], dtype=np.int64)
        m = 0
        for i in range(cur_y.shape[0]):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    y, x = cur_y[i] + dy, cur_x[i] + dx
                    if 0 <= y < h and 0 <= x < w and free[y, x] and not queued[y, x]:
                        queued[y, x] = True
                        ny[m] = y
                        nx[m] = x
                        m += 1
        hit = np.zeros(m, dtype=np.bool_)
        for i in range(m):
            hit[i] = _is_glimpse(ny[i], nx[i], passable, wall, cos, sin, steps, need)
        for i in range(m):
            queued[ny[i], nx[i]] = False
        n_hit = 0
        for i in range(m):
            if hit[i]:
                n_hit += 1
        if n_hit == 0:
            break
        cur_y = np.empty(n_hit, dtype=np.int64)
        cur_x = np.empty(n_hit, dtype=np.int64)
        j = 0
        for i in range(m):
            if hit[i]:
                y, x = ny[i], nx[i]
                found[y, x] = True
                free[y, x] = False
                passable[y, x] = False
                if near_wall[y, x]:
                    wall[y, x] = True
                cur_y[j] = y
                cur_x[j] = x
                j += 1


def clean_map(grid: GridMap, speck_m: float, sliver_m: float, range_m: float, robot_radius_m: float,
              glimpse_share: float = 0.5) -> Cleaning:
    """Clean ``grid`` (see the module docstring). Deterministic; the input is not changed."""
    res = grid.resolution_m
    free = grid.free
    n = sliver_cells(sliver_m, res)
    structure = disk(n)

    h, w = grid.shape
    side = max(2, int(math.ceil(speck_m / res - 1e-9)))  # cells; two at least, so that a speck of two counts

    def small_boxes(labels: np.ndarray, n_lab: int, side: int = side) -> np.ndarray:
        """(n_lab + 1,) bool: the labels whose cells fit in a side x side box off the map border."""
        small = np.zeros(n_lab + 1, dtype=bool)
        for k, box in enumerate(ndimage.find_objects(labels, max_label=n_lab), start=1):
            if box is None:
                continue
            ys, xs = box
            small[k] = (ys.stop - ys.start <= side and xs.stop - xs.start <= side and ys.start > 0
                        and xs.start > 0 and ys.stop < h and xs.stop < w)
        return small

    # 1a. unknown specks with only free neighbours
    unknown = grid.unknown
    ulab, n_u = ndimage.label(unknown, structure=np.ones((3, 3), dtype=bool))
    made_free = np.zeros_like(free)
    if n_u:
        small = small_boxes(ulab, n_u)
        beside_occupied = ndimage.binary_dilation(grid.occupied, structure=np.ones((3, 3), dtype=bool)) & unknown
        small[np.unique(ulab[beside_occupied])] = False
        small[0] = False
        made_free = unknown & small[ulab]
    free = free | made_free

    # 1b. occupied speckle: small pieces of non-free cells, clustered when within n cells of each other
    # (walls and other large pieces do not join a cluster, so a speck beside a door jamb is still a speck)
    def clusters(nonfree: np.ndarray, plab: np.ndarray, n_p: int, side: int) -> tuple[np.ndarray, np.ndarray]:
        """(cluster label of each piece cell, 0 elsewhere; cells per cluster label) of the pieces that
        fit in a side x side box, two pieces in one cluster when within n cells of each other."""
        piece = nonfree & small_boxes(plab, n_p, side)[plab]
        # an n x n square, dilated as a row and then a column (the same set, in a fraction of the time)
        reach = ndimage.binary_dilation(ndimage.binary_dilation(piece, structure=np.ones((n, 1), dtype=bool)),
                                        structure=np.ones((1, n), dtype=bool))
        labels, n_lab = ndimage.label(reach, structure=np.ones((3, 3), dtype=bool))
        lab_nf = np.where(piece, labels, 0)
        return lab_nf, np.bincount(lab_nf.ravel(), minlength=n_lab + 1)

    nonfree = ~free
    plab, n_p = ndimage.label(nonfree, structure=np.ones((3, 3), dtype=bool))
    if n_p:
        # a cluster is speckle when it holds no more cells than a speck square (two specks a hand apart
        # in front of a door are still speckle; a shelf drawn as speckle holds dozens)
        lab_nf, count = clusters(nonfree, plab, n_p, side)
        few = count <= side * side
        few[0] = False
        made_free |= (lab_nf > 0) & few[lab_nf]
        # 1c. a cluster of pieces no wider than the robot, with fewer cells than its footprint, that alone
        # shuts a passage between drivable regions
        width = int(math.floor(2 * robot_radius_m / res + 1e-9))
        lab_nf, count = clusters(nonfree & ~made_free, plab, n_p, width)
        footprint = int(np.count_nonzero(disk(2 * int(math.ceil(robot_radius_m / res - 1e-9)) + 1)))
        blockers = np.flatnonzero((count[1:] > 0) & (count[1:] < footprint)) + 1
        if len(blockers):
            made_free |= passage_blockers(free | made_free, lab_nf, blockers, robot_radius_m / res)
    free1 = free | made_free

    # 2. glimpses: free cells that look mostly into unknown space (spray fans through doors and glass),
    # peeled round after round; what the later rounds took stays off only where it is a fan
    glimpse, first = glimpses(free1, grid.occupied & ~made_free, grid.unknown & ~made_free, range_m / res,
                              glimpse_share, grid.wall_evidence, grid.free_evidence, WALL_GAP_M / res,
                              MAX_GLIMPSE_ROUNDS)
    free1 &= ~glimpse
    fans = deep_pieces(glimpse & ~first, free1, res)
    back = glimpse & ~first & ~fans
    glimpse &= ~back
    free1 |= back
    glimpsed = grid.free & glimpse

    # 3. slivers: open the free space with the disk (cells outside the map count as non-free)
    padded = np.pad(free1, n, constant_values=False)
    opened = ndimage.binary_opening(padded, structure=structure)[n:-n, n:-n]
    # 4. diagonal leaks: free cells that touch only at a corner between two non-free cells
    opened &= ~diagonal_leaks(opened)
    dropped = grid.free & ~opened
    made_free &= opened  # a speck inside a sliver that goes keeps its value

    occ = grid.occupancy.copy()
    occ[made_free] = FREE
    occ[dropped] = UNKNOWN
    cleaned = GridMap(occupancy=occ, resolution_m=res, origin_x_m=grid.origin_x_m,
                      origin_y_m=grid.origin_y_m, origin_yaw_rad=grid.origin_yaw_rad, source=grid.source)
    return Cleaning(grid=cleaned, made_free=made_free, dropped=dropped, glimpsed=glimpsed, speck_m=speck_m,
                    fans=fans,
                    given_free_cells=int(grid.free.sum()),
                    sliver_cells=n)


def deep_pieces(peeled: np.ndarray, floor: np.ndarray, resolution_m: float) -> np.ndarray:
    """(H, W) bool: the 8-connected pieces of ``peeled`` that lie deep behind their mouth onto ``floor``
    (area over the length of the border they share with it, at least ``FAN_DEPTH_M``): fans. A piece
    peeled along a wide front is floor the laser crossed sparsely (a probability map's ray texture)."""
    if not peeled.any():
        return peeled.copy()
    eight = np.ones((3, 3), dtype=bool)
    lab, n_lab = ndimage.label(peeled, structure=eight)
    mouth = lab * (ndimage.binary_dilation(floor, structure=eight) & peeled)
    area = np.bincount(lab.ravel(), minlength=n_lab + 1) * resolution_m ** 2
    front = np.bincount(mouth.ravel(), minlength=n_lab + 1) * resolution_m
    deep = area / np.maximum(front, resolution_m) >= FAN_DEPTH_M
    deep[0] = False
    return deep[lab]


def diagonal_leaks(free: np.ndarray) -> np.ndarray:
    """(H, W) bool: the free cells that make 8-connected links through walls (two free cells that touch
    only at a corner, the other two cells of their 2 x 2 block non-free), repeated until none is left."""
    free = free.copy()
    leaks = np.zeros_like(free)
    while True:
        a, b, c, d = free[:-1, :-1], free[:-1, 1:], free[1:, :-1], free[1:, 1:]
        main = a & d & ~b & ~c   # free on the block's main diagonal only
        anti = b & c & ~a & ~d
        if not (main.any() or anti.any()):
            return leaks
        hit = np.zeros_like(free)
        hit[:-1, :-1] |= main
        hit[1:, 1:] |= main
        hit[:-1, 1:] |= anti
        hit[1:, :-1] |= anti
        leaks |= hit
        free &= ~hit


def passage_blockers(free: np.ndarray, cluster_of: np.ndarray, candidates: np.ndarray,
                     radius_cells: float) -> np.ndarray:
    """(H, W) bool: the cells of the clusters among ``candidates`` (labels of ``cluster_of``) whose
    freeing alone joins two drivable regions (4-connected cells with clearance >= ``radius_cells``, as
    region.reachable_cells) that are separate with the cluster in place."""
    four = ndimage.generate_binary_structure(2, 1)
    h, w = free.shape
    edt = ndimage.distance_transform_edt(np.pad(free, 1, constant_values=False))[1:-1, 1:-1]
    regions, _ = ndimage.label(free & (edt >= radius_cells - 1e-9), structure=four)
    boxes = ndimage.find_objects(cluster_of, max_label=int(cluster_of.max()))
    # a cell that freeing the cluster makes reachable lies within the radius of it, and so does its
    # nearest obstacle: in a window of twice the radius (and a margin) around the cluster, with the map
    # beyond the window taken as free (outside the image as non-free), its clearance is exact
    m = 2 * int(math.ceil(radius_cells)) + 3
    out = np.zeros_like(free)
    for k in candidates:
        ys, xs = boxes[k - 1]
        y0, y1, x0, x1 = max(ys.start - m, 0), min(ys.stop + m, h), max(xs.start - m, 0), min(xs.stop + m, w)
        near = regions[y0:y1, x0:x1]
        if len(np.unique(near[near > 0])) < 2:
            continue  # one region (or none) around it: freeing it joins nothing
        mine = cluster_of[y0:y1, x0:x1] == k
        f = free[y0:y1, x0:x1] | mine
        pad = np.pad(f, 1, constant_values=True)
        if y0 == 0:
            pad[0, :] = False
        if y1 == h:
            pad[-1, :] = False
        if x0 == 0:
            pad[:, 0] = False
        if x1 == w:
            pad[:, -1] = False
        clear = ndimage.distance_transform_edt(pad)[1:-1, 1:-1]
        by_it = ndimage.distance_transform_edt(~mine) <= radius_cells + 1.0
        reach = (near > 0) | (f & by_it & (clear >= radius_cells - 1e-9))
        lab, n = ndimage.label(reach, structure=four)
        for j in range(1, n + 1):
            if np.count_nonzero(np.unique(near[lab == j])) >= 2:
                out[y0:y1, x0:x1] |= mine
                break
    return out
