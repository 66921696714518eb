"""Experiment runner: configs, runs, HDF5 records, checkpoints, plots."""
