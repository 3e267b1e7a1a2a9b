"""Foundation: errors, CF2X parameters and constants, rotations, the drone state, aerodynamic formulas, file I/O."""
