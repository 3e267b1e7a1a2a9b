"""quadmppi: MPPI control of a Crazyflie 2.x with learned neural-network dynamics."""

import os as _os

# crazyflow (the optional external world, quadmppi.sim.crazyflow) needs scipy in its array-API mode, which scipy reads
# once, when it is first imported; set here, before any of our code imports scipy, so that a process that flew another
# world first can still build a crazyflow world. Our scipy calls (expm, solve_continuous_lyapunov, lfilter,
# savgol_filter, Rotation) give the same bits in both modes (checked on numpy inputs).
_os.environ.setdefault("SCIPY_ARRAY_API", "1")

__version__ = "0.1.0"
