"""Demonstration datasets: the robomimic-layout HDF5 store, collection, and synthetic ground-truth problems."""
