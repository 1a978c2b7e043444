"""Measurements on demonstrations and policies: joint fidelity and stochasticity analysis."""
