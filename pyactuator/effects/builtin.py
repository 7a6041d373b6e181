"""Built-in physical effects (DESIGN.md section 4 names)."""

from __future__ import annotations
