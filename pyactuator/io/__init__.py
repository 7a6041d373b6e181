"""Reading and writing files: measurement / result CSV (``measurement``, ``csvout``), drive
reconstruction from a measured voltage (``drive``), JSON results (``jsonout``: one sanitiser,
atomic writes).

This room sits just above ``model``: solvers, analyses, fits and the CLI write through it,
and it imports nothing above ``model``.
"""
