"""Section 2.7: heightmap G -> millimetres (compression, size, base, tactile limits)."""
