"""MuJoCo arm tasks (Reach, PushPen, PickPlace): a grid-stepped mocap tool with two friction fingers.

Imported lazily by Gymnasium through the entry points in `stochact.envs`.
"""
