"""The paper's experiments end to end: the reproduction grid and its report."""
