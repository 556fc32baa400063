"""Byte formats shared by `sim` and `rig` (peers that may not import each other)."""
