"""The spec stage's inputs: the spec's pydantic model, its YAML loading and schema docs, and
the rig it binds to (`rigging`)."""
