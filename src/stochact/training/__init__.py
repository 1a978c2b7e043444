"""Fitting a policy to demonstrations: the loop, its checkpoints, held-out validation, weight averaging and
training across processes."""
