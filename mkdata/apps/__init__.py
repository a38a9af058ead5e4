"""Applications on decomposed portraits: makeup transfer, editing (interpolation, removal,
relighting) and textured-mesh export."""
