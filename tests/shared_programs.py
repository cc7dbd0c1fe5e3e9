"""Program texts several test modules share (tests/ is on sys.path: its conftest.py)."""

# a table (a top and four legs in two translation loops) the CLI, export and serve tests share
TABLE = """\
Draw(Top, Rectangle, P=(7, 0, 0), G=(2, 10, 12))
For(2, Translation, u=(0, 0, 20))
  For(2, Translation, u=(0, 16, 0))
    Draw(Leg, Cuboid, P=(-16, -9, -11), G=(23, 2, 2))
  EndFor
EndFor
"""
