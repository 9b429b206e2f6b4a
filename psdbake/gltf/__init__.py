"""psdbake.gltf."""
