"""Program search around the generator's output, scored by the symbolic executor.

The stages, in the order inference runs them (:func:`img2prog.search.decoding.infer`):

* :mod:`.refinement`, while decoding: the least certain arguments of each block tried
  at the generator's second choice (:func:`refine_blocks`);
* :mod:`.decoding`: greedy decoding with refinement, retries from the least certain
  blocks, decoding again without refinement, appending decode, and the second generator's
  rescue of shapes still not drawn exactly;
* :mod:`.polish`: hill climbing on IoU by one-voxel edits and block drops
  (:func:`polish_programs`), and from edits that keep the IoU (:func:`sidestep_programs`);
* :mod:`.refits`: several arguments of one kind of part changed together (tilted backs,
  segments, loops, stars, seat columns, rear posts, bars on beams, missed parts);
* :mod:`.canonical`: of the programs drawing the same voxels, one canonical program
  (:func:`settle_programs`, the ordered table :data:`REWRITES`).  The drawing never changes.
"""
from __future__ import annotations

from img2prog.search.canonical import REWRITES, Rewrite, settle_programs
from img2prog.search.canonical.hidden import (drop_hidden_blocks, lower_hidden_tops, lower_shared_faces,
                                              raise_hidden_bottoms, raise_tilted_bottoms, retract_hidden_ends,
                                              retract_hidden_pair_ends, shrink_hidden_centred,
                                              square_hidden_rectangles, trim_hidden_copies, widen_tops_on_supports)
from img2prog.search.canonical.merges import (backs_between_posts_as_one, bars_between_beams_as_one,
                                              merge_looped_boxes, merge_side_by_side_parts, merge_stacked_parts,
                                              merge_touching_copies, nest_shifted_copies, tops_between_flanks_as_one)
from img2prog.search.canonical.order import (order_nested_steps, sort_blocks, stack_ids_upward,
                                             start_rotations_first, unwrap_single_loops)
from img2prog.search.canonical.parts import (give_corners_to_a2_bars, grid_diagonal_copies, grid_rear_posts,
                                             long_beams_as_bars, order_column_roles, rear_legs_up_as_posts,
                                             seats_beside_arm_panels, seats_under_backs, seats_under_backs_as_tops,
                                             split_bar_chains_at_legs, square_discs, stand_legs_on_bars,
                                             straighten_steps, thick_bars_as_sideboards, thin_supports_as_bases)
from img2prog.search.common import first_best
from img2prog.search.polish import polish_programs, sidestep_programs
from img2prog.search.refinement import refine_blocks
from img2prog.search.refits import (add_missed_stars, missed_parts, refit_backs, refit_bars_on_beams, refit_columns,
                                    refit_lines, refit_loops, refit_rear_pairs, refit_rear_posts, refit_spokes,
                                    spoke_merges, spoke_turns)
