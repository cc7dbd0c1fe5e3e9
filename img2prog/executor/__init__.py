"""Program execution: the symbolic voxel executor and program/voxel meshes."""
from img2prog.executor.symbolic import draw_primitives, execute, unroll, unroll_blocks

__all__ = ["execute", "unroll", "unroll_blocks", "draw_primitives"]
