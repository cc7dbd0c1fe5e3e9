"""File input/output of img2prog: voxel grids and Pix3D annotations (Pix3D: CC BY 4.0)."""
from img2prog.io.voxels import (
    Pix3DEntry,
    downsample,
    load_pix3d_entries,
    load_shape,
    load_voxels,
    normalize_to_frame,
    save_binvox,
    save_voxels,
)

__all__ = [
    "Pix3DEntry",
    "downsample",
    "load_pix3d_entries",
    "load_shape",
    "load_voxels",
    "normalize_to_frame",
    "save_binvox",
    "save_voxels",
]
