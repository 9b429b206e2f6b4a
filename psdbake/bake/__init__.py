"""psdbake.bake."""
