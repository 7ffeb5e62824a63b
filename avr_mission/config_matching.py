"""The ``[matching]`` table: when two photos register, the planner's view graph.

The limits are measured, not guessed: ``tools/match_limits.py`` renders pairs of views of the
bundled gas station (640 x 480, hfov 84 deg, d = 10 m, 12 anchor points on walls and roofs,
258 pairs), extracts SIFT, matches and verifies each pair with pycolmap as ``reconstruct`` does,
and keeps the last step at which 3 in 4 pairs still have 30 verified inliers (COLMAP's mapper
needs ``min_num_matches`` = 15; 30 is a margin of 2). Its table, 2026-12-22, on 2 cores:
angle 30 deg: 10 / 12 pairs, 40 deg: 10 / 12, 50 deg: 7 / 12; distance ratio 2: 11 / 12,
2.5: 7 / 12; co-observed share (of one photo's pixels that the other sees) 0.55: 9 / 11,
0.49: 7 / 11. Then ``tools/match_limits.py --plan-run`` checks the limits against the 1,041
pairs ``reconstruct`` tried among the photos of the village plan (missions/demo.toml, B = 150,
rendered at the planned poses, 800 x 600): which registered a two-view geometry (15 inliers)
against the view graph's measures. Both tables are in ``docs/matching.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from avr_mission.errors import ConfigError


@dataclass(frozen=True)
class MatchingConfig:
    """``[matching]``: the view graph (which photos SIFT can match) and its rule."""

    max_angle_deg: float = 45.0
    """Two photos link only where the surface they share is tilted differently in the two
    images by no more than this, degrees (its mean normal in the two camera frames). Judged
    with the frame test below, on the pairs ``reconstruct`` tried on the two shared scenes
    (docs/matching.md, 2026-12-24): of the pairs sharing at least 0.06 of the frame, 0.74
    (truss bridge) and 0.77 (gas station) registered a two-view geometry at 30-45 deg, 0.54
    and 0.90 at 45-60 (a second truss plan: 0.72, 0.71); and at 30 the view graph split the gas
    station's plan in two (45 of its 128 photos in the main component where the mapper made
    one model of 116). Without the frame
    test it was 30: the village plan's pairs 0.53 at 20-30, 0.20 at 30-45 (gas-station pairs
    of tools/match_limits.py: 3 in 4 keep 30 inliers up to 40 deg)."""
    max_distance_ratio: float = 2.0
    """... and where the farther photo is no more than this many times as far from it (depth
    along the optical axis; gas station: 11 in 12 pairs at 2, 7 in 12 at 2.5; village plan:
    0.45 at 1.5-2, none of 4 at 2-3)."""
    min_shared_share: float = 0.05
    """... and where, of what one of the two photos images, at least this share is seen by the
    other (solid-angle weighted). The village plan's pairs within the angle and ratio limits:
    0.11 register below 0.02, 0.91 at 0.02-0.05, 0.89 at 0.05-0.1 (the gas-station sideways pairs,
    walls against sky, needed 0.55 for 3 in 4 at 30 inliers: a bound, not the limit)."""
    min_frame_share: float = 0.06
    """... and where the surface both see, each face within ``max_incidence_deg`` of its
    normal in both photos, fills at least this share of each photo's frame (solid angle; the
    smaller of the two). A low view of a small structure holds it in a corner of the frame,
    the rest sky and grazing ground: its share of what the other photo sees is high, its
    matchable content is not. The pairs ``reconstruct`` tried among the photos of ``plan`` on
    the two shared scenes (missions/demo.toml, B = 150, flown with ``fly --sitl``, 800 x 600,
    2026-12-24; truss bridge 616 pairs, gas station 903, tilt <= 30 deg): 0.24 and 0.55
    registered a two-view geometry (15 inliers) at 0.02-0.05 of the frame, 0.61 and 0.84 at
    0.05-0.1, 0.82 and 0.94 at 0.1-0.15; the co-observed share alone did not tell them apart
    (0.64 and 0.80 of the pairs above 0.6 registered). 0.06 is where the view graph's main
    component came closest to the mapper's largest model on three of these reconstructions
    (at most 15 % of the photos in one and not the other; 47 % without the frame test; 0.05:
    27 %, 0.07: 19 %). 0 = no frame test."""
    max_incidence_deg: float = 50.0
    """The frame share counts a face only where each photo sees it within this angle of its
    normal (grazing surface matches poorly). Of 50, 60, 70 and 90 deg on the same pairs, 50
    parts them best: at 0.1-0.15 of the frame 0.82 (truss) and 0.94 (gas station) registered
    at 50, 0.72 and 0.84 at 60, 0.57 and 0.64 at 70, 0.31 and 0.57 at 90."""
    patch_px: float = 16.0
    """The frame share counts each face by how much of a disc this many pixels across at d (in
    the pixels SIFT sees) the surface around it fills
    (:func:`avr_mission.plan.viewgraph.surface_solidity`): a truss member a few pixels wide
    holds no SIFT patch of its own. On ours' truss bridge flight of eed56bd (121 photos, 102
    registered in models of 62, 24 and 16; 800 x 600 px, d = 10 m), the view graph at 0 put all
    but 2 photos in its main component (98.3 %) and none of the 19 that failed outside it; at
    16, 90 (7 components, 75.6 %) and 16 of the 19 outside; at 32, 56 (47.1 %). At 16 it gave
    the village, plant and gas station flights 94.0, 94.7 and 93.3 % where the mapper
    registered 96.7, 95.4 and 99.3 % in one model (at 0: 96.0, 96.7, 96.7). Planned with it
    (docs/matching.md), the truss registered 97 of its 130 photos in one model in one flight
    and 115 in models of 83, 37 and 15 in another (before: 102 in 62 + 24 + 16 of 121, and 95
    in one model); the plant 145 / 152 and the gas station 151 / 153 in one model as before.
    0 = every face in full."""
    min_links: int = 2
    """k: every photo should link to at least this many others (a weakly linked photo has
    fewer, and is the first to fail to register)."""
    range_factor: float = 2.5
    """The view graph sees the surface up to this many times d from each planned photo (the
    quality model's band d +- eps_d is narrower: matching uses whatever is in the photo)."""
    sample_faces: int = 10_000
    """At most this many faces (every n-th, in order) make the view graph: bounds its time on a
    large proxy; the shares are of their area."""
    pairing_neighbors: int = 0
    """Photos are tried against only their this many nearest photos by position, as
    ``recon.spatial_neighbors`` makes ``reconstruct`` do; 0 = take ``recon.spatial_neighbors``."""
    bridge: bool = True
    """Where the rule fails, add bridging views (displacing the least useful views, so the
    budget B holds)."""
    max_bridges: int = 80
    """At most this many bridging views per plan. 40 was reached in one round on the
    benchmark's village at B = 150 (d fitted to the budget, 16.4 m: predicted registration
    77 %, 15 components); 80 took it to 96 % (5 components; at d = 18 m the flown plan
    registered 147 of 152 photos in one model), while the plan's reconstructable share fell
    from 67 to 62 % (the displaced views). The other benchmark scenes used 12-33."""
    tour_link_weight: float = 0.25
    """Ours' tour keeps consecutive photos linked (sequential matching pairs them): each
    consecutive pair the view graph does not link costs this many times d metres of tour in
    a last 2-opt / Or-opt search; 0 = the shortest tour alone. At 0.25 (example.toml, B = 800,
    2026-12-24): village 0.787 -> 0.899 of consecutive pairs linked for a 2.1 % longer tour,
    plant 0.775 -> 0.876 for 1.8 %, bridge 0.801 -> 0.881 for 1.5 %; at 0.5 about 0.92 for
    3.7-5.4 %. ``reconstruct`` matches spatially, so this is for pipelines that match in
    flight order and for flights split or cut short (unmeasured, docs/matching.md)."""


def check_matching(mc: MatchingConfig, src: str) -> None:
    """Raise :class:`ConfigError` for an impossible ``[matching]`` value."""

    def bad(key: str, why: str) -> ConfigError:
        return ConfigError(f"{src}: matching.{key} = {getattr(mc, key)!r}: {why}")

    if not 0.0 < mc.max_angle_deg < 180.0:
        raise bad("max_angle_deg", "give an angle in (0, 180) degrees")
    if mc.max_distance_ratio < 1.0:
        raise bad("max_distance_ratio", "give a ratio >= 1")
    if not 0.0 <= mc.min_shared_share <= 1.0:
        raise bad("min_shared_share", "give a share in [0, 1]")
    if not 0.0 <= mc.min_frame_share <= 1.0:
        raise bad("min_frame_share", "give a share of the frame in [0, 1] (0 = no frame test)")
    if not mc.patch_px >= 0.0:
        raise bad("patch_px", "give 0 (every face in full) or a patch size in pixels")
    if not 0.0 < mc.max_incidence_deg <= 90.0:
        raise bad("max_incidence_deg", "give an angle in (0, 90] degrees")
    if mc.min_links < 1:
        raise bad("min_links", "give at least 1")
    if mc.range_factor < 1.0:
        raise bad("range_factor", "give a factor >= 1 (of planning.distance_m)")
    if mc.sample_faces < 100:
        raise bad("sample_faces", "give at least 100 faces")
    if mc.pairing_neighbors < 0:
        raise bad("pairing_neighbors", "give 0 (recon.spatial_neighbors) or more")
    if mc.max_bridges < 0:
        raise bad("max_bridges", "give 0 or more")
    if not mc.tour_link_weight >= 0.0:
        raise bad("tour_link_weight", "give 0 (the shortest tour) or more (times d, metres)")
