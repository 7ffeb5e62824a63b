"""Measure what SIFT matching tolerates on our own rendered photos: the limits of the view graph.

Renders pairs of views of a textured scene (default: the bundled gas station,
``missions/scenes/gas_station/scene.json``, with :mod:`avr_mission.render`), at controlled
differences of viewing angle, distance ratio and image overlap, then extracts SIFT, matches and
verifies each pair's two-view geometry with pycolmap (the reconstruct stage's options), and
tabulates the verified inliers. Every pair looks at one anchor point on the building:

- angle: the second view turned about the anchor by 0-70 degrees, same distance;
- ratio: the second view along the same ray, 1-4 times farther;
- overlap: the second view shifted sideways, parallel to the image plane, by a share of the
  footprint width (nominal overlap 1 - shift), same distance and look.

The co-observed share of each pair (the area of true faces both photos see over the smaller of
the two photos' seen areas, from the renders' face ids) is what the planner's view graph
measures (:mod:`avr_mission.plan.viewgraph`). A limit is the last step at which at least
``--share-ok`` (3 in 4) of the pairs keep ``--need`` verified inliers (COLMAP's mapper needs
``min_num_matches`` = 15 by default; 30 keeps a margin of 2). The ``[matching]`` defaults of
``missions/example.toml`` come from this tool.

    .venv/bin/python tools/match_limits.py --out /tmp/match_limits     # about 4 min on 2 cores
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402

ANGLES_DEG = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0)
RATIOS = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0)
SHIFTS = (0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.625, 0.75)


def _pose(cam: np.ndarray, target: np.ndarray) -> Any:
    from avr_mission.quality import camera_axes
    from avr_mission.render.camera import CameraPose

    look, right, up = camera_axes((target - cam)[None, :])
    r = np.column_stack([right[0], -up[0], look[0]])
    return CameraPose.from_arrays(cam, r)


def _rotate(v: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' rotation of ``v`` about the unit ``axis``."""
    k = axis / np.linalg.norm(axis)
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return v * c + np.cross(k, v) * s + k * np.dot(k, v) * (1.0 - c)


def anchors(scene: Any, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` anchor points on the model (not its ground) with their outward normals, area-
    weighted at random, on walls and roofs alike."""
    mesh = scene.mesh
    n_truth = scene.n_truth_faces if scene.n_truth_faces >= 0 else len(mesh.faces)
    normals = mesh.face_normals[:n_truth]
    centers = mesh.triangles_center[:n_truth]
    area = mesh.area_faces[:n_truth].copy()
    ground_z = float(mesh.bounds[0, 2])
    area[(centers[:, 2] < ground_z + 0.5) & (normals[:, 2] > 0.9)] = 0.0  # the ground
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(area), size=n, replace=False, p=area / area.sum())
    return [(centers[i], normals[i]) for i in picks]


def plan_pairs(
    scene: Any, renderer: Any, d_m: float, hfov_deg: float, n_anchors: int, seed: int
) -> list[dict[str, Any]]:
    """The reference and second camera of every pair, with what it tests."""
    pairs: list[dict[str, Any]] = []
    width = 2.0 * d_m * math.tan(math.radians(hfov_deg) / 2.0)
    ground_z = float(scene.mesh.bounds[0, 2])
    for a, (p, n) in enumerate(anchors(scene, n_anchors * 3, seed)):
        if len({pp["anchor"] for pp in pairs}) >= n_anchors:
            break
        # the reference looks at p from d along the normal, lifted 20 degrees where it is a wall
        horiz = abs(n[2]) < 0.7
        axis = np.cross(n, [0.0, 0.0, 1.0]) if horiz else np.array([1.0, 0.0, 0.0])
        axis /= np.linalg.norm(axis)
        ref_dir = _rotate(n, axis, math.radians(20.0)) if horiz else n
        if ref_dir[2] < 0:
            ref_dir = _rotate(n, axis, -math.radians(20.0))
        turn_axis = np.array([0.0, 0.0, 1.0]) if horiz else axis
        cases: list[tuple[str, float, np.ndarray, np.ndarray]] = []
        for ang in ANGLES_DEG[1:]:
            dirn = _rotate(ref_dir, turn_axis, math.radians(ang))
            cases.append(("angle", ang, p + d_m * dirn, p))
        for ratio in RATIOS[1:]:
            cases.append(("ratio", ratio, p + d_m * ratio * ref_dir, p))
        ref_cam = p + d_m * ref_dir
        right = np.cross(ref_dir, turn_axis)
        right /= np.linalg.norm(right)
        for shift in SHIFTS:
            off = right * shift * width
            cases.append(("overlap", 1.0 - shift, ref_cam + off, p + off))
        cams = np.array([ref_cam] + [c[2] for c in cases])
        tgts = np.array([p] + [c[3] for c in cases])
        vec = tgts - cams
        dist = np.linalg.norm(vec, axis=1)
        blocked = renderer.index.rays_blocked(cams, vec, dist - 0.05)
        low = cams[:, 2] < ground_z + 1.0
        if blocked[0] or low[0]:
            continue
        for (kind, value, cam, tgt), bad in zip(cases, blocked[1:] | low[1:], strict=True):
            if bad:
                continue
            pairs.append(
                {"anchor": a, "kind": kind, "value": value, "ref": ref_cam, "cam": cam, "tgt": tgt}
            )
        # the same-view pair (angle 0, ratio 1) stands for the first row of both tables
        pairs.append({"anchor": a, "kind": "same", "value": 0.0, "ref": ref_cam, "cam": None})
        pairs[-1]["ref_tgt"] = p
        for pp in pairs:
            if pp["anchor"] == a:
                pp["ref_tgt"] = p
    return pairs


def co_observed_share(a: Any, pose_a: Any, b: Any, pose_b: Any, intr: Any, step: int = 4) -> float:
    """The share of photo A's surface pixels (every ``step``-th row and column) that photo B
    sees too: back-projected with A's depth, projected into B, in B's frame and not hidden
    there (B's depth within 2 % + 5 cm)."""
    rows = slice(0, intr.height_px, step)
    rays = intr.pixel_rays_cam(rows).reshape(-1, intr.width_px, 3)[:, ::step].reshape(-1, 3)
    depth = a.depth_m[rows, ::step].reshape(-1).astype(np.float64)
    ok = np.isfinite(depth)
    world = pose_a.position + (rays[ok] * depth[ok, None]) @ pose_a.rotation.T
    cam = (world - pose_b.position) @ pose_b.rotation
    z = cam[:, 2]
    front = z > 1e-6
    u = np.where(front, cam[:, 0] / np.where(front, z, 1.0) * intr.fx_px + intr.cx_px, -1.0)
    v = np.where(front, cam[:, 1] / np.where(front, z, 1.0) * intr.fy_px + intr.cy_px, -1.0)
    inside = front & (u >= 0) & (u < intr.width_px) & (v >= 0) & (v < intr.height_px)
    seen = np.zeros(len(z), dtype=bool)
    ui, vi = u[inside].astype(np.int64), v[inside].astype(np.int64)
    zb = b.depth_m[vi, ui].astype(np.float64)
    seen[inside] = np.isfinite(zb) & (np.abs(zb - z[inside]) <= 0.02 * z[inside] + 0.05)
    return float(seen.mean()) if len(seen) else 0.0


def render_pairs(pairs: list[dict[str, Any]], renderer: Any, intr: Any, folder: Path) -> None:
    """Render every photo once (JPEG, as the render stage writes it); record each pair's
    co-observed share (:func:`co_observed_share`)."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    refs: dict[int, tuple[Any, Any]] = {}
    for k, pp in enumerate(pairs):
        a = pp["anchor"]
        ref_name = f"a{a:02d}_ref.jpg"
        if a not in refs:
            pose = _pose(pp["ref"], pp["ref_tgt"])
            res = renderer.render(pose, intr)
            cv2.imwrite(str(folder / ref_name), res.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
            refs[a] = (res, pose)
        pp["name1"] = ref_name
        if pp["cam"] is None:
            pp["name2"], pp["shared"] = ref_name, 1.0
            continue
        name = f"a{a:02d}_{k:04d}.jpg"
        pose = _pose(pp["cam"], pp["tgt"])
        res = renderer.render(pose, intr)
        cv2.imwrite(str(folder / name), res.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
        ref, ref_pose = refs[a]
        pp["name2"] = name
        pp["shared"] = co_observed_share(ref, ref_pose, res, pose, intr)


def match_pairs(pairs: list[dict[str, Any]], folder: Path, intr: Any, cfg: Any) -> None:
    """SIFT, matching and two-view verification of each pair with pycolmap, as ``reconstruct``
    sets them (features, first octave, seeded RANSAC)."""
    import pycolmap

    db_path = folder / "database.db"
    if db_path.exists():
        db_path.unlink()
    reader = pycolmap.ImageReaderOptions(
        camera_model="PINHOLE", camera_params=",".join(repr(v) for v in intr.params)
    )
    extraction = pycolmap.FeatureExtractionOptions(num_threads=cfg.recon.num_threads)
    extraction.sift.max_num_features = cfg.recon.max_num_features
    extraction.sift.first_octave = cfg.recon.sift_first_octave
    pycolmap.logging.minloglevel = 2
    pycolmap.extract_features(
        db_path,
        folder,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    same = [pp for pp in pairs if pp["name1"] == pp["name2"]]
    rest = [pp for pp in pairs if pp["name1"] != pp["name2"]]
    list_path = folder / "pairs.txt"
    list_path.write_text("".join(f"{pp['name1']} {pp['name2']}\n" for pp in rest))
    verification = pycolmap.TwoViewGeometryOptions(detect_watermark=False)
    verification.ransac.random_seed = 0
    pycolmap.match_image_pairs(
        db_path,
        matching_options=pycolmap.FeatureMatchingOptions(num_threads=1),
        pairing_options=pycolmap.ImportedPairingOptions(match_list_path=str(list_path)),
        verification_options=verification,
        device=pycolmap.Device.cpu,
    )
    db = pycolmap.Database.open(db_path)
    try:
        ids = {img.name: img.image_id for img in db.read_all_images()}
        for pp in rest:
            i, j = ids[pp["name1"]], ids[pp["name2"]]
            geom = db.read_two_view_geometry(i, j) if db.exists_two_view_geometry(i, j) else None
            pp["inliers"] = 0 if geom is None else len(geom.inlier_matches)
            pp["config"] = "none" if geom is None else str(geom.config).split(".")[-1]
        for pp in same:
            pp["inliers"] = int(db.read_keypoints(ids[pp["name1"]]).shape[0])
    finally:
        db.close()


def _inliers_of(pairs: list[dict[str, Any]], kind: str, value: float) -> list[int]:
    if (kind == "angle" and value == 0.0) or (kind == "ratio" and value == 1.0):
        return [pp["inliers"] for pp in pairs if pp["kind"] == "same"]
    return [pp["inliers"] for pp in pairs if pp["kind"] == kind and pp["value"] == value]


def table(
    pairs: list[dict[str, Any]], need: int, share_ok: float
) -> tuple[list[str], dict[str, float]]:
    """The tables (markdown lines) and the limits. A step passes when at least ``share_ok`` of
    its pairs reach ``need`` verified inliers; the angle and ratio limits are the last of the
    passing steps from the start, the overlap limit the smallest median co-observed share of a
    passing step (angle 0 and ratio 1 are the photo itself: its keypoints)."""
    lines: list[str] = []
    limits: dict[str, float] = {}
    for kind, values, unit in (
        ("angle", ANGLES_DEG, "angle difference deg"),
        ("ratio", RATIOS, "distance ratio"),
        ("overlap", tuple(1.0 - s for s in SHIFTS), "nominal overlap"),
    ):
        lines += [
            f"| {unit} | pairs | co-observed share (median) | verified inliers: min | "
            "median | max | pairs >= need |",
            "|---:|---:|---:|---:|---:|---:|---:|",
        ]
        passing = True
        for v in values:
            inl = _inliers_of(pairs, kind, v)
            sel = [pp for pp in pairs if pp["kind"] == kind and pp["value"] == v]
            shared = float(np.median([pp["shared"] for pp in sel])) if sel else 1.0
            if not inl:
                continue
            ok = sum(1 for x in inl if x >= need)
            lines.append(
                f"| {v:g} | {len(inl)} | {shared:.2f} | {min(inl)} | {np.median(inl):.0f} | "
                f"{max(inl)} | {ok} / {len(inl)} |"
            )
            passing = passing and ok >= share_ok * len(inl)
            if not passing:
                continue
            if kind == "overlap":
                limits["min_shared_share"] = round(shared, 2)
            else:
                limits["max_angle_deg" if kind == "angle" else "max_distance_ratio"] = v
        lines.append("")
    return lines, limits


def plan_run_pairs(plan_json: Path, visit: Path, recon: Path, mesh: Path, matching: Any) -> Any:
    """The pairs ``reconstruct`` tried among a plan's photos (spatial pairing, as its config
    set it) with the view graph's measures (shared share, tilt, depth ratio) and the verified
    inliers pycolmap stored (0: none): an (n, 8) array ``i, j, inliers, share, tilt, ratio,
    frame, turn`` (frame: :func:`viewgraph.frame_shares`, the smaller share of the two frames
    that what both see within ``matching.max_incidence_deg`` fills, each face counted as the
    planner counts it, by ``matching.patch_px``; turn: :func:`viewgraph.pair_geometry`'s).

    The plan's own config is used but for ``matching`` (the limits being judged). Photos are
    matched to planned views by position (within 1 m of the prior position), so a
    flown visit works as well as photos rendered at the planned poses.
    """
    import pycolmap
    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    from avr_mission.config import config_from_dict
    from avr_mission.model import Plan
    from avr_mission.plan import memory, viewgraph
    from avr_mission.plan.method_base import prepare_site

    plan = Plan.read(plan_json)
    params = {k: v for k, v in plan.params.items() if k not in ("resolved", "clusters_used")}
    params["matching"] = dataclasses.asdict(matching)
    cfg = config_from_dict(params, source=str(plan_json))
    proxy, _ = memory.load_proxy(mesh, cfg)
    index = prepare_site(proxy, cfg).index
    pos = np.array([v.position_enu_m for v in plan.views])
    look = np.array([v.look_enu for v in plan.views])
    photos = json.loads((visit / "photos.json").read_text())["photos"]
    prior = np.array([p["prior_position_enu_m"] for p in photos])
    dist, near = cKDTree(pos).query(prior)
    of_name = {p["name"]: int(k) for p, k, dd in zip(photos, near, dist, strict=True) if dd < 1.0}
    db = pycolmap.Database.open(recon / "database.db")
    try:
        node = {
            img.image_id: of_name[img.name.split("/", 1)[-1]]
            for img in db.read_all_images()
            if img.name.split("/", 1)[-1] in of_name
        }
        pair_ids, counts = db.read_two_view_geometry_num_inliers()
    finally:
        db.close()
    inliers: dict[tuple[int, int], int] = {}
    for pid, c in zip(pair_ids, counts, strict=True):
        i1, i2 = pycolmap.pair_id_to_image_pair(pid)
        if i1 in node and i2 in node:
            a, b = sorted((node[i1], node[i2]))
            inliers[(a, b)] = int(c)
    k = cfg.recon.spatial_neighbors
    taken = sorted(set(node.values()))
    _, nn = cKDTree(pos[taken]).query(pos[taken], k=min(k + 1, len(taken)))
    tried = {tuple(sorted((taken[i], taken[int(j)]))) for i in range(len(taken)) for j in nn[i, 1:]}
    pairs = np.array(sorted(tried | set(inliers)), dtype=np.int64)
    faces = viewgraph.sample_faces(index, cfg.matching)
    d = cfg.planning.resolved_distance_m(cfg.camera)
    vis = viewgraph.seen_matrix(index, pos, look, cfg.camera, cfg.matching.range_factor * d, faces)
    areas, centers = index.face_areas[faces], index.face_centers[faces]
    normals = index.face_normals[faces]
    w = viewgraph.image_weights(vis, areas, centers, normals, pos)
    v = sp.csc_matrix(vis, dtype=np.float64)
    seen = np.asarray(w.sum(axis=0)).ravel()
    of_a = (w.T @ v).tocsr()
    shared = (v.T @ (sp.diags(areas) @ v)).tocsr()
    r, c = pairs[:, 0], pairs[:, 1]
    share = np.maximum(
        np.asarray(of_a[r, c]).ravel() / np.maximum(seen[r], 1e-12),
        np.asarray(of_a[c, r]).ravel() / np.maximum(seen[c], 1e-12),
    )
    area = np.asarray(shared[r, c]).ravel()
    tilt, ratio, turn = np.full(len(r), 180.0), np.full(len(r), 99.0), np.full(len(r), 180.0)
    has = area > 0
    tilt[has], ratio[has], turn[has] = viewgraph.pair_geometry(
        v, areas, centers, normals, pos, look, r[has], c[has], area[has]
    )
    y = np.array([inliers.get((int(a), int(b)), 0) for a, b in pairs])
    scale = float(index.face_areas.sum() / max(float(areas.sum()), 1e-12))
    counted = viewgraph.frame_areas(index, faces, cfg)
    frame = viewgraph.frame_shares(vis, counted, centers, normals, pos, r, c, cfg, scale)
    return np.column_stack([r, c, y, share, tilt, ratio, frame, turn]), cfg


def plan_run_table(rows: Any, cfg: Any, need: int = 15) -> list[str]:
    """Markdown: the share of tried pairs with ``need`` inliers by each measure, the other two
    within the config's limits."""
    mc = cfg.matching
    _, _, y, share, tilt, ratio, frame, turn = rows.T
    ok = y >= need
    framed = frame >= mc.min_frame_share
    lines = [f"{len(rows)} pairs tried, {int(ok.sum())} with >= {need} verified inliers.", ""]
    for name, x, bins, other in (
        (
            "co-observed share",
            share,
            (0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 1.01),
            (tilt <= mc.max_angle_deg) & (ratio <= mc.max_distance_ratio) & framed,
        ),
        (
            f"frame share (faces within {mc.max_incidence_deg:g} deg)",
            frame,
            (0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2, 0.3, 0.45, 1.01),
            (share >= mc.min_shared_share)
            & (tilt <= mc.max_angle_deg)
            & (ratio <= mc.max_distance_ratio),
        ),
        (
            "tilt deg",
            tilt,
            (0.0, 10.0, 20.0, 30.0, 45.0, 60.0, 181.0),
            (share >= mc.min_shared_share) & (ratio <= mc.max_distance_ratio) & framed,
        ),
        (
            "turn deg",
            turn,
            (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 75.0, 90.0, 181.0),
            (share >= mc.min_shared_share)
            & (tilt <= mc.max_angle_deg)
            & (ratio <= mc.max_distance_ratio)
            & framed,
        ),
        (
            "depth ratio",
            ratio,
            (1.0, 1.25, 1.5, 2.0, 3.0, 100.0),
            (share >= mc.min_shared_share) & (tilt <= mc.max_angle_deg) & framed,
        ),
    ):
        lines += [f"| {name} | pairs | registered a two-view geometry |", "|---|---:|---:|"]
        for lo, hi in itertools.pairwise(bins):
            m = other & (x >= lo) & (x < hi)
            frac = f"{ok[m].mean():.2f}" if m.any() else "-"
            lines.append(f"| {lo:g} - {hi:g} | {int(m.sum())} | {frac} |")
        lines.append("")
    link = (share >= mc.min_shared_share) & (tilt <= mc.max_angle_deg)
    link &= (ratio <= mc.max_distance_ratio) & framed
    lines.append(
        f"Predicted links: {int(link.sum())}, of which {ok[link].mean():.2f} registered; "
        f"predicted not linked: {int((~link).sum())}, of which {ok[~link].mean():.2f} did."
    )
    return lines


def main(argv: list[str] | None = None) -> int:
    from avr_mission.config import load_config, replace
    from avr_mission.render.camera import Intrinsics
    from avr_mission.render.renderer import Renderer
    from avr_mission.render.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "missions/scenes/gas_station/scene.json"))
    ap.add_argument("--config", default=str(ROOT / "missions/demo.toml"))
    ap.add_argument("--out", required=True, help="folder for the photos, database and results")
    ap.add_argument(
        "--plan-run",
        nargs=4,
        metavar=("PLAN_JSON", "VISIT", "RECON", "MESH"),
        help="instead: tabulate the pairs reconstruct tried among a plan's photos",
    )
    ap.add_argument("--anchors", type=int, default=8, help="anchor points on the model")
    ap.add_argument("--width-px", type=int, default=640)
    ap.add_argument("--height-px", type=int, default=480)
    ap.add_argument("--need", type=int, default=30, help="inliers a link needs (15 x 2)")
    ap.add_argument("--share-ok", type=float, default=0.75, help="share of pairs >= need")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.plan_run:
        matching = load_config(args.config).matching
        rows, run_cfg = plan_run_pairs(*(Path(x) for x in args.plan_run), matching)
        text = "\n".join(
            [f"# View graph against {args.plan_run[2]}", "", *plan_run_table(rows, run_cfg)]
        )
        print(text)
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "plan_run.md").write_text(text + "\n")
        return 0
    cfg = load_config(args.config)
    cfg = replace(cfg, "render", width_px=args.width_px, height_px=args.height_px)
    d = cfg.planning.resolved_distance_m(cfg.camera)
    t0 = time.perf_counter()
    scene = load_scene(args.scene, cfg.render.base_rgb)
    renderer = Renderer(scene, cfg.render)
    intr = Intrinsics.from_fov(cfg.camera, args.width_px, args.height_px)
    pairs = plan_pairs(scene, renderer, d, cfg.camera.hfov_deg, args.anchors, args.seed)
    out = Path(args.out)
    render_pairs(pairs, renderer, intr, out / "photos")
    t_render = time.perf_counter() - t0
    match_pairs(pairs, out / "photos", intr, cfg)
    t_all = time.perf_counter() - t0
    lines, limits = table(pairs, args.need, args.share_ok)
    head = [
        f"# SIFT matching limits on rendered photos ({Path(args.scene).name})",
        "",
        f"Hardware: {hardware()}. {len(pairs)} pairs, {len({p['anchor'] for p in pairs})} "
        f"anchors, {args.width_px}x{args.height_px} px, hfov {cfg.camera.hfov_deg} deg, "
        f"d = {d:g} m, SIFT max {cfg.recon.max_num_features} features (first octave "
        f"{cfg.recon.sift_first_octave}); render {t_render:.0f} s, all {t_all:.0f} s. "
        f"A step passes when {100 * args.share_ok:.0f} % of its pairs reach {args.need} "
        "verified inliers. Angle 0 / ratio 1: the photo's "
        "own keypoints.",
        "",
    ]
    text = "\n".join(head + lines + [f"Limits: {json.dumps(limits)}", ""])
    print(text)
    (out / "match_limits.md").write_text(text)
    rows = [
        {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in pp.items()} for pp in pairs
    ]
    (out / "match_limits.json").write_text(json.dumps({"limits": limits, "pairs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
