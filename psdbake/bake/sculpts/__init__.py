"""Sculpt files: their formats and suffixes, the checks a sculpt passes before it bakes,
and the mesh's weld and seam groups."""
