"""The shape-program DSL: AST, text and JSON forms, the reference's integer encodings."""
from img2prog.dsl.encoding import from_blocks, from_labels, to_blocks, to_labels
from img2prog.dsl.program import Draw, For, Program, Statement, validate
from img2prog.dsl.text import format_program, parse_program

__all__ = ["Draw", "For", "Program", "Statement", "validate", "parse_program", "format_program",
           "to_labels", "from_labels", "to_blocks", "from_blocks"]
