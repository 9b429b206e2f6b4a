"""The targets stage: POSITION/NORMAL/TANGENT deltas per target, streamed, and the
normal recipe detected from the stored normals."""
