"""Measuring a trained policy in its task: seeded rollouts, success as each task family reports it, and the
scores computed from them."""
