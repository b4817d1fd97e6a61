"""The paper's complex grid world: pure JAX environment, exact model, Gymnasium edge, task suites.

Importing this package registers ``btlt/GridWorld-v0`` with Gymnasium.
"""

from btlt_ppl.envs.exact import (
    RewardMoments,
    RewardOutcomes,
    expected_reward,
    reward_moments,
    reward_outcomes,
    transition_probabilities,
)
from btlt_ppl.envs.grid import (
    BACKWARD,
    BACKWARD_REWARD,
    FORWARD,
    NUM_ACTIONS,
    NUM_HEADINGS,
    NUM_OUTCOMES,
    TURN_LEFT,
    TURN_RIGHT,
    WALL_REWARD,
    EnvParams,
    EnvState,
    GridWorld,
)
from btlt_ppl.envs.gym_env import ENV_ID, GridWorldEnv, register_envs
from btlt_ppl.envs.suites import (
    TaskSuite,
    check_mgmdp,
    four_corner_suite,
    single_goal_suite,
    stack_tasks,
    two_goal_suite,
)

register_envs()

__all__ = [
    "BACKWARD",
    "BACKWARD_REWARD",
    "ENV_ID",
    "FORWARD",
    "NUM_ACTIONS",
    "NUM_HEADINGS",
    "NUM_OUTCOMES",
    "TURN_LEFT",
    "TURN_RIGHT",
    "WALL_REWARD",
    "EnvParams",
    "EnvState",
    "GridWorld",
    "GridWorldEnv",
    "RewardMoments",
    "RewardOutcomes",
    "TaskSuite",
    "check_mgmdp",
    "expected_reward",
    "four_corner_suite",
    "register_envs",
    "reward_moments",
    "reward_outcomes",
    "single_goal_suite",
    "stack_tasks",
    "transition_probabilities",
    "two_goal_suite",
]
