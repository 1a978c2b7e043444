"""The policy and its parts: observation and action spaces, the observation encoder, the action representation
(bins, chunks, history) and the heads that model the joint action distribution."""
