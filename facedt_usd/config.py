"""Options of every stage: frozen dataclasses with documented defaults.

:class:`Config` bundles them; :func:`Config.from_dict` takes the flat ``{"stage.option": value}``
or nested ``{"stage": {"option": value}}`` forms used by the job prim and the CLI, and rejects
unknown keys with a :class:`UsageError` naming them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from facedt_usd.errors import UsageError

__all__ = [
    "RenderConfig", "LandmarkConfig", "CorrespondenceConfig", "TransferConfig",
    "OutputConfig", "Config", "EXISTING_SHAPES",
]

EXISTING_SHAPES = ("error", "replace", "keep")  # OutputConfig.existing_shapes


def _non_negative(section: str, options, keys) -> None:
    """UsageError naming ``section.key`` for the first of ``keys`` that is negative or NaN."""
    for k in keys:
        v = getattr(options, k)
        if not v >= 0:
            raise UsageError(f"{section}.{k} must be >= 0, got {v}")


@dataclass(frozen=True)
class RenderConfig:
    """Front-view rasterization.

    resolution : int
        Image width and height in pixels (square), default 512.
    margin : float
        Empty border around the mesh, as a fraction of the image, default 0.05.
    """

    resolution: int = 512
    margin: float = 0.05


@dataclass(frozen=True)
class LandmarkConfig:
    """Detection, refinement and correction of the 68 landmarks.

    detector : str
        Registered detector name (``sdm`` built in; others from the ``facedt_usd.detectors``
        entry point group).
    model : str
        Model file for detectors that take one ("" = the detector's default).
    min_confidence : float
        Faces scoring below this are refused with a LandmarkError.
    max_ring : int
        Largest ring searched for a valid pixel when a landmark lands on an empty one.
    correct_eyes_mouth : bool
        Apply the PCA correction of eye and mouth points on the boundary loops.
    correction_blend : float
        In [0, 1]: how far the corrected points are pulled from the PCA placement towards the
        detector's own points along the loop (0 = the paper's pure PCA placement, 1 = the
        detected point snapped onto its arc; see facedt_usd/landmarks/correct.py).
    subset : str
        Which landmarks feed the correspondence: ``"inner"`` (46 points: all but the jaw line,
        the brow tips 17/26, the outer mouth corners 48/54 and the nose-ridge point 29; see
        docs/landmarks.md), ``"all"`` (68).
    try_orientations : bool
        Always search the candidate view directions (not only when the score is low); use it
        when the stage's front direction is unknown.
    frontal_turn_min_deg : float
        After the landmarks are found, a face turned about its up axis by more than this
        (degrees; the eye line against the camera's) is squared up: its canonical frame is
        turned so that it looks along +Z for the transfer (contacts, margins and their
        visibility are measured from the front). 0 = always; a large value turns nothing.
    pose_turn_min_deg : float
        After the source is fitted onto a target by a similarity from their landmarks, a target
        that sits turned against the source by more than this (degrees; pitch, roll and what
        yaw is left: a head looking down or tilted, which the eye line cannot square up) is
        turned to the source's pose for the transfer, so that both faces' lids and lips are
        seen from the same front (5.0; two upright faces of different proportions differ by
        0.6-3.6°; a large value turns nothing; docs/pipeline.md "Canonical frame").
    correction_fit_weight : float
        Weight of a boundary loop's misfit to the detected eye/mouth contour when the correction
        picks the loop (default 2.0; 0 = the loop nearest the points' centre and width, which
        picks an eyelash strip's rim over the lid on heads with lashes).
    min_found_fraction : float
        In (0, 1]: fewer of the subset's landmarks on the mesh than this fraction is a
        LandmarkError (default 0.5).
    skin_snap : float
        Landmarks lifted onto another piece than the skin (tear line, occlusion shell,
        eyelashes, eyeball) move to the nearest skin vertex when it is within this fraction
        of the face size (default 0.01; 0 = never).
    region_max_move : float
        ``sdm`` detector: a region stage (eye, brow, mouth) whose points would move by more than
        this fraction of the outer-eye distance (mean) keeps the cascade's points (default
        0.12; on held-out ICT renders the mean move is 1.3-2.8 %, the largest 5.4 %).
    inward_orientation : float
        A connected piece whose winding score (facedt_usd/landmarks/facing.py: +1 = a sphere
        wound outwards, -1 inwards, ~0 double-sided or flat) is below minus this value is drawn
        reversed, so the render shows its outside (default 0.25), and, if not redrawn, counts
        as showing its inside in the view check.
    redraw_inward : bool
        Draw the pieces wound inwards reversed (default True); off, the view check alone
        refuses views of their inside.
    check_views : bool
        Refuse views that do not show the outside of a face (default True; see
        docs/landmarks.md "Never a wrong face"). Off only to study the detector alone.
    view_min_coverage : float
        A view is refused when less than this fraction of the landmarks' convex hull is covered
        by the mesh (default 0.5).
    view_min_bulge : float
        A view is refused when the nose and mouth are not at least this far (outer-eye
        distances) nearer the camera than the jaw line: a hollow face is the inside of a
        surface (default 0.0).
    view_min_handedness : float
        A view is refused when the nose tip lies more than minus this value (outer-eye
        distances) behind the plane of the eyes and mouth, on the side the detection's
        left/right makes the front: a mirrored detection (default -0.02).
    seed_tolerance : float
        With seed points: the detection's seed points (eye centroids, nose tip, mouth corners)
        must lie within this fraction of the seeds' eye distance of the seeds (mean); the
        ``sdm`` detector falls back to its mean shape placed on the seeds beyond it, other
        detectors are refused (default 0.25).
    stylized_fallback : bool
        ``sdm`` detector: when its (human) cascade's confidence in a view is below
        ``min_confidence``, run the second, stylized cascade (anime and cartoon heads) in the
        same view and keep its result if it reaches ``min_confidence`` (default True; the view
        check judges either). Faces the human cascade accepts never reach it.
    stylized_model : str
        Model file of that stylized cascade ("" = the shipped ``sdm68-stylized.npz`` beside the
        default model).
    correction_closed_min_facing : float
        The eye/mouth correction takes a loop of the visible surface on a separate *closed*
        piece (an eyeball: no boundary of its own) only where that piece faces the camera along
        it: mean |normal . view| of the loop's vertices at least this (default 0.5, 60 deg). An
        eyeball seen through the lid opening shows its front cap there (ICT heads: 0.63-0.90);
        a cartoon eyeball stuck on a closed skin shows itself down to where it enters the skin,
        near its outline (0.38-0.45 on the cartoon test heads), a loop behind the lid. 0 = every
        such loop; above 1 = none.
    lip_edge_radius, lip_edge_depth : float
        An outer-lip landmark (48-59) whose pixel lies past an occluding edge of the lip (a
        muzzle's lower lip seen from a little above hides the chin far behind it) moves to the
        nearest pixel within ``lip_edge_radius`` outer-eye distances, towards the mouth's
        centre, that is nearer the camera by more than ``lip_edge_depth`` outer-eye distances
        and has a 4-neighbour that much behind it (a cliff, not a slope; defaults 0.15 and 0.2;
        docs/landmarks.md "Lip outline past an occluding edge").
        ``lip_edge_radius`` 0 = off.
    seed_eye_max_offset : float
        With both eye seeds: an eye whose six points (after the correction) are centred more
        than this fraction of the seeds' eye distance from its seed, in the image, keeps their
        shape and is moved onto the seed, then lifted again (kind ``"seeded"``; default 0.05;
        0 = never). The seed is the TD's word on the eye's centre.
    detect_max_triangles : int
        A face with more triangles than this is detected on a decimated copy (vertex
        clustering, facedt_usd/landmarks/proxy.py): the view search, the detection renders,
        the piece orientation and the view check run on the copy; the ring search, the lift
        and the eye/mouth correction on the full mesh in windows round the detected points
        (docs/landmarks.md "Dense faces"; default 300000, 0 = never: every face in full).
    detect_cell : float
        The copy's cell side, in pixels of the render (the face's largest extent spans
        ``render.resolution`` pixels; default 4.0).
    detect_window : int
        Dense faces: the full-resolution render of the chosen view covers this many pixels
        round each detected point (default 1; a point whose ring search needs more gets a
        second window of ``max_ring``).
    correction_window : float
        Dense faces: the eye and mouth windows, where the correction renders the skin and
        looks for loops, are each feature's detected box grown by this many of its widths on
        every side (default 0.35).
    facing_min : float
        A mesh refused in every axis view whose surface faces one way (a front scan, a face
        mask: the length of its area-weighted mean normal at least this fraction of its area)
        is looked at along that direction, and the small turns are tried around that view
        instead of around the least unlikely axis view (default 0.3; 0 = off; docs/landmarks.md,
        "Open sheets").
    head_windows : tuple of float
        A mesh refused in every view of the search (a whole character modelled as one mesh,
        its face a few pixels across) is looked at again through square windows at the top of
        its front view, their sides these fractions of its height (default 0.4, 0.25, 0.15;
        empty = off); the best window that passes ``min_confidence`` and the view check is
        kept; when none does, those of each other axis view in turn (a character facing +X,
        or standing along Z in a Y-up shot; docs/landmarks.md, "Whole characters").
    head_window_aspect : float
        The other axis views' windows are tried only in a view where the drawn mesh stands at
        least this tall against its width (0.8: a character lying across a view has no head
        at its top there; a T-pose is about as wide as tall).
    frame_below : float
        A face whose eyes lie less than this fraction of the image apart (small in the frame:
        a bust, a whole character) is detected again through a square window of
        ``face_window`` eye distances round it, and seeds that close together frame the
        seeded view alike (default 0.1; 0 = never; docs/landmarks.md, "Whole characters").
    face_window : float
        That square's side in eye distances (default 5; a head render shows its eyes about
        0.2 of the image apart).
    worn_touch, worn_lying : float
        A piece of the face is *worn* (glasses' lenses and rims) when none of its vertices
        lies within ``worn_touch`` eye distances of the skin or of a piece attached to it, and
        less than half of its area within ``worn_lying`` eye distances: landmarks are lifted
        through it onto the face, the contacts do not let it hide the lid margins, and it
        stays still in every shape (facedt_usd/worn.py; docs/landmarks.md "Worn pieces";
        defaults 0.03 and 0.1, ~2 and ~6 mm on a human: a tongue touches its mouth, the
        stylized brows and ears made here lie 2-3 mm off the skin over their whole area, a
        lens comes within 4 mm of a brow at its edge but lies 10-15 mm off; 0 = off).
    """

    detector: str = "sdm"
    model: str = ""
    min_confidence: float = 0.5
    max_ring: int = 64
    correct_eyes_mouth: bool = True
    correction_blend: float = 0.7
    subset: str = "inner"
    try_orientations: bool = False
    frontal_turn_min_deg: float = 2.0
    pose_turn_min_deg: float = 5.0
    correction_fit_weight: float = 2.0
    min_found_fraction: float = 0.5
    skin_snap: float = 0.01
    region_max_move: float = 0.12
    inward_orientation: float = 0.25
    redraw_inward: bool = True
    check_views: bool = True
    view_min_coverage: float = 0.5
    view_min_bulge: float = 0.0
    view_min_handedness: float = -0.02
    seed_tolerance: float = 0.25
    stylized_fallback: bool = True
    stylized_model: str = ""
    correction_closed_min_facing: float = 0.5
    lip_edge_radius: float = 0.15
    lip_edge_depth: float = 0.2
    seed_eye_max_offset: float = 0.05
    detect_max_triangles: int = 300_000
    detect_cell: float = 4.0
    detect_window: int = 1
    correction_window: float = 0.35
    facing_min: float = 0.3
    head_windows: tuple = (0.4, 0.25, 0.15)
    head_window_aspect: float = 0.8
    frame_below: float = 0.1
    face_window: float = 5.0
    worn_touch: float = 0.03
    worn_lying: float = 0.1


@dataclass(frozen=True)
class CorrespondenceConfig:
    """Sumner & Popović correspondence phase.

    smoothness_weight, identity_weight : float
        w_S and w_I of the paper (1.0 and 0.001).
    closest_weights : tuple[float, ...]
        Schedule of w_C over the closest-point iterations (paper: 1 → 5000 in four steps).
    normal_angle_deg : float
        Closest-point and triangle-map matches need normals within this angle.
    max_distance : float
        Closest-point matches farther than this (canonical units, face width = 2) are dropped.
    hold_markers : str
        Which landmark pairs stay hard constraints through the closest-point steps:
        ``"authored"`` (default: pairs whose ids were authored on both faces, in the primvar or
        a landmarks JSON; detected pairs are released after the first fit, pulled towards
        where it put them, so the detector's millimetre of noise does not stay baked into the
        fit), ``"all"`` (the paper: every pair held), ``"none"``.
    min_markers : int
        Fewest usable marker pairs the fit accepts (4).
    marker_softness : float
        Weight of the soft markers in the first (``w_C = 0``) solve, relative to each marker's
        own Schur stiffness (0.4; measured in docs/transfer.md); ``<= 0``: hard markers from
        the start, as in the paper.
    symmetric_weight : float
        Weight of the target -> source closest-point rows (relative to ``w_C``, per target
        vertex scaled by ``ns / nt``) in the closest-point steps with ``w_C >=
        symmetric_from``; 0: source -> target only, as in the paper (10.0 and 500.0).
    symmetric_from : float
    marker_release : float
        Markers not held (see ``hold_markers``) are unknowns again in the closest-point steps,
        pulled towards where the first fit put them with ``marker_release · w_C`` (1.0).
    factor_reuse_ratio : float
        A closest-point step whose ``w_C`` is at most this many times the last factored one is
        solved by conjugate gradients preconditioned with that factor instead of a new
        factorization (the results agree to round-off); 0: factor every step. 1.5: with the
        symmetric rows the closest-point terms change from step to step and CG needed 50 to
        140 iterations from the last factor, or failed after 80 and refactored anyway (8.7k
        case: 5.9-6.7 CPU s with 1.5, 7.6-8.4 with 10); only the first closest-point step
        (``w_C`` below 1 % of the mean diagonal) reuses the ``w_C = 0`` factor, and only when
        both steps are on the same unknowns (not with the default ``fourth_vertex_first``).
    fourth_vertex_steps : int
        How many of the schedule's last steps (the ``w_C = 0`` step included) are solved over
        the vertices and the triangles' fourth vertices (the paper's unknowns, three times as
        many); the other steps over the vertices alone, with each triangle's in-plane affine
        map (smoothness and identity measured on the displacement's gradient). 0 (default,
        with ``fourth_vertex_first``): the closest-point steps are vertex-only. 5: every step
        of the default schedule as in the paper.
    fourth_vertex_first : bool
        The first (``w_C = 0``, soft-marker) step on the paper's unknowns whatever
        ``fourth_vertex_steps`` says (True). That step decides where the soft markers settle
        and is the one whose vertex-only version changed results (the demo's brow shapes
        reaching the crown, docs/transfer.md); the closest-point steps after it lock the
        tangential placement it chose, and vertex-only they give the same errors (ICT 10k and
        Blender-style re-mesh, MakeHuman: docs/performance.md) in 0.6x the time of the paper's
        unknowns in every step (8.7k case: 2.5-3.3 instead of 4.7-7.0 CPU s, the same runs). With
        ``fourth_vertex_steps = 0`` and False: every step vertex-only (2.3-2.9 CPU s, the
        trade-offs measured in docs/transfer.md).
    symmetric_cell : float
        The target vertices whose symmetric (target -> source) rows pull: one per cubic cell
        of this many median source edges (0.5; the lowest-numbered vertex of the cell), so a
        target much finer than the source (a million vertices) pulls at the source's own
        resolution in time and memory that do not grow with it; a target no finer than that
        keeps all its vertices. 0: every target vertex.
    """

    smoothness_weight: float = 1.0
    identity_weight: float = 0.001
    closest_weights: tuple = (1.0, 500.0, 1000.0, 5000.0)
    normal_angle_deg: float = 90.0
    max_distance: float = 0.1
    hold_markers: str = "authored"
    min_markers: int = 4
    marker_softness: float = 0.4
    symmetric_weight: float = 10.0
    symmetric_from: float = 500.0
    marker_release: float = 1.0
    factor_reuse_ratio: float = 1.5
    fourth_vertex_steps: int = 0
    fourth_vertex_first: bool = True
    symmetric_cell: float = 0.5

    def __post_init__(self):
        if self.min_markers < 3:
            raise UsageError(f"correspondence.min_markers must be at least 3, got "
                             f"{self.min_markers}")
        _non_negative("correspondence", self, ("symmetric_weight", "marker_release",
                                               "factor_reuse_ratio", "symmetric_cell",
                                               "fourth_vertex_steps"))


@dataclass(frozen=True)
class TransferConfig:
    """Deformation-gradient transfer.

    sparse_tolerance : float
        Offsets shorter than this fraction of the face size are dropped from sparse shapes; a
        target skin vertex whose source moves less than this (× source face size) in every
        shape is anchored at rest.
    solver : str
        ``"auto"`` (the fastest available factorization), ``"cholmod"``, ``"superlu"``.
    regularization : float
        Pull to rest of the vertices of components without any anchor, relative to the mean
        diagonal of the normal matrix (1e-10: keeps the matrix definite, removes their free
        translation).
    on_vertex : float
        A target vertex within this many local source edges of a source vertex sits on it and
        is static when that vertex is (0.25).
    static_snap : float
        A target vertex between source vertices is static when a static source vertex is within
        this many local edges (the larger of the two meshes', 0.5).
    guide_limit : float
        Unanchored target vertices whose interpolated source peak motion is below this
        (× source face size) get soft guides towards the source motion under them (2e-3).
    guide_weight : float
        Weight of those guides at zero motion, relative to the mean diagonal (1.0); it falls
        as ``(1 - motion / limit)²``.
    rigid_tolerance : float
        A matched rigid piece whose source piece's best-fit residual exceeds this fraction of
        its size in some shape also gets that non-rigid residual (0.02).
    piece_group_gap : float
        Source pieces closer than this (× source face size) may form a co-moving group that
        one target piece stands for (one mesh per jaw against one per tooth; 0.02).
    piece_group_tolerance : float
        ... when their union's best-fit rigid residual stays within this fraction of its size
        in every shape (0.005; facedt_usd/transfer/pieces.py, "Co-moving groups").
    skin_hair_names : str
        Comma-separated name parts (case-insensitive) of pieces that grow on the skin: a
        piece whose prim name holds one (``EyeLashes``, ``Brow_L``, ``Beard``) and has no
        namesake on the source follows the skin (its lid, its brow) instead of being matched
        to a source piece by position ("lash,brow,beard,moustache,mustache,hair,fur";
        empty = none).
    piece_on_skin : float
        A target piece is not matched by position to a source piece when at least this share
        of its vertices has its closest point on the source's skin (carried by the
        correspondence) and at least four times as many as on that piece: it grows on the
        skin (lash lines along a lid, a nose stuck on a muzzle, in one mesh with no names) and
        follows it (0.7; 0 turns the rule off; facedt_usd/transfer/pieces.py, "On the skin").
    piece_part_share : float
        A target piece matched to a deforming source piece of which less than this share lies
        near it (within a tenth of its size) stands for a part of it (a tongue for a
        gums-and-tongue piece) and moves with that part's dominant rigid motion (rule
        ``part``; 0.8; 0 turns the rule off).
    weld_tolerance : float
        Skin vertices closer than this (× face size) are welded into one unknown (1e-6).
    contact_weight : float
        Weight of the lid and lip contact rows, relative to the mean diagonal (see
        facedt_usd/transfer/contacts.py: the relative motion of matched upper/lower margin
        points follows the source's, a source closure closing the same fraction of the
        target's own rest gap); 0: no rows (the self-checks still run).
    contact_pairs : int
        Margin point pairs per eye and for the lips (16).
    contact_band, contact_band_weight : float
        The lids (lips) beyond each margin, up to ``contact_band`` × the region's width, follow
        the source's lid at the same place in 3-D (width fraction; height beyond the margin and
        depth in front of it, both / width), relative to the facing margin and mapped as the
        pairs are, with ``contact_band_weight`` × ``contact_weight`` fading to 0 at the band's
        edge (0.5 and 1.0; 0 = pairs only: MakeHuman's lids close 0.51 / 0.52 of its rig's
        blink instead of 0.63 / 0.64, docs/transfer.md).
    contact_band_hidden : float
        The lid bands of both faces also take the hidden skin (the lids' back, behind the
        eyeball, and on ICT the lid skin under the welded lashes: front visibility leaves it
        out) within this distance of the margin along the skin (× the eye's width; 0.2; 0 =
        visible skin only). It then moves with the lid instead of dragging it (MakeHuman's
        blink closes 0.76 of its rig's instead of 0.74, ICT's eyes 1.5× larger 0.97-0.99
        instead of 0.92-0.94; 0.1 and 0.3 traded one for the other; docs/transfer.md).
    contact_view : float
        The contacts' visibility render (which skin the margins' rims and bands take as seen)
        frames the whole face mesh unless it spans more than this × its landmarks' extent
        (a head on a body, a bust): then a square of that size round the landmarks, so the
        depth test keeps a head's scale (2.5; a head with its neck spans 1.8-2.3; 0 = always
        the whole mesh: a head on a T-posed body then closed 0.14 of its rig's blink).
    contact_lid_paths : bool
        An eye whose lids have no opening in the mesh (a scan with the eyeballs fused to the
        lids; the landmark correction finds no loop there) takes as its margins the skin's edge
        path through its six lid landmarks, so a blink is held and checked there too (true;
        false: such an eye gets no rows and its blinks warn; docs/transfer.md "Lids without an
        opening").
    contact_lid_crease : float
        How much such a path prefers the skin's concave edges, the crease where a lid meets
        the eye's surface: an edge costs its length / (1 + ``contact_lid_crease`` x its concave
        bend, 1 at 90°) (16; 0 = the shortest path by length, which follows the detected points
        and not the lid line: MakeHuman's scan closed 0.649 / 0.636 of its rig's blink against
        0.665 / 0.673, the ICT head's 0.787 / 0.819 against 0.847 / 0.879; docs/transfer.md).
    dense_from, dense_to : float; dense_min_vertices, dense_relax : int
        A target skin of more than ``dense_from`` × the source skin's vertices (and more than
        ``dense_min_vertices``) is solved on a decimated copy of about ``dense_to`` × the source
        skin's vertices and the result carried to every vertex (facedt_usd/transfer/dense.py:
        a source shape has no motion finer than the source's skin; on the dense mesh the lid
        band rows crumpled the lids, MakeHuman subdivided to 545k triangles closed its blink
        0.62 of its rig's, on the copy 0.80 / 0.73; a 542k-vertex head's transfer 23 -> 13 s).
        8, 2 and 50,000; ``dense_from = 0``: every target solved at its own resolution. The
        copy's vertices are relaxed ``dense_relax`` (5) times along the fine surface: the
        collapses leave slivers where the skin is flat, and the solve crumpled the lids on them.
    contact_absolute, contact_absolute_from, contact_absolute_full : float
        Where a target eye opens much more than the source's (the median gap ratio ``α`` of
        its margin pairs beyond ``from``×), each margin point also follows the source's
        margin point at the same width fraction mapped through the pair's map (the height
        scaled by ``α``), not only relative to the facing margin: the source's
        split of a blink between the upper and the lower lid, and a smooth meeting line, where
        the gradients alone leave the extra travel to the lids' stiffness (an anime eye 2.5×
        the source's opening closed along a jagged line). Weight ``contact_absolute`` (1.0,
        relative to the pair rows) at ``α`` ≥ ``full``× (2.0), 0 below ``from``× (1.25),
        log-linear between; not for the lips, nor for eyes that open less than the source's.
        Off for faces of the source's proportions (ICT identities, MakeHuman: α 0.86-1.1);
        docs/transfer.md has the measurements.
    contact_regions : str
        Comma-separated regions that get rows in every shape: ``eye_left``, ``eye_right``,
        ``lips`` (default the eyes: lip rows in every shape cost MakeHuman's median cosine
        0.764 → 0.711; the lips get rows in the closing shape of a seal pair, ``seal_pairs``;
        docs/transfer.md). Every region is self-checked either way.
    contact_gap_floor_eyes, contact_gap_floor_lips : float
        ``δ / region width``: rest gaps small against ``δ`` scale with the region's width
        instead of the gap ratio (lids: 0.02; lips, which may touch at rest: 0.2).
    seal_pairs : str
        The shape pairs whose sum seals the lips (facedt_usd/transfer/seal.py): ``"auto"``
        (found from the source's lip motion: a shape opening the lips by more than
        ``seal_opening`` × the mouth width and the shape that cancels it best, accepted when the
        residual is below ``seal_residual``), ``""`` (off) or ``"jawOpen+mouthClose,..."``. The
        closing shape is solved with the lip rows so that the pair's sum holds the target's
        lips as at rest (MakeHuman: lip gap 8.06 → 1.95 mm, its rig's 1.95; docs/transfer.md).
    seal_mode : str
        How a seal pair's sum holds the target's lips: ``"closed"`` (default: the closing shape
        re-solved, the lips meet as in the target's neutral, and lips that stand apart at rest
        more than the source's close to the source's closed gap, scaled), ``"rest"`` (re-solved,
        the lips as in the target's neutral, open or not) or ``"source"`` (the ordinary
        transfer: the target keeps the source's own sealed state, right for a target of the
        source's rig family; ICT onto another ICT identity, whose lips press past each other as
        ICT's do; docs/transfer.md).
    seal_weight : float
        Weight of the lip rows in the closing shape's solve, relative to the mean diagonal (100;
        with the lids' 10 the demo's sealed lips still crossed by 0.40 mm, 0.07 mm with 100).
    seal_band : float
        The closing shape's lip band rows reach this far beyond the lip margins (× the mouth
        width): the lips return to rest against each other, the chin below stays open.
    seal_opening, seal_residual : float
        The ``auto`` thresholds (0.25 and 0.5; ICT's jawOpen opens 0.53, mouthClose cancels it
        to 0.28).
    seal_open_from, seal_open_full : float
        ``closed``: the target's lips close their excess gap when their median rest gap stands
        this many times the source's closed gap (scaled) apart: not at all below
        ``seal_open_from`` (2: lips that touch at rest read 1.3-1.8 × by how their loop is
        sampled), fully from ``seal_open_full`` (3), linearly between.
    seal_closed_floor : float
        ``closed``: the source's closed gap counts as at least this × the target's mouth width
        (0.01: lips that touch at rest read 0.009-0.011 apart; a source whose lips cross a
        little at rest gave 0, and every target's lips then read as apart).
    seal_cover : float
        ``closed``: the lips' rest gap counts only where the camera sees it open: a pair's gap
        is hidden where skin lies more than this × the mouth width in front of it (0.02). A
        mouth hole cut at the back of the lips (the rim where a mouth bag begins, behind lips
        that touch) then reads as closed lips, not as lips 8 mm apart to be closed
        (docs/transfer.md "A mouth hole behind the lips").
    check_tolerance : float
        Self-check: a shape warns when the source closes a region by more than half its gap
        and the target's closure differs from the source's by more than this (0.15).
    check_max_crossing_mm : float
        Self-check: a shape warns when the upper margin ends below the lower one by more than
        this many millimetres where the source's does not (scaled) (0.3).
    check_fold_ratio, check_fold_slack : float
        Self-check (:mod:`facedt_usd.transfer.folds`): a shape warns when the turned-over share
        of the skin area it moves exceeds ``ratio`` × the source's share + ``slack`` (2.0 and
        0.001) and at least 10 triangles turn over.
    check_dense_band : float
        Self-check: a lid warning on a target whose lid band holds more than this many times
        the source band's vertices (a scan, a subdivided head) adds that the band rows crumple
        so dense a lid and names the work-around (4.0; docs/transfer.md, dense targets).
    threads : int
        Threads of the transfer's nearest-neighbour searches (k-d tree queries) and of its
        right-hand-side builders (1..16; default 2, at most the machine's cores). The results
        are the same bytes whatever it is; on a farm node shared by several jobs, 1.
    """

    sparse_tolerance: float = 1e-5
    solver: str = "auto"
    regularization: float = 1e-10
    on_vertex: float = 0.25
    static_snap: float = 0.5
    guide_limit: float = 2e-3
    guide_weight: float = 1.0
    rigid_tolerance: float = 0.02
    piece_group_gap: float = 0.02
    piece_group_tolerance: float = 0.005
    piece_part_share: float = 0.8
    piece_on_skin: float = 0.7
    skin_hair_names: str = "lash,brow,beard,moustache,mustache,hair,fur"
    weld_tolerance: float = 1e-6
    contact_weight: float = 10.0
    contact_pairs: int = 16
    contact_band: float = 0.5
    contact_band_weight: float = 1.0
    contact_band_hidden: float = 0.2
    contact_view: float = 2.5
    contact_lid_paths: bool = True
    contact_lid_crease: float = 16.0
    contact_regions: str = "eye_left,eye_right"
    contact_gap_floor_eyes: float = 0.02
    contact_gap_floor_lips: float = 0.2
    seal_pairs: str = "auto"
    seal_mode: str = "closed"
    seal_weight: float = 100.0
    seal_band: float = 0.2
    seal_opening: float = 0.25
    seal_residual: float = 0.5
    seal_open_from: float = 2.0
    seal_open_full: float = 3.0
    seal_closed_floor: float = 0.01
    seal_cover: float = 0.02
    check_tolerance: float = 0.15
    check_max_crossing_mm: float = 0.3
    check_fold_ratio: float = 2.0
    check_fold_slack: float = 0.001
    check_dense_band: float = 4.0
    threads: int = 2
    contact_absolute: float = 1.0
    contact_absolute_from: float = 1.25
    contact_absolute_full: float = 2.0
    dense_from: float = 8.0
    dense_to: float = 2.0
    dense_min_vertices: int = 50000
    dense_relax: int = 5

    def __post_init__(self):
        if not 1.0 <= self.contact_absolute_from <= self.contact_absolute_full:
            raise UsageError("transfer.contact_absolute_from must be >= 1 and at most "
                             f"contact_absolute_full, got {self.contact_absolute_from} and "
                             f"{self.contact_absolute_full}")
        if not 1 <= self.threads <= 16:
            raise UsageError(f"transfer.threads must be within 1..16, got {self.threads}")
        _non_negative("transfer", self, (
            "regularization", "on_vertex", "static_snap", "guide_limit", "guide_weight",
            "rigid_tolerance", "piece_group_gap", "piece_group_tolerance", "piece_part_share",
            "piece_on_skin",
            "weld_tolerance",
            "sparse_tolerance", "contact_weight",
            "contact_band", "contact_band_weight", "contact_band_hidden", "contact_view",
            "contact_absolute",
            "contact_lid_crease",
            "contact_gap_floor_eyes",
            "contact_gap_floor_lips", "check_tolerance", "check_max_crossing_mm",
            "check_fold_ratio", "check_fold_slack", "check_dense_band",
            "seal_weight", "seal_band", "seal_opening",
            "seal_residual", "seal_closed_floor", "seal_cover", "dense_from"))
        if self.dense_to <= 0 or self.dense_min_vertices < 0 or self.dense_relax < 0:
            raise UsageError("transfer.dense_to must be > 0, transfer.dense_min_vertices and "
                             f"dense_relax >= 0, got {self.dense_to}, "
                             f"{self.dense_min_vertices} and {self.dense_relax}")
        if not 1.0 <= self.seal_open_from < self.seal_open_full:
            raise UsageError("transfer.seal_open_from must be >= 1 and below seal_open_full, "
                             f"got {self.seal_open_from} and {self.seal_open_full}")
        if self.seal_mode not in ("closed", "rest", "source"):
            raise UsageError(f"transfer.seal_mode must be closed, rest or source, got "
                             f"{self.seal_mode!r}")
        for item in self.seal_pairs.split(","):
            a, plus, b = item.partition("+")
            if item.strip() and item.strip().lower() != "auto" and not (
                    plus and a.strip() and b.strip()):
                raise UsageError(f"transfer.seal_pairs: {item.strip()!r} is not "
                                 "'opening+closing'; use auto, an empty string (off) or e.g. "
                                 "jawOpen+mouthClose")
        bad = set(self.contact_regions.replace(" ", "").split(",")) - {
            "eye_left", "eye_right", "lips", ""}
        if bad:
            raise UsageError(f"transfer.contact_regions: unknown region(s) {sorted(bad)}; use "
                             "eye_left, eye_right, lips")
        if self.contact_pairs < 1:
            raise UsageError(f"transfer.contact_pairs must be >= 1, got {self.contact_pairs}")
        if self.regularization <= 0:
            raise UsageError("transfer.regularization must be > 0 (it keeps pieces without "
                             f"anchors determined), got {self.regularization}")


@dataclass(frozen=True)
class OutputConfig:
    """What is written.

    review : bool
        Write the review (``review/``: EXRs, PNGs, the page ``index.html``).
    review_shapes : bool
        Also draw every transferred shape (source and target, front and three-quarter).
    review_tile : int
        Side in pixels of one view in the shape images (64..512), default 160.
    review_disagree : float
        Authored landmarks farther than this fraction of the eye-corner distance from where
        the detector puts them on the same render are marked and reported (0 = no check).
    review_threads : int
        Shape images drawn at once (1..16, default 2); the files are the same whatever it is.
    verify : bool
        Bake the authored shapes in a session layer and compare with the solved points.
    verify_tolerance : float
        Largest allowed difference, as a fraction of the face size.
    input_path : str
        How the wrapper refers to the input layer: ``"relative"`` (default: a path relative to
        the output folder; move the output and the input together), ``"absolute"`` (the input's
        absolute path: a publish may move the output folder alone), ``"identifier"`` (the input
        as given, e.g. an asset-resolver identifier; it must resolve from the output folder).
        See docs/publish.md.
    existing_shapes : str
        What to do when a target mesh already has blend shapes (bound, or channels its
        animation drives) named as the source's: ``"error"`` (default: refused before any work,
        exit 9), ``"replace"`` (the transferred shapes take those names in the binding; the
        target's own BlendShape prims stay in its layer, unbound, and its animation keeps its
        channels), ``"keep"`` (the target's own shapes of those names stay bound; only the
        others are authored). See docs/usd.md "Targets that already have shapes".
    """

    review: bool = True
    review_shapes: bool = True
    review_tile: int = 160
    review_disagree: float = 0.1
    review_threads: int = 2
    verify: bool = True
    verify_tolerance: float = 1e-5
    input_path: str = "relative"
    existing_shapes: str = "error"


@dataclass(frozen=True)
class Config:
    render: RenderConfig = field(default_factory=RenderConfig)
    landmarks: LandmarkConfig = field(default_factory=LandmarkConfig)
    correspondence: CorrespondenceConfig = field(default_factory=CorrespondenceConfig)
    transfer: TransferConfig = field(default_factory=TransferConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    strict: bool = False

    def to_dict(self) -> dict:
        """Nested plain dict (for the report and provenance)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict | None, base: "Config | None" = None) -> "Config":
        """Overlay ``values`` on ``base`` (default config). Keys: ``"stage.option"`` or nested."""
        base = base or cls()
        flat: dict[str, object] = {}
        for k, v in (values or {}).items():
            if isinstance(v, dict):
                for k2, v2 in v.items():
                    flat[f"{k}.{k2}"] = v2
            else:
                flat[k] = v
        sections = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
        for key, value in flat.items():
            if key == "strict":
                sections["strict"] = bool(value)
                continue
            stage, _, opt = key.partition(".")
            sec = sections.get(stage)
            if not dataclasses.is_dataclass(sec) or opt not in {
                f.name for f in dataclasses.fields(sec)
            }:
                raise UsageError(f"unknown option {key!r}; known: {', '.join(_known(base))}")
            cur = getattr(sec, opt)
            try:
                if isinstance(cur, bool):
                    value = value if isinstance(value, bool) else str(value).lower() in (
                        "1", "true", "yes", "on")
                elif isinstance(cur, tuple):
                    value = tuple(float(x) for x in (
                        [v for v in value.split(",") if v.strip()] if isinstance(value, str)
                        else value))
                else:
                    value = type(cur)(value)
            except (TypeError, ValueError):
                raise UsageError(
                    f"option {key!r} expects a {type(cur).__name__}, got {value!r}") from None
            sections[stage] = dataclasses.replace(sec, **{opt: value})
        cfg = cls(**sections)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise UsageError on out-of-range values."""
        r = self.render
        if not 64 <= r.resolution <= 8192:
            raise UsageError(f"render.resolution must be within 64..8192, got {r.resolution}")
        if not 0 <= r.margin < 0.45:
            raise UsageError(f"render.margin must be within [0, 0.45), got {r.margin}")
        if self.landmarks.subset not in ("inner", "all"):
            raise UsageError("landmarks.subset must be 'inner' or 'all'")
        if not 0.0 <= self.landmarks.correction_blend <= 1.0:
            raise UsageError("landmarks.correction_blend must be within [0, 1], got "
                             f"{self.landmarks.correction_blend}")
        if self.landmarks.max_ring < 1:
            raise UsageError("landmarks.max_ring must be at least 1")
        lm = self.landmarks
        if not 0.0 < lm.min_found_fraction <= 1.0:
            raise UsageError("landmarks.min_found_fraction must be within (0, 1], got "
                             f"{lm.min_found_fraction}")
        _non_negative("landmarks", lm, ("correction_fit_weight", "skin_snap", "region_max_move",
                                          "frontal_turn_min_deg", "pose_turn_min_deg",
                                          "correction_closed_min_facing",
                                          "lip_edge_radius", "lip_edge_depth",
                                          "seed_eye_max_offset", "detect_max_triangles",
                                          "detect_window", "correction_window", "frame_below",
                                          "worn_touch", "worn_lying", "facing_min",
                                          "head_window_aspect"))
        if not all(0.0 < f <= 1.0 for f in lm.head_windows):
            raise UsageError("landmarks.head_windows must be fractions in (0, 1], got "
                             f"{lm.head_windows}")
        if not lm.face_window > 0:
            raise UsageError(f"landmarks.face_window must be > 0, got {lm.face_window}")
        if not lm.detect_cell > 0:
            raise UsageError(f"landmarks.detect_cell must be > 0, got {lm.detect_cell}")
        if self.correspondence.hold_markers not in ("authored", "all", "none"):
            raise UsageError("correspondence.hold_markers must be authored, all or none, got "
                             f"{self.correspondence.hold_markers!r}")
        if self.output.input_path not in ("relative", "absolute", "identifier"):
            raise UsageError("output.input_path must be relative, absolute or identifier, got "
                             f"{self.output.input_path!r}")
        if self.output.existing_shapes not in EXISTING_SHAPES:
            raise UsageError("output.existing_shapes must be error, replace or keep, got "
                             f"{self.output.existing_shapes!r}")
        if not 64 <= self.output.review_tile <= 512:
            raise UsageError(f"output.review_tile must be within 64..512, got "
                             f"{self.output.review_tile}")
        _non_negative("output", self.output, ("review_disagree",))
        if not 1 <= self.output.review_threads <= 16:
            raise UsageError(f"output.review_threads must be within 1..16, got "
                             f"{self.output.review_threads}")
        if self.transfer.solver not in ("auto", "cholmod", "superlu"):
            raise UsageError("transfer.solver must be auto, cholmod or superlu")


def _known(cfg: Config) -> list[str]:
    out = ["strict"]
    for f in dataclasses.fields(cfg):
        sec = getattr(cfg, f.name)
        if dataclasses.is_dataclass(sec):
            out += [f"{f.name}.{g.name}" for g in dataclasses.fields(sec)]
    return out
