"""The experiment simd_pins (see its README.md)."""
