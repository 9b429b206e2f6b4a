"""The front ends: the typer CLI, one module per command (inspect, pose, diff, build tools)
and their terminal rendering. Nothing here holds bake logic; it parses, calls, prints."""
