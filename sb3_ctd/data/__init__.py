"""Data shipped with the package: a trained CTDUL policy for SPBMaze (see examples/quickstart.py)."""
