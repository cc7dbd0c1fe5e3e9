"""The synthetic templates: every sample is a valid, encodable, in-grid piece of furniture."""
from __future__ import annotations

import time
from collections import Counter

import numpy as np
import pytest

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError
from img2prog.data.sampling import CATEGORIES, sample_at, sample_program, sample_programs
from img2prog.data.templates import TEMPLATES, template_names
from img2prog.data.templates._parts import bbox, shift
from img2prog.dsl.encoding import from_blocks, from_labels, to_blocks, to_labels
from img2prog.dsl.program import For, validate
from img2prog.dsl.text import format_program, parse_program
from img2prog.executor.symbolic import execute

SEEDS = 200


@pytest.fixture(scope="module")
def samples():
    """200 samples per category in each frame, with their executions."""
    out = {}
    for frame in ("centred", "floor"):
        for cat in CATEGORIES:
            progs = sample_programs(cat, SEEDS, seed=11, frame=frame)
            vox = execute([p for p, _ in progs]).numpy()
            out[frame, cat] = (progs, vox)
    return out


@pytest.mark.parametrize("cat", CATEGORIES)
def test_programs_are_valid_and_encodable(cat, samples):
    for prog, meta in samples["centred", cat][0]:
        validate(prog)
        assert meta["category"] == cat and meta["template"] in template_names(cat)
        assert TEMPLATES[cat][meta["template_index"]].name == meta["template"]
        blocks = to_blocks(prog)  # <= 10 blocks of the allowed kinds
        assert from_blocks(blocks, strict=True) == prog
        assert from_labels(to_labels(prog)) == prog  # <= 20 label rows
        assert parse_program(format_program(prog)) == prog
        for s in prog:  # a Rotation turns exactly one Base Line or Leg Line
            if isinstance(s, For) and s.kind == "Rotation":
                assert len(s.body) == 1 and s.body[0].statement_id in C.ROTATABLE


@pytest.mark.parametrize("frame", ["centred", "floor"])
@pytest.mark.parametrize("cat", CATEGORIES)
def test_inside_grid_and_every_part_visible(cat, frame, samples):
    progs, vox = samples[frame, cat]
    singles, owners = [], []
    for i, ((prog, _), v) in enumerate(zip(progs, vox)):
        lo, hi = bbox(prog)
        assert all(0 <= a < b <= C.GRID_SIZE for a, b in zip(lo, hi)), (lo, hi, format_program(prog))
        occ = np.nonzero(v)
        # the exact box agrees with the executor: nothing was clipped
        assert tuple(int(o.min()) for o in occ) == lo and tuple(int(o.max()) + 1 for o in occ) == hi
        if frame == "floor":
            assert lo[0] == 0 and v[0].any()  # stands on the floor
        for a in (0, 1, 2) if frame == "centred" else (1, 2):
            assert abs((lo[a] + hi[a]) / 2 - C.CENTER) <= 0.5
        singles += [(s,) for s in prog]
        owners += [i] * len(prog)
    alone = execute(singles).numpy().reshape(len(singles), -1).any(1)
    assert alone.all(), format_program(progs[owners[int(np.argmin(alone))]][0])


def test_floor_frame_is_the_centred_frame_moved_down(samples):
    for cat in CATEGORIES:
        (pc, mc), (pf, mf) = samples["centred", cat][0][0], samples["floor", cat][0][0]
        d = tuple(b - a for a, b in zip(mc["shift"], mf["shift"]))
        assert d[1:] == (0, 0) and shift(pc, d) == pf


def test_chair_backs_toward_plus_a1(samples):
    for frame in ("centred", "floor"):
        for (prog, meta), v in zip(*samples[frame, "chair"]):
            a0, a1, _ = np.nonzero(v)
            top = a0 >= a0.min() + (a0.max() + 1 - a0.min()) * 2 / 3
            assert a1[top].mean() > C.CENTER, (meta, format_program(prog))
            assert 22 <= a0.max() + 1 - a0.min() <= 26  # seat plus back 22-26


def test_deterministic_and_indexable():
    for cat in CATEGORIES:
        a = sample_programs(cat, 30, seed=5)
        assert a == sample_programs(cat, 30, seed=5)
        assert sample_programs(cat, 10, seed=5, start=20) == a[20:]
        assert sample_at(cat, 17, seed=5) == a[17]
        assert sample_program(cat, np.random.default_rng([5, 17]))[0] == a[17][0]
        b = sample_programs(cat, 30, seed=6)
        same = sum(p == q for (p, _), (q, _) in zip(a, b))
        assert same <= 3, f"{cat}: {same} of 30 programs equal under different seeds"
        assert len({format_program(p) for p, _ in a}) >= 25


@pytest.mark.parametrize("cat", CATEGORIES)
def test_every_template_occurs_roughly_uniformly(cat):
    n = 500
    counts = Counter(m["template"] for _, m in sample_programs(cat, n, seed=3))
    temps = TEMPLATES[cat]
    total = sum(t.weight for t in temps)
    for t in temps:
        expected = n * t.weight / total
        assert 0.5 * expected <= counts[t.name] <= 1.5 * expected, (t.name, counts)


def test_chair_and_table_variants_occur():
    metas = [m for _, m in sample_programs("chair", 1000, seed=4)]
    general = [m["variant"] for m in metas if m["template"] == "general"]
    assert {v["legs"] for v in general} == {"four", "cylinder", "square", "two_legs_bars",
                                            "four_runners", "front_panel", "side_panels"}
    assert {v["arms"] for v in general} == {"none", "panels", "four_beams", "two_beams", "bars"}
    assert {v["back"] for v in general} == {"tilted", "support"}
    assert {v.get("base") for v in general if "base" in v} == {"none", "circle", "square", "star"}
    tables = [m["variant"] for _, m in sample_programs("table", 500, seed=4)]
    assert {v.get("top") for v in tables} >= {"rectangle", "square", "circle"}
    assert {v["base"] for v in tables if "base" in v} == {"circle", "cross", "square"}


def test_reference_table_ranges():
    for prog, meta in sample_programs("table", 300, seed=8, frame="floor"):
        top = prog[0]
        assert top.semantics == "Top"
        t = top.G[0]
        assert t in (1, 2, 3)
        height = top.P[0] + t + C.CENTER  # the floor is voxel 0 = offset -16
        assert height % 2 == 0 and 8 <= height <= 24  # legs + top = 2 * U{4..12}
        if top.shape == "Rectangle":
            assert 3 <= top.G[1] < top.G[2] <= 12 and top.G[2] >= 10
        else:
            assert 8 <= top.G[1] <= 12


def test_errors_say_what_was_expected():
    with pytest.raises(Img2ProgError, match="unknown category 'lamp': expected one of table, chair"):
        sample_programs("lamp", 1, seed=0)
    with pytest.raises(Img2ProgError, match="unknown category"):
        sample_program("lamp", np.random.default_rng(0))
    with pytest.raises(Img2ProgError, match="unknown frame"):
        sample_programs("table", 1, seed=0, frame="up")
    with pytest.raises(Img2ProgError, match="seed: expected a non-negative int"):
        sample_programs("table", 1, seed=-1)
    with pytest.raises(Img2ProgError, match="count: expected a non-negative int"):
        sample_programs("table", -1, seed=0)
    with pytest.raises(Img2ProgError, match="unknown chair template 'stool'"):
        sample_program("chair", np.random.default_rng(0), template="stool")
    with pytest.raises(Img2ProgError, match="numpy.random.Generator"):
        sample_program("chair", 0)
    assert sample_program("chair", np.random.default_rng(0), template="club")[1]["template"] == "club"
    assert sample_program("chair", np.random.default_rng(0), template=1)[1]["template"] == "swivel"


def test_sampling_speed():
    t0 = time.perf_counter()
    out = sample_programs("chair", 2000, seed=0)
    dt = time.perf_counter() - t0
    print(f"\nsample_programs('chair', 2000, seed=0): {len(out) / dt:.0f} samples/s ({dt:.2f} s)")


def _segment_bbox_slow(a):
    """Every voxel of the box around the segment tested, one by one."""
    p, q, r = np.array(a[:3]) + C.CENTER, np.array(a[3:6]) + C.CENTER, abs(a[6])
    d, hits = q - p, []
    for v in np.ndindex(*(np.maximum(p, q) - np.minimum(p, q) + 2 * r + 1)):
        x = np.minimum(p, q) - r + np.array(v) - p
        c, t, dd = np.cross(x, d), int(x @ d), int(d @ d)
        if (dd == 0 and x @ x <= r * r) or (dd and c @ c <= r * r * dd and 0 <= t <= dd):
            hits.append(x + p)
    if not hits:
        return None
    hits = np.array(hits)
    return tuple(int(v) for v in hits.min(0)), tuple(int(v) + 1 for v in hits.max(0))


def test_segment_boxes_match_a_voxel_by_voxel_reference():
    from img2prog.data.templates._parts import _line_bbox

    rng = np.random.default_rng(3)
    for _ in range(60):  # reaching past the grid too: boxes are not clamped
        a = [int(v) for v in rng.integers(-20, 24, 6)] + [int(rng.integers(-2, 3))]
        assert _line_bbox(a) == _segment_bbox_slow(a), a
    assert _line_bbox([3, 1, 2, 3, 1, 2, 1]) == ((18, 16, 17), (21, 19, 20))  # a point: the ball about it
