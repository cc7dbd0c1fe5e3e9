"""The canonical form: of the programs drawing the same voxels, the one written.

Template labels are given it (:func:`img2prog.data.programs.sample_blocks`) and inference
ends with it, so that programs drawing the same voxels compare equal where no input could
tell them apart.  It is an ordered table of named rewrites, :data:`REWRITES`, each a
function ``(B, K, 3, 8) -> same`` that writes one kind of reading one way and never
changes a drawing; :func:`settle_programs` applies the table in order, pass after pass,
until no program changes.  The order matters where a rewrite keeps the earlier of two
blocks or where one rewrite's output is another's input (bottoms rise before panels are
stood on seats).  By role:

* :mod:`.hidden`: hidden blocks dropped, hidden faces moved to where parts meet;
* :mod:`.merges`: parts and loops that draw as one part written as that part;
* :mod:`.parts`: parts written as the part a template would use (thick bars as
  sideboards, thin supports on the floor as bases, seats under backs, column roles);
* :mod:`.order`: loops unwrapped and ordered, IDs stacked upward, rotations started at
  their least angle, blocks sorted.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from img2prog.core import constants as C
from img2prog.search.canonical.hidden import (drop_hidden_blocks, lower_hidden_tops, lower_shared_faces, raise_hidden_bottoms, raise_tilted_bottoms, retract_hidden_ends, retract_hidden_pair_ends, shrink_hidden_centred, square_hidden_rectangles, trim_hidden_copies, widen_tops_on_supports)
from img2prog.search.canonical.merges import (backs_between_posts_as_one, bars_between_beams_as_one, merge_looped_boxes, merge_side_by_side_parts, merge_stacked_parts, merge_touching_copies, nest_shifted_copies, tops_between_flanks_as_one)
from img2prog.search.canonical.order import (order_nested_steps, sort_blocks, stack_ids_upward, start_rotations_first, unwrap_single_loops)
from img2prog.search.canonical.parts import (give_corners_to_a2_bars, grid_diagonal_copies, grid_rear_posts, long_beams_as_bars, order_column_roles, rear_legs_up_as_posts, seats_beside_arm_panels, seats_under_backs, seats_under_backs_as_tops, split_bar_chains_at_legs, square_discs, stand_legs_on_bars, straighten_steps, thick_bars_as_sideboards, thin_supports_as_bases)


@dataclass(frozen=True)
class Rewrite:
    """One named step of the canonical form: ``fn(blocks, **kw)`` with the keywords in
    ``takes`` (of ``size``, the grid, and ``drawn``, each program's packed drawing)."""

    fn: Callable[..., torch.Tensor]
    takes: tuple[str, ...] = ("size", "drawn")

    @property
    def name(self) -> str:
        return self.fn.__name__

    def __call__(self, blocks: torch.Tensor, *, size: int, drawn: torch.Tensor) -> torch.Tensor:
        given = {"size": size, "drawn": drawn}
        return self.fn(blocks, **{k: given[k] for k in self.takes})


REWRITES: tuple[Rewrite, ...] = (
    Rewrite(drop_hidden_blocks, ("size",)),
    Rewrite(straighten_steps),
    Rewrite(grid_diagonal_copies),
    Rewrite(lower_hidden_tops),
    Rewrite(raise_hidden_bottoms),
    Rewrite(raise_tilted_bottoms),
    # after bottoms rise: panels starting inside a seat stand on it, and a seat's
    # sides are square only where what stands beside it hides them
    Rewrite(square_hidden_rectangles),
    Rewrite(widen_tops_on_supports),
    Rewrite(seats_beside_arm_panels),
    Rewrite(retract_hidden_ends),
    Rewrite(retract_hidden_pair_ends),
    Rewrite(shrink_hidden_centred),
    Rewrite(lower_shared_faces),
    Rewrite(merge_stacked_parts),
    Rewrite(merge_side_by_side_parts),
    Rewrite(backs_between_posts_as_one),
    Rewrite(rear_legs_up_as_posts),
    Rewrite(tops_between_flanks_as_one),
    Rewrite(bars_between_beams_as_one),
    Rewrite(seats_under_backs),
    Rewrite(merge_looped_boxes),
    Rewrite(merge_touching_copies),
    Rewrite(nest_shifted_copies),
    Rewrite(give_corners_to_a2_bars),
    Rewrite(split_bar_chains_at_legs),
    Rewrite(stand_legs_on_bars),
    Rewrite(grid_rear_posts),
    Rewrite(square_discs),
    Rewrite(order_column_roles),
    Rewrite(thin_supports_as_bases),
    Rewrite(seats_under_backs_as_tops),
    Rewrite(long_beams_as_bars),
    Rewrite(thick_bars_as_sideboards),
    Rewrite(trim_hidden_copies),
    Rewrite(unwrap_single_loops, ()),
    Rewrite(order_nested_steps, ()),
    Rewrite(stack_ids_upward, ()),
    Rewrite(start_rotations_first, ("size",)),
)
"""The canonical form's rewrites, in the order each pass of :func:`settle_programs` applies them."""


def settle_programs(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, order: bool = True) -> torch.Tensor:
    """Write programs one way without changing their drawings: each pass applies
    :data:`REWRITES` in order and, with ``order``, :func:`sort_blocks` (before each pass
    too: where a step keeps the earlier of two blocks, the order decides), until no
    program changes or :data:`C.SETTLE_PASSES` passes.  ``order=False`` keeps the blocks
    in the order written (what ``evaluate generator`` reports as ``exact_in_order``).
    (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import execute

    if not len(blocks):
        return blocks.clone()
    blocks = sort_blocks(blocks) if order else blocks.clone()
    drawn = execute(blocks, size=size, packed=True)  # what every step keeps (packed: compared eight times cheaper)
    todo = torch.arange(len(blocks), device=blocks.device)
    for _ in range(C.SETTLE_PASSES):
        before = blocks[todo]
        b, d = before, drawn[todo]
        for step in REWRITES:
            b = step(b, size=size, drawn=d)
        if order:
            b = sort_blocks(b)
        blocks[todo] = b
        todo = todo[(b != before).flatten(1).any(1)]
        if not len(todo):
            break
    return blocks


__all__ = ["REWRITES", "Rewrite", "settle_programs", "sort_blocks", *(r.name for r in REWRITES)]
