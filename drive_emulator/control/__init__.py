"""Digital servo loops and trajectory / excitation generators (pure)."""
