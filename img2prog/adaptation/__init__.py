"""Adapting the program generator to real shapes: guided adaptation and self-training
(``img2prog adapt``), and the evaluation on them (``img2prog evaluate real``)."""
from img2prog.adaptation.shapes import adaptation_shapes, pix3d_name
from img2prog.adaptation.training import METHODS, PRESETS, AdaptConfig, adapt

__all__ = ["AdaptConfig", "PRESETS", "METHODS", "adapt", "adaptation_shapes", "pix3d_name"]
