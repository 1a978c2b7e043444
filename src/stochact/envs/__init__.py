"""Benchmark tasks, registered with Gymnasium when `stochact` is imported.

Entry points are resolved lazily by `gymnasium.make`, so importing stochact does not import MuJoCo.
"""

import gymnasium

from stochact.envs.trust import DEFAULT_TRUSTED_MODULES, check_env_id, make_env, module_of

# 5 Hz control, as in the paper; episode limits sized so the demonstrators finish with room to spare.
_TASKS = {
    "stochact/Reach-v0": ("stochact.envs.arm.reach:ReachEnv", 60),
    "stochact/PushPen-v0": ("stochact.envs.arm.push_pen:PushPenEnv", 120),
    "stochact/PickPlace-v0": ("stochact.envs.arm.pick_place:PickPlaceEnv", 120),
    "stochact/DriveStraight-v0": ("stochact.envs.car.drive_straight:DriveStraightEnv", 150),
    "stochact/LineFollow-v0": ("stochact.envs.car.line_follow:LineFollowEnv", 600),
    # A real Dobot Magician and an overhead camera with the arm tasks' spaces (docs/real-arm.md).
    "stochact/DobotReal-v0": ("stochact.robots.env:DobotRealEnv", 300),
}

for _env_id, (_entry_point, _max_steps) in _TASKS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(id=_env_id, entry_point=_entry_point, max_episode_steps=_max_steps)

TASK_IDS: tuple[str, ...] = tuple(_TASKS)

__all__ = ["DEFAULT_TRUSTED_MODULES", "TASK_IDS", "check_env_id", "make_env", "module_of"]
