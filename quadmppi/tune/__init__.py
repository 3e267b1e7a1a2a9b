"""MPPI tuned by search: Ray Tune + Optuna TPE over K, T, sigma, ESS and Q's blocks (``python -m quadmppi.tune``)."""
