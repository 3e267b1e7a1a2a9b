"""Real Crazyflie flights (a NanoBench subset shipped as package data) and the models compared on them.

``flights`` (loader, schema checks, converter, split), ``fit`` (nominal and fitted physics), ``learn``
(the paper's network and the residual network on real data), ``openloop`` (horizon comparison), ``study``
(notebook 05's driver).
"""
