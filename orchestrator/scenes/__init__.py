"""The scenes: one module per scene (compress for settle and compress, bulge, elbow), on
the filler's common physics (filler) and the tube beside it (coupled)."""
