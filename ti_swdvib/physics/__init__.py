"""Cell physics as Taichi functions: the bond law, the corner term, the force pass."""
