"""Pictures of voxel grids and shape programs (OpenCV only, no matplotlib)."""
from img2prog.vis.voxels import DEFAULT_PALETTE, render_grid, render_voxels, save_png

__all__ = ["DEFAULT_PALETTE", "render_grid", "render_voxels", "save_png"]
