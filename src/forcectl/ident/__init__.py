"""Identification of a robot's dynamic parameters from its own logs (beyond the paper; docs/identify.md).

* :mod:`~forcectl.ident.excitation` — the Fourier excitation trajectory and its design;
* :mod:`~forcectl.ident.regressor` — the joint-torque regressor with friction, the base parameters;
* :mod:`~forcectl.ident.filtering` — offline zero-phase filtering and differentiation;
* :mod:`~forcectl.ident.fit` — least squares, the physically consistent fit, the identified model;
* :mod:`~forcectl.ident.report` — the parameter table, the torque figure, a simulated run's true model.
"""
