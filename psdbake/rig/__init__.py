"""psdbake.rig."""
