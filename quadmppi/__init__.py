"""quadmppi: MPPI control of a Crazyflie 2.x with learned neural-network dynamics."""

__version__ = "0.1.0"
