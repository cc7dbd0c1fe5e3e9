"""Constants of the shape-program world: grid, vocabulary, tolerances.

Every other module takes these from here, so that grid size, statement IDs and
axis conventions live in exactly one place.

Axis convention (the reference's): a voxel grid is indexed ``[a0, a1, a2]``;
**a0 is up** (a higher index is higher), chair backs sit toward +a1.  Program
coordinates are integer offsets from the grid centre: voxel index = 16 + value
on the reference 32^3 grid.
"""
from __future__ import annotations

GRID_SIZE: int = 32
"""Side of the reference voxel grid."""

CENTER: int = GRID_SIZE // 2
"""Program coordinates are offsets from this voxel index."""

EVAL_SEED: int = 1_000_003
"""The held-out stream of ``evaluate generator`` / ``evaluate executor`` and of the
training's periodic evaluation (sample i from ``default_rng([seed, i])``); training
never draws from it."""

MAX_ROWS: int = 20
"""Rows of the reference flat label form (N, 20, 8)."""

NUM_BLOCKS: int = 10
NUM_STEPS: int = 3
ROW_WIDTH: int = 8
"""A statement row: ID + up to 7 arguments."""

MAX_ARGS: int = ROW_WIDTH - 1

ARG_MIN: int = -16
ARG_MAX: int = 32
"""Integer argument values the generator picks from (offsets from voxel 16 and sizes;
every template argument lies in this range)."""
ARG_BINS: int = ARG_MAX - ARG_MIN + 1

REFINE_SLOTS: int = 6
"""Default of ``--refine``: second choices tried for this many argument slots per block."""
REFINE_MIN_P: float = 0.01
"""Refinement tries a slot's second-choice value only when the generator gives it at
least this probability."""
RETRY_BLOCKS: int = 4
"""Inference's default ``retry``: blocks decoded again with their second-choice first
token, for a shape polishing left near its input
(:meth:`img2prog.models.generator.ProgramGenerator.infer`)."""
RETRY_MIN_IOU: float = 0.9
"""Only shapes drawn at least this well are retried: a near miss is a part missed,
added or mistaken; an input far from every program gains little from a second choice."""
RESCUE_BLOCKS: int = 2
"""Shapes drawn worse than ``RETRY_MIN_IOU`` after the search are decoded again with
every statement ID as the first token of each of their first this many blocks (0: not
at all; :meth:`img2prog.models.generator.ProgramGenerator.infer`)."""
RESCUE_CHUNK: int = 256
"""Those decodings run this many at a time (the memory of a batch of 32^3 canvases)."""
RETRY_ALL_MIN_IOU: float = 0.99
RETRY_ALL_BLOCKS: int = 10
"""Shapes drawn at least this well are retried at up to this many of their least certain
blocks (every block of a program): a small part missed anywhere (a back support of 6
voxels), and few shapes come this near without being exact."""
RETRY_UNREFINED: bool = True
"""Retrying also decodes, without refinement, the shapes not drawn exactly whose first
decoding refinement changed (at any IoU: 0.9974 exact against 0.9962 within
``RETRY_MIN_IOU``).  Refinement judges a block alone, before the later blocks
are drawn: a panel grown over a later part's voxels raises the IoU then and costs it in
the end."""
PRIOR_RECHECK: bool = True
"""Inference rewrites the programs drawing their input exactly that no template would
write, and keeps the exact rewrite a template would that templates write most often
(:mod:`img2prog.data.prior`)."""
PRIOR_DROP_ROUNDS: int = 2
"""Polish rounds after a block is dropped in the prior's check (a part written twice
over needs a face or two moved once the other copy is gone)."""
PRIOR_BONUS: float = 1e-6
"""With ``PRIOR_RECHECK``, a retry's exact drawing scores this much higher when a
template would write it (ties keep the first candidate otherwise)."""
POLISH_ROUNDS: int = 8
"""Default of ``--polish``: whole-program edits tried, one after another, per shape
(:func:`img2prog.search.polish_programs`)."""
DROP_BONUS: float = 1e-6
"""Polishing scores a program with one block fewer this much higher: it wins ties
(an IoU step of one voxel in a 32^3 grid is at least 3e-5)."""
SIDESTEP_WIDTH: int = 8
SIDESTEP_ROUNDS: int = 3
"""Sideways edits (the IoU kept) per shape that polishing left short, and the polish
rounds after each (:func:`img2prog.search.sidestep_programs`)."""
POLISH_REACH: int = 2
"""Polishing edits only parts within this many voxels of a wrong voxel."""
BACK_REFIT: tuple[int, int, int, int] = (2, 3, 4, 2)
"""The tilted-back refit's grid (:func:`img2prog.search.refit_backs`): bottom
face +-2, top face +-3, every tilt 0..4, a1 start +-2 (875 edits per back)."""
LINE_REFIT: tuple[int, int, int] = (4, 1, 2)
"""The segment refit's grid (:func:`img2prog.search.refit_lines`): the second end
point +-4 along each axis (729 edits), then the first +-1 (27), and that twice."""
LINE_REFIT_MIN_IOU: float = 0.8
"""Segments are refitted only in shapes drawn at least this well (a near miss: a spoke
off); a real shape far from every program would pay about 1,500 edits a segment for
little (0.37 s a Pix3D chair)."""
SPOKE_REFIT_COPIES: tuple[int, ...] = (3, 4, 5, 6)
"""The copies a star's loop of spokes is refitted with (:func:`img2prog.search.spoke_merges`:
the executor turns a segment's copies by 360 / clamp(n, 3, 6) degrees)."""
SPOKE_REFIT_REACH: int = 1
"""Spokes starting within this many voxels (along each axis) of one another are one star's."""
COLUMN_REFIT_MIN_IOU: float = 0.97
"""Seat, support and base are refitted layer by layer (:func:`img2prog.search.refit_columns`)
only in shapes drawn at least this well: a thin support or base a voxel narrower or wider
than what a network merged it into is worth a fraction of a percent of IoU."""
MISSED_STAR_ENDS: int = 6
"""A missed star's first spoke is tried to each of this many missing voxels farthest from
the column's axis on the lowest missing layer (:func:`img2prog.search.add_missed_stars`)."""
COLUMN_REFIT_REACH: int = 2
"""The column refit fits this many voxels above and below the column's parts as well."""

LOOP_REFIT: tuple[int, int] = (5, 26)
"""The loop refit's wraps (:func:`img2prog.search.refit_loops`): up to 5 copies,
the copies spanning up to 26 voxels along one axis (318 wraps per part)."""
LOOP_REFIT_MIN_IOU: float = 0.9
"""Parts are wrapped in loops only in shapes drawn at least this well (a copy missed)."""
PHASE_GRAD_MAX_CHANNELS: int = 16
"""The input gradient of a 3^3 stride-2 convolution is computed by parity classes
(:func:`img2prog.models.generator.strided_conv3d_input_grad`) for up to this many input
channels; above, oneDNN's own is faster (measured on one AVX-512 thread, 165 blocks:
8 -> 16 channels at 16^3 29-45 against 85-89 ms, 16 -> 32 at 8^3 13 against 23, 16 -> 32
at 16^3 163 against 180, 32 -> 64 at 8^3 49-51 against 33)."""
POOL_MIN_BATCHES: int = 4
"""``--workers 0`` spreads inference over worker processes only from this many batches
on: starting the workers costs about 1.5 s, two batches of 64 template shapes' work
(:func:`img2prog.inference.pool_size`)."""
MISSED_MAX_VOXELS: int = 64
MISSED_MIN_IOU: float = 0.9
"""Inference adds a block for parts the program misses (:func:`img2prog.search.missed_parts`,
as each of ``MISSED_PART_IDS``) in shapes drawn at least ``MISSED_MIN_IOU`` well,
nothing drawn outside them, at most ``MISSED_MAX_VOXELS`` voxels missing: small parts
(a pair of one-voxel chair beams) that the network leaves out and no retry brings back
(0.95 before: a small table's pair of bars under its top, missed, leaves it at 0.94;
0.98 before that: an arm's four beams of 3 x 2 x 1 voxels leave a small chair at 0.976)."""
MISSED_ROUNDS: int = 2
"""At most this many parts the missed-part step adds to one program, one per round."""
VOCAB_SIZE: int = 22

# Statement IDs of the published encoding.
ID_VACANT = 0
ID_LEG_CUBOID = 1
ID_TOP_RECTANGLE = 2
ID_TOP_SQUARE = 3
ID_TOP_CIRCLE = 4
ID_LAYER_RECTANGLE = 5
ID_SUPPORT_CYLINDER = 6
ID_SUPPORT_CUBOID = 7
ID_BASE_CIRCLE = 8
ID_BASE_SQUARE = 9
ID_BASE_LINE = 10  # the 2-voxel-wide cross arm
ID_SIDEBOARD = 11
ID_HORIZONTAL_BAR = 12
ID_VERTICAL_BOARD = 13
ID_LOCKER = 14
ID_BACK = 15  # tilted cuboid
ID_CHAIR_BEAM = 16
ID_LINE = 17  # a segment between two voxel centres
ID_BACK_SUPPORT = 18
ID_TRANSLATE = 19
ID_ROTATE = 20
ID_END = 21
MISSED_PART_IDS: tuple[int, ...] = (ID_CHAIR_BEAM, ID_HORIZONTAL_BAR, ID_LEG_CUBOID)
"""The parts a missed box is tried as (corner-anchored boxes; ``MISSED_MAX_VOXELS``)."""

ARG_COUNTS: tuple[int, ...] = (0, 6, 6, 5, 5, 6, 5, 5, 5, 5, 6, 6, 6, 6, 6, 7, 6, 7, 6, 4, 2, 0)
"""Number of arguments of each statement ID (index = ID)."""

SEMANTICS: tuple[str, ...] = (
    "Leg", "Top", "Layer", "Support", "Base", "Sideboard", "HorizontalBar",
    "VerticalBoard", "Locker", "Back", "BackSupport", "ChairBeam",
)
SHAPES: tuple[str, ...] = ("Cuboid", "Cylinder", "Circle", "Square", "Rectangle", "Line")

DRAW_IDS: dict[tuple[str, str], int] = {
    ("Leg", "Cuboid"): ID_LEG_CUBOID,
    ("Top", "Rectangle"): ID_TOP_RECTANGLE,
    ("Top", "Square"): ID_TOP_SQUARE,
    ("Top", "Circle"): ID_TOP_CIRCLE,
    ("Layer", "Rectangle"): ID_LAYER_RECTANGLE,
    ("Support", "Cylinder"): ID_SUPPORT_CYLINDER,
    ("Support", "Cuboid"): ID_SUPPORT_CUBOID,
    ("Base", "Circle"): ID_BASE_CIRCLE,
    ("Base", "Square"): ID_BASE_SQUARE,
    ("Base", "Line"): ID_BASE_LINE,
    ("Sideboard", "Cuboid"): ID_SIDEBOARD,
    ("HorizontalBar", "Cuboid"): ID_HORIZONTAL_BAR,
    ("VerticalBoard", "Cuboid"): ID_VERTICAL_BOARD,
    ("Locker", "Cuboid"): ID_LOCKER,
    ("Back", "Cuboid"): ID_BACK,
    ("ChairBeam", "Cuboid"): ID_CHAIR_BEAM,
    ("Leg", "Line"): ID_LINE,
    ("BackSupport", "Cuboid"): ID_BACK_SUPPORT,
}
"""(semantics, shape) -> statement ID.  ``Leg Line`` is the free segment (ID 17)."""

DRAW_NAMES: dict[int, tuple[str, str]] = {v: k for k, v in DRAW_IDS.items()}

# Statement families, by how the executor draws them.
CORNER_CUBOIDS = frozenset({ID_LEG_CUBOID, ID_HORIZONTAL_BAR, ID_VERTICAL_BOARD, ID_LOCKER,
                            ID_CHAIR_BEAM, ID_BACK_SUPPORT})
CENTRED_RECTANGLES = frozenset({ID_TOP_RECTANGLE, ID_LAYER_RECTANGLE})
CENTRED_SQUARES = frozenset({ID_TOP_SQUARE, ID_SUPPORT_CUBOID, ID_BASE_SQUARE})
DISCS = frozenset({ID_TOP_CIRCLE, ID_SUPPORT_CYLINDER, ID_BASE_CIRCLE})
SQUARE_OF_DISC = {ID_TOP_CIRCLE: ID_TOP_SQUARE, ID_SUPPORT_CYLINDER: ID_SUPPORT_CUBOID,
                  ID_BASE_CIRCLE: ID_BASE_SQUARE}
"""Each disc and the square of the same arguments (same semantics, same argument layout)."""
THICK_BAR: int = 3
"""A horizontal bar this many voxels thick is written as a sideboard where one draws the
same: the templates draw bars 1-2 voxels thick and sideboards 3 or more (an arm panel a
network writes as a bar)."""
LONG_BEAM: int = 3
"""A chair beam this many voxels long along a1 or a2 is written as the horizontal bar of
the same box (the same drawing): of 12,000 labels of six categories, every chair beam
is 1-2 voxels long that way, every bar 2 or more (a bar along a seat's back edge a
network writes as a beam)."""
BASE_OF_SUPPORT = {ID_SUPPORT_CYLINDER: ID_BASE_CIRCLE, ID_SUPPORT_CUBOID: ID_BASE_SQUARE}
"""Each support and the base of the same arguments (the same drawing)."""
TOP_OF_SUPPORT = {ID_SUPPORT_CYLINDER: ID_TOP_CIRCLE, ID_SUPPORT_CUBOID: ID_TOP_SQUARE}
"""Each support and the top of the same arguments (the same drawing)."""
THIN_SUPPORT: int = 2
"""A support this many voxels thick or less, standing lowest in a program with no base,
is written as the base of its footprint (:data:`BASE_OF_SUPPORT`): of 20,000 chair
labels, 200 have a 1-2 voxel disc alone under the seat written as a base, 1 as a support,
and no input tells them apart."""
SQUARE_OF_RECTANGLE = {ID_TOP_RECTANGLE: ID_TOP_SQUARE}
"""A centred rectangle and the square of its shorter radius (arguments ``h, a1, a2, t, r``)."""
ROTATABLE = frozenset({ID_BASE_LINE, ID_LINE})
"""The only bodies a Rotation loop may hold."""
START_FACES_A1 = CORNER_CUBOIDS | {ID_BACK}
START_FACES_A2 = CORNER_CUBOIDS | {ID_BACK, ID_SIDEBOARD}
"""Statements whose second and fifth (a1), third and sixth (a2) arguments are a corner
and a span ``[s, s + r)``: a start face moves by ``(s - d, r + d)``."""
CENTRED_A1_PANELS = frozenset({ID_SIDEBOARD})
"""Statements centred along a1 (``[s1 - r1, s1 + r1)``): one a1 face moves by two,
the other kept, through ``(s1 +- d, r1 + d)``."""
VERTICAL_EXTENTS = frozenset(set(range(ID_LEG_CUBOID, ID_LINE)) | {ID_BACK_SUPPORT})
"""Statements whose first and fourth arguments are a vertical extent ``[h, h + t)``."""
SETTLE_IDS = VERTICAL_EXTENTS
"""Parts whose hidden top faces settling lowers (:func:`img2prog.search.lower_hidden_tops`)."""
SETTLE_ROUNDS: int = 16
"""At most this many voxels settling moves a hidden face or a face two parts share."""
BLOCK_ORDER: tuple[int, ...] = (
    ID_TOP_RECTANGLE, ID_TOP_SQUARE, ID_TOP_CIRCLE, ID_LAYER_RECTANGLE, ID_SUPPORT_CYLINDER, ID_SUPPORT_CUBOID,
    ID_BASE_CIRCLE, ID_BASE_SQUARE, ID_BASE_LINE, ID_LEG_CUBOID, ID_LINE, ID_SIDEBOARD, ID_LOCKER,
    ID_VERTICAL_BOARD, ID_HORIZONTAL_BAR, ID_CHAIR_BEAM, ID_BACK, ID_BACK_SUPPORT,
)
"""The canonical order of blocks, by the part each draws
(:func:`img2prog.search.sort_blocks`): top down, then legs, panels, bars, backs."""
SETTLE_GROW: int = 2
"""At most this many voxels settling widens a part to cover the top of a part it cuts
(:func:`img2prog.search.lower_hidden_tops`)."""
SETTLE_PASSES: int = 3
"""Settling repeats its steps on the programs the last pass changed, at most this often
(one step can bare a move for an earlier one)."""
SETTLE_BACK_END_IN = frozenset({ID_LEG_CUBOID})
"""Parts in which settling pulls a back's hidden a2 ends back (its a1 faces shift with
the tilt and stay; hidden in other parts, as a sofa's back in its arms, templates
write them so)."""
SETTLE_CENTRED_END_IDS = CENTRED_A1_PANELS
SETTLE_END_IN = frozenset({ID_BACK})
"""Panels (centred on a1) whose +a1 ends, hidden in a back, settling pulls back
(:func:`img2prog.search.retract_hidden_ends`; the side faces of corner cuboids
move in wherever hidden)."""

DISC_RADIUS_SCALE: float = 1.01
"""A disc holds the voxels whose centre lies within 1.01 r of its centre."""

GEOMETRY_EPS: float = 1e-9
"""Slack of the segment test on scaled grids (on 32^3 every quantity is an exact integer)."""

MAX_FOR_TIMES: int = 32
"""Largest loop count accepted (and the clamp applied to predicted counts)."""

ARG_LIMIT: int = 4 * GRID_SIZE
"""|argument| above this is 'far outside the grid' and rejected by validation."""

# Real-shape frame (the reference's ShapeNet voxelisation).
FRAME_LONGEST_SIDE: int = 24
FRAME_MARGIN: int = 4

# Metrics.
IOU_THRESHOLD: float = 0.5
SURFACE_POINTS: int = 1024
MARCHING_CUBES_LEVEL: float = 0.5

# ---------------------------------------------------------------------------
# Voxel I/O and shape metrics (img2prog.io.voxels, img2prog.metrics.shape).
# ---------------------------------------------------------------------------
PIX3D_VOXEL_SIZE: int = 128
"""Side of a Pix3D ``voxel.mat`` grid (variable ``voxel``)."""

PIX3D_VOXEL_KEY: str = "voxel"
"""Variable name of the grid inside a Pix3D ``voxel.mat``."""

NPZ_VOXEL_KEY: str = "voxels"
"""Default array name inside our ``.npz`` voxel files."""

STABILITY_TOLERANCE: float = 1e-6
"""Slack (voxel units) of the point-in-contact-hull test; a centre of mass on the
hull boundary, or within this distance of a degenerate (segment/point) contact set,
counts as stable."""

DEFAULT_CONNECTIVITY: int = 6
"""Neighbourhood of :func:`img2prog.metrics.is_connected`: 6 = face-adjacent voxels only."""

# ---------------------------------------------------------------------------
# Rendered training sets (img2prog.render): cameras, depth encoding.
# ---------------------------------------------------------------------------
RENDER_SIZE: int = 128
"""Default side of a rendered picture (pixels; pictures are square)."""

RENDER_FOV_DEG: float = 34.0
"""Horizontal field of view of the render camera: a 50 mm lens as in MarrNet's renders."""

RENDER_ELEVATION_DEG: tuple[float, float] = (0.0, 40.0)
"""Range of the random camera elevation (degrees above the horizon)."""

RENDER_DISTANCE_RATIO: tuple[float, float] = (2.0, 2.6)
"""Camera distance / the shape's bounding-box diagonal (MarrNet: 2.2 for unit-diagonal
shapes), so that the shape fills about half the frame."""

RENDER_TARGET_JITTER: float = 0.02
"""Standard deviation of the look-at point around the shape's centre, x its diagonal."""

RENDER_DEPTH_SCALE: float = 1e-4
"""World units (grid side = 1) per count of the 16-bit depth PNGs: depth = png * scale,
up to 6.5535 grid sides."""

RENDER_FORMAT_VERSION: int = 1
"""Version of the on-disk layout of a rendered set (``dataset.json``)."""

# ---------------------------------------------------------------------------
# Image stage (img2prog.models.sketch, img2prog.reconstruct).
# ---------------------------------------------------------------------------
CHANNELS_LAST_MIN_WIDTH: int = 8
"""The image networks run channels_last only from this encoder width on.  On some CPUs
(an AMD EPYC with torch 2.13's oneDNN) the backward pass of a channels_last 1x1
stride-2 convolution of 2 or 4 input channels corrupts the heap and aborts the
process (measured: 2 -> 4 and 4 -> 8 channels crash, 8 -> 16 and wider do not); only
tiny test networks are that narrow."""
IMAGE_SIZE: int = 128
"""Side of the image stage's input picture (pixels)."""

CROP_PAD: float = 0.15
"""Padding around a mask's bounding box, x its longer side on each side, before the
square crop is resized to IMAGE_SIZE (MarrNet crops the box with padding)."""

SILHOUETTE_THRESHOLD: float = 0.3
"""The predicted silhouette's probability threshold (ShapeHD/GenRe release)."""

PIX3D_MC_LEVEL: float = 0.1
"""Marching-cubes level of the Pix3D protocol's CD and EMD on predicted probabilities."""

# ---------------------------------------------------------------------------
# Completion: agreement with the photo, viewpoint (img2prog.completion.evidence, .viewpoint).
# ---------------------------------------------------------------------------
EVIDENCE_CONFIDENT_ON: float = 0.7
"""Raw voxel probability from which a voxel counts as surely filled (raw recall)."""

EVIDENCE_CONFIDENT_OFF: float = 0.02
"""Raw voxel probability up to which a voxel counts as surely empty (raw violation)."""

EVIDENCE_SILHOUETTE_SLACK_PX: int = 1
"""The silhouette is grown by this many pixels before a voxel counts as projecting
outside it: a voxel on the outline is not shown to be empty."""

EVIDENCE_NO_OVERLAP_DEPTH: float = 1.0
"""Depth error (world units) of a candidate whose silhouette misses the photo's."""

EVIDENCE_WEIGHTS: dict = {"silhouette_iou": 1.0, "raw_iou": 1.0, "raw_recall": 0.25, "depth_error": 1.0,
                          "raw_violation": 0.5, "implausible": 0.5}
"""Weights of :func:`img2prog.completion.evidence.combined_score` (the IoUs and recall add,
depth error (world units), violation and implausibility subtract).  Chosen on the
validation renders (seed 4, 360 views; two-fold cross-validated by program) for the
completed shape's IoU with the truth; the implausibility penalty makes a plausible
candidate win wherever there is one."""

CAMERA_FIT_AZIMUTH_STEP_DEG: float = 15.0
"""Azimuth spacing of :func:`~img2prog.completion.evidence.fit_camera`'s search without given candidates."""

CAMERA_FIT_ELEVATIONS_DEG: tuple = (-5.0, 5.0, 15.0, 25.0, 35.0, 45.0)
"""Elevations the camera fit tries."""

CAMERA_FIT_PRIOR_WEIGHT: float = 0.02
"""Weight of the log-prior of an azimuth candidate against silhouette IoU in the camera fit."""

CAMERA_FIT_BELOW_PENALTY: float = 0.002
"""Camera fit: ranking penalty per degree of elevation below the horizon (a tie-break:
the silhouette of a mirror-symmetric shape is the same from (az, el) and (-az, -el))."""

CAMERA_FIT_REFINE_STEPS: int = 4
"""Local refinement rounds of the camera fit (azimuth, elevation, scale and offset; the
steps halve each round)."""

VIEWPOINT_LABEL_SIGMA_DEG: float = 10.0
"""Width of the viewpoint head's soft azimuth label (a Gaussian over the bins)."""

VIEWPOINT_ACCURACY_DEG: float = 15.0
"""An azimuth within this of the truth counts as right in the viewpoint evaluation."""

# ---------------------------------------------------------------- photo -> program (completion)
COMPLETION_INPUT_LEVELS: tuple[float, ...] = (0.5, 0.3, 0.15)
"""``photo``: besides the raw probabilities, the completion generator decodes the raw grid
on from each of these levels; the candidates are scored on the photo's evidence."""

VIEWPOINT_TOP_AZIMUTHS: int = 4
"""``photo``: the viewpoint head's likeliest azimuth bins the camera fit starts from
(furniture is often symmetric: the head's distribution has several modes)."""

DEMO_RENDER_SEED: int = 5
"""``img2prog demo`` renders its chair and table with this seed (plus ``--seed``): not
a seed any network here was trained or validated on (image stage 0 and 1, completion 3
and 4; the test set is 2)."""

COMPLETION_POLISH_ROUNDS: int = 8
"""``photo``: face moves (no part dropped) fitting each decoding to the raw grid at 0.5;
the fitted programs join the candidates (0: none)."""

RENDER_TEST_SEED: int = 2
"""Render seed of the held-out test set (the image stage trains on seed 0 and validates
on 1, the completion stage on 3 and 4): reported on, never trained on or used to choose
a checkpoint; the completion and viewpoint trainers refuse it."""

# ---------------------------------------------------------------- export (img2prog export)
EXPORT_SUFFIXES: dict[str, tuple[str, ...]] = {"scad": (".scad",), "obj": (".obj",), "glb": (".glb",),
                                               "json": (".json", ".jsonl")}
"""``img2prog export --to`` formats and the file extensions each writes."""
SCAD_DISC_FACETS: int = 64
"""Sides of an exported disc's polygon, drawn around the circle of 1.01 r: every voxel
centre within 1.01 r lies inside it and none outside lies inside up to r = 20 (with 48
sides some are from r = 14 on)."""
SCAD_SEGMENT_FACETS: int = 64
"""Sides of an exported segment's cylinder, drawn around the circle of radius r + eps:
every voxel centre within r is inside; one outside, within r / cos(180 / 64) (0.12 %
more), may be taken in (none of a template's; 2-4 voxels of 700 on some long random
segments of r = 3)."""
SCAD_EPS: float = 1e-4
"""An exported segment is grown by this much at its radius and both ends: the executor's
tests are closed (a voxel centre at exactly r, or on an end face, is on), a rendered
solid's boundary is not reliably; on 32^3 no centre beyond an end face lies within 0.018
of it, and rendered vertices (binary STL, float32) are good to 1e-5."""
SCAD_MIN_IOU: float = 0.99
"""The exported OpenSCAD script, rendered and voxelised, agrees with the executor at least
this well (the acceptance check of ``img2prog.export.check``)."""
