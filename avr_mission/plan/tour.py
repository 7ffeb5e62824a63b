"""The tour through all views: the paper's construction, its bound, and shorter tours.

Paper ("Algorithm outline"), with home (the take-off point) as one more node:

1. per rectangle a back-and-forth sweep T_i over its grid points (rows along the rectangle's
   long axis u, alternate rows reversed), closed back to its first point;
2. D[i, j] = the minimum distance between the points of grids G_i and G_j (home is a grid of
   one point), and its minimum spanning tree;
3. every MST edge (between the two closest points of its grids) doubled, plus the closed
   sweeps, is a connected graph with even degrees: an Euler circuit from home exists;
4. shortcutting the circuit (keep each point's first visit) gives a Hamiltonian cycle from home
   back to home, no longer than the circuit (triangle inequality).

Its length l_f obeys the paper's bound against LB = max(MST weight, sum Area(P_i) / (4 d)):
l_f <= (12 d / r + 6) LB. The MST includes home: any tour from home must still connect home
and every grid, so this MST weight is a valid, slightly tighter, lower bound.

Beyond the paper, on the same views and the same home: 2-opt with neighbour lists, then Or-opt
(moving runs of 1 to 3 views, possibly reversed) alternating with 2-opt, and for up to
:data:`LKH_MAX_NODES` nodes LKH through ``elkai``. The shortest tour is kept; an improvement is
only reported when it is strictly shorter than the paper's tour, so the kept tour is never
longer. Lengths are straight lines; obstacle-safe routing happens later
(``routing.route_tour``).

Given the view graph's links (ours, ``matching.tour_link_weight`` > 0), a last 2-opt / Or-opt
search from the shortest tour prices each consecutive pair of photos that the graph does not
link at ``link_weight_m`` metres of tour, so sequential matching pairs photos that match; the
result is kept where it is no longer than the paper's tour (``TourReport.shortest_length_m``,
``shortest_linked_share`` and ``linked_share`` tell what it cost and gave, docs/matching.md).

The MST uses ``scipy.sparse.csgraph`` (the same tree as networkx's, 20x faster on the dense
grid-distance graph); the Euler circuit uses networkx.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable

import elkai
import networkx as nx
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from avr_mission.errors import PlanError
from avr_mission.model import Rectangle, TourReport, View

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Cost = Callable[[IntArray, IntArray], FloatArray]
"""Cost of the edges between two arrays of node indices (broadcast), metres."""

LKH_MAX_NODES = 400
"""LKH (elkai) is tried only up to this many nodes (it takes ~0.5 s at 300, ~6 s at 1000)."""
NEIGHBOURS = 10
"""Candidate neighbours per node for 2-opt and Or-opt."""
LINK_NEIGHBOURS = 6
"""Linked views (nearest first) added to a node's candidate neighbours in the link-aware search."""
_MAX_ROUNDS = 10_000
_BLOCK = 1024


def path_length(points: FloatArray) -> float:
    """Length of the polyline through ``points``, (n, 3) float metres."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _cycle_length(pts: FloatArray, order: IntArray) -> float:
    return path_length(pts[np.append(order, order[0])])


# --------------------------------------------------------------------------- sweeps


def sweep_order(points: FloatArray, rect: Rectangle, r: float) -> IntArray:
    """Back-and-forth order of one grid's points, rows along u, alternate rows reversed.

    points (m, 3) -> (m,) indices. Rows are found from the v coordinate (a new row where v
    jumps by more than r/4), so views moved slightly off the grid still sweep correctly.
    """
    rel = points - np.asarray(rect.center_enu_m)
    uu, vv = rel @ np.asarray(rect.axis_u), rel @ np.asarray(rect.axis_v)
    by_v = np.argsort(vv, kind="stable")
    row = np.concatenate([[0], np.cumsum(np.diff(vv[by_v]) > 0.25 * r)])
    order = []
    for k in range(int(row[-1]) + 1 if len(row) else 0):
        members = by_v[row == k]
        members = members[np.argsort(uu[members], kind="stable")]
        order.append(members[::-1] if k % 2 else members)
    return np.concatenate(order).astype(np.int64) if order else np.zeros(0, dtype=np.int64)


def _group_min_distances(pts: FloatArray, starts: IntArray) -> FloatArray:
    """(G, G) minimum distance between point groups ``pts[starts[g]:starts[g+1]]``."""
    n_groups = len(starts)
    group_of = np.repeat(np.arange(n_groups), np.diff(np.append(starts, len(pts))))
    out = np.full((n_groups, n_groups), np.inf)
    for s in range(0, len(pts), _BLOCK):
        block = cdist(pts[s : s + _BLOCK], pts)
        per_col_group = np.minimum.reduceat(block, starts, axis=1)  # (blk, G)
        np.minimum.at(out, group_of[s : s + _BLOCK], per_col_group)
    return np.minimum(out, out.T)


def _paper_tour(
    pts: FloatArray, groups: list[IntArray], sweeps: list[IntArray]
) -> tuple[IntArray, float, float, float]:
    """The paper's construction; pts[0] is home and groups[0] = [0].

    Returns (order starting at 0, MST weight, closed-sweep length, Euler circuit length).
    """
    order_pts = np.concatenate(groups)
    starts = np.cumsum([0] + [len(g) for g in groups[:-1]]).astype(np.int64)
    gd = _group_min_distances(pts[order_pts], starts)
    mst = minimum_spanning_tree(gd + 1e-9 * (1.0 - np.eye(len(groups)))).tocoo()
    graph = nx.MultiGraph()
    graph.add_nodes_from(range(len(pts)))
    sweep_total = 0.0
    for seq in sweeps:
        if len(seq) < 2:
            continue
        cyc = np.append(seq, seq[0])
        for a, b in zip(cyc[:-1].tolist(), cyc[1:].tolist(), strict=True):
            graph.add_edge(a, b)
        sweep_total += path_length(pts[cyc])
    mst_weight = 0.0
    for gi, gj in zip(mst.row.tolist(), mst.col.tolist(), strict=True):
        a_idx, b_idx = groups[gi], groups[gj]
        pair = cdist(pts[a_idx], pts[b_idx])
        ia, ib = np.unravel_index(int(np.argmin(pair)), pair.shape)
        a, b = int(a_idx[ia]), int(b_idx[ib])
        mst_weight += float(pair[ia, ib])
        graph.add_edge(a, b)
        graph.add_edge(a, b)
    seen = np.zeros(len(pts), dtype=bool)
    order = [0]
    seen[0] = True
    for _, v in nx.eulerian_circuit(graph, source=0):
        if not seen[v]:
            seen[v] = True
            order.append(v)
    if not seen.all():  # cannot happen: MST edges connect every grid
        raise PlanError("tour construction left views unvisited; report this as a bug")
    return np.asarray(order, dtype=np.int64), mst_weight, sweep_total, sweep_total + 2 * mst_weight


# --------------------------------------------------------------------------- local search


def _dist(pts: FloatArray, a: IntArray, b: IntArray) -> FloatArray:
    diff = pts[a] - pts[b]
    return np.asarray(np.sqrt(np.einsum("...k,...k->...", diff, diff)))


def _two_opt(
    pts: FloatArray, order: IntArray, nbr: IntArray, cost: Cost | None = None
) -> tuple[IntArray, bool]:
    """2-opt with neighbour lists, several disjoint improving moves per round; order[0] fixed."""
    dist = cost or functools.partial(_dist, pts)
    tour = order.copy()
    n = len(tour)
    improved = False
    for _ in range(_MAX_ROUNDS):
        pos = np.empty(n, dtype=np.int64)
        pos[tour] = np.arange(n)
        idx = np.arange(n)
        a = tour
        c = nbr[a]  # (n, K): new edge (a, c)
        j = pos[c]
        lo_l, hi_l, gain_l = [], [], []
        for step in (1, -1):  # drop the edges after a and c, or the edges before them
            b = tour[(idx + step) % n]
            dd = tour[(j + step) % n]
            gain = dist(a, b)[:, None] + dist(c, dd) - dist(a[:, None], c) - dist(b[:, None], dd)
            valid = (c != b[:, None]) & (dd != a[:, None]) & (gain > 1e-9)
            ea = np.broadcast_to(((idx if step == 1 else idx - 1) % n)[:, None], j.shape)
            ec = (j if step == 1 else j - 1) % n  # positions of the dropped edges
            lo_l.append(np.minimum(ea, ec)[valid])
            hi_l.append(np.maximum(ea, ec)[valid])
            gain_l.append(gain[valid])
        cand_gain = np.concatenate(gain_l)
        if not len(cand_gain):
            break
        lo, hi = np.concatenate(lo_l), np.concatenate(hi_l)
        taken = np.zeros(n + 1, dtype=bool)
        applied = 0
        for k in np.argsort(-cand_gain, kind="stable")[:64]:
            l0, h0 = int(lo[k]), int(hi[k])
            if taken[l0 : h0 + 2].any():
                continue
            taken[l0 : h0 + 2] = True
            tour[l0 + 1 : h0 + 1] = tour[l0 + 1 : h0 + 1][::-1].copy()
            applied += 1
        improved |= applied > 0
    return tour, improved


def _or_opt(
    pts: FloatArray, order: IntArray, nbr: IntArray, cost: Cost | None = None
) -> tuple[IntArray, bool]:
    """One round of Or-opt: runs of 1..3 views moved elsewhere (maybe reversed).

    Every improving move is scored at once; moves touching disjoint nodes are applied
    together on a successor/predecessor list, best first. Home (order[0]) never moves.
    """
    dist = cost or functools.partial(_dist, pts)
    tour = order
    n = len(tour)
    pos = np.empty(n, dtype=np.int64)
    pos[tour] = np.arange(n)
    moves: list[tuple[FloatArray, IntArray, int, IntArray, bool]] = []
    for seg in (1, 2, 3):
        if n < seg + 3:
            break
        i = np.arange(1, n - seg + 1)  # segment tour[i:i+seg]
        s0, s1 = tour[i], tour[i + seg - 1]
        p, q = tour[i - 1], tour[(i + seg) % n]
        remove = dist(p, s0) + dist(s1, q) - dist(p, q)
        for ends in (s0, s1):
            c = nbr[ends]  # (m, K): insert between c and its successor e
            jc = pos[c]
            e = tour[(jc + 1) % n]
            inside = (jc >= i[:, None] - 1) & (jc <= i[:, None] + seg - 1)
            for rev in (False, True):
                first, last = (s1, s0) if rev else (s0, s1)
                add = dist(c, first[:, None]) + dist(last[:, None], e) - dist(c, e)
                gain = np.where(inside, -np.inf, remove[:, None] - add)
                col = np.argmax(gain, axis=1)
                g = gain[np.arange(len(i)), col]
                ok = g > 1e-9
                moves.append((g[ok], i[ok], seg, c[ok, col[ok]], rev))
    gains = np.concatenate([m[0] for m in moves]) if moves else np.zeros(0)
    if not len(gains):
        return tour, False
    starts = np.concatenate([m[1] for m in moves])
    segs = np.concatenate([np.full(len(m[1]), m[2]) for m in moves])
    afters = np.concatenate([m[3] for m in moves])
    revs = np.concatenate([np.full(len(m[1]), m[4]) for m in moves])
    succ = np.roll(tour, -1)[pos]  # succ[node]
    pred = np.roll(tour, 1)[pos]
    used = np.zeros(n, dtype=bool)
    applied = 0
    for k in np.argsort(-gains, kind="stable"):
        st, sg, cn = int(starts[k]), int(segs[k]), int(afters[k])
        seg_nodes = tour[st : st + sg]
        pn, qn, en = int(pred[seg_nodes[0]]), int(succ[seg_nodes[-1]]), int(succ[cn])
        involved = np.concatenate([seg_nodes, [pn, qn, cn, en]])
        # nodes of an applied move are locked, so every later move's old edges still exist
        if used[involved].any() or cn in seg_nodes or en in seg_nodes:
            continue
        used[involved] = True
        run = seg_nodes[::-1] if revs[k] else seg_nodes
        succ[pn], pred[qn] = qn, pn
        succ[cn], pred[run[0]] = run[0], cn
        for x, y in zip(run[:-1].tolist(), run[1:].tolist(), strict=True):
            succ[x], pred[y] = y, x
        succ[run[-1]], pred[en] = en, run[-1]
        applied += 1
    if not applied:
        return tour, False
    out = np.empty(n, dtype=np.int64)
    node = int(tour[0])
    for idx in range(n):
        out[idx] = node
        node = int(succ[node])
    return out, True


def _local_search(pts: FloatArray, order: IntArray) -> tuple[IntArray, IntArray]:
    """(2-opt result, 2-opt + Or-opt result), both starting at home."""
    k = min(NEIGHBOURS, len(pts) - 1)
    _, nbr = cKDTree(pts).query(pts, k=k + 1)
    nbr = np.asarray(nbr[:, 1:], dtype=np.int64)
    two, _ = _two_opt(pts, order, nbr)
    both = two
    for _ in range(_MAX_ROUNDS):
        both, moved = _or_opt(pts, both, nbr)
        if not moved:
            break
        both, _ = _two_opt(pts, both, nbr)
    return two, both


def _lkh(pts: FloatArray) -> IntArray:
    """LKH (elkai, one run) on millimetre distances; the cycle rotated to start at home."""
    mm = np.rint(cdist(pts, pts) * 1000.0).astype(np.int64)
    cycle = elkai.DistanceMatrix(mm.tolist()).solve_tsp(runs=1)[:-1]
    cyc = np.asarray(cycle, dtype=np.int64)
    start = int(np.flatnonzero(cyc == 0)[0])
    return np.roll(cyc, -start)


def _link_cost(pts: FloatArray, links: sp.spmatrix, weight_m: float) -> tuple[Cost, Cost]:
    """(length + ``weight_m`` per edge between two photos not linked, that indicator alone).

    ``links`` is over the views (node k + 1 is view k); edges to home (node 0) are never
    counted as unlinked."""
    n = len(pts)
    coo = sp.coo_matrix(links)
    keys = np.unique((coo.row.astype(np.int64) + 1) * n + (coo.col.astype(np.int64) + 1))

    def unlinked(a: IntArray, b: IntArray) -> FloatArray:
        a, b = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64))
        k = a * n + b
        at = np.clip(np.searchsorted(keys, k), 0, max(len(keys) - 1, 0))
        hit = keys[at] == k if len(keys) else np.zeros(k.shape, dtype=bool)
        return ((~hit) & (a != 0) & (b != 0)).astype(np.float64)

    def cost(a: IntArray, b: IntArray) -> FloatArray:
        return _dist(pts, a, b) + weight_m * unlinked(a, b)

    return cost, unlinked


def _link_neighbours(pts: FloatArray, links: sp.spmatrix) -> IntArray:
    """Candidate neighbours: the :data:`NEIGHBOURS` nearest nodes and the
    :data:`LINK_NEIGHBOURS` nearest linked views (padded with the nearest node)."""
    k = min(NEIGHBOURS, len(pts) - 1)
    _, nbr = cKDTree(pts).query(pts, k=k + 1)
    nbr = np.asarray(nbr[:, 1:], dtype=np.int64)
    extra = np.repeat(nbr[:, :1], LINK_NEIGHBOURS, axis=1)
    csr = sp.csr_matrix(links)
    for i in range(csr.shape[0]):
        js = csr.indices[csr.indptr[i] : csr.indptr[i + 1]].astype(np.int64) + 1
        if len(js):
            near = js[np.argsort(np.linalg.norm(pts[js] - pts[i + 1], axis=1), kind="stable")]
            extra[i + 1, : min(len(near), LINK_NEIGHBOURS)] = near[:LINK_NEIGHBOURS]
    return np.hstack([nbr, extra])


def _keep_linked(
    pts: FloatArray, order: IntArray, links: sp.spmatrix, weight_m: float
) -> tuple[IntArray, float, float]:
    """2-opt and Or-opt from ``order`` on the tour length plus ``weight_m`` per consecutive
    pair of photos that the view graph does not link (the moves only ever lower that sum).

    Returns the tour and the shares of consecutive photo pairs linked before and after."""
    cost, unlinked = _link_cost(pts, links, weight_m)
    nbr = _link_neighbours(pts, links)

    def share(o: IntArray) -> float:
        return 1.0 - float(unlinked(o[1:-1], o[2:]).mean()) if len(o) > 2 else 1.0

    tour, _ = _two_opt(pts, order, nbr, cost)
    for _ in range(_MAX_ROUNDS):
        tour, moved = _or_opt(pts, tour, nbr, cost)
        if not moved:
            break
        tour, _ = _two_opt(pts, tour, nbr, cost)
    return tour, share(order), share(tour)


# --------------------------------------------------------------------------- public


def plan_tour(
    views: list[View],
    rects: list[Rectangle],
    home_enu_m: tuple[float, float, float],
    d: float,
    r: float,
    improve: bool = True,
    seed: int = 0,
    links: sp.spmatrix | None = None,
    link_weight_m: float = 0.0,
) -> tuple[list[int], TourReport]:
    """The tour from home through every view and back (see the module docstring).

    Parameters
    ----------
    views : list of View
        Each ``rect_id`` must name one of ``rects``.
    rects : list of Rectangle
    home_enu_m : (3,) float, ENU metres, take-off point
    d, r : float
        Viewing distance and grid resolution in metres (for the bound).
    improve : bool
        Try 2-opt / Or-opt / LKH and keep a strictly shorter tour.
    seed : int
        Reserved for randomised improvements; the current ones are deterministic.
    links : (n, n) sparse bool, optional
        The view graph's links between the views (in the order of ``views``). With
        ``link_weight_m`` > 0 the shortest tour found is searched on (2-opt, Or-opt) for one
        whose consecutive photos are linked: each consecutive pair not linked costs
        ``link_weight_m`` metres of tour. It is kept when no longer than the paper's tour, so
        the paper's bound still holds.

    Returns
    -------
    order : list of view ids in flight order (home is implied at both ends)
    report : TourReport
    """
    del seed  # every step below is deterministic
    if not views:
        raise PlanError("no views to plan a tour through; check the mesh and planning.distance_m")
    if not (d > 0 and r > 0):
        raise PlanError(f"plan_tour: d = {d} and r = {r} must both be > 0")
    home = np.asarray(home_enu_m, dtype=np.float64)
    if home.shape != (3,) or not np.isfinite(home).all():
        raise PlanError(f"home position {home_enu_m!r}: need three finite ENU metres")
    by_id = {x.id: x for x in rects}
    pts = np.vstack([home, np.array([v.position_enu_m for v in views], dtype=np.float64)])
    if not np.isfinite(pts).all():
        raise PlanError("a view position is not finite; re-plan the views")
    rect_ids = np.array([v.rect_id for v in views], dtype=np.int64)
    unknown = sorted(set(rect_ids.tolist()) - set(by_id))
    if unknown:
        raise PlanError(
            f"view rect_id {unknown[0]} names no rectangle; pass the rectangles "
            "the views were built on"
        )
    groups: list[IntArray] = [np.array([0], dtype=np.int64)]
    sweeps: list[IntArray] = [np.array([0], dtype=np.int64)]
    area = 0.0
    for rid in np.unique(rect_ids).tolist():
        members = np.flatnonzero(rect_ids == rid) + 1
        seq = members[sweep_order(pts[members], by_id[rid], r)]
        groups.append(members)
        sweeps.append(seq)
        area += by_id[rid].area_m2
    paper, mst_weight, sweep_len, euler_len = _paper_tour(pts, groups, sweeps)
    paper_len = _cycle_length(pts, paper)
    best, best_len, how = paper, paper_len, ""
    if improve and len(pts) >= 4:
        candidates = []
        two, both = _local_search(pts, paper)
        candidates += [("2-opt", two), ("or-opt", both)]
        if len(pts) <= LKH_MAX_NODES:
            candidates.append(("lkh", _lkh(pts)))
        for name, order in candidates:
            length = _cycle_length(pts, order)
            if length < best_len - 1e-9:
                best, best_len, how = order, length, name
    shortest_len, share_before, share_after = best_len, math.nan, math.nan
    if links is not None and link_weight_m > 0 and len(pts) >= 4:
        linked, share_before, share_after = _keep_linked(pts, best, links, link_weight_m)
        linked_len = _cycle_length(pts, linked)
        if linked_len <= paper_len + 1e-9:
            best, best_len = linked, linked_len
        else:
            share_after = share_before
        log.info(
            "tour kept linked: %.1f m -> %.1f m, consecutive photos linked %.3f -> %.3f",
            shortest_len,
            best_len,
            share_before,
            share_after,
        )
    area_bound = area / (4.0 * d)
    report = TourReport(
        length_m=best_len,
        lower_bound_m=max(mst_weight, area_bound),
        paper_length_m=paper_len,
        bound_factor=12.0 * d / r + 6.0,
        mst_weight_m=mst_weight,
        area_bound_m=area_bound,
        improved_by=how,
        link_weight_m=link_weight_m if math.isfinite(share_after) else 0.0,
        shortest_length_m=shortest_len,
        shortest_linked_share=share_before,
        linked_share=share_after,
    )
    log.info(
        "tour over %d views: paper %.1f m (Euler %.1f m: sweeps %.1f + 2 x MST %.1f), "
        "kept %.1f m%s, LB %.1f m, l_f/LB %.2f",
        len(views),
        paper_len,
        euler_len,
        sweep_len,
        mst_weight,
        best_len,
        f" ({how})" if how else "",
        report.lower_bound_m,
        report.ratio,
    )
    order_ids = [views[int(k) - 1].id for k in best[1:]]
    return order_ids, report


def euler_bound_m(report: TourReport) -> float:
    """The paper's guarantee for ``report``: (12 d / r + 6) LB, metres."""
    if not math.isfinite(report.lower_bound_m):
        return math.inf
    return report.bound_factor * report.lower_bound_m


def plan_point_tour(
    positions: FloatArray, home_enu_m: tuple[float, float, float], improve: bool = True
) -> tuple[IntArray, TourReport]:
    """A tour from home through views that lie on no rectangle (the baselines' free views).

    Every view is its own grid, so the paper's construction becomes MST doubling over the
    points (shortcut Euler circuit, at most twice the MST: ``bound_factor`` 2), improved like
    :func:`plan_tour`. LB is the MST weight with home.

    Parameters
    ----------
    positions : (m, 3) float, ENU metres
    home_enu_m : (3,) float, ENU metres

    Returns
    -------
    order : (m,) int, indices into ``positions`` in flight order (home implied at both ends)
    report : TourReport
    """
    pts = np.vstack([np.asarray(home_enu_m, dtype=np.float64), np.asarray(positions)])
    if len(pts) < 2 or not np.isfinite(pts).all():
        raise PlanError("no finite view positions to plan a tour through")
    groups = [np.array([k], dtype=np.int64) for k in range(len(pts))]
    paper, mst_weight, _, _ = _paper_tour(pts, groups, groups)
    paper_len = _cycle_length(pts, paper)
    best, best_len, how = paper, paper_len, ""
    if improve and len(pts) >= 4:
        two, both = _local_search(pts, paper)
        candidates = [("2-opt", two), ("or-opt", both)]
        if len(pts) <= LKH_MAX_NODES:
            candidates.append(("lkh", _lkh(pts)))
        for name, order in candidates:
            length = _cycle_length(pts, order)
            if length < best_len - 1e-9:
                best, best_len, how = order, length, name
    report = TourReport(
        length_m=best_len,
        lower_bound_m=mst_weight,
        paper_length_m=paper_len,
        bound_factor=2.0,
        mst_weight_m=mst_weight,
        area_bound_m=0.0,
        improved_by=how,
    )
    return best[1:] - 1, report


def fixed_order_report(path_enu_m: FloatArray) -> TourReport:
    """TourReport of a path flown in a given order (a survey's lines, a structure scan's
    orbits): its length, and LB = the MST weight over its points (home included). There is
    no length guarantee for such an order: ``bound_factor`` is 0.

    Parameters
    ----------
    path_enu_m : (n, 3) float, home first and last, ENU metres
    """
    pts = np.asarray(path_enu_m, dtype=np.float64)
    length = path_length(pts)
    uniq = np.unique(pts, axis=0)
    mst_weight = (
        float(minimum_spanning_tree(cdist(uniq, uniq) + 1e-12).sum()) if len(uniq) > 1 else 0.0
    )
    return TourReport(
        length_m=length,
        lower_bound_m=mst_weight,
        paper_length_m=length,
        bound_factor=0.0,
        mst_weight_m=mst_weight,
        area_bound_m=0.0,
    )


def lkh_length_m(positions: FloatArray, home_enu_m: tuple[float, float, float]) -> float:
    """Length of one LKH (elkai) tour from home through ``positions`` (m, 3), metres."""
    pts = np.vstack([np.asarray(home_enu_m, dtype=np.float64), np.asarray(positions)])
    if len(pts) < 4:
        return _cycle_length(pts, np.arange(len(pts)))
    return _cycle_length(pts, _lkh(pts))
