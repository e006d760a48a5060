"""The stop-test profile of ``experiments.indoor_stop_replay`` on a hand-made trace."""

import types

import numpy as np

from experiments import indoor_stop_replay as replay


def test_profile_classes_split_steps_by_heading_at_goal_and_by_distance_elsewhere():
    # 6 steps of one episode, goal yaw 0: poses (yaw) seen at each step, then the final pose
    yaw = np.radians([10.0, 30.0, 100.0, 170.0, -175.0, 0.0, 0.0])
    pose = np.zeros((7, 1, 3), np.float32)
    pose[:, 0, 2] = yaw
    at_goal = np.array([True, True, True, True, False, False])[:, None]
    distance = np.array([0.5, 0.5, 0.9, 0.2, 1.5, 7.0])[:, None]
    active = np.array([True, True, True, True, True, False])[:, None]
    tr = types.SimpleNamespace(pose=pose, at_goal=at_goal, distance=distance, active=active)
    classes = replay.profile_classes(tr, np.zeros(1))
    # 10 deg, 30 deg, 100 deg, 170 deg off at the goal; 1.5 m away; an inactive step
    np.testing.assert_array_equal(classes[:, 0], [0, 1, 3, 4, 5, -1])

    d = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 9.0])[:, None]
    rows = replay.stop_profile([d], [classes])
    by_class = {r["class"]: r for r in rows}
    assert [r["class"] for r in rows] == replay.profile_labels()
    assert by_class["at goal, heading off 0-15 deg"]["q50"] == 0.1
    assert by_class["1-2 m from goal"]["steps"] == 1 and by_class["1-2 m from goal"]["q01"] == 0.5
    assert by_class["1-2 m from goal"]["episodes"] == 1
    assert by_class["5+ m from goal"]["steps"] == 0  # the inactive step is not counted
    assert by_class["5+ m from goal"]["q50"] is None
    assert "| 1-2 m from goal | 1 | 1 | 0.50 |" in replay.profile_table(rows)
    # one episode's step repeated in a second bin: twice the steps, two episodes
    twice = {r["class"]: r for r in replay.stop_profile([d, d], [classes, classes])}
    assert twice["1-2 m from goal"]["steps"] == 2 and twice["1-2 m from goal"]["episodes"] == 2
