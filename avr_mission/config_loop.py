"""The loop's config tables: ``[render]``, ``[recon]``, ``[evaluate]`` and ``[next]``.

Part of :mod:`avr_mission.config` (which loads and validates them with the rest); kept apart
so each module stays one concept: these tables configure the stages after the flight.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class NextVisitConfig:
    """The next visit (``avr-mission next``): which faces of a reconstruction need new views,
    and when the loop stops."""

    target_share: float = 0.95
    """Stop when this share of the visible proxy area is good (|kappa| >= t, Q >= Q* and the
    reconstruction's point support at least ``min_point_density_per_m2``), 0..1."""
    min_gain: float = 0.02
    """Stop when the last visit raised the share of the visible area with |kappa| >= t and
    Q >= Q* by less than this (share, 0..1): more visits would bring little."""
    min_point_density_per_m2: float = 5.0
    """Faces of the reconstruction's proxy with fewer reconstructed points per m^2 than this
    have thin support and get new views, however many views saw them."""
    min_dense_density_share: float = 0.15
    """With a dense proxy, faces whose fused points per m^2 fall below this share of the
    median over its reconstructed faces have thin support too (the fused density follows the
    photos' ground sampling, so a fixed count would not do: the demo's survey proxy has a
    median of 148 per m^2, and 0.15 of it is 22); 0 keeps ``min_point_density_per_m2``
    alone."""
    min_region_area_m2: float = 0.5
    """Connected low-quality regions smaller than this (m^2) are left alone (meshing noise)."""
    view_budget: int = 0
    """Most new views in one next visit; 0 takes ``planning.view_budget``."""


@dataclass(frozen=True)
class ReconConfig:
    """``reconstruct``: pycolmap structure from motion on the CPU, alignment and proxy mesh."""

    num_threads: int = 2
    """CPU threads for SIFT extraction, matching, mapping and bundle adjustment."""
    max_image_size_px: int = 3200
    """Photos larger than this (longest side, pixels) are downscaled for SIFT."""
    max_num_features: int = 2048
    """Most SIFT features kept per photo (COLMAP's default is 8192). 2048 kept all 150
    photos of ``tools/bench_recon.py`` registered with 11 % fewer points than 4096 and the
    same accuracy, in half the time."""
    global_ba_growth: float = 1.4
    """Incremental mapping runs a global bundle adjustment each time the model has grown by
    this factor in photos or points (COLMAP's ``ba_global_frames_ratio`` and
    ``ba_global_points_ratio``, default 1.1); larger is faster, with the final adjustment
    unchanged."""
    sift_first_octave: int = 0
    """SIFT's first octave: 0 starts at the photo's own resolution; -1 (COLMAP's default)
    upsamples it 2x first, which finds more small features in low-resolution photos but took
    4x as long here (8 photos of 800 x 600: 15.4 s against 3.8 s on 2 cores)."""
    spatial_neighbors: int = 15
    """Spatial matching: each photo is matched with at most this many nearest photos (by the
    logged position priors)."""
    spatial_max_distance_m: float = 40.0
    """Spatial matching: only photos whose position priors lie within this distance (metres)."""
    min_registered_fraction: float = 0.5
    """The reconstruction fails (exit 2) when it registers fewer than this share of photos."""
    align_max_error_m: float = 1.0
    """RANSAC inlier distance (metres) between a camera centre and its logged position when
    the model is aligned (Sim3) to the mission's ENU frame; about the GNSS error."""
    mesh: Literal["auto", "heightfield", "poisson"] = "auto"
    """proxy.ply surface: ``heightfield`` (2.5D, Delaunay on xy, fine after a nadir survey),
    ``poisson`` (screened Poisson on oriented points, true 3D with overhangs) or ``auto``
    (heightfield for one visit, poisson for several)."""
    heightfield_cell_m: float = 0.5
    """Heightfield proxy: the points are thinned to one (median height) per square cell of
    this size (metres) before the triangulation."""
    poisson_depth: int = 9
    """Screened Poisson octree depth (finer surfaces, longer runs)."""
    poisson_trim: float = 5.0
    """Screened Poisson density trim (PoissonRecon's SurfaceTrimmer --trim): higher removes
    more of the surface that few points support."""
    support_radius_m: float = 0.5
    """Faces gather the evidence of the points within this distance (metres) of their centre;
    Poisson faces with no point that close are trimmed."""
    carry_distance_m: float = 1.0
    """With ``--from``, the earlier proxy's faces farther than this (metres) from the new
    surface are carried into the new proxy with the new points' evidence (none: thin
    support), so parts of the site not reconstructed yet stay in the loop; 0 carries none."""
    normal_neighbors: int = 12
    """Points used to fit each point's normal (PCA over its nearest neighbours)."""
    dense: bool = True
    """Dense model after the sparse one (``reconstruct --sparse`` turns it off): depth maps by
    semi-global matching on the CPU (PatchMatch stereo with a CUDA build of pycolmap), fused
    into ``dense/points.ply`` and meshed into ``dense/mesh.ply``."""
    dense_max_image_size_px: int = 800
    """Depth maps are computed at this size (longest side, pixels); larger photos are
    downscaled for stereo matching (fusion takes the colours from the full photos)."""
    dense_partners: int = 3
    """Partner photos per photo for stereo (each pair is rectified and matched), 1-6."""
    dense_min_shared_points: int = 20
    """A partner must share at least this many sparse points with the photo, or see enough
    of them (``dense_min_frame_share``)."""
    dense_min_frame_share: float = 0.5
    """... or at least this share of the photo's sparse points must lie in front of the
    partner and project into its frame (0 turns this off): a photo of little texture has few
    matched points but overlaps its neighbours all the same (13 of the 30 photos of ours on
    the benchmark's gas station that had no partner by shared points found one so)."""
    dense_baseline_ratio: tuple[float, float] = (0.04, 0.8)
    """A partner's baseline over the photo's median sparse depth must lie in this range: a
    shorter one measures depth poorly, a longer one sees the surface too differently."""
    dense_max_view_angle_deg: float = 45.0
    """A partner's optical axis must lie within this angle (degrees) of the photo's."""
    dense_max_disparities: int = 256
    """Most disparities SGBM searches per pair (a multiple of 16); a pair whose sparse depth
    range needs more is searched over the central part of that range."""
    sgbm_block_size_px: int = 5
    """SGBM matching block size (odd, pixels)."""
    sgbm_uniqueness_pct: int = 10
    """SGBM uniqueness margin (percent): the best cost must beat the second best by this."""
    sgbm_plane_prior: bool = True
    """Before SGBM, warp the partner along its rows onto the dominant plane of the photo's
    sparse points, so SGBM matches what lies off that plane over a narrow range: a surface
    seen obliquely or from a wide baseline keeps its shape between the two photos."""
    dense_max_depth_error: float = 0.01
    """Geometric consistency: a depth agrees with another photo's depth map when they differ
    by less than this share of the depth (relative, 0.01 = 1 %)."""
    dense_max_reproj_px: float = 1.0
    """Geometric consistency: the other photo's depth, projected back, must land within this
    distance (pixels, at the depth maps' size) of the pixel it came from."""
    dense_min_agreeing_views: int = 1
    """A depth is kept only where at least this many other photos' depth maps agree with it."""
    dense_consistency_views: int = 16
    """Geometric consistency checks each photo's depth map against its partners', those of
    the photos that took it as a partner and those of up to this many more photos, the ones
    sharing the most sparse points with it (0: partners only). A photo of ours, oblique
    and seen by neighbours from other sides, shares its partners' view of only part of its
    frame: on the benchmark's village (ours' flight of 9eb4a23, its photometric maps
    reused) the depth maps kept 47.6 % of the photos' site pixels with partners only, 51.0 %
    with 8 more and 51.6 % with 16; dense completeness at 50 / 200 mm 50.0 / 81.2 ->
    51.5 / 82.8 -> 51.9 / 83.3 %, pixel completeness 83.3 -> 84.7 -> 85.1 %, the check
    16.5 -> 20.3 -> 20.0 s; the zig-zag's nadir grid, whose partners cover its frames,
    60.5 % at 50 mm both ways. On the gas station (ours' flight of cb440f2) with 16: 53.1 /
    67.7 -> 55.5 / 69.5 % at 50 / 200 mm, but pixel completeness 80.5 -> 77.9 % and median
    accuracy 6.8 -> 7.6 mm (a depth one of many photos agrees with by chance is kept)."""
    fusion_min_pixels: int = 3
    """Fusion: a fused point needs at least this many consistent depth pixels (all photos)."""
    fusion_max_normal_error_deg: float = 30.0
    """Fusion: most angle (degrees) between the normals of pixels fused into one point."""
    mesh_poisson_depth: int = 10
    """``dense/mesh.ply``: screened Poisson octree depth over the fused points."""
    mesh_trim: float = 7.0
    """``dense/mesh.ply``: Poisson density trim; higher removes more thinly supported surface."""
    proxy_max_faces: int = 60_000
    """``proxy.ply`` from the dense mesh: simplified (quadric decimation) to at most this many
    faces, which the planner remeshes and ray casts."""
    frontier_voxel_m: float = 0.5
    """``dense/frontier.ply``: voxel edge (metres) of the space carving by the depth maps;
    the faces between seen-free and unknown voxels (where no photo has looked: under a
    canopy, behind a wall) join ``proxy.ply`` with no support, so ``next`` plans views of
    them. 0 turns it off."""
    frontier_max_gap_m: float = 2.0
    """Only unknown voxels within this distance (metres) of reconstructed points are frontier
    (a gap in the site, not the sky or the space beyond the photos)."""
    frontier_min_free_views: int = 2
    """A voxel is seen free when at least this many photos saw past it (a wrong depth of one
    depth map must not carve the ground away)."""
    frontier_min_points: int = 3
    """A voxel is occupied when at least this many fused points lie in it (one stray point is
    not a surface)."""
    frontier_min_voxels: int = 8
    """Unknown pockets of fewer voxels than this are holes of the depth maps, taken as free."""
    mapper: Literal["auto", "incremental", "global"] = "incremental"
    """Structure from motion's mapper: ``incremental`` (COLMAP's, photo by photo; with
    ``--from`` it starts from the earlier model), ``global`` (GLOMAP, ``pycolmap.global_mapping``:
    rotation averaging and global positioning of every photo at once, then bundle
    adjustment; maps every photo each time) or ``auto``: global first, and the incremental
    mapper too when the global one registers fewer than ``global_min_registered_share`` of
    the photos in its largest model, makes more than one model, or its largest model does
    not fit the logged positions (under 90 % of its cameras within ``align_max_error_m``
    once aligned, as ``reconstruct`` warns of); then the models of the mapper whose largest
    model holds more photos are kept, a global one only where it fits. ``report.json``'s
    ``mapper`` says which ran, with what each registered and ``global_misfit``. Incremental
    is the default: the global mapper registers more photos in one model (the demo's visit
    2: 191 / 191 against 183 / 191; the shared truss and gas station: one model where the
    incremental mapper made two), but it does not always place them right: in three demo
    runs with ``auto`` its visit-3 model sat 0.77, 2.0 and 13.2 m RMS off the logged
    positions (one visit-2 model 1.85 m, with 47 % precision), the benchmark's uniform grid
    on the gas station 6.3 m and ours on the village 34.7 m (108 of 128 within 1 m: ``auto``
    now keeps the incremental mapper's 109 / 152 in three models there, 0.15 m RMS), where
    the incremental mapper's models sit 0.14-0.23 m off. The fit check catches a model with
    a tenth of its cameras far off, not one that is off by under a metre throughout (0.77 m
    RMS), so ``auto`` is not the default until a demo and the benchmark run with it."""
    global_min_registered_share: float = 0.95
    """``mapper = "auto"``: the global mapper's model is kept when its largest model registers
    at least this share of the photos (and it makes one model)."""


@dataclass(frozen=True)
class EvaluateConfig:
    """``evaluate``: accuracy and completeness of a reconstruction against the true mesh."""

    tau_m: float = 0.05
    """Distance threshold tau (metres) for completeness, precision and the F-score."""
    surface_samples: int = 200_000
    """Points sampled on the true surface (area-uniform, seeded) for completeness."""
    max_depth_m: float = 50.0
    """Depth error and pixel completeness count only ground-truth pixels nearer than this
    (metres), as the paper does."""
    seed: int = 0
    """Seed of the surface sampling."""
    dense_taus_m: tuple[float, ...] = (0.05, 0.1, 0.2)
    """Thresholds (metres) at which the dense model's accuracy, completeness and F-score are
    reported, beside ``tau_m``'s sparse figures."""
    crop_margin_m: float = 0.0
    """Points outside the true mesh's bounding box grown by tau plus this (metres) are left
    out of accuracy and precision, as benchmarks crop to the site (the ground or backdrop
    around a site is not part of its truth; a point farther than tau outside the box cannot
    be within tau of the truth anyway); ``metrics.json`` counts them."""


@dataclass(frozen=True)
class RenderConfig:
    """Photos rendered in simulation from the site's true mesh (``avr_mission.render``).

    The detail texture is a simulation choice: the models' own textures are too coarse for
    SIFT, so a deterministic 3D noise attached to the surface multiplies their colour.
    """

    width_px: int = 1024
    """Rendered image width in pixels (the camera's field of view at a resolution of its own)."""
    height_px: int = 768
    """Rendered image height in pixels (pixels are square: the vertical field of view follows)."""
    jpeg_quality: int = 92
    """JPEG quality of the photos, 1-95."""
    detail_amplitude: float = 0.3
    """Strength of the multiplicative detail texture: colour x (1 +- this); 0 turns it off."""
    detail_wavelength_m: float = 0.06
    """Finest wavelength of the detail noise in metres (about 3 pixels at the usual distance)."""
    detail_octaves: int = 4
    """Noise octaves; each one 2.5 times coarser than the previous."""
    detail_seed: int = 0
    """Seed of the detail noise (the same seed gives the same surface everywhere)."""
    base_rgb: tuple[float, float, float] = (0.62, 0.6, 0.56)
    """Colour of faces without texture or colour, in [0, 1]."""
    sun_azimuth_deg: float = 135.0
    """Sun direction, degrees clockwise from north."""
    sun_elevation_deg: float = 50.0
    """Sun elevation above the horizon in degrees."""
    ambient: float = 0.4
    """Share of the light that is ambient (sky), in [0, 1]; the rest comes from the sun."""
    shadows: bool = True
    """Cast sun shadows (one more ray per lit pixel)."""
    preview_width_px: int = 320
    """Width of the downscaled photos in the MCAP for Foxglove, pixels."""
    workers: int = 2
    """Threads that render tiles of one image in parallel."""
