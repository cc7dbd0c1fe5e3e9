"""Shape metrics: IoU, Chamfer distance, EMD (Pix3D protocol; Pix3D: CC BY 4.0), stability, connectivity."""
import sys
import types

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


class _CallableModule(types.ModuleType):
    """``img2prog.metrics(a, b)`` is :func:`shape_metrics`: the package is the API's
    ``metrics`` function too, so importing the package never hides the function."""

    def __call__(self, reference, prediction, **kwargs):
        return shape_metrics(reference, prediction, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
