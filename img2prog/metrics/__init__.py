"""Shape metrics: IoU, Chamfer distance, EMD (Pix3D protocol; Pix3D: CC BY 4.0), stability, connectivity."""
from img2prog.metrics.shape import (
    chamfer_distance,
    chamfer_points,
    emd,
    emd_points,
    iou,
    iou_batch,
    is_connected,
    is_stable,
    normalize_points,
    shape_metrics,
    surface_points,
)

__all__ = [
    "chamfer_distance",
    "chamfer_points",
    "emd",
    "emd_points",
    "iou",
    "iou_batch",
    "is_connected",
    "is_stable",
    "normalize_points",
    "shape_metrics",
    "surface_points",
]
