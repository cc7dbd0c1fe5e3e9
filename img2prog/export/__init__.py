"""Programs out of img2prog: an OpenSCAD script that reads like the program
(:func:`to_scad`), the executed shape's mesh (.obj, .glb) and the program's JSON
(:func:`export_program` writes any of them)."""
from img2prog.export.scad import to_scad
from img2prog.export.files import export_program, export_text

__all__ = ["to_scad", "export_program", "export_text"]
