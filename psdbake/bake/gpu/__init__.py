"""``output.live``: the live outputs written after the metadata block (the
KHR_interactivity graph, and with ``gpu`` the exact WPSD tables for a vertex shader)."""
