"""Estimators: what turns raw rates into compensated ones (runs on the vehicle).

``methods`` is the registry the daemon selects from by name (``--method``) and ``filtering``
the per-axis contract every method meets; ``identify`` and ``kalman`` are the paper's
multiscale model and its filter, ``ratekf`` the default ``ms-rate``, ``baselines`` the
reference filters.  Importing this package imports none of them: the registry loads
``ratekf`` and ``baselines`` only when a method needs them.
"""
