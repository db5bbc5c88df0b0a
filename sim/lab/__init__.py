"""The laboratory around the simulator: running many seeds, statistics, evaluation,
certification, plots, the controller catalogue and the command-line plumbing of the scripts.

Nothing here is imported by a controller; importing a module of ``sim.lab`` imports no
plotting library (:mod:`sim.lab.plot` is the only module that needs matplotlib).
"""
