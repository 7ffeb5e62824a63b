"""Bridging views: where the view graph breaks the rule, views that join it again.

The rule (:mod:`avr_mission.plan.viewgraph`): every photo links to at least k others and the
plan is one component (with the photos already taken). Where it fails, candidate bridges are
made between a photo of a small component (or a weakly linked photo) and the photos of the
main component nearest to it: positions between the two on a geometric scale (so a close-up
and a far survey photo get intermediate-scale views), looking at what the two look at, the
gimbal pitch clamped. All candidates of a round join the view graph at once; each is scored by
how many components it joins (two points each) and how many weak photos it links (one each),
and the best are taken greedily, a component joined only once per round. A round repeats while
it joins something, up to ``matching.max_bridges`` bridges.

Budget B still holds: where the plan would pass B, each bridge displaces the least useful
view, the one seeing the least area that it alone brings to ``t`` views, among the views of the
main component whose removal leaves every neighbour with more than k links.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from avr_mission import quality
from avr_mission.config import Config
from avr_mission.model import Rectangle, View
from avr_mission.plan import routing, safety, viewgraph
from avr_mission.plan.avr import plane_basis
from avr_mission.plan.candidates import look_at
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PAIRS_PER_GROUP = 3
"""Nearest photo pairs between a group and the main component that get candidates."""
MAX_ROUNDS = 4
MIN_APART_M = 0.25
"""A candidate bridge this close to a photo or to an earlier candidate is left out (chains
of neighbouring pairs meet; duplicate stops slow the tour's LKH down by minutes)."""


@dataclass
class BridgeResult:
    """What :func:`bridge_views` did."""

    views: list[View]
    """The plan's views: the bridges added, the displaced views removed."""
    added: list[View] = field(default_factory=list)
    displaced: list[View] = field(default_factory=list)
    rounds: int = 0
    candidates: int = 0
    before: dict[str, int | float] = field(default_factory=dict)
    """Components, weak views and the predicted registered share before bridging."""

    def report(self) -> dict[str, object]:
        return {
            "bridges": len(self.added),
            "bridge_view_ids": [v.id for v in self.added],
            "displaced_view_ids": [v.id for v in self.displaced],
            "rounds": self.rounds,
            "candidates_tried": self.candidates,
            "before": self.before,
        }


def _targets(index: SceneIndex, pos: FloatArray, look: FloatArray, d: float) -> FloatArray:
    """What each photo looks at: the first surface along its axis, else d ahead."""
    face, dist = index.first_hit(pos, look)
    far = (face < 0) | ~np.isfinite(dist)
    dist = np.where(far, d, dist)
    return pos + look * dist[:, None]


def chain_steps(
    pa: FloatArray, ta: FloatArray, pb: FloatArray, tb: FloatArray, d: float, cfg: Config
) -> int:
    """How many bridging views a chain from photo a to photo b needs, so that each step keeps
    well inside the limits: 0.45 d of shift along the surface, 0.45 of ``max_angle_deg``, and
    a distance ratio of ``max_distance_ratio ** 0.45`` (so each bridge links to the next two:
    no joint of a single pair)."""
    mc = cfg.matching
    la, lb = float(np.linalg.norm(pa - ta)), float(np.linalg.norm(pb - tb))
    ua, ub = (pa - ta) / max(la, 1e-9), (pb - tb) / max(lb, 1e-9)
    angle = math.degrees(math.acos(float(np.clip(ua @ ub, -1.0, 1.0))))
    scale = abs(math.log(max(la, 1e-3) / max(lb, 1e-3)))
    n = max(
        float(np.linalg.norm(ta - tb)) / (0.45 * d),
        angle / (0.45 * mc.max_angle_deg),
        scale / (0.45 * math.log(mc.max_distance_ratio)) if mc.max_distance_ratio > 1 else 0.0,
    )
    return max(1, math.ceil(n) - 1)


def candidates_between(
    pa: FloatArray,
    ta: FloatArray,
    pb: FloatArray,
    tb: FloatArray,
    steps: list[float],
    pitch_range_deg: tuple[float, float],
) -> tuple[FloatArray, FloatArray]:
    """Bridge positions and looks between photo a (position ``pa``, looking at ``ta``) and b.

    At each step s the bridge looks at the point s of the way from ``ta`` to ``tb``, from the
    direction s of the way between the two photos' directions to what they look at, at the
    distance ``|pa ta|^(1 - s) |pb tb|^s`` (a geometric step, so a scale gap closes in equal
    ratios). ``pa`` ... ``tb``: (3,) float; returns (len(steps), 3) positions and unit looks.
    """
    la, lb = float(np.linalg.norm(pa - ta)), float(np.linalg.norm(pb - tb))
    ua, ub = (pa - ta) / max(la, 1e-9), (pb - tb) / max(lb, 1e-9)
    out = []
    tgts = []
    for st in steps:
        tgt = ta + st * (tb - ta)
        u = (1.0 - st) * ua + st * ub
        norm = float(np.linalg.norm(u))
        u = u / norm if norm > 1e-6 else ua
        out.append(tgt + u * la ** (1.0 - st) * lb**st)
        tgts.append(tgt)
    p, t = np.array(out).reshape(-1, 3), np.array(tgts).reshape(-1, 3)
    return p, look_at(p, t, pitch_range_deg)


def _group_pairs(g: viewgraph.ViewGraph, pos: FloatArray, k: int) -> tuple[IntArray, IntArray]:
    """Node pairs (a outside the rule, b in the main component) that get candidates: for every
    component but the main one its ``PAIRS_PER_GROUP`` nearest pairs; for every weak photo
    of the main component its nearest photo it is not linked to."""
    main = g.main_component()
    in_main = np.flatnonzero(g.labels == main)
    a_out: list[int] = []
    b_out: list[int] = []
    if len(in_main) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    from scipy.spatial import cKDTree

    tree = cKDTree(pos[in_main])
    for lab in np.unique(g.labels[: g.n_planned]):
        if lab == main:
            continue
        members = np.flatnonzero(g.labels[: g.n_planned] == lab)
        dist, nb = tree.query(pos[members], k=1)
        for i in np.argsort(dist)[:PAIRS_PER_GROUP]:
            a_out.append(int(members[i]))
            b_out.append(int(in_main[nb[i]]))
    deg = g.degree
    weak = [i for i in np.flatnonzero(deg[: g.n_planned] < k) if g.labels[i] == main]
    if weak:
        kk = min(len(in_main), 4)
        _, nb = tree.query(pos[weak], k=kk)
        nb = np.asarray(nb).reshape(len(weak), -1)
        for i, row in zip(weak, nb, strict=True):
            for j in in_main[row]:
                if j != i and not g.links[i, j]:
                    a_out.append(int(i))
                    b_out.append(int(j))
                    break
    return np.array(a_out, dtype=np.int64), np.array(b_out, dtype=np.int64)


def _pick_chains(
    g: viewgraph.ViewGraph,
    links: sp.csr_matrix,
    chains: list[IntArray],
    k: int,
    room: int,
) -> list[int]:
    """Greedy choice of chains (node indices of ``links`` past the graph's own nodes):
    score = 2 x components the chain joins + weak photos it links, per bridging view; a
    chain is taken while its score stays positive and the room lasts. A connected piece of a
    chain joins a component only with at least k links into it: the mapper splits models
    at a joint of one photo pair (measured on the village: bridges joined by single links
    were predicted as one component of 119 photos, the mapper made models of 67, 29, 14 and
    10 of them)."""
    n_nodes = len(g.labels)
    parent = list(range(int(g.labels.max()) + 1))

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    deg = g.degree.copy()
    # per chain and connected piece: the graph's nodes it links to, once per link
    pieces: list[list[IntArray]] = []
    for nodes in chains:
        sub = links[nodes][:, nodes]
        n_comp, lab = connected_components(sub, directed=False)
        touch = []
        for c in range(n_comp):
            nb = links[nodes[lab == c]].indices
            touch.append(nb[nb < n_nodes])
        pieces.append(touch)

    def strong_roots(t: IntArray) -> set[int]:
        roots, counts = np.unique([root(int(g.labels[x])) for x in t], return_counts=True)
        return {int(r) for r, n in zip(roots, counts, strict=True) if n >= k}

    chosen: list[int] = []
    alive = set(range(len(chains)))
    used = 0
    while alive:
        best, best_score = -1, 0.0
        for c in alive:
            if used + len(chains[c]) > room:
                continue
            joined = sum(max(0, len(strong_roots(t)) - 1) for t in pieces[c] if len(t))
            weak = sum(int((deg[np.unique(t)] < k).sum()) for t in pieces[c])
            score = (2 * joined + weak) / len(chains[c])
            if score > best_score:
                best, best_score = c, score
        if best < 0:
            break
        alive.discard(best)
        chosen.append(best)
        used += len(chains[best])
        for t in pieces[best]:
            if not len(t):
                continue
            roots = sorted(strong_roots(t))
            for r in roots[1:]:
                parent[root(r)] = root(roots[0])
            deg[np.unique(t)] += 1
    return chosen


def usefulness(index: SceneIndex, views: list[View], cfg: Config) -> FloatArray:
    """(m,) float: the area each view alone brings to ``t`` views (faces it sees with exactly
    t views), m^2: what the plan loses first when it is displaced."""
    pl = cfg.planning
    d = pl.resolved_distance_m(cfg.camera)
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64)
    look = np.array([v.look_enu for v in views], dtype=np.float64)
    vis = quality.visibility(index, pos, look, cfg.camera, d, pl.resolved_tolerance_m(d))
    kappa = np.diff(vis.indptr)
    crit = (kappa <= pl.min_views_per_face).astype(np.float64) * index.face_areas
    return np.asarray(vis.T @ crit).ravel()


def bridge_views(
    index: SceneIndex,
    views: list[View],
    cfg: Config,
    limits: safety.SafetyLimits,
    first_id: int,
    budget: int,
    earlier: tuple[FloatArray, FloatArray] | None = None,
    keep_ids: set[int] | None = None,
    in_band: bool = False,
) -> BridgeResult:
    """Add bridging views until the plan is one component with every photo linked k times,
    or nothing more joins; keep at most ``budget`` views (displacing the least useful).

    ``earlier``: positions and looks of the photos already taken (next visits: the plan must
    join them). ``keep_ids``: views never displaced. ``in_band``: a bridge must see a face
    from the quality model's band d +- eps_d, as every view of ``plan`` does (``next`` leaves
    it out: its bridges step down from a survey's height).
    """
    mc = cfg.matching
    k = mc.min_links
    d = cfg.planning.resolved_distance_m(cfg.camera)
    pitch = (cfg.gimbal.pitch_min_deg, cfg.gimbal.pitch_max_deg)
    views = list(views)
    result = BridgeResult(views=views)
    e_pos, e_look = earlier if earlier is not None else (np.zeros((0, 3)), np.zeros((0, 3)))
    next_id = first_id
    added: list[View] = []
    cache: dict[tuple[float, ...], sp.csc_matrix] = {}
    for rnd in range(MAX_ROUNDS):
        pos = np.array([v.position_enu_m for v in views], dtype=np.float64).reshape(-1, 3)
        look = np.array([v.look_enu for v in views], dtype=np.float64).reshape(-1, 3)
        g = viewgraph.build(index, pos, look, cfg, e_pos, e_look, cache=cache)
        rep = g.report()
        if rnd == 0:
            result.before = {
                "components": rep["components"],
                "weak_views": rep["weak_views"],
                "predicted_registered_share": rep["predicted_registered_share"],
            }
        if (
            rep["components"] <= 1
            and rep["weak_views"] == 0
            and (len(e_pos) == 0 or rep["predicted_registered_share"] >= 1.0)
        ):
            break
        room = mc.max_bridges - len(added)
        if room <= 0:
            break
        all_pos = g.positions
        all_look = np.vstack([look, e_look]) if len(e_look) else look
        a, b = _group_pairs(g, all_pos, k)
        if len(a) == 0:
            break
        tgt = _targets(index, all_pos, all_look, d)
        cand: list[View] = []
        chain_of: list[int] = []
        for c, (i, j) in enumerate(zip(a, b, strict=True)):
            n = chain_steps(all_pos[i], tgt[i], all_pos[j], tgt[j], d, cfg)
            if n > room:
                continue
            steps = [(s + 1) / (n + 1) for s in range(n)]
            cp, cl = candidates_between(all_pos[i], tgt[i], all_pos[j], tgt[j], steps, pitch)
            cand += [
                View(next_id + len(cand) + m, -1, _t3(p), _t3(q))
                for m, (p, q) in enumerate(zip(cp, cl, strict=True))
            ]
            chain_of += [c] * n
        chain_by_id = dict(zip([v.id for v in cand], chain_of, strict=True))
        cand = _apart(cand, all_pos, MIN_APART_M)
        # the cheap rules here; reachability from open air (costly) only for the chosen ones
        bad = safety.point_violations(index, [v.position_enu_m for v in cand], limits)
        cand = [v for v, why in zip(cand, bad, strict=True) if not why]
        if in_band and cand:  # as every view of ``plan``: it sees a face from d +- eps_d
            eps = cfg.planning.resolved_tolerance_m(d)
            sees = quality.visibility(
                index,
                [v.position_enu_m for v in cand],
                [v.look_enu for v in cand],
                cfg.camera,
                d,
                eps,
            )
            n_seen = np.asarray(sees.sum(axis=0)).ravel()
            cand = [v for v, n in zip(cand, n_seen, strict=True) if n > 0]
        result.candidates += len(cand)
        if not cand:
            break
        next_id = max(v.id for v in cand) + 1
        c_pos = np.array([v.position_enu_m for v in cand])
        c_look = np.array([v.look_enu for v in cand])
        g_all = viewgraph.build(
            index,
            pos,
            look,
            cfg,
            np.vstack([e_pos, c_pos]) if len(e_pos) else c_pos,
            np.vstack([e_look, c_look]) if len(e_look) else c_look,
            cache=cache,
        )
        n_nodes = len(g.labels)
        members: dict[int, list[int]] = {}
        for m, v in enumerate(cand):
            members.setdefault(chain_by_id[v.id], []).append(n_nodes + m)
        chains = [np.array(x, dtype=np.int64) for x in members.values()]
        chosen = _pick_chains(g, g_all.links, chains, k, room)
        if not chosen:
            break
        new = [cand[int(m) - n_nodes] for c in chosen for m in chains[c]]
        new, _ = routing.check_views(index, new, limits)
        if not new:
            break
        views = views + new
        added += new
        result.rounds = rnd + 1
    if added:  # a bridge left without any link joins nothing: drop it
        pos = np.array([v.position_enu_m for v in views], dtype=np.float64)
        look = np.array([v.look_enu for v in views], dtype=np.float64)
        final = viewgraph.build(index, pos, look, cfg, e_pos, e_look, cache=cache)
        deg = final.degree[: len(views)]
        lone = {v.id for v, n in zip(views, deg, strict=True) if n == 0}
        added = [v for v in added if v.id not in lone]
        views = [v for v in views if v.id not in lone or v.id < first_id]
    result.added = added
    over = len(views) - budget
    if over > 0:
        protected = {v.id for v in added} | (keep_ids or set())
        views, result.displaced = _displace(
            index, views, cfg, over, protected, e_pos, e_look, cache
        )
    result.views = views
    if added:
        log.info(
            "view graph: %d bridging views (%d displaced), %d rounds",
            len(added),
            len(result.displaced),
            result.rounds,
        )
    return result


def _apart(cand: list[View], taken: FloatArray, min_m: float) -> list[View]:
    """The candidates at least ``min_m`` from every photo and every kept earlier candidate."""
    from scipy.spatial import cKDTree

    if not cand:
        return cand
    pos = np.array([v.position_enu_m for v in cand])
    near_taken = (
        cKDTree(taken).query(pos, k=1)[0] < min_m if len(taken) else np.zeros(len(pos), bool)
    )
    kept: list[int] = []
    tree_pts: list[FloatArray] = []
    for i in range(len(cand)):
        if near_taken[i]:
            continue
        if tree_pts and np.min(np.linalg.norm(np.array(tree_pts) - pos[i], axis=1)) < min_m:
            continue
        kept.append(i)
        tree_pts.append(pos[i])
    return [cand[i] for i in kept]


def _displace(
    index: SceneIndex,
    views: list[View],
    cfg: Config,
    n: int,
    protected: set[int],
    e_pos: FloatArray,
    e_look: FloatArray,
    cache: dict[tuple[float, ...], sp.csc_matrix],
) -> tuple[list[View], list[View]]:
    """Remove the ``n`` least useful views (:func:`usefulness`), never a protected one, and
    only where each neighbour keeps more than k links, the view is in the main component and
    the main component stays one without it (a view that is the only joint between two parts
    of it is not displaced)."""
    k = cfg.matching.min_links
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64)
    look = np.array([v.look_enu for v in views], dtype=np.float64)
    g = viewgraph.build(index, pos, look, cfg, e_pos, e_look, cache=cache)
    deg = g.degree.copy()
    main = g.main_component()
    in_main = g.labels == main
    use = usefulness(index, views, cfg)
    gone: set[int] = set()

    def splits_main(i: int) -> bool:
        keep = in_main.copy()
        keep[list(gone | {i})] = False
        nodes = np.flatnonzero(keep)
        n_comp, _ = connected_components(g.links[nodes][:, nodes], directed=False)
        return bool(n_comp > 1)

    for i in np.argsort(use, kind="stable"):
        if len(gone) == n:
            break
        i = int(i)
        if views[i].id in protected or g.labels[i] != main:
            continue
        nb = g.links[i].indices
        nb = nb[[j not in gone for j in nb]] if len(nb) else nb
        if (deg[nb] <= k).any() or splits_main(i):
            continue
        gone.add(i)
        deg[nb] -= 1
    if len(gone) < n:  # fall back to the least useful unprotected views
        for i in np.argsort(use, kind="stable"):
            if len(gone) == n:
                break
            if views[int(i)].id not in protected:
                gone.add(int(i))
    kept = [v for i, v in enumerate(views) if i not in gone]
    return kept, [views[i] for i in sorted(gone)]


def _t3(p: FloatArray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def apply_bridges(
    index: SceneIndex,
    views: list[View],
    rects: list[Rectangle],
    dropped: list[dict[str, Any]],
    cfg: Config,
    limits: safety.SafetyLimits,
    budget: int,
    earlier: tuple[FloatArray, FloatArray] | None = None,
    in_band: bool = False,
) -> tuple[list[View], list[Rectangle], dict[str, Any]]:
    """The plan's bridging step: :func:`bridge_views`, each bridge on a rectangle of its own
    (the tour sweeps it like any other), each displaced view recorded in ``dropped`` (in
    place). Returns the views, the rectangles and plan.json's ``quality.bridges``."""
    used = [v.id for v in views] + [int(x["id"]) for x in dropped]
    first_id = max(used, default=-1) + 1
    res = bridge_views(index, views, cfg, limits, first_id, budget, earlier, in_band=in_band)
    if not res.added:
        return views, rects, res.report()
    first_rect = max((rc.id for rc in rects), default=-1) + 1
    new_rects: dict[int, Rectangle] = {}
    out: list[View] = []
    added = {v.id for v in res.added}
    for v in res.views:
        if v.id in added:
            rc = _rect_for(v, first_rect + len(new_rects))
            new_rects[v.id] = rc
            v = dataclasses.replace(v, rect_id=rc.id)
        out.append(v)
    dropped += [
        {
            "id": v.id,
            "position_enu_m": list(v.position_enu_m),
            "reason": f"view budget B = {budget}: displaced by a bridging view (view graph)",
            "look_enu": list(v.look_enu),
        }
        for v in res.displaced
    ]
    return out, rects + list(new_rects.values()), res.report()


def _rect_for(view: View, rect_id: int) -> Rectangle:
    """A point rectangle at the bridge, facing back along its look."""
    normal = -np.asarray(view.look_enu, dtype=np.float64)
    a, b = plane_basis(normal)
    return Rectangle(
        id=rect_id,
        center_enu_m=view.position_enu_m,
        axis_u=_t3(a),
        axis_v=_t3(b),
        normal=_t3(normal),
        size_m=(1e-3, 1e-3),
    )
