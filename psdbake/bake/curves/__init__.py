"""The sample and curves stages: clip frames, tolerance-bounded key reduction, and a bake
read back from the file."""
