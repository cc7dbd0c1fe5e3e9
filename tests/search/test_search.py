"""Execution-guided refinement: proposals are kept only when they raise the IoU."""
import pytest
import torch

from img2prog.core import constants as C
from img2prog.executor import execute
from img2prog.search import (drop_hidden_blocks, merge_looped_boxes, merge_touching_copies, refit_lines, refit_loops, thick_bars_as_sideboards, give_corners_to_a2_bars, grid_rear_posts, lower_hidden_tops, lower_shared_faces, merge_side_by_side_parts, merge_stacked_parts, polish_programs, raise_hidden_bottoms, raise_tilted_bottoms, refine_blocks, split_bar_chains_at_legs, refit_backs, retract_hidden_ends, settle_programs, sidestep_programs, sort_blocks, square_discs, square_hidden_rectangles, start_rotations_first, trim_hidden_copies, unwrap_single_loops, order_nested_steps, missed_parts, stand_legs_on_bars, straighten_steps, stack_ids_upward, grid_diagonal_copies, thin_supports_as_bases, seats_beside_arm_panels, seats_under_backs_as_tops, backs_between_posts_as_one, retract_hidden_pair_ends, shrink_hidden_centred, widen_tops_on_supports)
from img2prog.metrics.shape import iou_batch


def leg_loop(s1=-8, r1=2):
    b = torch.zeros(1, 3, 8, dtype=torch.long)
    b[0, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 12, 0, 0, 0, 0])
    b[0, 1] = torch.tensor([C.ID_LEG_CUBOID, -16, s1, -8, 12, r1, 2, 0])
    return b


def top():
    b = torch.zeros(1, 3, 8, dtype=torch.long)
    b[0, 0] = torch.tensor([C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0])
    return b


def run(target_blocks, canvas_blocks, block, moves):
    target = execute(target_blocks[None])
    canvas = execute(canvas_blocks[None]) if canvas_blocks is not None else torch.zeros_like(target)
    return refine_blocks(target, canvas, block, torch.tensor([moves]))


def test_the_right_value_is_taken_and_a_wrong_one_is_not():
    truth = torch.cat([top(), leg_loop()])
    off = leg_loop(s1=-7)
    # step 1 (the leg), slot 1 (s1): proposals -9 (worse) and -8 (right)
    got = run(truth, top(), off, [[1, 1, -9], [1, 1, -8]])
    assert torch.equal(got, leg_loop())
    got = run(truth, top(), leg_loop(), [[1, 1, -9], [1, 1, -7]])
    assert torch.equal(got, leg_loop())  # already right: nothing moves


def test_two_moves_in_one_block_and_padding():
    truth = torch.cat([top(), leg_loop()])
    off = leg_loop(s1=-7, r1=3)
    got = run(truth, top(), off, [[-1, 0, 0], [1, 4, 2], [1, 1, -8]])
    assert torch.equal(got, leg_loop())


def test_ties_keep_the_network_value():
    # the top is drawn already: a leg one voxel taller hides inside it, so no proposal wins
    truth = torch.cat([top(), leg_loop()])
    tall = leg_loop()
    tall[0, 1, 4] = 13
    got = run(truth, top(), tall, [[1, 3, 12]])
    assert torch.equal(got, tall)


def test_vacant_blocks_and_batches():
    truth = torch.cat([top(), leg_loop()])
    target = execute(torch.stack([truth, truth]))
    canvas = execute(torch.stack([top(), top()]))
    block = torch.cat([torch.zeros(1, 3, 8, dtype=torch.long), leg_loop(s1=-7)])
    moves = torch.tensor([[[1, 1, -8]], [[1, 1, -8]]])
    got = refine_blocks(target, canvas, block, moves)
    assert torch.equal(got[0], block[0]) and torch.equal(got[1], leg_loop()[0])


# ------------------------------------------------------------------ whole-program polish
def seat_on_support(seat_h=-4, seat_t=2, support_t=8):
    """A stool: a square seat standing on a square support (support top = seat bottom)."""
    b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    b[0, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, seat_h, 0, 0, seat_t, 8, 0, 0])
    b[0, 1, 0] = torch.tensor([C.ID_SUPPORT_CUBOID, -12, 0, 0, support_t, 3, 0, 0])
    return b


def test_polish_moves_a_shared_face():
    # The seat is one layer too thick downwards and the support one layer too short:
    # one edit alone cannot fix it (the seat hides the support's top), the shared-face
    # edit does.
    truth = seat_on_support()
    off = seat_on_support(seat_h=-5, seat_t=3, support_t=7)
    got = polish_programs(execute(truth), off, rounds=1)
    assert torch.equal(got, truth)


def test_polish_drops_a_block_that_only_hurts_or_hides():
    truth = seat_on_support()
    extra = truth.clone()
    extra[0, 2, 0] = torch.tensor([C.ID_LEG_CUBOID, -16, 10, 10, 3, 2, 2, 0])  # drawn where nothing is
    assert torch.equal(polish_programs(execute(truth), extra, rounds=1), truth)
    hidden = truth.clone()
    hidden[0, 2, 0] = torch.tensor([C.ID_SUPPORT_CUBOID, -10, 0, 0, 2, 2, 0, 0])  # inside the support
    off = hidden.clone()
    off[0, 0, 0, 5] = 7  # and the seat one voxel narrow: polishing drops the block and fixes the seat
    assert torch.equal(polish_programs(execute(truth), off, rounds=1), truth)
    assert torch.equal(polish_programs(execute(truth), hidden), hidden)  # drawn exactly: left to settling
    assert torch.equal(drop_hidden_blocks(hidden), truth) and torch.equal(settle_programs(hidden), sort_blocks(truth))
    assert drop_hidden_blocks(hidden[:0]).shape == (0, 10, 3, 8)
    empty = torch.zeros(2, 10, 3, 8, dtype=torch.long)  # programs of vacant blocks only
    assert torch.equal(drop_hidden_blocks(empty), empty)
    # a wrong block written twice: neither copy alone can go, both do
    twice = truth.clone()
    twice[0, 2, 0] = twice[0, 3, 0] = torch.tensor([C.ID_LEG_CUBOID, -16, 10, 10, 3, 2, 2, 0])
    assert torch.equal(polish_programs(execute(truth), twice, rounds=1), truth)


def test_polish_moves_start_faces_and_the_faces_of_loop_copies():
    panels = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    panels[0, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0])
    panels[0, 1, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 13, 0, 0, 0])
    panels[0, 1, 1] = torch.tensor([C.ID_SIDEBOARD, -2, 0, -8, 6, 8, 3, 0])  # a2 [8, 11) and [21, 24)
    target = execute(panels)
    thick = panels.clone()  # inner faces one voxel in: [8, 12) and [20, 24)
    thick[0, 1, 0, 4], thick[0, 1, 1, 6] = 12, 4
    wide = panels.clone()  # outer faces one voxel out: [7, 11) and [21, 25)
    wide[0, 1, 0, 4], wide[0, 1, 1, 3], wide[0, 1, 1, 6] = 14, -9, 4
    late = panels.clone()  # starts one voxel late, ends right: [9, 11) and [22, 24)
    late[0, 1, 1, 3], late[0, 1, 1, 6] = -7, 2
    for off in (thick, wide, late):
        assert torch.equal(polish_programs(target, off, rounds=1), panels)


def test_polish_fixes_an_argument_and_leaves_exact_and_hidden_alone():
    truth = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    truth[0, 0] = top()[0]
    truth[0, 1] = leg_loop()[0]
    off = truth.clone()
    off[0, 1, 1, 2] = -7  # a leg offset one voxel
    hidden = truth.clone()
    hidden[0, 1, 1, 4] = 13  # a leg whose extra voxel hides inside the top
    target = execute(truth)
    assert torch.equal(polish_programs(target, off), truth)
    assert torch.equal(polish_programs(target, truth), truth)
    assert torch.equal(polish_programs(target, hidden), hidden)
    assert torch.equal(polish_programs(target, off, rounds=0), off)


def _slow_moves(rows):
    """The edits of one program, by plain loops (the order polish_programs uses):
    arguments, bottom faces, shared faces, start faces, panel ends, the faces of loop copies, then
    discs and squares swapped."""
    ext = set(range(1, C.ID_LINE)) | {C.ID_BACK_SUPPORT}
    out = []
    for d in (-1, 1):
        for r, row in enumerate(rows):
            if row[0] != C.ID_VACANT:
                out += [[(r, a, d)] for a in range(C.ARG_COUNTS[row[0]])]
        out += [[(r, 0, d), (r, 3, -d)] for r, row in enumerate(rows) if row[0] in ext]
        out += [[(i, 0, d), (i, 3, -d), (j, 3, d)] for i, ri in enumerate(rows) for j, rj in enumerate(rows)
                if i != j and ri[0] in ext and rj[0] in ext and ri[1] == rj[1] + rj[4]]
        for a, ids in ((1, C.START_FACES_A1), (2, C.START_FACES_A2)):
            out += [[(r, a, -d), (r, a + 3, d)] for r, row in enumerate(rows) if row[0] in ids]
        for side in (-1, 1):
            out += [[(r, 1, side * d), (r, 4, d)] for r, row in enumerate(rows) if row[0] == C.ID_SIDEBOARD]
        for a, ids in ((1, C.START_FACES_A1), (2, C.START_FACES_A2)):
            for step in (0, 1):
                found = []
                for k in range(len(rows) // 3):
                    ids_k = [rows[3 * k + i][0] for i in range(3)]
                    body = 3 * k + (2 if ids_k[1] == C.ID_TRANSLATE else 1)
                    if (ids_k[0] == C.ID_TRANSLATE and (step == 0 or ids_k[1] == C.ID_TRANSLATE)
                            and rows[body][0] in ids and rows[3 * k + step][1 + a + 1] != 0):
                        found.append((3 * k + step, body))
                out += [[(body, a + 3, d), (loop, a + 1, -d)] for loop, body in found]
                out += [[(body, a, -d), (body, a + 3, d), (loop, a + 1, d)] for loop, body in found]
    partner = {}
    for disc, square in C.SQUARE_OF_DISC.items():
        partner[disc], partner[square] = square, disc
    for d in (0, -1, 1):  # argument -1: the statement ID
        out += [[(r, -1, partner[row[0]] - row[0]), (r, 4, d)] for r, row in enumerate(rows) if row[0] in partner]
    return out


def _slow_polish(target, blocks, rounds):
    """Hill climbing one program at a time, every edit executed as a whole program;
    dropping a block also wins ties."""
    def score(b):
        occ = execute(b[None], size=target.shape[-1])[0]
        return (occ & target).sum().item() / max((occ | target).sum().item(), 1)

    def without(b, k):
        return torch.stack([b[j] for j in range(len(b)) if j != k] + [torch.zeros_like(b[0])])

    cur, best = blocks.clone(), score(blocks)
    if best < 1:  # hidden blocks go first, the first of them each time
        drawn = execute(cur[None], size=target.shape[-1])
        gone = True
        while gone:
            gone = False
            for k in range(len(cur)):
                if cur[k, 0, 0] != C.ID_VACANT and torch.equal(execute(without(cur, k)[None], size=target.shape[-1]),
                                                               drawn):
                    cur, gone = without(cur, k), True
                    break
    for _ in range(rounds):
        if best == 1:
            break
        cands = []
        for edits in _slow_moves(cur.reshape(-1, 8).tolist()):
            cand = cur.clone().reshape(-1, 8)
            for r, a, d in edits:
                cand[r, 1 + a] = max(C.ARG_MIN, min(C.ARG_MAX, int(cand[r, 1 + a]) + d))
            cands.append((cand.view_as(cur), 0.0))
        for k in range(len(cur)):
            if cur[k, 0, 0] != C.ID_VACANT:
                kept = [cur[j] for j in range(len(cur)) if j != k] + [torch.zeros_like(cur[0])]
                cands.append((torch.stack(kept), C.DROP_BONUS))
        found = None
        for cand, bonus in cands:
            s = score(cand)
            if s + bonus > best + 1e-7 and (found is None or s + bonus > found[0] + found[1]):
                found = (s, bonus, cand)
        if found is None:
            break
        best, _, cur = found
    return cur


def test_polish_matches_a_slow_hill_climb():
    from img2prog.data.programs import sample_blocks

    g = torch.Generator().manual_seed(0)
    truth = torch.from_numpy(sample_blocks({"chair": 1, "table": 1}, 6, [7])[0])
    noisy = truth.clone()
    used = (truth[..., 0] != C.ID_VACANT).nonzero()
    for n in range(len(truth)):  # two random +-1 argument errors per program
        mine = used[used[:, 0] == n]
        for _ in range(2):
            k, s = mine[torch.randint(len(mine), (1,), generator=g)][0, 1:]
            a = torch.randint(max(C.ARG_COUNTS[int(truth[n, k, s, 0])], 1), (1,), generator=g)
            noisy[n, k, s, 1 + a] += 1 if torch.rand(1, generator=g) < 0.5 else -1
    target = execute(truth, size=16)
    fast = polish_programs(target, noisy, rounds=3)
    for n in range(len(truth)):
        assert torch.equal(fast[n], _slow_polish(target[n], noisy[n], 3)), n
    drawn = lambda b: iou_batch(target, execute(b, size=16))  # noqa: E731
    assert bool((drawn(fast) >= drawn(noisy)).all()) and float(drawn(fast).mean()) > float(drawn(noisy).mean())


# ------------------------------------------------------------------ hidden top faces
def arm(beam_t=4, bar_s1=-6, bar_r1=10):
    """A chair arm: a beam pair standing under an arm-bar pair (beam top = bar bottom)."""
    b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    b[0, 0, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 9, 0, 0, 0])
    b[0, 0, 1] = torch.tensor([C.ID_CHAIR_BEAM, 0, -6, -5, beam_t, 2, 1, 0])
    b[0, 1, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 9, 0, 0, 0])
    b[0, 1, 1] = torch.tensor([C.ID_HORIZONTAL_BAR, 4, bar_s1, -5, 1, bar_r1, 1, 0])
    return b


def test_hidden_tops_are_lowered_and_the_drawing_kept():
    truth = seat_on_support(seat_h=-4, support_t=8)  # support [-12, -4), seat from -4
    tall = seat_on_support(seat_h=-4, support_t=9)  # the support's top hides in the seat
    assert torch.equal(lower_hidden_tops(tall), truth)
    # a part poking one layer into a part that starts one voxel late: lowered, and that part widened
    poke = arm(beam_t=5, bar_s1=-5, bar_r1=9)
    assert torch.equal(execute(poke), execute(arm()))
    assert torch.equal(lower_hidden_tops(poke), arm())
    # legs in a loop too: a leg running up into the top ends where the top begins
    truth = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    truth[0, 0] = top()[0]
    truth[0, 1] = leg_loop()[0]
    leg = truth.clone()
    leg[0, 1, 1, 4] = 14  # [-16, -2): two layers into the top [-4, -2)
    assert torch.equal(lower_hidden_tops(leg), truth)

    # beams at both ends of a bar, two voxels wide, poking into it: the bar reaches over both
    def grid_arm(beam_t, bar_s1, bar_r1):
        b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
        b[0, 0] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 8, 0, 0, 0, 0], [C.ID_TRANSLATE, 2, 0, 0, 9, 0, 0, 0],
                                [C.ID_CHAIR_BEAM, 0, -6, -5, beam_t, 2, 1, 0]])
        b[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 9, 0, 0, 0], [C.ID_HORIZONTAL_BAR, 4, bar_s1, -5, 1, bar_r1, 1, 0]])
        return b

    both = grid_arm(5, -4, 6)  # beams a1 [-6, -4) and [2, 4) up to a0 5, the bar [-4, 2) between them
    assert torch.equal(execute(both), execute(grid_arm(4, -6, 10)))
    assert torch.equal(lower_hidden_tops(both), grid_arm(4, -6, 10))


def test_hidden_tops_keep_every_drawing():
    from img2prog.data.programs import sample_blocks

    truth = torch.from_numpy(sample_blocks({"chair": 1, "table": 1, "cabinet": 1, "bed": 1}, 24, [3])[0])
    grown = truth.clone()
    grown[..., 4] += (grown[..., 0] != C.ID_VACANT) & (grown[..., 0] < C.ID_LINE)  # every top one layer up
    for b in (truth, grown):
        assert torch.equal(execute(lower_hidden_tops(b)), execute(b))


def test_template_labels_are_settled_and_settling_is_a_fixed_point():
    # labels are the canonical form: settling them again changes nothing, and settling
    # the raw template programs kept every drawing
    from img2prog.data.programs import sample_blocks

    cats = {c: 1 for c in ("chair", "table", "bed", "bench", "sofa", "cabinet")}
    raw = torch.from_numpy(sample_blocks(cats, 120, [11], settle=False)[0])
    labels = torch.from_numpy(sample_blocks(cats, 120, [11])[0])
    assert torch.equal(execute(labels), execute(raw))
    assert bool((labels != raw).flatten(1).any(1).any())  # some hidden extents moved
    assert torch.equal(settle_programs(labels), labels)
    # programs with hidden overshoots (every top one layer up, where it hides) settle to a fixed point too
    grown = labels.clone()
    grown[..., 4] += (grown[..., 0] != C.ID_VACANT) & (grown[..., 0] < C.ID_LINE)
    once = settle_programs(grown)
    assert torch.equal(execute(once), execute(grown)) and torch.equal(settle_programs(once), once)


def one(*rows):
    """A program of single-statement blocks."""
    b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    for k, r in enumerate(rows):
        b[0, k, 0] = torch.tensor(r)
    return b


def test_support_feet_hidden_in_a_base_are_raised():
    base = [C.ID_BASE_SQUARE, -16, 0, 0, 2, 6, 0, 0]
    truth = one(base, [C.ID_SUPPORT_CYLINDER, -14, 0, 0, 10, 2, 0, 0])
    deep = one(base, [C.ID_SUPPORT_CYLINDER, -16, 0, 0, 12, 2, 0, 0])  # down through the base
    assert torch.equal(raise_hidden_bottoms(deep), truth) and torch.equal(settle_programs(deep), sort_blocks(truth))
    # a side panel starting inside the seat starts on it, however deep it began
    seat = [C.ID_TOP_SQUARE, -6, 0, 0, 3, 8, 0, 0]  # a0 [-6, -3)
    panel = one(seat, [C.ID_SIDEBOARD, -3, 0, -8, 6, 7, 2, 0])
    for h in (-4, -6):
        deep = one(seat, [C.ID_SIDEBOARD, h, 0, -8, 3 - h, 7, 2, 0])
        assert torch.equal(execute(deep), execute(panel))
        assert torch.equal(raise_hidden_bottoms(deep), panel)


def test_tilted_back_bottoms_hidden_in_the_seat_rise_along_their_slope():
    seat = [C.ID_TOP_SQUARE, -2, -1, 0, 4, 11, 0, 0]  # a0 [14, 18)
    back = [C.ID_BACK, 2, 8, -11, 9, 2, 22, 3]  # from a0 18, a1 shift rint(k / 3)
    truth = one(seat, back)
    deep = one(seat, [C.ID_BACK, -1, 7, -11, 12, 2, 22, 4])  # the same slope from a0 15, in the seat
    assert torch.equal(execute(deep), execute(truth))
    assert torch.equal(raise_hidden_bottoms(deep), deep)  # a layer at a time re-rounds every shift
    assert torch.equal(raise_tilted_bottoms(deep), truth)
    assert torch.equal(settle_programs(deep), settle_programs(truth))
    assert torch.equal(settle_programs(truth), sort_blocks(truth))
    # a bottom in sight stays; so does one whose slope has no whole step (g d / t) to rise by
    alone = one([C.ID_BACK, -1, 7, -11, 12, 2, 22, 4])
    assert torch.equal(raise_tilted_bottoms(alone), alone)
    odd = one(seat, [C.ID_BACK, -1, 7, -11, 12, 2, 22, 5])
    assert torch.equal(raise_tilted_bottoms(odd), odd)
    # on a 16^3 grid too, batched with a program it leaves alone
    both = torch.cat([deep, alone])
    assert torch.equal(raise_tilted_bottoms(both, size=16)[1:], alone)


def test_h_stretcher_pieces_take_the_width_of_the_legs_they_join():
    def table(bar, pieces, step):
        b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
        b[0, 0, 0] = torch.tensor([C.ID_TOP_RECTANGLE, 8, 0, 0, 1, 4, 10, 0])
        b[0, 1] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 4, 0, 0, 0, 0], [C.ID_TRANSLATE, 2, 0, 0, 14, 0, 0, 0],
                                [C.ID_LEG_CUBOID, -9, -3, -8, 17, 2, 2, 0]])  # legs a2 [-8, -6) and [6, 8)
        b[0, 2, 0] = torch.tensor([C.ID_HORIZONTAL_BAR, -3, -1, *bar[:1], 2, 2, *bar[1:], 0])
        b[0, 3, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, step, 0, 0, 0],
                                    [C.ID_HORIZONTAL_BAR, -3, -1, -8, 2, 2, pieces, 0]])
        return b

    truth = table((-6, 12), 2, 14)  # pieces as wide as the legs, the bar between them
    for bar, pieces, step in (((-7, 14), 1, 15), ((-5, 10), 3, 13)):
        moved = table(bar, pieces, step)
        assert torch.equal(execute(moved), execute(truth))
        assert torch.equal(split_bar_chains_at_legs(moved), truth)
        assert torch.equal(settle_programs(moved), settle_programs(truth))
    assert torch.equal(split_bar_chains_at_legs(truth), truth)
    assert torch.equal(settle_programs(truth), sort_blocks(truth))
    # a bar that does not meet the pieces is left alone
    apart = table((-5, 10), 1, 15)
    assert torch.equal(split_bar_chains_at_legs(apart), apart)


def test_bar_ends_hidden_in_other_parts_are_pulled_back():
    back = [C.ID_BACK, 0, 5, -5, 10, 2, 10, 0]  # a1 [21, 23)
    truth = one(back, [C.ID_HORIZONTAL_BAR, 4, -6, -5, 1, 11, 1, 0])  # a1 [10, 21): meets the back
    long = one(back, [C.ID_HORIZONTAL_BAR, 4, -6, -5, 1, 12, 1, 0])
    assert torch.equal(retract_hidden_ends(long), truth) and torch.equal(settle_programs(long), sort_blocks(truth))
    # a bar running into a leg ends where the leg begins, at either end and along either axis
    back, leg = [C.ID_BACK, 0, 9, -5, 10, 2, 10, 0], [C.ID_LEG_CUBOID, -16, 4, -6, 21, 2, 2, 0]
    legged = one(back, leg, [C.ID_HORIZONTAL_BAR, 4, -6, -5, 1, 12, 1, 0])  # a1 [-6, 6), the leg [4, 6)
    truth = one(back, leg, [C.ID_HORIZONTAL_BAR, 4, -6, -5, 1, 10, 1, 0])
    assert torch.equal(execute(legged), execute(truth)) and torch.equal(retract_hidden_ends(legged), truth)
    across = one(leg, [C.ID_HORIZONTAL_BAR, 4, 4, -9, 1, 1, 6, 0])  # a2 [-9, -3), the leg [-6, -4)
    assert torch.equal(retract_hidden_ends(across), across)  # it runs on past the leg: seen
    start = one(leg, [C.ID_HORIZONTAL_BAR, 4, 4, -5, 1, 1, 6, 0])  # a2 [-5, 1) starts inside the leg
    want = one(leg, [C.ID_HORIZONTAL_BAR, 4, 4, -4, 1, 1, 5, 0])
    assert torch.equal(execute(start), execute(want)) and torch.equal(retract_hidden_ends(start), want)


def test_panel_ends_hidden_in_a_back_are_pulled_back_two_at_a_time():
    # a side panel centred on a1 ([a1 - r1, a1 + r1)) keeps its -a1 end: its +a1 end moves by two
    back = [C.ID_BACK, 0, 5, -5, 10, 4, 10, 0]  # a1 [5, 9)
    truth = one(back, [C.ID_SIDEBOARD, 2, 0, -5, 3, 6, 1, 0])  # [-6, 6): one voxel into the back
    long = one(back, [C.ID_SIDEBOARD, 2, 1, -5, 3, 7, 1, 0])  # [-6, 8)
    assert torch.equal(execute(long), execute(truth))
    assert torch.equal(retract_hidden_ends(long), truth) and torch.equal(settle_programs(long), sort_blocks(truth))
    # without a back to hide it the end is seen, and stays
    bare = long.clone()
    bare[0, 0] = 0
    assert torch.equal(retract_hidden_ends(bare), bare)


def test_a_face_two_parts_of_one_footprint_share_goes_down():
    # a support on a base of its own footprint: no drawing shows where one ends
    def stand(base_t):
        return one([C.ID_BASE_CIRCLE, -16, 0, 0, base_t, 5, 0, 0],
                   [C.ID_SUPPORT_CYLINDER, -16 + base_t, 0, 0, 12 - base_t, 5, 0, 0])

    assert torch.equal(execute(stand(1)), execute(stand(3)))
    assert torch.equal(lower_shared_faces(torch.cat([stand(3), stand(2), stand(1)])), torch.cat([stand(1)] * 3))
    # a support narrower than its base: the face is seen, and stays
    narrow = stand(3)
    narrow[0, 1, 0, 5] = 2
    assert torch.equal(lower_shared_faces(narrow), narrow) and torch.equal(settle_programs(narrow), sort_blocks(narrow))


def test_stacked_parts_that_draw_as_one_become_one():
    # the support on a base of its own footprint is the support reaching the floor
    # (of the two, the part of lower statement ID stays: Support 6 before Base 8)
    stand = one([C.ID_BASE_CIRCLE, -16, 0, 0, 1, 5, 0, 0], [C.ID_SUPPORT_CYLINDER, -15, 0, 0, 11, 5, 0, 0])
    post = one([C.ID_SUPPORT_CYLINDER, -16, 0, 0, 12, 5, 0, 0])
    assert torch.equal(execute(stand), execute(post))
    assert torch.equal(merge_stacked_parts(stand), post) and torch.equal(settle_programs(stand), sort_blocks(post))
    # under a part of higher ID the lower part reaches up instead: panels under bars
    def panels(*rows):
        b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
        for k, r in enumerate(rows):
            b[0, k, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 18, 0, 0, 0])
            b[0, k, 1] = torch.tensor(r)
        return b
    two = panels([C.ID_SIDEBOARD, -16, 0, -10, 1, 7, 2, 0], [C.ID_HORIZONTAL_BAR, -15, -7, -10, 5, 14, 2, 0])
    tall = panels([C.ID_SIDEBOARD, -16, 0, -10, 6, 7, 2, 0])
    assert torch.equal(execute(two), execute(tall)) and torch.equal(settle_programs(two), sort_blocks(tall))
    # parts drawing more than either could alone stay, as do parts in different loops
    wide = stand.clone()
    wide[0, 0, 0, 5] = 7
    assert torch.equal(merge_stacked_parts(wide), wide)
    looped = panels([C.ID_SIDEBOARD, -16, 0, -10, 1, 7, 2, 0])
    looped[0, 1, 0] = torch.tensor([C.ID_HORIZONTAL_BAR, -15, -7, -10, 5, 14, 2, 0])
    assert torch.equal(merge_stacked_parts(looped), looped)
    # a seat on a support one voxel narrower, side panels standing on the seat's rim:
    # the support reaching up through the seat, the panels down to the seat's bottom
    seat = one([C.ID_TOP_RECTANGLE, -7, -1, 0, 3, 9, 10, 0], [C.ID_SUPPORT_CUBOID, -10, -1, 0, 3, 9, 0, 0])
    seat[0, 2, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 18, 0, 0, 0], [C.ID_SIDEBOARD, -4, -1, -10, 8, 9, 2, 0]])
    column = one([C.ID_SUPPORT_CUBOID, -10, -1, 0, 6, 9, 0, 0])
    column[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 18, 0, 0, 0], [C.ID_SIDEBOARD, -7, -1, -10, 11, 9, 2, 0]])
    assert torch.equal(execute(seat), execute(column))
    assert torch.equal(merge_stacked_parts(seat), column) and torch.equal(settle_programs(seat), sort_blocks(column))


def test_parts_side_by_side_that_draw_as_one_become_one():
    back = [C.ID_BACK, 0, 3, -5, 11, 3, 10, 1]  # a1 [3, 6), tilted by one
    split = one([C.ID_BACK, 0, 3, -5, 11, 2, 10, 1], [C.ID_BACK, 0, 5, -5, 11, 1, 10, 1])
    overlap = one([C.ID_BACK, 0, 4, -5, 11, 2, 10, 1], [C.ID_BACK, 0, 3, -5, 11, 2, 10, 1])
    for two in (split, overlap):
        assert torch.equal(execute(two), execute(one(back)))
        assert torch.equal(merge_side_by_side_parts(two), one(back)) and torch.equal(settle_programs(two), one(back))
    # along a2, in the same loops
    bars = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    bars[0, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 9, 0, 0, 0, 0], [C.ID_HORIZONTAL_BAR, -8, -6, -6, 1, 1, 4, 0]])
    bars[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 9, 0, 0, 0, 0], [C.ID_HORIZONTAL_BAR, -8, -6, -2, 1, 1, 8, 0]])
    want = torch.zeros_like(bars)
    want[0, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 9, 0, 0, 0, 0], [C.ID_HORIZONTAL_BAR, -8, -6, -6, 1, 1, 12, 0]])
    assert torch.equal(merge_side_by_side_parts(bars), want)
    # a gap between them, another height, or other loops: they stay
    gap = one([C.ID_BACK, 0, 3, -5, 11, 2, 10, 1], [C.ID_BACK, 0, 6, -5, 11, 1, 10, 1])
    high = one([C.ID_BACK, 0, 3, -5, 11, 2, 10, 1], [C.ID_BACK, 1, 5, -5, 10, 1, 10, 1])
    looped = bars.clone()
    looped[0, 1, 0, 3] = 10
    for keep in (gap, high, looped):
        assert torch.equal(merge_side_by_side_parts(keep), keep)


def loops(*pairs):
    """A program of [T, P] blocks from (translation row, body row) pairs."""
    b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    for k, (t, p) in enumerate(pairs):
        b[0, k, :2] = torch.tensor([t, p])
    return b


def test_mirrored_loops_of_boxes_become_one_loop():
    # arm panels a2 [-11, -8) and [8, 11), written as an outer pair 2 thick and an inner pair 1 thick
    want = loops(([C.ID_TRANSLATE, 2, 0, 0, 19, 0, 0, 0], [C.ID_SIDEBOARD, -5, 0, -11, 6, 9, 3, 0]))
    split = loops(([C.ID_TRANSLATE, 2, 0, 0, 20, 0, 0, 0], [C.ID_SIDEBOARD, -5, 0, -11, 6, 9, 2, 0]),
                  ([C.ID_TRANSLATE, 2, 0, 0, 17, 0, 0, 0], [C.ID_SIDEBOARD, -5, 0, -9, 6, 9, 1, 0]))
    assert torch.equal(execute(split), execute(want))
    assert torch.equal(merge_looped_boxes(split), want) and torch.equal(settle_programs(split), settle_programs(want))
    # stacked pairs of legs, one on the other
    legs = loops(([C.ID_TRANSLATE, 2, 0, 12, 0, 0, 0, 0], [C.ID_LEG_CUBOID, -16, -7, -7, 4, 2, 2, 0]),
                 ([C.ID_TRANSLATE, 2, 0, 12, 0, 0, 0, 0], [C.ID_LEG_CUBOID, -12, -7, -7, 5, 2, 2, 0]))
    tall = loops(([C.ID_TRANSLATE, 2, 0, 12, 0, 0, 0, 0], [C.ID_LEG_CUBOID, -16, -7, -7, 9, 2, 2, 0]))
    assert torch.equal(merge_looped_boxes(legs), tall)
    # a gap that shows, other counts, other IDs: they stay
    gap = loops(([C.ID_TRANSLATE, 2, 0, 12, 0, 0, 0, 0], [C.ID_LEG_CUBOID, -16, -7, -7, 3, 2, 2, 0]),
                ([C.ID_TRANSLATE, 2, 0, 12, 0, 0, 0, 0], [C.ID_LEG_CUBOID, -12, -7, -7, 5, 2, 2, 0]))
    count = legs.clone()
    count[0, 1, 0, 1] = 3
    other = legs.clone()
    other[0, 1, 1, 0] = C.ID_CHAIR_BEAM
    for keep in (gap, count, other):
        assert torch.equal(merge_looped_boxes(keep), keep)


def test_thick_bars_are_written_as_sideboards():
    even = [C.ID_HORIZONTAL_BAR, -2, -7, -11, 5, 14, 3, 0]  # a1 [-7, 7)
    assert torch.equal(thick_bars_as_sideboards(one(even)), one([C.ID_SIDEBOARD, -2, 0, -11, 5, 7, 3, 0]))
    # an odd extent, a1 [-7, 6), takes in the voxel a post beside it hides
    post = [C.ID_LEG_CUBOID, -2, 6, -11, 5, 1, 3, 0]
    odd = one([C.ID_HORIZONTAL_BAR, -2, -7, -11, 5, 13, 3, 0], post)
    want = one([C.ID_SIDEBOARD, -2, 0, -11, 5, 7, 3, 0], post)
    assert torch.equal(execute(odd), execute(want)) and torch.equal(thick_bars_as_sideboards(odd), want)
    low = one([C.ID_HORIZONTAL_BAR, -2, -6, -11, 5, 13, 3, 0], [C.ID_LEG_CUBOID, -2, -7, -11, 5, 1, 3, 0])
    assert torch.equal(thick_bars_as_sideboards(low)[0, 0, 0], torch.tensor([C.ID_SIDEBOARD, -2, 0, -11, 5, 7, 3, 0]))
    # in a loop too; thin bars, and odd ones with nothing to hide the extra voxel, stay
    looped = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    looped[0, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 19, 0, 0, 0], even])
    assert int(thick_bars_as_sideboards(looped)[0, 0, 1, 0]) == C.ID_SIDEBOARD
    for keep in (one([C.ID_HORIZONTAL_BAR, -2, -7, -11, 2, 14, 3, 0]), one([C.ID_HORIZONTAL_BAR, -2, -7, -11, 5, 13, 3, 0])):
        assert torch.equal(thick_bars_as_sideboards(keep), keep)
    # the templates draw no such bar: settled labels never change by it
    from img2prog.data.programs import sample_blocks

    labels = torch.from_numpy(sample_blocks({"chair": 1, "table": 1, "bench": 1, "bed": 1}, 64, [8])[0])
    rows = labels.view(-1, 8)
    assert not bool(((rows[:, 0] == C.ID_HORIZONTAL_BAR) & (rows[:, 4] >= C.THICK_BAR)).any())


def test_copies_that_draw_nothing_are_trimmed():
    loop = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    loop[0, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 3, 0, 0, 12, 0, 0, 0], [C.ID_LEG_CUBOID, -11, -7, -7, 5, 1, 2, 0]])
    want = loop.clone()
    want[0, 0, 0, 1] = 2  # the third copy, a2 [17, 19) past the grid's end, draws nothing
    assert torch.equal(execute(loop), execute(want))
    assert torch.equal(trim_hidden_copies(loop), want) and torch.equal(settle_programs(loop), want)
    assert torch.equal(trim_hidden_copies(want), want)


def test_blocks_are_sorted_by_the_part_they_draw():
    legs = [[C.ID_TRANSLATE, 2, 0, 9, 0, 0, 0, 0], [C.ID_LEG_CUBOID, -16, -6, -6, 10, 2, 2, 0], [0] * 8]
    top = [[C.ID_TOP_SQUARE, -6, 0, 0, 2, 8, 0, 0], [0] * 8, [0] * 8]
    back = [[C.ID_BACK, -4, 5, -6, 14, 2, 12, 1], [0] * 8, [0] * 8]
    b = torch.zeros(2, 10, 3, 8, dtype=torch.long)
    b[0, :3] = torch.tensor([back, legs, top])
    b[1, 1:4] = torch.tensor([legs, top, back])  # a vacant block first
    want = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    want[0, :3] = torch.tensor([top, legs, back])
    got = sort_blocks(b)
    assert torch.equal(got, torch.cat([want, want])) and torch.equal(execute(got), execute(b))
    # blocks of one part: by their rows, value by value
    two = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    two[0, 0, 0] = torch.tensor([C.ID_LEG_CUBOID, -16, 4, -6, 10, 2, 2, 0])
    two[0, 1, 0] = torch.tensor([C.ID_LEG_CUBOID, -16, -6, -6, 10, 2, 2, 0])
    assert torch.equal(sort_blocks(two)[0, :2], two[0, [1, 0]])


def test_rear_posts_beside_a_back_become_a_leg_grid_under_a_full_back():
    seat = [C.ID_TOP_RECTANGLE, -3, 0, 0, 2, 9, 10, 0]
    pair = [C.ID_TRANSLATE, 2, 0, 0, 18, 0, 0, 0]
    posts = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    posts[0, 0, 0] = torch.tensor(seat)
    posts[0, 1, :2] = torch.tensor([pair, [C.ID_LEG_CUBOID, -12, -8, -10, 9, 1, 2, 0]])  # front legs
    posts[0, 2, :2] = torch.tensor([pair, [C.ID_LEG_CUBOID, -12, 7, -10, 25, 1, 2, 0]])  # rear legs up to the top
    posts[0, 3, 0] = torch.tensor([C.ID_BACK, -1, 7, -8, 14, 1, 16, 0])  # between them
    grid = torch.zeros_like(posts)
    grid[0, 0, 0] = torch.tensor(seat)
    grid[0, 1] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 15, 0, 0, 0, 0], pair, [C.ID_LEG_CUBOID, -12, -8, -10, 9, 1, 2, 0]])
    grid[0, 2, 0] = torch.tensor([C.ID_BACK, -1, 7, -10, 14, 1, 20, 0])
    assert torch.equal(execute(posts), execute(grid))
    assert torch.equal(grid_rear_posts(posts), grid) and torch.equal(settle_programs(posts), sort_blocks(grid))
    # posts that show below the back (a gap over the seat) stay posts
    gap = posts.clone()
    gap[0, 3, 0, 1], gap[0, 3, 0, 4] = 1, 12
    assert torch.equal(grid_rear_posts(gap), gap)


def test_discs_with_hidden_rims_are_written_as_squares():
    from img2prog.executor.symbolic import execute as run_rows

    disc = [C.ID_BASE_CIRCLE, -16, 0, 0, 2, 3, 0, 0]
    square = [C.ID_BASE_SQUARE, -16, 0, 0, 2, 3, 0, 0]
    rim = run_rows(one(square))[0] & ~run_rows(one(disc))[0]  # what the square draws beyond the disc
    cols = rim.any(0).nonzero().tolist()
    assert 0 < len(cols) <= 9
    # cover the rim with legs: the disc then draws as the square
    legs = [[C.ID_LEG_CUBOID, -16, a - C.CENTER, b - C.CENTER, 2, 1, 1, 0] for a, b in cols]
    hidden = one(disc, *legs)
    assert torch.equal(square_discs(hidden), one(square, *legs))
    assert torch.equal(settle_programs(hidden)[0, 0, 0], torch.tensor(square))
    assert torch.equal(square_discs(one(disc)), one(disc))  # a rim seen stays round


def test_rectangles_with_hidden_long_sides_are_written_as_squares():
    # a seat 2 x 8 wider along a2 than along a1, between panels from the floor that hide the difference
    panels = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    panels[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 14, 0, 0, 0], [C.ID_SIDEBOARD, -16, 0, -8, 14, 7, 2, 0]])
    seat = panels.clone()
    seat[0, 0, 0] = torch.tensor([C.ID_TOP_RECTANGLE, -6, 0, 0, 2, 6, 8, 0])
    square = panels.clone()
    square[0, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, -6, 0, 0, 2, 6, 0, 0])
    assert torch.equal(execute(seat), execute(square))
    assert torch.equal(square_hidden_rectangles(seat), square) and torch.equal(settle_programs(seat), sort_blocks(square))
    alone = seat.clone()
    alone[0, 1] = 0
    assert torch.equal(square_hidden_rectangles(alone), alone)  # its sides seen: it stays


def test_rectangles_stopping_short_inside_side_boards_are_written_as_squares():
    # a seat 9 x 8 whose a2 ends stop inside the side boards: the 9 x 9 square draws the
    # same (the strips it adds lie in the boards), the 8 x 8 one does not (its a1 ends are seen)
    boards = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    boards[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 19, 0, 0, 0], [C.ID_SIDEBOARD, -12, -1, -11, 13, 9, 3, 0]])
    seat = boards.clone()
    seat[0, 0, 0] = torch.tensor([C.ID_TOP_RECTANGLE, -7, -1, 0, 3, 9, 8, 0])
    square = boards.clone()
    square[0, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, -7, -1, 0, 3, 9, 0, 0])
    small = square.clone()
    small[0, 0, 0, 5] = 8
    assert torch.equal(execute(seat), execute(square)) and not torch.equal(execute(seat), execute(small))
    assert torch.equal(square_hidden_rectangles(seat), square) and torch.equal(settle_programs(seat), sort_blocks(square))
    both = torch.cat([seat, square])  # per shape: one already square is left as it is
    assert torch.equal(square_hidden_rectangles(both), torch.cat([square, square]))
    alone = seat.clone()
    alone[0, 1] = 0
    assert torch.equal(square_hidden_rectangles(alone), alone)  # its ends seen: it stays


def test_tops_narrower_than_their_support_are_widened_where_the_ring_is_hidden():
    # held-out chair 1205 of the default stream (the session-26 budget pair): a seat one
    # voxel narrower than the support under it, off centre by one, whose missing ring the
    # side boards and back draw, against the label's one top down to the support's floor
    # (the back's a1 start and depth moved from (3, 4) to (4, 3): with an odd start, the
    # reference's rint(g / t * k + s1) shifts the 14-layer back's layer 7, an exact half,
    # up, and the seat's back no longer draws as the label's 13-layer one)
    from img2prog.dsl.encoding import to_blocks
    from img2prog.dsl.text import parse_program

    def blocks(text):
        return torch.from_numpy(to_blocks(parse_program(text)))[None]

    rest = ("For(2, Translation, u=(0, 0, 10))\n  Draw(Sideboard, Cuboid, P=(-2, -1, -7), G=(9, 6, 4))\nEndFor\n"
            "Draw(Back, Cuboid, P=(-2, 4, -7), G=(14, 3, 14, 1))\n")
    support = "Draw(Support, Cuboid, P=(-12, 0, 0), G=(10, 7))\n"
    seat = blocks("Draw(Top, Square, P=(-2, -1, 0), G=(1, 6))\n" + support + rest)
    wide = blocks("Draw(Top, Square, P=(-2, 0, 0), G=(1, 7))\n" + support + rest)
    label = blocks("Draw(Top, Square, P=(-12, 0, 0), G=(11, 7))\nFor(2, Translation, u=(0, 0, 10))\n"
                   "  Draw(Sideboard, Cuboid, P=(-1, -1, -7), G=(8, 6, 4))\nEndFor\n"
                   "Draw(Back, Cuboid, P=(-1, 4, -7), G=(13, 3, 14, 1))\n")
    assert torch.equal(execute(seat), execute(label)) and torch.equal(execute(wide), execute(label))
    assert torch.equal(widen_tops_on_supports(seat), wide)
    assert torch.equal(settle_programs(seat), label) and torch.equal(settle_programs(label), label)
    bare = blocks("Draw(Top, Square, P=(-2, -1, 0), G=(1, 6))\n" + support)  # no boards: the ring is seen
    assert torch.equal(widen_tops_on_supports(bare), bare)
    both = torch.cat([seat, bare, wide])  # per shape; one already as wide is left as it is
    assert torch.equal(widen_tops_on_supports(both), torch.cat([wide, bare, wide]))


def test_loops_of_one_copy_or_a_zero_step_are_unwrapped():
    body = [C.ID_CHAIR_BEAM, -2, -10, -10, 4, 2, 2, 0]
    loop = [C.ID_TRANSLATE, 2, 0, 0, 18, 0, 0, 0]
    single = [C.ID_TRANSLATE, 1, 0, 17, 0, 0, 0, 0]
    still = [C.ID_TRANSLATE, 3, 0, 0, 0, 0, 0, 0]  # three copies in one place
    b = torch.zeros(5, 10, 3, 8, dtype=torch.long)
    b[0, 0, :3] = torch.tensor([single, loop, body])
    b[1, 0, :3] = torch.tensor([loop, single, body])
    b[2, 0, :2] = torch.tensor([single, body])
    b[3, 0, :3] = torch.tensor([loop, still, body])
    b[4, 0, :2] = torch.tensor([still, body])
    want = torch.zeros_like(b)
    want[[0, 1, 3], 0, :2] = torch.tensor([loop, body])
    want[[2, 4], 0, 0] = torch.tensor(body)
    got = unwrap_single_loops(b)
    assert torch.equal(got, want) and torch.equal(execute(got), execute(b))
    assert torch.equal(settle_programs(b), sort_blocks(want))


def star(n, end):
    b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    b[0, 0, 0] = torch.tensor([C.ID_ROTATE, n, 1, 0, 0, 0, 0, 0])
    b[0, 0, 1] = torch.tensor([C.ID_LINE, -14, 0, 0, -16, *end, 1])
    return b


def test_refit_lines_moves_spokes_several_voxels_at_once():
    truth = star(4, (0, 8))
    off = star(4, (2, 5))  # the end point 2 voxels off along a1 and 3 along a2
    off[0, 1, 0] = torch.tensor([C.ID_TOP_SQUARE, 0, 0, 0, 2, 8, 0, 0])  # a part drawn right stays
    target = execute(torch.cat([truth[:, :1], off[:, 1:]], 1))
    assert C.LINE_REFIT_MIN_IOU <= float(iou_batch(target, execute(off))) < 1
    got = refit_lines(target, off)
    assert torch.equal(execute(got), target) and torch.equal(got[0, 1], off[0, 1])
    # a shape drawn exactly, one without segments, or one far from its target is left as it is
    exact = torch.cat([truth[:, :1], off[:, 1:]], 1)
    assert torch.equal(refit_lines(target, exact), exact)
    legs = one([C.ID_LEG_CUBOID, -16, 0, 0, 5, 1, 1, 0])
    assert torch.equal(refit_lines(target, legs), legs)
    far = off.clone()
    far[0, 1] = 0
    assert float(iou_batch(execute(truth), execute(far))) < C.LINE_REFIT_MIN_IOU
    assert torch.equal(refit_lines(execute(truth), far), far)


def test_refit_loops_repeats_parts_drawn_once():
    seat = [C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0]
    bar = [C.ID_HORIZONTAL_BAR, -10, -1, -3, 1, 2, 2, 0]
    legs = [[C.ID_TRANSLATE, 2, 0, 14, 0, 0, 0, 0], [C.ID_TRANSLATE, 2, 0, 0, 14, 0, 0, 0],
            [C.ID_LEG_CUBOID, -16, -8, -8, 12, 2, 2, 0]]
    truth = torch.zeros(3, 10, 3, 8, dtype=torch.long)
    truth[:, 0, 0] = torch.tensor(seat)
    truth[:, 1, :3] = torch.tensor(legs)
    truth[0, 2, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 5, 0, 0, 0], bar])  # a bar and its copy 5 on
    truth[1, 2, :2] = torch.tensor([[C.ID_TRANSLATE, 3, 0, 4, 0, 0, 0, 0], bar])  # three bars 4 apart along a1
    truth[2, 2, :3] = torch.tensor([[C.ID_TRANSLATE, 2, 4, 0, 0, 0, 0, 0], [C.ID_TRANSLATE, 2, 0, 0, 5, 0, 0, 0],
                                    bar])  # a pair of bars, twice in height
    target = execute(truth)
    once = truth.clone()
    once[:, 2] = 0
    once[:, 2, 0] = torch.tensor(bar)
    once[1, 2, 0, 2] += 8  # the bar drawn is the last of the three
    once[2, 2, :2] = truth[2, 2, 1:]  # the pair drawn once
    assert bool((iou_batch(target, execute(once)) >= C.LOOP_REFIT_MIN_IOU).all())
    got = refit_loops(target, once)
    assert torch.equal(execute(got), target) and torch.equal(got[:, :2], once[:, :2])
    assert torch.equal(settle_programs(got), settle_programs(truth))
    # a shape drawn exactly, or far from its target, is left as it is
    assert torch.equal(refit_loops(target, truth), truth)
    far = once.clone()
    far[:, 0] = 0
    assert bool((iou_batch(target, execute(far)) < C.LOOP_REFIT_MIN_IOU).all())
    assert torch.equal(refit_loops(target, far), far)


def test_touching_copies_are_one_part():
    back = [C.ID_BACK, 0, 7, -10, 11, 3, 19, 0]
    b = torch.zeros(4, 10, 3, 8, dtype=torch.long)
    b[:, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0])
    b[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 1, 0, 0, 0], back])  # one voxel on: overlapping
    bar = [C.ID_HORIZONTAL_BAR, -10, -1, -6, 1, 2, 3, 0]
    b[1, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 3, 0, 0, 3, 0, 0, 0], bar])  # touching, three copies
    sideboard = [C.ID_SIDEBOARD, -2, 0, -8, 6, 4, 2, 0]  # a1 centred
    b[2, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 6, 0, 0, 0, 0], sideboard])
    b[3, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 8, 0, 0, 0], [C.ID_LEG_CUBOID, -16, -8, -8, 12, 2, 2, 0]])
    want = b.clone()
    want[:, 1] = 0
    want[0, 1, 0] = torch.tensor([C.ID_BACK, 0, 7, -10, 11, 3, 20, 0])
    want[1, 1, 0] = torch.tensor([C.ID_HORIZONTAL_BAR, -10, -1, -6, 1, 2, 9, 0])
    want[2, 1, 0] = torch.tensor([C.ID_SIDEBOARD, -2, 3, -8, 6, 7, 2, 0])
    want[3, 1] = b[3, 1]  # legs apart: as they are
    got = merge_touching_copies(b)
    assert torch.equal(execute(got), execute(b))
    assert torch.equal(got, want), got[:, 1, 0]
    assert torch.equal(settle_programs(b)[:3], settle_programs(want)[:3])


def test_touching_copies_stepping_down_or_nested():
    b = torch.zeros(3, 10, 3, 8, dtype=torch.long)
    b[:, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0])
    board = torch.tensor([C.ID_SIDEBOARD, -2, -1, -8, 3, 8, 1, 0])
    down, apart = torch.tensor([C.ID_TRANSLATE, 2, -1, 0, 0, 0, 0, 0]), torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 15, 0, 0, 0])
    b[0, 1, :2] = torch.stack([down, board])  # the copy one voxel lower
    b[1, 1] = torch.stack([apart, down, board])  # two side boards, each written as two
    b[2, 1] = torch.stack([down, apart, board])
    tall = board.clone()
    tall[1], tall[4] = -3, 4
    want = b.clone()
    want[:, 1] = 0
    want[0, 1, 0] = tall
    want[1:, 1, :2] = torch.stack([apart, tall])
    got = merge_touching_copies(b)
    assert torch.equal(execute(got), execute(b))
    assert torch.equal(got, want), got[:, 1]


def test_missed_parts_proposes_the_boxes_not_drawn():
    b = torch.zeros(3, 10, 3, 8, dtype=torch.long)
    b[:, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0])
    truth = b.clone()
    truth[:, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 9, 0, 0, 0],
                                    [C.ID_CHAIR_BEAM, -8, -6, -5, 1, 1, 1, 0]])  # two single voxels
    truth[2, 2, 0] = torch.tensor([C.ID_HORIZONTAL_BAR, 6, 3, 3, 1, 1, 2, 0])
    target = execute(truth)
    b[1, 0, 0, 4] = 3  # draws a layer more than the target: no proposal
    cand, owner = missed_parts(target, b)
    assert set(owner.tolist()) == {0, 2}
    drawn = execute(cand)
    exact = (drawn == target[owner]).flatten(1).all(1)
    # the pair, as each part of C.MISSED_PART_IDS (boxes all); shape 2 misses a third box
    assert not exact[owner == 2].any() and int(exact.sum()) == len(C.MISSED_PART_IDS)
    assert {int(x) for x in cand[exact][:, 1, 1, 0]} == set(C.MISSED_PART_IDS)
    assert torch.equal(cand[exact][0, 1], truth[0, 1])
    assert not (drawn & ~target[owner]).any()  # each adds only voxels the target has
    full = truth[:1].clone()
    full[0, 2:, 0, 0] = C.ID_LEG_CUBOID  # of no size: no room for a block, nothing drawn
    assert len(missed_parts(target[2:], full)[0]) == 0


def test_legs_stand_on_the_bars_they_reach_through():
    # a chair's legs on a bar pair (held-out shape 2199 of the second stream), and a
    # table's bottom frame between two copies of a leg loop (shape 1721 of the third)
    on = torch.zeros(2, 10, 3, 8, dtype=torch.long)
    on[0, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 6, 0, 0, 0], [C.ID_LEG_CUBOID, -11, -7, -4, 8, 1, 2, 0]])
    on[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 6, 0, 0, 0], [C.ID_HORIZONTAL_BAR, -12, -7, -4, 1, 9, 2, 0]])
    on[1, 0] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 4, 0, 0, 0, 0], [C.ID_TRANSLATE, 2, 0, 0, 23, 0, 0, 0],
                             [C.ID_LEG_CUBOID, -5, -3, -12, 11, 2, 1, 0]])
    on[1, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 4, 0, 0, 0, 0], [C.ID_HORIZONTAL_BAR, -7, -3, -12, 2, 2, 24, 0]])
    through = on.clone()
    through[0, 0, 1] = torch.tensor([C.ID_LEG_CUBOID, -12, -7, -4, 9, 1, 2, 0])
    through[0, 1, 1] = torch.tensor([C.ID_HORIZONTAL_BAR, -12, -6, -4, 1, 8, 2, 0])
    through[1, 0, 2] = torch.tensor([C.ID_LEG_CUBOID, -7, -3, -12, 13, 2, 1, 0])
    through[1, 1, 1] = torch.tensor([C.ID_HORIZONTAL_BAR, -7, -3, -11, 2, 2, 22, 0])
    assert torch.equal(execute(through), execute(on))
    got = stand_legs_on_bars(through)
    assert torch.equal(got, on), got
    assert torch.equal(stand_legs_on_bars(on), on)  # standing already: as it is
    assert torch.equal(settle_programs(through), settle_programs(on))


def test_nested_translations_in_one_order():
    legs = torch.zeros(4, 10, 3, 8, dtype=torch.long)
    leg = torch.tensor([C.ID_LEG_CUBOID, -12, -8, -7, 8, 1, 1, 0])
    a1, a2 = torch.tensor([C.ID_TRANSLATE, 2, 0, 15, 0, 0, 0, 0]), torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 13, 0, 0, 0])
    legs[:, 0, 2] = leg
    legs[0, 0, 0], legs[0, 0, 1] = a1, a2  # as templates write it
    legs[1, 0, 0], legs[1, 0, 1] = a2, a1
    legs[2:, 0, 0], legs[2:, 0, 1] = a2, a2.clone()
    legs[3, 0, 0, 1] = 3  # equal offsets: the greater count first
    got = order_nested_steps(legs)
    assert torch.equal(execute(got), execute(legs))
    assert torch.equal(got[0], legs[0]) and torch.equal(got[1], legs[0]) and torch.equal(got[2], legs[2])
    assert got[3, 0, 0, 1] == 3 and got[3, 0, 1, 1] == 2
    assert torch.equal(settle_programs(legs[1:2]), settle_programs(legs[:1]))
    # a plain loop and a rotation are left as they are
    one = torch.zeros(2, 10, 3, 8, dtype=torch.long)
    one[0, 0, :2] = torch.stack([a2, leg])
    one[1] = star(4, (0, 8))[0]
    assert torch.equal(order_nested_steps(one), one)


def test_rotations_start_at_their_least_angle():
    # four spokes from 90 degrees (toward -a1) are the star from 0 (toward +a2)
    assert torch.equal(execute(star(4, (-8, 0))), execute(star(4, (0, 8))))
    assert torch.equal(start_rotations_first(star(4, (-8, 0))), star(4, (0, 8)))
    assert torch.equal(start_rotations_first(star(4, (0, 8))), star(4, (0, 8)))
    # three spokes from 90 are not the star from 0: the least angle of its copies is its own
    assert torch.equal(start_rotations_first(star(3, (-8, 0))), star(3, (-8, 0)))
    # a cross arm's direction counts mod 4; a loop of copies 1, 2, 3, 4 starts at 0
    arms = torch.zeros(2, 10, 3, 8, dtype=torch.long)
    arms[:, 0, 0] = torch.tensor([C.ID_ROTATE, 4, 1, 0, 0, 0, 0, 0])
    arms[:, 0, 1] = torch.tensor([C.ID_BASE_LINE, -16, 0, 0, 2, 9, 1, 0])
    arms[1, 0, 1, 6] = 0
    got = start_rotations_first(arms)
    assert torch.equal(execute(got), execute(arms)) and torch.equal(got[0], arms[1]) and torch.equal(got[1], arms[1])
    # a segment turns by 360 / n degrees whatever the loop's k: k is written 1
    for k in (0, 2, 5):
        odd = star(3, (0, 8))
        odd[0, 0, 0, 2] = k
        assert torch.equal(execute(odd), execute(star(3, (0, 8)))) and torch.equal(start_rotations_first(odd), star(3, (0, 8)))
    # settling ends with it; other programs pass through
    assert torch.equal(settle_programs(star(4, (-8, 0))), star(4, (0, 8)))
    broken = star(4, (-8, 0))
    broken[0, 0, 2, 0] = C.ID_LEG_CUBOID  # [R, P, P] is no block: it draws nothing, and stays
    assert torch.equal(start_rotations_first(broken), broken)


def test_refit_backs_finds_a_tilted_back_no_single_edit_reaches():
    seat = [C.ID_TOP_SQUARE, -6, 0, 0, 2, 8, 0, 0]
    support = [C.ID_BACK_SUPPORT, -4, 6, -2, 3, 2, 4, 0]
    truth = one(seat, support, [C.ID_BACK, -1, 6, -8, 12, 2, 16, 3])
    target = execute(truth)
    off = one(seat, [*support[:4], 5, *support[5:]], [C.ID_BACK, 1, 7, -8, 10, 2, 16, 1])  # 2 up, tilt 1
    assert float(iou_batch(target, execute(polish_programs(target, off, rounds=8)))[0]) < 1
    fit = refit_backs(target, off)
    assert float(iou_batch(target, execute(fit))[0]) == 1.0
    assert torch.equal(refit_backs(target, truth), truth)  # drawn exactly: left alone


def test_polish_swaps_a_disc_and_a_square():
    truth = one([C.ID_BASE_CIRCLE, -16, 0, 0, 1, 9, 0, 0], [C.ID_SUPPORT_CYLINDER, -15, 0, 0, 10, 2, 0, 0])
    wrong = truth.clone()
    wrong[0, 0, 0, 0], wrong[0, 0, 0, 5] = C.ID_BASE_SQUARE, 8  # a square base one voxel smaller
    assert torch.equal(polish_programs(execute(truth), wrong, rounds=1), truth)


def test_part_boxes_hold_every_voxel_the_part_draws():
    # the box tests that skip faces before executing rely on it (discs and tilted backs included)
    from img2prog.data.programs import sample_blocks
    from img2prog.search.common import _tilted_bounds
    from img2prog.executor.symbolic import unroll_blocks

    cats = {c: 1 for c in ("chair", "table", "bed", "bench", "sofa", "cabinet")}
    parts = unroll_blocks(torch.from_numpy(sample_blocks(cats, 80, [5], settle=False)[0])).view(-1, 8)
    parts = parts[(parts[:, 0] != C.ID_VACANT) & (parts[:, 0] != C.ID_LINE)]
    box = _tilted_bounds(parts[:, None])[:, 0]
    occ = execute(torch.nn.functional.pad(parts[:, None, None], (0, 0, 0, 2)))  # each part alone
    for q in range(len(parts)):
        where = occ[q].nonzero().double() + 0.5  # voxel centres, in reference units at N = 32
        assert len(where), parts[q]
        assert bool((where >= box[q, :3]).all() and (where < box[q, 3:]).all()), parts[q]
    kinds = set(parts[:, 0].tolist())
    assert kinds & C.DISCS and C.ID_BACK in kinds and kinds & C.CORNER_CUBOIDS  # all kinds were checked


def test_polish_moves_one_end_of_a_panel_by_two():
    truth = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    truth[0, 0, 0] = torch.tensor([C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0])
    truth[0, 1, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 13, 0, 0, 0])
    truth[0, 1, 1] = torch.tensor([C.ID_SIDEBOARD, -2, -3, -8, 6, 4, 2, 0])  # a1 [-7, 1)
    target = execute(truth)
    for ds, dr in ((1, 1), (-1, 1), (1, -1), (-1, -1)):  # one a1 end two voxels off
        off = truth.clone()
        off[0, 1, 1, 2] += ds
        off[0, 1, 1, 5] += dr
        assert torch.equal(polish_programs(target, off, rounds=1), truth), (ds, dr)


def _table_with_lockers(panel_r2, panel_step, locker_s2, locker_r2, locker_step):
    """A table: a top, a pair of side panels along a2, and a pair of lockers inside them."""
    b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
    b[0, 0, 0] = torch.tensor([C.ID_TOP_RECTANGLE, 4, 0, 0, 2, 10, 11, 0])
    b[0, 1, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, panel_step, 0, 0, 0])
    b[0, 1, 1] = torch.tensor([C.ID_SIDEBOARD, -6, 0, -10, 10, 10, panel_r2, 0])
    b[0, 2, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, locker_step, 0, 0, 0])
    b[0, 2, 1] = torch.tensor([C.ID_LOCKER, -6, -10, locker_s2, 10, 19, locker_r2, 0])
    return b


def test_sidestep_passes_a_plateau_polish_cannot():
    # The panels are one voxel too thick where the lockers meet them, the lockers one
    # voxel short: the lockers' outer faces have to move out under the panels (no
    # change to the drawing) before the panels' inner faces can move in.
    truth = _table_with_lockers(1, 19, -9, 5, 13)
    off = _table_with_lockers(2, 18, -8, 4, 12)
    target = execute(truth)
    polished = polish_programs(target, off)
    assert not torch.equal(execute(polished), target)
    fixed = sidestep_programs(target, polished)
    assert torch.equal(execute(fixed), target)
    assert torch.equal(sidestep_programs(target, polished, width=0), polished)
    assert torch.equal(sidestep_programs(target, truth), truth)  # exact programs are left alone
    # batches: shapes are independent
    both = sidestep_programs(torch.cat([target, target]), torch.cat([polished, truth]))
    assert torch.equal(both[0], fixed[0]) and torch.equal(both[1], truth[0])


def test_frame_corners_go_to_the_bars_along_a2():
    def frame(a1_s1, a1_r1, a2_s2, a2_r2):
        """Two bars along a1 (a loop along a2) and two along a2 (a loop along a1)."""
        b = torch.zeros(1, 10, 3, 8, dtype=torch.long)
        b[0, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 9, 0, 0, 0],
                                    [C.ID_HORIZONTAL_BAR, 9, a1_s1, -6, 1, a1_r1, 3, 0]])
        b[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 15, 0, 0, 0, 0],
                                    [C.ID_HORIZONTAL_BAR, 9, -8, a2_s2, 1, 1, a2_r2, 0]])
        return b

    long_a1 = frame(-8, 16, -3, 6)  # the a1 bars hold the corners
    long_a2 = frame(-7, 14, -6, 12)
    assert torch.equal(execute(long_a1), execute(long_a2))
    assert torch.equal(give_corners_to_a2_bars(long_a1), long_a2)
    assert torch.equal(give_corners_to_a2_bars(long_a2), long_a2)
    assert torch.equal(settle_programs(long_a1), settle_programs(long_a2))
    # bars that only meet (a gap at the far corner): the drawing would change, they stay
    open_ = long_a1.clone()
    open_[0, 1, 0, 3] = 14
    assert torch.equal(give_corners_to_a2_bars(open_), open_)


def _program(blocks) -> torch.Tensor:
    """(10, 3, 8) from a list of blocks, each a list of up to three rows."""
    out = torch.zeros(10, 3, 8, dtype=torch.long)
    for k, rows in enumerate(blocks):
        out[k, :len(rows)] = torch.tensor(rows)
    return out


def test_steps_along_two_axes_are_straightened():
    # held-out shape 2284 of the fourth stream: side bars between a chair's legs, written
    # two voxels longer and stepping two voxels along their length from one copy to the next
    top, back = [[2, -8, -2, 0, 3, 7, 8, 0]], [[15, -5, 4, -8, 18, 2, 16, 4]]
    legs = [[19, 2, 0, 12, 0, 0, 0, 0], [19, 2, 0, 0, 13, 0, 0, 0], [1, -13, -9, -7, 5, 2, 1, 0]]
    label = _program([top, legs, [[19, 2, 0, 0, 13, 0, 0, 0], [12, -12, -7, -7, 1, 10, 1, 0]], back])
    slanted = _program([top, legs, [[19, 2, 0, 2, 13, 0, 0, 0], [12, -12, -9, -7, 1, 12, 1, 0]], back])
    # the same bars on their own: the slant is drawn, nothing hides it
    bare = _program([top, [[19, 2, 0, 2, 13, 0, 0, 0], [12, -12, -9, -7, 1, 12, 1, 0]], back])
    # an outer step along two axes (shape 1326): beams from a seat to a bar, one copy a voxel higher
    beams = [[19, 2, 1, 20, 0, 0, 0, 0], [19, 2, 0, 0, 15, 0, 0, 0], [16, 1, -11, -8, 4, 2, 1, 0]]
    chair = [[[3, 0, 0, 0, 2, 11, 0, 0]], [[19, 2, 0, 0, 20, 0, 0, 0], [1, -9, -11, -11, 9, 1, 2, 0]],
             [[19, 2, 0, 0, 15, 0, 0, 0], [12, 5, -11, -8, 2, 22, 1, 0]]]
    nested = _program([*chair, beams])
    b = torch.stack([slanted, bare, nested])
    got = straighten_steps(b)
    assert torch.equal(execute(got), execute(b))
    assert torch.equal(got[1], bare)
    straight = got[[0, 2]]
    loops = straight[..., :2, 0] == C.ID_TRANSLATE
    assert (straight[..., :2, 2:5] != 0).sum(-1)[loops].eq(1).all()  # one axis each
    assert torch.equal(settle_programs(slanted[None])[0], settle_programs(label[None])[0])
    beams_label = [[19, 2, 0, 20, 0, 0, 0, 0], [19, 2, 0, 0, 15, 0, 0, 0], [16, 2, -11, -8, 3, 2, 1, 0]]
    assert torch.equal(settle_programs(nested[None]), settle_programs(_program([*chair, beams_label])[None]))


def test_stacked_parts_that_draw_alike_take_their_ids_by_height():
    # held-out shape 3697 of the second stream: the seat written as the support under the
    # support written as the seat
    seat, support = [C.ID_TOP_SQUARE, -10, 0, 0, 5, 6, 0, 0], [C.ID_SUPPORT_CUBOID, -12, 0, 0, 2, 5, 0, 0]
    base = [C.ID_BASE_CIRCLE, -13, 0, 0, 1, 6, 0, 0]
    label = _program([[seat], [support], [base]])
    swapped = label.clone()
    swapped[0, 0, 0], swapped[1, 0, 0] = C.ID_SUPPORT_CUBOID, C.ID_TOP_SQUARE
    # round ones: a base above the seat; and two parts at one height keep their IDs
    discs = _program([[[C.ID_BASE_CIRCLE, 2, 0, 0, 1, 6, 0, 0]], [[C.ID_TOP_CIRCLE, -5, 0, 0, 2, 6, 0, 0]]])
    level = _program([[[C.ID_TOP_SQUARE, -5, 0, 0, 2, 6, 0, 0]], [[C.ID_SUPPORT_CUBOID, -5, 0, 0, 3, 2, 0, 0]]])
    b = torch.stack([swapped, discs, level])
    got = stack_ids_upward(b)
    assert torch.equal(execute(got), execute(b))
    assert torch.equal(got[0], label)
    assert got[1, :2, 0, 0].tolist() == [C.ID_TOP_CIRCLE, C.ID_BASE_CIRCLE]
    assert torch.equal(got[2], level)
    assert torch.equal(settle_programs(swapped[None])[0], settle_programs(label[None])[0])


def test_diagonal_copies_with_the_other_corners_are_a_grid():
    # held-out shape 1893 of the fifth stream: four one-voxel chair beams written as a
    # loop stepping diagonally and two single beams
    seat, back = [[3, -1, -2, 0, 1, 9, 0, 0]], [[15, 0, 5, -9, 13, 3, 18, 4]]
    bars = [[19, 2, 0, 0, 17, 0, 0, 0], [12, 1, -10, -9, 2, 15, 1, 0]]
    beam = [16, 0, -10, -9, 1, 1, 1, 0]
    grid = _program([seat, bars, [[19, 2, 0, 14, 0, 0, 0, 0], [19, 2, 0, 0, 17, 0, 0, 0], beam], back])
    diagonal = _program([seat, bars, [[16, 0, -10, 8, 1, 1, 1, 0]], [[16, 0, 4, -9, 1, 1, 1, 0]],
                         [[19, 2, 0, 14, 17, 0, 0, 0], beam], back])
    # a diagonal pair alone stays as it is
    pair = _program([seat, [[19, 2, 0, 14, 17, 0, 0, 0], beam], back])
    b = torch.stack([diagonal, pair])
    got = grid_diagonal_copies(b)
    assert torch.equal(execute(got), execute(b))
    assert torch.equal(got[1], pair)
    assert torch.equal(settle_programs(diagonal[None]), settle_programs(grid[None]))


def _text(src: str) -> torch.Tensor:
    from img2prog.dsl import parse_program, to_blocks

    return torch.from_numpy(to_blocks(parse_program(src)))[None]


BAR_FRAME = """
Draw(Top, Rectangle, P=(-6, -1, 0), G=(3, 9, 10))
For(2, Translation, u=(0, 0, 15))
  Draw(Leg, Cuboid, P=(-12, -10, -8), G=(6, 1, 1))
EndFor
Draw(HorizontalBar, Cuboid, P=(-13, 7, {s2}), G=(1, 1, {r2}))
For(2, Translation, u=(0, 0, 15))
  Draw(HorizontalBar, Cuboid, P=(-13, -10, -8), G=(1, {r1}, 1))
EndFor
"""


def test_frame_corners_at_the_a1_end_go_to_the_bar_along_a2():
    # a bar along a2 across the a1 ends of a pair of bars along a1 (stream-6 shape 1418)
    long_a1, long_a2 = _text(BAR_FRAME.format(s2=-7, r2=14, r1=18)), _text(BAR_FRAME.format(s2=-8, r2=16, r1=17))
    assert torch.equal(execute(long_a1), execute(long_a2))
    assert torch.equal(give_corners_to_a2_bars(long_a1), long_a2)
    assert torch.equal(give_corners_to_a2_bars(long_a2), long_a2)
    short = _text(BAR_FRAME.format(s2=-7, r2=14, r1=17))  # a1 bars stop short: the drawing would change
    assert torch.equal(give_corners_to_a2_bars(short), short)


LEG_GRID = """
Draw(Top, Square, P=(-7, -1, 0), G=(2, 6))
For(2, Translation, u=(0, {u1}, 0))
  For(2, Translation, u=(0, 0, 6))
    Draw(Leg, Cuboid, P=(-12, {s1}, -4), G=(5, 1, 2))
  EndFor
EndFor
"""


@pytest.mark.parametrize("s1, u1", [(-7, 10), (-5, 8)])
def test_polish_moves_the_first_copy_of_a_loop(s1, u1):
    # the front legs one voxel early (or late), the back ones right: the position and the
    # step move together (stream-6 shape 1642); either alone leaves two legs wrong
    truth, off = _text(LEG_GRID.format(s1=-6, u1=9)), _text(LEG_GRID.format(s1=s1, u1=u1))
    target = execute(truth)
    assert torch.equal(polish_programs(target, off, rounds=1), truth)


CLUB = """
Draw(Top, Square, P=(-10, 0, 0), G=(7, 10))
Draw({part}, P=(-11, 0, 0), G=({t}, 10))
For(2, Translation, u=(0, 0, 16))
  Draw(Sideboard, Cuboid, P=(-11, 0, -10), G=(16, 10, 4))
EndFor
"""


def test_thin_supports_on_the_floor_are_written_as_bases():
    # stream-7 shape 547: a club chair's base disc under the seat, decoded as a support
    support, base = _text(CLUB.format(part="Support, Cylinder", t=1)), _text(CLUB.format(part="Base, Circle", t=1))
    assert torch.equal(execute(support), execute(base))
    assert torch.equal(thin_supports_as_bases(support), base) and torch.equal(thin_supports_as_bases(base), base)
    assert torch.equal(settle_programs(support), settle_programs(base))
    cuboid = _text(CLUB.format(part="Support, Cuboid", t=2))
    assert torch.equal(thin_supports_as_bases(cuboid), _text(CLUB.format(part="Base, Square", t=2)))
    # a post 3 voxels tall, a support above the floor, one beside a base: supports still
    post = _text(CLUB.format(part="Support, Cylinder", t=3))
    raised = _text(CLUB.format(part="Support, Cylinder", t=1).replace("P=(-11, 0, 0)", "P=(-10, 0, 0)", 1)
                   .replace("Draw(Top, Square, P=(-10, 0, 0), G=(7, 10))", "Draw(Top, Square, P=(-9, 0, 0), G=(6, 10))"))
    based = _text(CLUB.format(part="Support, Cylinder", t=1) + "Draw(Base, Line, P=(-11, 0, 0), G=(1, 4, 0))\n")
    for keep in (post, raised, based):
        assert torch.equal(thin_supports_as_bases(keep), keep)


CLUB_ARMS = """
{seat}
Draw(Base, Circle, P=(-12, 0, 0), G=(2, 6))
For(2, Translation, u=(0, 0, 10))
  Draw(Sideboard, Cuboid, P=({h}, {a1}, -7), G=({t}, {r1}, 4))
EndFor
Draw(Back, Cuboid, P=(-4, 3, -7), G=(16, 3, 14, 0))
"""


def test_a_support_written_through_the_seat_is_split_at_the_arm_panels():
    # stream-9 shape 3387: the label's seat (wider than the support) with arm panels on
    # it, decoded as the support running up through the seat and the panels down beside it
    label = _text(CLUB_ARMS.format(seat="Draw(Top, Rectangle, P=(-8, 0, 0), G=(4, 6, 7))\n"
                                        "Draw(Support, Cuboid, P=(-10, 0, 0), G=(2, 6))", h=-4, a1=-1, t=6, r1=5))
    decoded = _text(CLUB_ARMS.format(seat="Draw(Support, Cuboid, P=(-10, 0, 0), G=(6, 6))", h=-8, a1=0, t=10, r1=6))
    assert torch.equal(execute(decoded), execute(label))
    split = seats_beside_arm_panels(decoded)
    want = _text(CLUB_ARMS.format(seat="Draw(Support, Cuboid, P=(-10, 0, 0), G=(2, 6))", h=-4, a1=0, t=6, r1=6))
    want[0, 4, 0] = torch.tensor([C.ID_TOP_RECTANGLE, -8, 0, 0, 4, 6, 7, 0])  # the seat, in the first vacant block
    assert torch.equal(split, want) and torch.equal(execute(split), execute(label))
    assert torch.equal(settle_programs(decoded), settle_programs(label))
    # the label stays; so do panels inside the square's sides and panels starting on its top
    inside = _text(CLUB_ARMS.format(seat="Draw(Top, Square, P=(-10, 0, 0), G=(6, 7))", h=-8, a1=0, t=10, r1=6))
    on_top = _text(CLUB_ARMS.format(seat="Draw(Support, Cuboid, P=(-10, 0, 0), G=(6, 6))", h=-4, a1=0, t=6, r1=6))
    for keep in (label, inside, on_top):
        assert torch.equal(seats_beside_arm_panels(keep), keep)


FLUSH_ARMS = """
Draw(Top, {seat}, P=(-5, 0, 0), G=(3, 6{r2}))
Draw(Support, Cylinder, P=(-11, 0, 0), G=(6, 6))
For(2, Translation, u=(0, 0, 12))
  Draw(Sideboard, Cuboid, P=({h}, {a1}, -8), G=({t}, {r1}, 4))
EndFor
Draw(Back, Cuboid, P=(-2, 3, -8), G=(14, 3, 16, 1))
"""


def test_arm_panels_from_the_seat_bottom_make_the_square_a_seat_rectangle():
    # stream-24 chair 930 as the budget pair read it: arm panels standing on the seat,
    # written from the seat's bottom up beside a square seat; no support to split off
    label = _text(FLUSH_ARMS.format(seat="Rectangle", r2=", 8", h=-2, a1=-1, t=7, r1=5))
    read = _text(FLUSH_ARMS.format(seat="Square", r2="", h=-5, a1=0, t=10, r1=6))
    assert torch.equal(execute(read), execute(label))
    got = seats_beside_arm_panels(read)
    assert torch.equal(got[0, 0, 0], label[0, 0, 0]) and torch.equal(execute(got), execute(label))
    assert int((got[0, :, 0, 0] != C.ID_VACANT).sum()) == int((read[0, :, 0, 0] != C.ID_VACANT).sum())
    assert torch.equal(settle_programs(read), settle_programs(label))
    # a support cuboid whose bottom the panels share is no seat, and a thick seat on the
    # floor with panels from the floor up beside it is how templates write a club chair:
    # both stay
    support = _text(FLUSH_ARMS.format(seat="Square", r2="", h=-5, a1=0, t=10, r1=6)
                    .replace("Draw(Top, Square", "Draw(Support, Cuboid"))
    club = _text("Draw(Top, Square, P=(-12, 0, 0), G=(11, 5))\nFor(2, Translation, u=(0, 0, 10))\n"
                 "  Draw(Sideboard, Cuboid, P=(-12, 0, -7), G=(17, 5, 4))\nEndFor\n"
                 "Draw(Back, Cuboid, P=(-1, 3, -7), G=(13, 2, 14, 1))")
    for keep in (support, club):
        assert torch.equal(seats_beside_arm_panels(keep), keep)


SEAT_UNDER_BACK = """
Draw({seat}, P=(-10, 0, 0), G=(9, {r}))
Draw(Base, Circle, P=(-11, 0, 0), G=(1, 10))
For(2, Translation, u=(0, 0, 20))
  Draw(Sideboard, Cuboid, P=(-11, 0, -11), G=(17, 10, 2))
EndFor
Draw(Back, Cuboid, P=({h}, 7, -11), G=(13, 3, 22, 0))
"""


@pytest.mark.parametrize("support, top", [("Support, Cuboid", "Top, Square"), ("Support, Cylinder", "Top, Circle")])
def test_a_support_a_back_stands_on_is_written_as_the_seat(support, top):
    # stream-2 shape 1416, stream-7 3558, stream-10 4634: a thick seat between arm
    # panels, the back on it, decoded as a support; templates write it as the top
    decoded, label = (_text(SEAT_UNDER_BACK.format(seat=s, r=10, h=-1)) for s in (support, top))
    assert torch.equal(execute(decoded), execute(label))
    assert torch.equal(seats_under_backs_as_tops(decoded), label)
    assert torch.equal(settle_programs(decoded), settle_programs(label))
    # supports stay where the back stands elsewhere, a top is written, or there are two
    elsewhere = _text(SEAT_UNDER_BACK.format(seat=support, r=10, h=0))
    topped = _text(SEAT_UNDER_BACK.format(seat=support, r=10, h=-1) + "Draw(Top, Square, P=(-1, 0, 0), G=(1, 4))\n")
    two = _text(SEAT_UNDER_BACK.format(seat=support, r=10, h=-1) + f"Draw({support}, P=(-10, 0, 0), G=(9, 4))\n")
    for keep in (label, elsewhere, topped, two):
        assert torch.equal(seats_under_backs_as_tops(keep), keep)


ARM_BARS = """
Draw(Top, Rectangle, P=(-2, -2, 0), G=(2, 7, 8))
For(2, Translation, u=(0, 13, 0))
  For(2, Translation, u=(0, 0, 15))
    Draw(Leg, Cuboid, P=(-11, -9, -8), G=(9, 1, 1))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 15))
  Draw(HorizontalBar, Cuboid, P=(1, {a1}, -8), G=(2, {r1}, 1))
EndFor
{beam}
Draw(Back, Cuboid, P=(0, 2, -8), G=(11, 3, 16, 4))
"""
BEAM_LOOP = "For(2, Translation, u=(0, 0, 15))\n  Draw(ChairBeam, Cuboid, P=(1, -9, -8), G=({t}, 2, 1))\nEndFor"


def test_a_bar_written_as_a_shorter_bar_and_a_chair_beam_is_merged():
    # stream-8 shape 1522, stream-10 4660: an arm's bar decoded as a chair beam at its
    # front end and the rest of the bar
    label = _text(ARM_BARS.format(a1=-9, r1=11, beam=""))
    decoded = _text(ARM_BARS.format(a1=-7, r1=9, beam=BEAM_LOOP.format(t=2)))
    assert torch.equal(execute(decoded), execute(label))
    assert torch.equal(merge_side_by_side_parts(decoded), label)
    assert torch.equal(settle_programs(decoded), settle_programs(label))
    # a beam of another height at the bar's end is a part of its own
    taller = _text(ARM_BARS.format(a1=-7, r1=9, beam=BEAM_LOOP.format(t=3)))
    assert torch.equal(merge_side_by_side_parts(taller), taller)


BACK_CHAIR = """
Draw(Top, Rectangle, P=(-5, 0, 0), G=(3, 6, 7))
For(2, Translation, u=(0, 10, 0))
  For(2, Translation, u=(0, 0, 12))
    Draw(Leg, Cuboid, P=(-12, -6, -7), G=(7, 2, 2))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 12))
  Draw(HorizontalBar, Cuboid, P=(-10, -4, -7), G=(1, 8, 2))
EndFor
{posts}
Draw(Back, Cuboid, P=({h}, 5, {a2}), G=({t}, 1, {r2}, {tilt}))
"""
POSTS = "For(2, Translation, u=(0, 0, {step}))\n  Draw(Leg, Cuboid, P=(-2, 5, -7), G=({t}, 1, 2))\nEndFor"


@pytest.mark.parametrize("a2, r2, step", [(-5, 10, 12), (-6, 12, 12), (-5, 11, 11)])
def test_a_back_between_posts_of_its_height_is_written_whole(a2, r2, step):
    # stream-14 shape 2596, stream-12 2004: a back decoded as two posts and a narrower
    # back between them, touching or overlapping them
    decoded = _text(BACK_CHAIR.format(posts=POSTS.format(step=step, t=15), h=-2, a2=a2, t=15, r2=r2, tilt=0))
    label = _text(BACK_CHAIR.format(posts="", h=-2, a2=-7, t=15, r2=step + 2, tilt=0))
    assert torch.equal(execute(decoded), execute(label))
    assert torch.equal(backs_between_posts_as_one(decoded), label)
    assert torch.equal(settle_programs(decoded), settle_programs(label))


@pytest.mark.parametrize("posts, back", [
    (POSTS.format(step=12, t=14), dict(h=-2, a2=-5, t=15, r2=10, tilt=0)),  # posts lower than the back
    (POSTS.format(step=12, t=15), dict(h=-2, a2=-4, t=15, r2=8, tilt=0)),  # a gap between post and back
    (POSTS.format(step=12, t=15), dict(h=-2, a2=-5, t=15, r2=10, tilt=2)),  # a tilted back
    (POSTS.format(step=12, t=15).replace("Leg", "VerticalBoard"), dict(h=-2, a2=-5, t=15, r2=10, tilt=0)),
])
def test_backs_and_posts_that_do_not_draw_one_back_stay(posts, back):
    program = _text(BACK_CHAIR.format(posts=posts, **back))
    assert torch.equal(backs_between_posts_as_one(program), program)


def test_a_back_reaching_into_the_rear_legs_ends_where_they_begin():
    # stream-14 shape 4786: the back's a2 ends hidden inside the rear legs (posts up
    # to the top of the back); templates end the back between them
    legs = """Draw(Top, Rectangle, P=(0, 0, 0), G=(2, 5, 6))
For(2, Translation, u=(0, 0, 6))
  Draw(Leg, Cuboid, P=(-11, -5, -4), G=(11, 2, 2))
EndFor
For(2, Translation, u=(0, 0, 6))
  Draw(Leg, Cuboid, P=(-11, 3, -4), G=(22, 2, 2))
EndFor
"""
    decoded = _text(legs + "Draw(Back, Cuboid, P=(6, 4, -3), G=(5, 1, 6, 0))\n")
    label = _text(legs + "Draw(Back, Cuboid, P=(6, 4, -2), G=(5, 1, 4, 0))\n")
    assert torch.equal(execute(decoded), execute(label))
    assert torch.equal(retract_hidden_ends(decoded), label)
    assert torch.equal(settle_programs(decoded), settle_programs(label))
    # hidden in an arm panel instead (a sofa's back, as its templates write it), it stays
    panels = legs.replace("Leg, Cuboid, P=(-11, 3, -4), G=(22, 2, 2)", "Sideboard, Cuboid, P=(-11, 4, -4), G=(22, 1, 2)")
    sofa = _text(panels + "Draw(Back, Cuboid, P=(6, 4, -3), G=(5, 1, 6, 0))\n")
    assert torch.equal(retract_hidden_ends(sofa), sofa)


CABINET = """
Draw(Top, Rectangle, P=(4, 0, 0), G=(2, 8, 12))
For(2, Translation, u=(0, 0, 19))
  Draw(Sideboard, Cuboid, P=(-6, 0, -11), G=(10, 7, 3))
EndFor
For(2, Translation, u=(0, 0, {u}))
  Draw(Locker, Cuboid, P=(-6, -7, {s2}), G=(10, 13, {r2}))
EndFor
"""


@pytest.mark.parametrize("s2, r2, u", [(-9, 5, 13), (-10, 6, 14)])
def test_a_pair_of_lockers_reaching_into_the_sideboards_is_pulled_in(s2, r2, u):
    # held-out shape 184 (a narrow generator's): the lockers' outer faces one voxel inside
    # the sideboards (or two), which the part's own faces cannot leave (one copy's face is
    # bare): the part, its start and the step move together
    label, over = _text(CABINET.format(s2=-8, r2=4, u=12)), _text(CABINET.format(s2=s2, r2=r2, u=u))
    assert torch.equal(execute(over), execute(label))
    assert torch.equal(retract_hidden_pair_ends(over), label)
    assert torch.equal(settle_programs(over), settle_programs(label))
    assert torch.equal(retract_hidden_pair_ends(label), label)


def test_a_pair_whose_ends_show_keeps_them():
    # no sideboards: each locker's faces are its drawing's
    bare = _text("For(2, Translation, u=(0, 0, 13))\n  Draw(Locker, Cuboid, P=(-6, -7, -9), G=(10, 13, 5))\nEndFor")
    assert torch.equal(retract_hidden_pair_ends(bare), bare)
    # copies stepping down mirror the edit; so do inner faces, hidden in a board between
    down = _text(CABINET.format(s2=4, r2=5, u=-13))
    assert torch.equal(retract_hidden_pair_ends(down), _text(CABINET.format(s2=4, r2=4, u=-12)))
    board = "Draw(VerticalBoard, Cuboid, P=(-6, -7, -4), G=(10, 13, 8))\n"
    inner, label = (_text(CABINET.format(s2=-8, r2=r2, u=u) + board) for r2, u in ((5, 11), (4, 12)))
    assert torch.equal(execute(inner), execute(label))
    assert torch.equal(retract_hidden_pair_ends(inner), label)


LAYERED = """
Draw(Top, Rectangle, P=(10, 0, 0), G=(1, 4, 10))
Draw(Layer, Rectangle, P=(-5, 0, 0), G=(1, 4, {r2}))
For(2, Translation, u=(0, 0, 15))
  Draw(Sideboard, Cuboid, P=(-11, 0, -9), G=(21, 4, 3))
EndFor
"""


def test_a_layer_reaching_into_the_sideboards_is_narrowed():
    # held-out shape 1521 (a narrow generator's): the layer a voxel into each sideboard
    label, over, far = (_text(LAYERED.format(r2=r)) for r in (6, 7, 8))
    assert torch.equal(execute(over), execute(label)) and torch.equal(execute(far), execute(label))
    assert torch.equal(shrink_hidden_centred(torch.cat([over, far])), torch.cat([label, label]))
    assert torch.equal(settle_programs(over), settle_programs(label))
    assert torch.equal(shrink_hidden_centred(label), label)  # its ends touch the sideboards: both show


ARMED_CHAIR = """
Draw(Top, Rectangle, P=(-2, 0, 0), G=(1, 4, 6))
For(2, Translation, u=(0, 6, 0))
  For(2, Translation, u=(0, 0, 10))
    Draw(Leg, Cuboid, P=(-10, -4, -6), G=(8, 2, 2))
  EndFor
EndFor
{arms}
For(2, Translation, u=(0, 0, 10))
  Draw(HorizontalBar, Cuboid, P=(-11, -4, -6), G=(1, 8, 2))
EndFor
Draw(Back, Cuboid, P=(2, 3, -5), G=(9, 1, 10, 0))
Draw(BackSupport, Cuboid, P=(-1, 3, -1), G=(3, 1, 2))
"""
BARS_ON_BEAMS = """For(2, Translation, u=(0, 0, 7))
  Draw(HorizontalBar, Cuboid, P=(2, -3, -4), G=(2, 6, 1))
EndFor
For(2, Translation, u=(0, 4, 0))
  For(2, Translation, u=(0, 0, 7))
    Draw(ChairBeam, Cuboid, P=(-1, -3, -4), G=(3, 2, 1))
  EndFor
EndFor"""
ARM_PANELS = """For(2, Translation, u=(0, 0, 7))
  Draw(Sideboard, Cuboid, P=(-1, 0, -4), G=(5, 3, 1))
EndFor"""


def test_refit_bars_on_beams_opens_the_gap_a_panel_drew_over():
    # held-out chair 489 as a narrow generator pair read it: each arm (a bar on two beams)
    # as one panel over the gap between the beams; no face edit opens the gap
    from img2prog.search import refit_bars_on_beams

    label = settle_programs(_text(ARMED_CHAIR.format(arms=BARS_ON_BEAMS)))
    read = settle_programs(_text(ARM_PANELS.join(ARMED_CHAIR.split("{arms}"))))
    target = execute(label)
    assert float(iou_batch(target, execute(read))[0]) < 0.98
    got = refit_bars_on_beams(target, read)
    assert torch.equal(execute(got), target)
    assert torch.equal(settle_programs(got), label)
    # panels the shape has stay panels; a program drawing its shape is left alone
    panels = execute(read)
    assert torch.equal(refit_bars_on_beams(panels, read), read)
    assert torch.equal(refit_bars_on_beams(target, label), label)
    # no vacant block for the beams: nothing to do
    full = read.clone()
    full[:, (full[0, :, 0, 0] == C.ID_VACANT).nonzero()[:, 0]] = top()[:, None]
    assert torch.equal(refit_bars_on_beams(target, full), full)


SMALL_ARMS = """
Draw(Top, Rectangle, P=(-7, -2, 0), G=(2, 4, 6))
For(2, Translation, u=(0, 7, 0))
  For(2, Translation, u=(0, 0, 10))
    Draw(Leg, Cuboid, P=(-13, -6, -6), G=(6, 1, 2))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 7))
  Draw(HorizontalBar, Cuboid, P=(-2, -6, -4), G=(2, 6, 1))
EndFor
For(2, Translation, u=(0, 0, 10))
  Draw(HorizontalBar, Cuboid, P=(-10, -5, -6), G=(1, 6, 2))
EndFor
Draw(Back, Cuboid, P=(-2, 0, -5), G=(15, 2, 10, 4))
"""


def test_missed_parts_take_two_rounds_for_two_parts():
    # held-out chair 2719 as a narrow generator pair read it: the arms' two front beams
    # and the back support left out (IoU 0.96), one part added a round
    import img2prog.search.decoding as G

    read = _text(SMALL_ARMS)
    label = _text(SMALL_ARMS + """For(2, Translation, u=(0, 0, 7))
  Draw(ChairBeam, Cuboid, P=(-5, -6, -4), G=(3, 2, 1))
EndFor
Draw(BackSupport, Cuboid, P=(-5, 0, -1), G=(3, 2, 2))""")
    target = execute(label)
    assert 0.95 <= float(iou_batch(target, execute(read))[0]) < 0.98
    one, gained = G._add_missed_once(target, read, polish=C.POLISH_ROUNDS)
    assert float(iou_batch(target, execute(one))[0]) < 1 and bool(gained[0])
    assert torch.equal(execute(G._add_missed(target, read, polish=C.POLISH_ROUNDS)), target)


SMALL_TABLE = """
Draw(Top, Rectangle, P=(3, 0, 0), G=(1, 4, 10))
For(2, Translation, u=(0, 5, 0))
  For(2, Translation, u=(0, 0, 16))
    Draw(Leg, Cuboid, P=(-4, -3, -9), G=(6, 1, 2))
  EndFor
EndFor
For(2, Translation, u=(0, 5, 0))
  Draw(HorizontalBar, Cuboid, P=(2, -3, -9), G=(1, 1, 18))
EndFor
"""


def test_missed_parts_of_a_small_table_drawn_below_095():
    # held-out table 4105 of stream 27000003 as the budget pair read it: the pair of bars
    # under the top left out, which leaves a shape this small at IoU 0.94
    import img2prog.search.decoding as G

    read = _text(SMALL_TABLE)
    label = _text(SMALL_TABLE + "For(2, Translation, u=(0, 0, 16))\n"
                                "  Draw(HorizontalBar, Cuboid, P=(2, -2, -9), G=(1, 4, 2))\nEndFor")
    target = execute(label)
    assert C.MISSED_MIN_IOU <= float(iou_batch(target, execute(read))[0]) < 0.95
    assert torch.equal(settle_programs(G._add_missed(target, read, polish=C.POLISH_ROUNDS)), settle_programs(label))


FLANKED_SEAT = """
{seat}
For(2, Translation, u=(0, 13, 0))
  For(2, Translation, u=(0, 0, 19))
    Draw(Leg, Cuboid, P=(-12, -7, -10), G=(8, 1, 1))
  EndFor
EndFor
{flanks}
For(2, Translation, u=(0, 0, 19))
  Draw(HorizontalBar, Cuboid, P=(-9, -6, -10), G=(1, 12, 1))
EndFor
Draw(Back, Cuboid, P=(-2, 5, -10), G=(14, 3, 20, 0))
"""


def test_tops_between_flanks_as_one_rectangle():
    # stream-4 chair 2401 as a narrow generator pair read it: the seat as a square and
    # its two a2 ends as a loop of bars beside it
    from img2prog.search import tops_between_flanks_as_one

    def prog(seat, flanks=""):
        return _text(FLANKED_SEAT.format(seat=seat, flanks=flanks))

    flanks = "For(2, Translation, u=(0, 0, {step}))\n  Draw(HorizontalBar, Cuboid, P=({h}, -8, -10), G=(2, 16, 2))\nEndFor"
    read = prog("Draw(Top, Square, P=(-4, 0, 0), G=(2, 8))", flanks.format(step=18, h=-4))
    label = prog("Draw(Top, Rectangle, P=(-4, 0, 0), G=(2, 8, 10))")
    assert torch.equal(execute(read), execute(label))
    got = tops_between_flanks_as_one(read)
    assert torch.equal(execute(got), execute(label))
    assert torch.equal(settle_programs(got), settle_programs(label))
    assert torch.equal(settle_programs(read), settle_programs(label))
    # flanks one voxel higher (arms stand above a seat) or stepping off centre stay
    for other in (flanks.format(step=18, h=-3), flanks.format(step=17, h=-4)):
        b = prog("Draw(Top, Square, P=(-4, 0, 0), G=(2, 8))", other)
        assert torch.equal(tops_between_flanks_as_one(b), b)
    # overlapping flanks join as well: bars reaching one voxel into the seat
    over = prog("Draw(Top, Square, P=(-4, 0, 0), G=(2, 8))",
                "For(2, Translation, u=(0, 0, 17))\n  Draw(HorizontalBar, Cuboid, P=(-4, -8, -10), G=(2, 16, 3))\nEndFor")
    assert torch.equal(execute(tops_between_flanks_as_one(over)), execute(label))
    assert torch.equal(tops_between_flanks_as_one(over)[:, 0, 0], label[:, 0, 0])


BEAMED_ARMS = """
Draw(Top, Circle, P=(-1, 0, 0), G=(1, 11))
Draw(Support, Cylinder, P=(-10, 0, 0), G=(9, 3))
Draw(Base, Square, P=(-11, 0, 0), G=(1, 7))
{arms}
Draw(Back, Cuboid, P=(0, 6, -8), G=(12, 2, 16, 2))
"""


@pytest.mark.parametrize("loops", [True, False])
def test_bars_between_beams_as_one_bar(loops):
    # stream-22 chair 3547 as the budget pair read it: each arm's bar a shorter bar
    # between two chair beams at its ends (and a lone arm of it, alike)
    from img2prog.search import bars_between_beams_as_one

    def arms(bar, beams):
        if loops:
            return (f"For(2, Translation, u=(0, 0, 13))\n  {bar}\nEndFor\n" + (
                f"For(2, Translation, u=(0, 11, 0))\n  For(2, Translation, u=(0, 0, 13))\n    {beams}\n"
                "  EndFor\nEndFor" if beams else ""))
        return f"{bar}\n" + (f"For(2, Translation, u=(0, 11, 0))\n  {beams}\nEndFor" if beams else "")

    beam = "Draw(ChairBeam, Cuboid, P=(1, -7, -7), G=(2, 2, 1))"
    label = _text(BEAMED_ARMS.format(arms=arms("Draw(HorizontalBar, Cuboid, P=(1, -7, -7), G=(2, 13, 1))", "")))
    read = _text(BEAMED_ARMS.format(arms=arms("Draw(HorizontalBar, Cuboid, P=(1, -5, -7), G=(2, 9, 1))", beam)))
    assert torch.equal(execute(read), execute(label))
    assert torch.equal(bars_between_beams_as_one(read), label)
    assert torch.equal(settle_programs(read), settle_programs(label))
    # beams a voxel off the bar's ends (a gap), or of another height, stay
    gap = _text(BEAMED_ARMS.format(arms=arms("Draw(HorizontalBar, Cuboid, P=(1, -4, -7), G=(2, 7, 1))", beam)))
    tall = _text(BEAMED_ARMS.format(arms=arms("Draw(HorizontalBar, Cuboid, P=(1, -5, -7), G=(2, 9, 1))",
                                              beam.replace("G=(2, 2, 1)", "G=(3, 2, 1)"))))
    for keep in (gap, tall, label):
        assert torch.equal(bars_between_beams_as_one(keep), keep)


# held-out shapes of the budget pair read as other programs drawing the same voxels:
# (the rule, the label, the reading)
SAME_DRAWING = {
    "column roles, a base read as the seat (stream-25 chair 232)": (
        "order_column_roles",
        "Draw(Top, Circle, P=(-9, -1, 0), G=(9, 7))\nDraw(Base, Square, P=(-11, -1, 0), G=(2, 7))\n{arms}",
        "Draw(Top, Square, P=(-11, -1, 0), G=(2, 7))\nDraw(Support, Cylinder, P=(-9, -1, 0), G=(9, 7))\n{arms}"),
    "column roles, support and base swapped (stream-26 chair 4603)": (
        "order_column_roles",
        "Draw(Top, Square, P=(-10, 0, 0), G=(5, 7))\nDraw(Support, Cuboid, P=(-11, 0, 0), G=(1, 6))\n"
        "Draw(Base, Circle, P=(-13, 0, 0), G=(2, 7))\n{arms}",
        "Draw(Top, Square, P=(-10, 0, 0), G=(5, 7))\nDraw(Support, Cylinder, P=(-13, 0, 0), G=(2, 7))\n"
        "Draw(Base, Square, P=(-11, 0, 0), G=(1, 6))\n{arms}"),
    # (its back a layer shorter than the chair's, 12 and 13 layers for 13 and 14: from
    # the odd a1 start 5, the reference's rint(g / t * k + s1) rounds the 14-layer back's
    # exact half at layer 7 up, and the two backs would no longer draw alike)
    "a seat short of the back drawn down beside it (stream-26 chair 2513)": (
        "seats_under_backs",
        "Draw(Top, Rectangle, P=(-1, 2, 0), G=(1, 5, 7))\nDraw(Support, Cuboid, P=(-10, 2, 0), G=(9, 1))\n"
        "Draw(Back, Cuboid, P=(0, 5, -7), G=(12, 2, 14, 1))",
        "Draw(Top, Rectangle, P=(-1, 1, 0), G=(1, 4, 7))\nDraw(Support, Cuboid, P=(-10, 2, 0), G=(9, 1))\n"
        "Draw(Back, Cuboid, P=(-1, 5, -7), G=(13, 2, 14, 1))"),
    "four legs as a diagonal pair and two beams (stream-25 chair 2410)": (
        "grid_diagonal_copies",
        "Draw(Top, Square, P=(0, 0, 0), G=(2, 6))\nFor(2, Translation, u=(0, 11, 0))\n"
        "  For(2, Translation, u=(0, 0, 11))\n    Draw(Leg, Cuboid, P=(-11, -6, -6), G=(11, 1, 1))\n  EndFor\nEndFor",
        "Draw(Top, Square, P=(0, 0, 0), G=(2, 6))\nFor(2, Translation, u=(0, 11, 11))\n"
        "  Draw(Leg, Cuboid, P=(-11, -6, -6), G=(11, 1, 1))\nEndFor\n"
        "Draw(ChairBeam, Cuboid, P=(-11, -6, 5), G=(11, 1, 1))\nDraw(ChairBeam, Cuboid, P=(-11, 5, -6), G=(11, 1, 1))"),
    "a bar along the seat's back edge read as a beam (stream-27 chair 998)": (
        "long_beams_as_bars",
        "Draw(Top, Square, P=(-2, 1, 0), G=(2, 11))\nDraw(HorizontalBar, Cuboid, P=(-11, 11, -11), G=(2, 1, 22))",
        "Draw(Top, Square, P=(-2, 1, 0), G=(2, 11))\nDraw(ChairBeam, Cuboid, P=(-11, 11, -11), G=(2, 1, 22))"),
    "an arm's bar with one beam inside it and one past its end (stream-27 chair 2536)": (
        "bars_between_beams_as_one",
        "Draw(Top, Circle, P=(-5, 0, 0), G=(3, 7))\nFor(2, Translation, u=(0, 0, 6))\n"
        "  Draw(HorizontalBar, Cuboid, P=(-1, -5, -4), G=(2, 9, 2))\nEndFor",
        "Draw(Top, Circle, P=(-5, 0, 0), G=(3, 7))\nFor(2, Translation, u=(0, 0, 6))\n"
        "  Draw(HorizontalBar, Cuboid, P=(-1, -5, -4), G=(2, 8, 2))\nEndFor\nFor(2, Translation, u=(0, 6, 0))\n"
        "  For(2, Translation, u=(0, 0, 6))\n    Draw(ChairBeam, Cuboid, P=(-1, -3, -4), G=(2, 1, 2))\n  EndFor\nEndFor"),
    "a seat as a square a bar narrower and a bar pair, one copy inside it (stream-34 chair 3022)": (
        "tops_between_flanks_as_one",
        "Draw(Top, Rectangle, P=(1, 0, 0), G=(1, 6, 7))\nFor(2, Translation, u=(0, 0, 10))\n"
        "  Draw(Leg, Cuboid, P=(-11, -6, -6), G=(12, 2, 2))\nEndFor\nFor(2, Translation, u=(0, 0, 10))\n"
        "  Draw(Leg, Cuboid, P=(-11, 4, -6), G=(22, 2, 2))\nEndFor\nDraw(Back, Cuboid, P=(6, 4, -4), G=(5, 2, 8, 0))",
        "Draw(Top, Square, P=(1, 0, -1), G=(1, 6))\nFor(2, Translation, u=(0, 0, 10))\n"
        "  Draw(Leg, Cuboid, P=(-11, -6, -6), G=(12, 2, 2))\nEndFor\nFor(2, Translation, u=(0, 0, 10))\n"
        "  Draw(Leg, Cuboid, P=(-11, 4, -6), G=(22, 2, 2))\nEndFor\nFor(2, Translation, u=(0, 0, 11))\n"
        "  Draw(HorizontalBar, Cuboid, P=(1, -6, -6), G=(1, 12, 2))\nEndFor\n"
        "Draw(Back, Cuboid, P=(6, 4, -4), G=(5, 2, 8, 0))"),
    "rear posts as rear legs, the back's sides and beams on them (stream-40 chair 1389)": (
        "rear_legs_up_as_posts",
        "Draw(Top, Square, P=(-2, 0, 0), G=(1, 10))\nFor(2, Translation, u=(0, 0, 19))\n"
        "  Draw(Leg, Cuboid, P=(-12, -10, -10), G=(10, 2, 1))\nEndFor\nFor(2, Translation, u=(0, 0, 19))\n"
        "  Draw(Leg, Cuboid, P=(-12, 8, -10), G=(25, 2, 1))\nEndFor\n"
        "Draw(Back, Cuboid, P=(-1, 8, -9), G=(13, 2, 18, 0))",
        "Draw(Top, Square, P=(-2, 0, 0), G=(1, 10))\nFor(2, Translation, u=(0, 18, 0))\n"
        "  For(2, Translation, u=(0, 0, 19))\n    Draw(Leg, Cuboid, P=(-12, -10, -10), G=(10, 2, 1))\n  EndFor\n"
        "EndFor\nFor(2, Translation, u=(0, 0, 19))\n  Draw(ChairBeam, Cuboid, P=(12, 8, -10), G=(1, 2, 1))\nEndFor\n"
        "Draw(Back, Cuboid, P=(-1, 8, -10), G=(13, 2, 20, 0))"),
    "a seat's ends as bars the back cuts short (stream-25 chair 1169)": (
        "tops_between_flanks_as_one",
        "Draw(Top, Rectangle, P=(-1, 0, 0), G=(1, 7, 9))\n{legs}\nDraw(Back, Cuboid, P=(0, 6, -9), G=(13, 1, 18, 0))",
        "Draw(Top, Square, P=(-1, 0, 0), G=(1, 7))\n{legs}\nFor(2, Translation, u=(0, 0, 16))\n"
        "  Draw(HorizontalBar, Cuboid, P=(-1, -7, -9), G=(1, 13, 2))\nEndFor\n"
        "Draw(Back, Cuboid, P=(-1, 6, -9), G=(14, 1, 18, 0))"),
}
_SAME_PARTS = dict(
    arms="For(2, Translation, u=(0, 0, 10))\n  Draw(Sideboard, Cuboid, P=(-2, -1, -7), G=(10, 7, 4))\nEndFor\n"
         "Draw(Back, Cuboid, P=(0, 4, -7), G=(12, 2, 14, 2))",
    legs="For(2, Translation, u=(0, 11, 0))\n  For(2, Translation, u=(0, 0, 17))\n"
         "    Draw(Leg, Cuboid, P=(-12, -6, -9), G=(11, 1, 1))\n  EndFor\nEndFor")


@pytest.mark.parametrize("case", sorted(SAME_DRAWING))
def test_settling_writes_readings_of_the_same_drawing_as_the_label(case):
    import img2prog.search as R

    rule, label, read = SAME_DRAWING[case]
    label, read = (_text(x.format(**_SAME_PARTS)) for x in (label, read))
    assert torch.equal(execute(read), execute(label)) and not torch.equal(settle_programs(label), read)
    step = getattr(R, rule)
    assert not torch.equal(step(read), read)  # the rule moves the reading
    assert torch.equal(execute(step(read)), execute(label))
    assert torch.equal(settle_programs(read), settle_programs(label))
    settled = settle_programs(label)
    assert torch.equal(step(settled), settled)  # and leaves the label as settled


SIDEBOARD_SEAT = """
Draw(Top, {seat}, P=(-3, -2, 0), G=(2, 8{r2}))
For(2, Translation, u=(0, 0, 15))
  Draw(Sideboard, Cuboid, P=(-11, -2, -9), G=({t}, 8, 3))
EndFor
For(2, Translation, u=(0, 0, 11))
  Draw(HorizontalBar, Cuboid, P=(4, -10, -6), G=(1, 16, 1))
EndFor
Draw(Back, Cuboid, P=(2, 5, -6), G=(9, 2, 12, 4))
Draw(BackSupport, Cuboid, P=(-1, 6, -2), G=(3, 1, 4))
"""


def test_side_panels_up_to_the_seat_top_end_under_the_seat_rectangle():
    # stream-23 chair 955 as the budget pair read it: the seat a square between two
    # side panels standing up to its top face; the label's panels end under the seat
    from img2prog.search import tops_between_flanks_as_one

    label = _text(SIDEBOARD_SEAT.format(seat="Rectangle", r2=", 9", t=8))
    read = _text(SIDEBOARD_SEAT.format(seat="Square", r2="", t=10))
    assert torch.equal(execute(read), execute(label))
    assert torch.equal(tops_between_flanks_as_one(read), label)
    assert torch.equal(settle_programs(read), settle_programs(label))
    assert torch.equal(tops_between_flanks_as_one(label), label)
    # panels past the seat's top face are arms beside it: they stay
    above = _text(SIDEBOARD_SEAT.format(seat="Square", r2="", t=11))
    assert torch.equal(tops_between_flanks_as_one(above), above)


STAR_CHAIR = """
Draw(Top, Rectangle, P=(-4, -1, 0), G=(2, 6, 8))
Draw(Support, Cylinder, P=(-11, -1, 0), G=(7, 2))
{spokes}
Draw(Back, Cuboid, P=(-2, 2, -8), G=(15, 3, 16, 2))
"""
SIX_SPOKES = "For(6, Rotation, k=1)\n  Draw(Leg, Line, P=(-12, -1, 0), G=(-12, -1, 7, 1))\nEndFor"


@pytest.mark.parametrize("read", [
    # held-out chair 4026 (stream 22000003) as the budget pair read it: loops of two and three
    "For(2, Rotation, k=1)\n  Draw(Leg, Line, P=(-12, -1, 0), G=(-12, -7, 4, 1))\nEndFor\n"
    "For(3, Rotation, k=1)\n  Draw(Leg, Line, P=(-12, -1, 0), G=(-12, -1, 7, 1))\nEndFor",
    # a loop of five and a lone spoke starting a voxel away (chair 4493 of stream 4000003, alike)
    "Draw(Leg, Line, P=(-12, 0, 0), G=(-12, -1, 7, 1))\n"
    "For(5, Rotation, k=1)\n  Draw(Leg, Line, P=(-12, -1, 0), G=(-12, -1, 7, 1))\nEndFor"])
def test_refit_spokes_writes_a_star_as_one_loop(read):
    from img2prog.search import refit_spokes, spoke_merges

    label = settle_programs(_text(STAR_CHAIR.format(spokes=SIX_SPOKES)))
    wrong = settle_programs(_text(STAR_CHAIR.format(spokes=read)))
    target = execute(label)
    assert float(iou_batch(target, execute(wrong))[0]) < 1
    got = refit_spokes(target, wrong)
    assert torch.equal(settle_programs(got), label)
    # the rewrites: each spoke as one loop of 3 to 6 copies, the spokes near it gone
    cand, own = spoke_merges(wrong)
    assert len(cand) == 2 * len(C.SPOKE_REFIT_COPIES) and bool((own == 0).all())
    assert all(int((c[:, 0, 0] == C.ID_ROTATE).sum() + (c[:, 0, 0] == C.ID_LINE).sum()) == 1 for c in cand)
    # a star drawn right, and a shape the star does not fit (drawn below the refit's IoU), are left alone
    assert torch.equal(refit_spokes(target, label), label)
    far = torch.zeros_like(target)
    far[0, :4, :4, :4] = True
    assert torch.equal(refit_spokes(far, wrong), wrong)


COLUMN_CHAIR = """
{column}
For(2, Translation, u=(0, 0, 11))
  Draw(Sideboard, Cuboid, P=(-13, 0, -7), G=(15, 7, 3))
EndFor
Draw(Back, Cuboid, P=(-5, 3, -7), G=(18, 4, 14, 1))
"""


@pytest.mark.parametrize("read", [
    # held-out chair 2048 (stream 24000003) as the budget pair read it: the support and
    # the base one cylinder, the seat a side panel between the arm panels
    "Draw(Support, Cylinder, P=(-13, 0, 0), G=(3, 7))\nDraw(Sideboard, Cuboid, P=(-10, 0, -4), G=(5, 7, 8))",
    # seat, support and base one part (chair 279 of stream 22000003, alike)
    "Draw(Top, Square, P=(-13, 0, 0), G=(8, 7))"])
def test_refit_columns_splits_merged_seat_support_and_base(read):
    from img2prog.search import refit_columns

    label = settle_programs(_text(COLUMN_CHAIR.format(
        column="Draw(Top, Square, P=(-10, 0, 0), G=(5, 7))\nDraw(Support, Cylinder, P=(-11, 0, 0), G=(1, 6))\n"
               "Draw(Base, Circle, P=(-13, 0, 0), G=(2, 7))")))
    wrong = _text(COLUMN_CHAIR.format(column=read))
    target = execute(label)
    assert 0.98 < float(iou_batch(target, execute(wrong))[0]) < 1
    assert torch.equal(settle_programs(refit_columns(target, wrong)), label)
    # at 16^3 too: two reference units a layer
    small = execute(label, size=16)
    assert float(iou_batch(small, execute(refit_columns(small, wrong), size=16))[0]) >= float(
        iou_batch(small, execute(wrong, size=16))[0])
    # a column drawn right, and a shape drawn worse than the refit's least IoU, are left alone
    assert torch.equal(refit_columns(target, label), label)
    far = torch.zeros_like(target)
    far[0, :4, :4, :4] = True
    assert torch.equal(refit_columns(far, wrong), wrong)


def test_refit_rear_posts_writes_posts_as_rear_legs_under_a_wider_back():
    # held-out chair 913 of stream 36000003 as the budget pair read it: the rear legs and
    # the back's sides one pair of tall posts, a voxel thicker than the legs, beside a
    # back narrower by them
    from img2prog.search import polish_programs, refit_rear_posts

    bars = ("For(2, Translation, u=(0, 0, 19))\n  Draw(HorizontalBar, Cuboid, P=(-10, -7, -10), G=(1, {r}, 1))\n"
            "EndFor\nFor(2, Translation, u=(0, 15, 0))\n  Draw(HorizontalBar, Cuboid, P=(-10, -8, -9), G=(1, 1, 18))\n"
            "EndFor\n")
    label = settle_programs(_text(
        "Draw(Top, Rectangle, P=(-5, 0, 0), G=(2, 8, 10))\nFor(2, Translation, u=(0, 15, 0))\n"
        "  For(2, Translation, u=(0, 0, 19))\n    Draw(Leg, Cuboid, P=(-12, -8, -10), G=(7, 1, 1))\n  EndFor\nEndFor\n"
        + bars.format(r=14) + "Draw(Back, Cuboid, P=(-3, 6, -10), G=(15, 2, 20, 0))"))
    wrong = _text(
        "Draw(Top, Rectangle, P=(-5, 0, 0), G=(2, 8, 10))\nFor(2, Translation, u=(0, 0, 19))\n"
        "  Draw(Leg, Cuboid, P=(-12, -8, -10), G=(7, 1, 1))\nEndFor\nFor(2, Translation, u=(0, 0, 19))\n"
        "  Draw(Leg, Cuboid, P=(-12, 6, -10), G=(24, 2, 1))\nEndFor\n"
        + bars.format(r=13) + "Draw(Back, Cuboid, P=(-3, 6, -9), G=(15, 2, 18, 0))")
    target = execute(label)
    before = float(iou_batch(target, execute(wrong))[0])
    fit = refit_rear_posts(target, wrong)
    assert float(iou_batch(target, execute(fit))[0]) > before
    assert torch.equal(settle_programs(polish_programs(target, fit)), label)
    # a chair drawn right, and one without a back at the posts, are left alone
    assert torch.equal(refit_rear_posts(target, label), label)
    no_back = wrong.clone()
    no_back[no_back[..., 0] == C.ID_BACK] = 0
    assert torch.equal(refit_rear_posts(target, no_back), no_back)


REFIT_READINGS = {
    # held-out chair 49 of stream 33000003 as the budget pair read it: the one-layer
    # square support written as a third layer of the disc base under it (IoU 0.979:
    # the disc's rim around the square, the square's corners outside the disc)
    "a thin support inside a thicker base (stream-33 chair 49)": (
        "refit_columns", C.COLUMN_REFIT_MIN_IOU, 0.98,
        "Draw(Top, Square, P=(-10, -1, 0), G=(5, 8))\n{x}\nFor(2, Translation, u=(0, 0, 12))\n"
        "  Draw(Sideboard, Cuboid, P=(-5, -2, -8), G=(5, 7, 4))\nEndFor\n"
        "Draw(Back, Cuboid, P=(-5, 5, -8), G=(18, 2, 16, 2))",
        "Draw(Support, Cuboid, P=(-11, -1, 0), G=(1, 6))\nDraw(Base, Circle, P=(-13, -1, 0), G=(2, 8))",
        "Draw(Base, Circle, P=(-13, -1, 0), G=(3, 8))"),
    # chair 316 of stream 40000003: a 2 x 2 grid's rear pair of legs and the gap between them one board
    "a grid's rear pair as one board (stream-40 chair 316)": (
        "refit_rear_pairs", 0.0, 1.0,
        "Draw(Top, Circle, P=(-6, -1, 0), G=(3, 6))\n{x}\nFor(2, Translation, u=(0, 0, 4))\n"
        "  Draw(HorizontalBar, Cuboid, P=(-12, -4, -3), G=(1, 6, 2))\nEndFor\n"
        "Draw(Back, Cuboid, P=(-3, 0, -4), G=(16, 3, 8, 4))",
        "For(2, Translation, u=(0, 5, 0))\n  For(2, Translation, u=(0, 0, 4))\n"
        "    Draw(Leg, Cuboid, P=(-11, -4, -3), G=(5, 1, 2))\n  EndFor\nEndFor",
        "For(2, Translation, u=(0, 0, 4))\n  Draw(Leg, Cuboid, P=(-11, -4, -3), G=(5, 1, 2))\nEndFor\n"
        "Draw(HorizontalBar, Cuboid, P=(-11, 1, -3), G=(5, 1, 6))"),
    # chair 1547 of stream 38000003: a star's spoke a voxel off at both ends, neither move
    # alone raising the IoU
    "a spoke a voxel off at both ends (stream-38 chair 1547)": (
        "refit_lines", 0.0, 1.0,
        "Draw(Top, Rectangle, P=(-5, -1, 0), G=(2, 8, 10))\nDraw(Support, Cuboid, P=(-11, -1, 0), G=(6, 2))\n"
        "For(6, Rotation, k=1, axis=a0)\n  {x}\nEndFor\n"
        "For(2, Translation, u=(0, 0, 14))\n  Draw(HorizontalBar, Cuboid, P=(1, -10, -8), G=(1, 15, 2))\nEndFor\n"
        "Draw(Back, Cuboid, P=(0, 5, -8), G=(13, 2, 16, 4))",
        "Draw(Leg, Line, P=(-11, -1, 0), G=(-11, -7, 6, 1))",
        "Draw(Leg, Line, P=(-10, -1, 0), G=(-12, -7, 6, 1))"),
}


@pytest.mark.parametrize("case", sorted(REFIT_READINGS))
def test_refits_write_held_out_readings_as_their_label(case):
    """A held-out shape as the budget pair read it: drawn with an IoU in [least, below),
    the refit turns the reading into the label, and leaves the label alone."""
    import img2prog.search as R

    rule, least, below, program, truth, read = REFIT_READINGS[case]
    label = settle_programs(_text(program.format(x=truth)))
    wrong = _text(program.format(x=read))
    target = execute(label)
    assert least <= float(iou_batch(target, execute(wrong))[0]) < below
    refit = getattr(R, rule)
    assert torch.equal(settle_programs(refit(target, wrong)), label)
    assert torch.equal(refit(target, label), label)


MISSED_STAR_CHAIR = """
Draw(Top, Square, P=(-5, 1, 0), G=(2, 11))
Draw(Support, Cuboid, P=(-10, 1, 0), G=(5, 2))
{star}
For(2, Translation, u=(0, 0, 21))
  Draw(HorizontalBar, Cuboid, P=(0, -11, -11), G=(2, 21, 1))
EndFor
Draw(Back, Cuboid, P=(-3, 10, -11), G=(15, 2, 22, 0))
"""


def test_add_missed_stars_draws_a_star_of_thin_spokes_under_the_support():
    # held-out chair 1563 (stream 23000003) as the budget pair read it: no star, its
    # three spokes two groups of missing voxels no box fits
    from img2prog.search import add_missed_stars, refit_lines

    star = "For(3, Rotation, k=1)\n  Draw(Leg, Line, P=(-10, 1, 0), G=(-11, -4, 5, 1))\nEndFor"
    label = settle_programs(_text(MISSED_STAR_CHAIR.format(star=star)))
    read = _text(MISSED_STAR_CHAIR.format(star=""))
    target = execute(label)
    assert 0.95 < float(iou_batch(target, execute(read))[0]) < 1
    got = refit_lines(target, add_missed_stars(target, read))
    assert torch.equal(settle_programs(got), label)
    # a program drawing its shape, one with a star already, or with no support or base, stays
    assert torch.equal(add_missed_stars(target, label), label)
    other = settle_programs(_text(MISSED_STAR_CHAIR.format(star=star.replace("-4, 5", "-3, 5"))))
    assert torch.equal(add_missed_stars(target, other), other)
    bare = _text(MISSED_STAR_CHAIR.format(star="").replace("Draw(Support, Cuboid", "Draw(Top, Square"))
    assert torch.equal(add_missed_stars(target, bare), bare)


def test_refit_spokes_turns_a_star_written_from_its_second_spoke():
    # held-out chair 3683 (stream 24000003) as the budget pair read it, alike: the six
    # spokes drawn from the second, whose rounded copies are not the label's
    from img2prog.search import refit_spokes, spoke_turns

    label = settle_programs(_text(STAR_CHAIR.format(spokes=SIX_SPOKES)))
    second = SIX_SPOKES.replace("G=(-12, -1, 7, 1)", "G=(-12, -7, 4, 1)")
    wrong = settle_programs(_text(STAR_CHAIR.format(spokes=second)))
    target = execute(label)
    assert 0.9 < float(iou_batch(target, execute(wrong))[0]) < 1
    assert torch.equal(settle_programs(refit_spokes(target, wrong)), label)
    # the turns: copies 1 to 5 of the spoke, the second of the label's among them
    cand, own = spoke_turns(label)
    assert len(cand) == 5 and bool((own == 0).all())
    assert any(torch.equal(settle_programs(c[None]), wrong) for c in cand)
    # a loop of three turns twice; programs without a rotation loop give none
    three = _text(STAR_CHAIR.format(spokes=SIX_SPOKES.replace("For(6", "For(3")))
    assert len(spoke_turns(three)[0]) == 2
    assert len(spoke_turns(_text(STAR_CHAIR.format(spokes="")))[0]) == 0
