"""Simulation: :func:`~forcectl.sim.experiment.build` assembles a scenario's parts, :func:`~forcectl.sim.loop.simulate`
runs the sampled loop (plant between samples, controller at each sample), and
:func:`~forcectl.sim.experiment.run` ties them to the output folder."""
