"""Task suites: reproducible, the paper's layouts, and the MGMDP property."""

import jax
import numpy as np
import pytest

from btlt_ppl.envs.exact import transition_probabilities
from btlt_ppl.envs.grid import GridWorld
from btlt_ppl.envs.suites import (
    DEFAULT_MEAN_RANGE,
    DEFAULT_STD_RANGE,
    TaskSuite,
    check_mgmdp,
    four_corner_suite,
    single_goal_suite,
    stack_tasks,
    two_goal_suite,
)


def leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.mark.parametrize("make", [four_corner_suite, single_goal_suite])
def test_suites_are_reproducible_from_their_seed(make):
    a, b, c = make(6, 0.01, key=3), make(6, 0.01, key=jax.random.key(3)), make(6, 0.01, key=4)
    assert a.world == b.world and leaves_equal(a.params, b.params) and a.names == b.names
    assert not leaves_equal(a.params, c.params)


def test_four_corner_suite_is_the_papers_figure_2():
    suite = four_corner_suite()
    assert suite.num_tasks == 14 and len(set(suite.names)) == 14
    assert set(suite.world.goals) == {(0, 0), (9, 0), (0, 9), (9, 9)} and all(suite.world.absorbing)
    mean, std = np.asarray(suite.params.goal_mean), np.asarray(suite.params.goal_std)
    assert mean.shape == (14, 4) and np.all(np.asarray(suite.params.slip) == 0.01)
    assert DEFAULT_MEAN_RANGE[0] <= mean.min() and mean.max() <= DEFAULT_MEAN_RANGE[1]
    assert DEFAULT_STD_RANGE[0] <= std.min() and std.max() <= DEFAULT_STD_RANGE[1]
    assert len({tuple(row) for row in mean.round(6)}) == 14  # tasks differ
    assert np.all(np.asarray(suite.params.goal_active))


def test_single_goal_suite_has_one_distinct_non_absorbing_goal_per_task():
    suite = single_goal_suite(8, 0.02, key=1)
    active = np.asarray(suite.params.goal_active)
    np.testing.assert_array_equal(active, np.eye(8, dtype=bool))
    assert len(set(suite.world.goals)) == 8 and not any(suite.world.absorbing)
    task = suite.task(3)
    assert np.asarray(task.goal_active).sum() == 1 and float(task.slip) == pytest.approx(0.02)


def test_suite_tasks_share_their_transitions_exactly():
    """The MGMDP property itself, on a world small enough for dense [n, S, A, S] tensors."""
    for suite in (
        four_corner_suite(5, 0.2, key=0, width=4, height=3),
        single_goal_suite(5, 0.2, key=0, width=4, height=3),
    ):
        probs = np.asarray(jax.vmap(transition_probabilities, (None, 0))(suite.world, suite.params))
        assert np.array_equal(probs, np.broadcast_to(probs[0], probs.shape))


def test_two_goal_suite_adds_a_far_corner_goal_to_one_task():
    base = single_goal_suite(3, 0.01, key=0)
    suite = two_goal_suite(base, 1)
    near = base.world.goals[1]
    far = suite.world.goals[-1]
    assert suite.num_tasks == 4 and suite.world.goals[:-1] == base.world.goals
    assert far[0] in (0, 9) and far[1] in (0, 9)
    assert max(abs(far[0] - near[0]), abs(far[1] - near[1])) >= 5
    np.testing.assert_array_equal(
        np.asarray(suite.params.goal_active)[:, -1], [False, False, False, True]
    )
    np.testing.assert_array_equal(
        np.asarray(suite.task(3).goal_mean)[1], np.asarray(base.task(1).goal_mean)[1]
    )
    with pytest.raises(ValueError, match="corner"):
        two_goal_suite(four_corner_suite(2), 0)


def test_check_mgmdp_rejects_different_slips():
    world = GridWorld(3, 3)
    with pytest.raises(ValueError, match="slip"):
        stack_tasks(world, [world.make_params(0.0, 1.0, 1.0), world.make_params(0.1, 1.0, 1.0)])


def test_check_mgmdp_rejects_an_absorbing_goal_active_in_some_tasks_only():
    world = GridWorld(3, 3, goals=((0, 0), (2, 2)))
    tasks = [
        world.make_params(0.1, 1.0, 1.0, [True, True]),
        world.make_params(0.1, 1.0, 1.0, [True, False]),
    ]
    with pytest.raises(ValueError, match="absorbing goal 1"):
        stack_tasks(world, tasks)


def test_check_mgmdp_rejects_mismatched_shapes_and_names():
    suite = four_corner_suite(3)
    with pytest.raises(ValueError, match="names"):
        check_mgmdp(TaskSuite(suite.world, suite.params, ("a",)))
    with pytest.raises(ValueError, match="goal_mean"):
        check_mgmdp(TaskSuite(GridWorld(goals=((1, 1),)), suite.params, suite.names))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: four_corner_suite(0), "num_tasks"),
        (lambda: single_goal_suite(9, width=3, height=3), "num_tasks"),
        (lambda: four_corner_suite(2, slip=1.5), "slip"),
        (lambda: four_corner_suite(2, std_range=(0.0, 1.0)), "std_range"),
        (lambda: single_goal_suite(2, mean_range=(5.0, 1.0)), "mean_range"),
        (lambda: stack_tasks(GridWorld(), []), "tasks"),
    ],
)
def test_bad_suite_arguments_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_task_index_out_of_range_raises():
    with pytest.raises(IndexError):
        four_corner_suite(2).task(2)
