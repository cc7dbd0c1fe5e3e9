"""The batched executor against a slow, obviously-correct voxelizer kept here."""
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings

from img2prog.core import constants as C
from img2prog.core.errors import ProgramError, ShapeError
from img2prog.dsl import Draw, For, from_labels, parse_program, to_blocks, to_labels
from img2prog.dsl.encoding import statement_row
from img2prog.executor import draw_primitives, execute, unroll, unroll_blocks
from img2prog.testing import programs, random_draw, random_program

N = 32


def naive_row(grid: np.ndarray, row) -> None:
    """Draw one row on a 32^3 grid exactly as the reference sheet words it."""
    sid, a = int(row[0]), [int(v) for v in row[1:]]

    def sl(lo, hi):  # slice bounds clamped to [0, 32]
        return slice(min(max(lo, 0), N), min(max(hi, 0), N))

    c = 16
    if sid in C.CORNER_CUBOIDS:
        h, s1, s2, t, r1, r2 = a[:6]
        grid[sl(c + h, c + h + t), sl(c + s1, c + s1 + r1), sl(c + s2, c + s2 + r2)] = 1
    elif sid in C.CENTRED_RECTANGLES or sid in C.CENTRED_SQUARES:
        h, c1, c2, t, r1 = a[:5]
        r2 = a[5] if sid in C.CENTRED_RECTANGLES else r1
        grid[sl(c + h, c + h + t), sl(c + c1 - r1, c + c1 + r1), sl(c + c2 - r2, c + c2 + r2)] = 1
    elif sid in C.DISCS:
        h, c1, c2, t, r = a[:5]
        for i in range(N):
            for j in range(N):
                if (i + 0.5 - (c + c1)) ** 2 + (j + 0.5 - (c + c2)) ** 2 <= (1.01 * r) ** 2:
                    grid[sl(c + h, c + h + t), i, j] = 1
    elif sid == C.ID_BASE_LINE:
        h, c1, c2, t, r, k = a[:6]
        c1, c2 = c + c1, c + c2
        box = {0: (c1 - 1, c1 + 1, c2 - r, c2), 1: (c1, c1 + r, c2 - 1, c2 + 1),
               2: (c1 - 1, c1 + 1, c2, c2 + r), 3: (c1 - r, c1, c2 - 1, c2 + 1)}[k % 4]
        grid[sl(c + h, c + h + t), sl(box[0], box[1]), sl(box[2], box[3])] = 1
    elif sid == C.ID_SIDEBOARD:
        h, s1, s2, t, r1, r2 = a[:6]
        grid[sl(c + h, c + h + t), sl(c + s1 - r1, c + s1 + r1), sl(c + s2, c + s2 + r2)] = 1
    elif sid == C.ID_BACK:  # the reference's loop (see test_tilted_back.py)
        h, s1, s2, t, r1, r2, g = a
        amount = g / t if t else g
        for k in range(max(t, 0)):
            layer = c + h + k
            if layer >= N:
                break
            start = c + int(np.rint(amount * k + s1))  # s1 inside the rounding: halves go to even
            grid[max(layer, 0), sl(start, start + r1), sl(c + s2, c + s2 + r2)] = 1  # below: on a0 = 0
    elif sid == C.ID_LINE:
        p1 = np.array(a[0:3]) + c
        p2 = np.array(a[3:6]) + c
        r = abs(a[6])
        d = p2 - p1
        dd = int(d @ d)
        for i in range(N):
            for j in range(N):
                for k in range(N):
                    q = np.array([i, j, k]) - p1
                    if dd == 0:
                        on = q @ q <= r * r
                    else:
                        cr = np.cross(q, d)
                        on = cr @ cr <= r * r * dd and 0 <= q @ d <= dd
                    if on:
                        grid[i, j, k] = 1
    else:
        assert sid == 0


def naive_unroll(body):
    """Loops unrolled by the words of the reference sheet."""
    out = []
    for s in body:
        if isinstance(s, Draw):
            out.append(statement_row(s))
            continue
        inner = naive_unroll(s.body)
        for k in range(s.times):
            for r in inner:
                r = list(r)
                if s.kind == "Translation":
                    for a in range(3):
                        r[1 + a] += k * s.u[a]
                elif r[0] == C.ID_BASE_LINE:
                    r[6] += k * s.k
                else:
                    ang = math.radians(k * 360 / min(max(s.times, 3), 6))
                    dy, dz = r[5] - r[2], r[6] - r[3]
                    r[5] = r[2] + int(np.rint(dy * math.cos(ang) - dz * math.sin(ang)))
                    r[6] = r[3] + int(np.rint(dy * math.sin(ang) + dz * math.cos(ang)))
                out.append(r)
    return out


def naive_execute(program) -> np.ndarray:
    grid = np.zeros((N, N, N), dtype=bool)
    for row in naive_unroll(program):
        naive_row(grid, row)
    return grid


def test_each_statement_matches_naive():
    rng = np.random.default_rng(0)
    rows = []
    for sid in sorted(C.DRAW_NAMES):
        for _ in range(12 if sid != C.ID_LINE else 4):
            d = random_draw(rng, span=14)
            while d.statement_id != sid:
                d = random_draw(rng, span=14)
            rows.append(statement_row(d))
    got = draw_primitives(torch.tensor(rows)[:, None, :]).numpy()
    for row, g in zip(rows, got):
        want = np.zeros((N, N, N), dtype=bool)
        naive_row(want, row)
        assert np.array_equal(g, want), row


def test_clipping_outside_the_grid():
    p = parse_program("Draw(Leg, Cuboid, P=(-20, 10, 14), G=(8, 10, 10))\n"
                      "Draw(Top, Circle, P=(40, 0, 0), G=(2, 5))")
    v = execute(p)[0]
    assert int(v.sum()) == 4 * 6 * 2 and bool(v[:4, 26:, 30:].all())


@settings(max_examples=25, deadline=None)
@given(programs(max_statements=4))
def test_programs_match_naive_executor(p):
    if any(r[0] == C.ID_LINE for r in naive_unroll(p)):
        return  # the triple-loop segment is slow; segments are covered below
    assert np.array_equal(execute(p)[0].numpy(), naive_execute(p))


def test_rotated_segments_match_naive():
    p = parse_program("For(5, Rotation, k=1)\n  Draw(Leg, Line, P=(-15, 0, 0), G=(-15, 9, 0, 1))\nEndFor\n"
                      "For(2, Rotation, k=1)\n  Draw(Leg, Line, P=(-4, 1, 2), G=(3, -7, 5, 2))\nEndFor")
    assert np.array_equal(execute(p)[0].numpy(), naive_execute(p))


def test_drawings_kept_between_calls_are_the_ones_drawn(monkeypatch):
    """Segments are drawn once and kept: the same voxels (with backs and discs beside
    them) from a cold cache, a warm one, one that overflows within a call, and one that
    holds nothing; a segment copied far out of the grid draws nothing."""
    import img2prog.executor.symbolic as S

    progs = [parse_program("For(5, Rotation, k=1)\n  Draw(Leg, Line, P=(-15, 0, 0), G=(-15, 9, 0, 1))\nEndFor"),
             parse_program("Draw(Leg, Line, P=(-4, 1, 2), G=(3, -7, 5, 2))\nDraw(Leg, Line, P=(3, 3, 3), G=(3, 3, 3, 2))"),
             parse_program("For(3, Rotation, k=1)\n  Draw(Leg, Line, P=(-15, 0, 0), G=(-15, 9, 0, 1))\nEndFor\n"
                           "Draw(Back, Cuboid, P=(-4, 5, -8), G=(14, 2, 16, 3))\n"
                           "Draw(Top, Circle, P=(2, -1, 3), G=(2, 7))"),
             parse_program("Draw(Back, Cuboid, P=(-4, 5, -8), G=(14, 2, 16, 3))\n"
                           "Draw(Back, Cuboid, P=(-2, -9, -6), G=(9, 3, 12, -4))\n"
                           "Draw(Top, Circle, P=(6, -1, 3), G=(2, 7))\nDraw(Top, Circle, P=(-6, -1, 3), G=(2, 7))")]
    want = [naive_execute(p) for p in progs]
    monkeypatch.setattr(S, "_KEPT", {})
    for limit in (4096, 4096, 3, 0):  # cold, warm, overflowing, keeping nothing
        monkeypatch.setattr(S, "_KEPT_ROWS", limit)
        got = execute(progs)
        assert all(np.array_equal(g.numpy(), w) for g, w in zip(got, want))
        assert torch.equal(execute(progs, packed=True), S._pack(got, torch.uint8))
        assert all(len(c) <= limit for c in S._KEPT.values())
        if limit == 4096:  # one drawing per distinct segment row
            seg = {tuple(r) for p in progs for r in unroll(p).tolist() if r[0] == C.ID_LINE}
            assert len(S._KEPT["segment", N]) == len(seg)
    far = torch.tensor([[C.ID_LINE, 100, 0, 0, 140, 0, 0, 1]])
    assert not execute(torch.cat([far, torch.zeros(2, C.ROW_WIDTH, dtype=torch.long)])[None, None]).any()


def test_for_equals_its_unrolled_draws():
    loop = parse_program("For(3, Translation, u=(0, 4, -2))\n"
                         "  For(2, Translation, u=(5, 0, 0))\n"
                         "    Draw(Leg, Cuboid, P=(-16, -9, 0), G=(3, 2, 2))\n"
                         "  EndFor\nEndFor\n"
                         "For(4, Rotation, k=1)\n  Draw(Base, Line, P=(-16, 0, 0), G=(1, 8, 0))\nEndFor")
    unrolled = tuple(Draw("Leg", "Cuboid", (-16 + 5 * j, -9 + 4 * i, -2 * i), (3, 2, 2))
                     for i in range(3) for j in range(2))
    unrolled += tuple(Draw("Base", "Line", (-16, 0, 0), (1, 8, k)) for k in range(4))
    assert torch.equal(execute(loop), execute(unrolled))
    assert unroll(loop).tolist() == [statement_row(d) for d in unrolled]


@settings(max_examples=200, deadline=None)
@given(programs())
def test_python_unroll_matches_the_sheet(p):
    assert unroll(p).tolist() == naive_unroll(p)


def test_blocks_path_equals_program_path():
    rng = np.random.default_rng(1)
    progs = [random_program(rng, blocks_only=True) for _ in range(200)]
    blocks = torch.from_numpy(np.stack([to_blocks(p) for p in progs]))
    assert torch.equal(execute(blocks), execute(progs))
    # flat labels decode to the same shapes
    labels = [from_labels(to_labels(p, rows=64)) for p in progs]
    assert torch.equal(execute(labels), execute(progs))


def test_invalid_blocks_draw_nothing():
    b = np.zeros((2, 10, 3, 8), dtype=np.int64)
    b[0, 0, 0] = [C.ID_TRANSLATE, 2, 0, 0, 4, 0, 0, 0]  # a loop without a body
    b[1, 0] = [[C.ID_ROTATE, 4, 1, 0, 0, 0, 0, 0], [C.ID_TOP_SQUARE, 0, 0, 0, 1, 3, 0, 0], [0] * 8]
    assert int(execute(torch.from_numpy(b)).sum()) == 0


def test_float_arguments_are_rounded():
    rows = torch.tensor([[[3, 0.4, 0.2, -0.3, 1.6, 2.2, 0, 0]]])
    assert torch.equal(draw_primitives(rows), draw_primitives(rows.round().long()))


@pytest.mark.parametrize("batch", [1, 2, 5])
def test_shapes_over_batch_sizes(batch, device):
    progs = [random_program(np.random.default_rng(i), blocks_only=True) for i in range(batch)]
    blocks = torch.from_numpy(np.stack([to_blocks(p) for p in progs])).to(device)
    out = execute(blocks)
    assert out.shape == (batch, N, N, N) and out.dtype == torch.bool and out.device.type == device.type
    assert unroll_blocks(blocks).shape[0] == batch


@pytest.mark.parametrize("size", [16, 64])
def test_other_grid_sizes_scale_coordinates(size):
    p = parse_program("Draw(Leg, Cuboid, P=(-16, -8, 0), G=(12, 4, 6))\n"
                      "Draw(Back, Cuboid, P=(-2, 6, -8), G=(12, 2, 16, 4))\n"
                      "Draw(Top, Rectangle, P=(4, 0, 2), G=(2, 10, 8))")
    a = execute(p)[0]
    b = execute(p, size=size)[0]
    if size == 64:  # integer bounds: each voxel becomes a 2x2x2 block
        up = a.repeat_interleave(2, 0).repeat_interleave(2, 1).repeat_interleave(2, 2)
        assert torch.equal(b, up)
    else:
        assert int(b.sum()) * 8 == int(a.sum())


def test_known_volumes():
    assert int(execute(parse_program("Draw(Top, Rectangle, P=(0, 0, 0), G=(2, 3, 4))")).sum()) == 2 * 6 * 8
    # disc of r = 2: the 12 voxel centres within 2.02 of a grid corner
    assert int(execute(parse_program("Draw(Base, Circle, P=(0, 0, 0), G=(1, 2))")).sum()) == 12
    assert int(execute(()).sum()) == 0


def test_bad_inputs():
    with pytest.raises(ShapeError, match=r"blocks: expected shape \(B, K, 3, 8\), got \(2, 10, 8\)"):
        execute(torch.zeros(2, 10, 8))
    with pytest.raises(ShapeError, match="expected finite values"):
        execute(torch.full((1, 10, 3, 8), float("nan")))
    with pytest.raises(ShapeError, match="loops unrolled"):
        draw_primitives(torch.tensor([[[19, 2, 0, 0, 0, 0, 0, 0]]]))
    with pytest.raises(ShapeError, match="size: expected a positive int"):
        draw_primitives(torch.zeros(1, 1, 8, dtype=torch.long), size=0)
    with pytest.raises(ProgramError, match="expected programs or a blocks tensor"):
        execute("Draw(Top)")
    with pytest.raises(ProgramError, match="statement 1"):
        execute((For(0, "Translation", (Draw("Top", "Square", (0, 0, 0), (1, 1)),)),))


# ---------------------------------------------------------------- batching and grid sizes
def naive_scaled(rows, n: int) -> np.ndarray:
    """Draw rows on an n^3 grid by the module's stated rule, voxel by voxel: a voxel is on
    when its centre, (i + 0.5) * 32 / n in reference units, lies in the part."""
    c = (np.arange(n) + 0.5) * (N / n)
    grid = np.zeros((n, n, n), dtype=bool)
    i0, i1, i2 = np.meshgrid(c, c, c, indexing="ij")
    for row in rows:
        sid, (h, p1, p2, t, r1, r2, g) = int(row[0]), [int(v) for v in row[1:]]
        h, p1, p2 = 16 + h, 16 + p1, 16 + p2
        on0 = (i0 >= h) & (i0 < h + t)
        if sid in C.CORNER_CUBOIDS:
            grid |= on0 & (i1 >= p1) & (i1 < p1 + r1) & (i2 >= p2) & (i2 < p2 + r2)
        elif sid in C.CENTRED_RECTANGLES or sid in C.CENTRED_SQUARES or sid == C.ID_SIDEBOARD:
            r2 = r1 if sid in C.CENTRED_SQUARES else r2
            lo2, hi2 = (p2, p2 + r2) if sid == C.ID_SIDEBOARD else (p2 - r2, p2 + r2)
            grid |= on0 & (i1 >= p1 - r1) & (i1 < p1 + r1) & (i2 >= lo2) & (i2 < hi2)
        elif sid in C.DISCS:
            rad = C.DISC_RADIUS_SCALE * r1
            grid |= on0 & ((i1 - p1) ** 2 + (i2 - p2) ** 2 <= rad * rad)
        elif sid == C.ID_BASE_LINE:  # r1 is the length, r2 the direction
            lo1, hi1, lo2, hi2 = {0: (p1 - 1, p1 + 1, p2 - r1, p2), 1: (p1, p1 + r1, p2 - 1, p2 + 1),
                                  2: (p1 - 1, p1 + 1, p2, p2 + r1), 3: (p1 - r1, p1, p2 - 1, p2 + 1)}[r2 % 4]
            grid |= on0 & (i1 >= lo1) & (i1 < hi1) & (i2 >= lo2) & (i2 < hi2)
        elif sid == C.ID_BACK:
            k = np.floor(i0 - h)  # the layer of each voxel
            amount = g / t if t else g
            start = 16 + np.rint(amount * k + (p1 - 16))
            grid |= on0 & (i1 >= start) & (i1 < start + r1) & (i2 >= p2) & (i2 < p2 + r2)
            for k in range(min(t, 1 - h)):  # layers at or below a0 = 0 all land on reference layer 0
                start = 16 + np.rint(amount * k + (p1 - 16))
                grid |= (i0 < 1) & (i1 >= start) & (i1 < start + r1) & (i2 >= p2) & (i2 < p2 + r2)
        elif sid == C.ID_LINE:
            a = np.array([h, p1, p2]) + 0.5
            e = np.array([16 + t, 16 + r1, 16 + r2]) + 0.5
            d, r, q = e - a, abs(g), (i0 - a[0], i1 - a[1], i2 - a[2])
            dd = d @ d
            if dd == 0:
                grid |= q[0] ** 2 + q[1] ** 2 + q[2] ** 2 <= r * r
                continue
            proj = q[0] * d[0] + q[1] * d[1] + q[2] * d[2]
            cross2 = ((q[1] * d[2] - q[2] * d[1]) ** 2 + (q[2] * d[0] - q[0] * d[2]) ** 2
                      + (q[0] * d[1] - q[1] * d[0]) ** 2)
            eps = C.GEOMETRY_EPS
            grid |= (cross2 <= r * r * dd + eps) & (proj >= -eps) & (proj <= dd + eps)
    return grid


def _mixed_programs():
    """Programs of very different sizes: empty, one part, several backs, discs and arms,
    segments (one a single point), and loops of up to 24 copies."""
    rng = np.random.default_rng(7)
    progs = [(), parse_program("Draw(Top, Circle, P=(2, -1, 3), G=(2, 7))")]
    progs.append(parse_program(
        "Draw(Back, Cuboid, P=(-4, 5, -8), G=(14, 2, 16, 3))\n"
        "Draw(Back, Cuboid, P=(-2, -9, -6), G=(9, 3, 12, -4))\n"
        "Draw(Back, Cuboid, P=(0, 0, 0), G=(5, 4, 4, 9))\n"
        "Draw(Leg, Line, P=(3, 3, 3), G=(3, 3, 3, 2))\n"
        "For(4, Rotation, k=1)\n  Draw(Base, Line, P=(-16, 0, 0), G=(2, 9, 0))\nEndFor"))
    progs.append(parse_program(
        "For(4, Translation, u=(0, 6, 0))\n  For(6, Translation, u=(0, 0, 5))\n"
        "    Draw(Leg, Cuboid, P=(-16, -12, -14), G=(9, 2, 2))\n  EndFor\nEndFor\n"
        "For(5, Rotation, k=1)\n  Draw(Leg, Line, P=(-15, 0, 0), G=(-14, 10, 3, 1))\nEndFor"))
    progs += [random_program(rng, max_statements=int(rng.integers(1, 9))) for _ in range(12)]
    return progs


def test_batch_of_mixed_shapes_equals_each_alone_and_naive():
    progs = _mixed_programs()
    together = execute(progs)
    for p, got in zip(progs, together):
        assert torch.equal(got, execute(p)[0])
        assert np.array_equal(got.numpy(), naive_scaled(naive_unroll(p), N))
    # the same shapes from rows with padding in between, in another order
    rows = [torch.tensor(unroll(p)).view(-1, 8) for p in progs[::-1]]
    pmax = max(len(r) for r in rows)
    padded = torch.zeros(len(rows), 2 * pmax + 1, 8, dtype=torch.long)
    for b, r in enumerate(rows):
        padded[b, 1:2 * len(r) + 1:2] = r
    assert torch.equal(draw_primitives(padded), together.flip(0))


def test_naive_scaled_is_the_naive_voxelizer_on_32():
    rows = [r for p in _mixed_programs() for r in naive_unroll(p)]
    rows = [r for r in rows if r[0] != C.ID_LINE] + [[17, 3, 3, 3, 3, 3, 3, 2], [17, -4, 1, 2, 3, -7, 5, 2]]
    for r in rows:  # the triple-loop segment is slow: two of them
        want = np.zeros((N, N, N), dtype=bool)
        naive_row(want, r)
        assert np.array_equal(naive_scaled([r], N), want), r


@pytest.mark.parametrize("size", [1, 8, 16, 20, 24, 33, 64, 72])
def test_grid_sizes_match_the_scaled_rule(size):
    """Every packed word type (N/8 bytes: 1, 2, 3, 5, 8, 9) and N not a multiple of 8."""
    progs = _mixed_programs()
    got = execute(progs, size=size)
    for p, g in zip(progs, got):
        assert np.array_equal(g.numpy(), naive_scaled(naive_unroll(p), size)), size


def test_unroll_blocks_matches_program_unroll():
    rng = np.random.default_rng(3)
    progs = [random_program(rng, blocks_only=True) for _ in range(100)]
    rows = unroll_blocks(torch.from_numpy(np.stack([to_blocks(p) for p in progs])))
    for p, r in zip(progs, rows):
        want = unroll(p)
        assert r[: len(want)].tolist() == want.tolist() and not r[len(want):].any()


@pytest.mark.parametrize("times", [1, 2, 3, 4, 5, 6, 7])
def test_rotated_segments_blocks_equal_programs(times):
    """Copy q of a rotated segment turns by q * 360 / clamp(n, 3, 6) degrees; the block
    path rounds the new end point exactly as the program path (ties included)."""
    progs = [parse_program(f"For({times}, Rotation, k=1)\n  Draw(Leg, Line, P=({a}, {b}, {c}), "
                           f"G=({a}, {b + dy}, {c + dz}, 1))\nEndFor")
             for a, b, c in [(-15, 0, 0), (-3, 2, -1)] for dy in range(-7, 8, 3) for dz in (-5, 0, 3)]
    blocks = torch.from_numpy(np.stack([to_blocks(p) for p in progs]))
    assert torch.equal(unroll_blocks(blocks)[:, :times], torch.from_numpy(np.stack([unroll(p) for p in progs])))
    assert torch.equal(execute(blocks), execute(progs))


@pytest.mark.parametrize("size", [32, 20])
def test_mixed_batch_on_device_equals_cpu(device, size):
    progs = _mixed_programs()
    want = execute(progs, size=size)
    assert torch.equal(execute(progs, size=size, device=device).cpu(), want)
    bprogs = [random_program(np.random.default_rng(i), blocks_only=True) for i in range(40)]
    blocks = torch.from_numpy(np.stack([to_blocks(p) for p in bprogs]))
    assert torch.equal(execute(blocks.to(device), size=size).cpu(), execute(bprogs, size=size))


def test_packed_execution_is_the_grid_bit_packed():
    from img2prog.data.programs import sample_blocks
    from img2prog.executor.symbolic import _pack

    cats = {c: 1 for c in ("chair", "table", "bed", "bench", "sofa", "cabinet")}
    blocks = torch.from_numpy(sample_blocks(cats, 60, [4])[0])  # star bases: segments too
    for n in (32, 16, 12):
        grid = execute(blocks, size=n)
        packed = execute(blocks, size=n, packed=True)
        assert packed.shape == (60, n, n, -(-n // 8)) and packed.dtype == torch.uint8
        assert torch.equal(packed, _pack(grid, torch.uint8))
        # voxel [i, j, k] is bit k % 8 of byte [i, j, k // 8]
        i, j, k = grid.nonzero()[0, 1:].tolist()
        assert (int(packed[grid.nonzero()[0, 0], i, j, k // 8]) >> (k % 8)) & 1


def test_pack_matches_a_weighted_sum_of_bytes():
    from img2prog.executor.symbolic import _pack

    g = torch.Generator().manual_seed(0)
    for n in (8, 13, 32):
        m = torch.rand(7, 5, n, generator=g) > 0.5
        pad = torch.cat([m, m.new_zeros(7, 5, -n % 8)], -1)
        want = (pad.view(7, 5, -1, 8).to(torch.uint8) * (1 << torch.arange(8, dtype=torch.uint8))).sum(-1,
                                                                                                      dtype=torch.uint8)
        assert torch.equal(_pack(m, torch.uint8), want)
