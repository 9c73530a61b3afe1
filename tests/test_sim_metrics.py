"""Trajectory metrics on hand-made polylines with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from rlihf_cli.sim.metrics import (
    collision_steps,
    minimum_clearance,
    path_deviation,
    path_efficiency,
    path_length,
    project_onto_polyline,
)

IDEAL = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])  # an L of length 2


def test_straight_line_along_the_ideal_path():
    executed = np.column_stack([np.linspace(0, 1, 11), np.zeros(11), np.zeros(11)])
    ideal = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    assert path_efficiency(executed, ideal) == pytest.approx(1.0)
    assert path_deviation(executed, ideal) == pytest.approx(0.0, abs=1e-12)


def test_following_the_l_exactly():
    executed = np.concatenate([np.column_stack([np.linspace(0, 1, 6), np.zeros(6), np.zeros(6)]),
                               np.column_stack([np.ones(5), np.linspace(0.2, 1, 5), np.zeros(5)])])
    assert path_length(executed) == pytest.approx(2.0)
    assert path_efficiency(executed, IDEAL) == pytest.approx(1.0)
    assert path_deviation(executed, IDEAL) == pytest.approx(0.0, abs=1e-12)


def test_detour_of_known_length():
    ideal = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    executed = np.array([[0.0, 0, 0], [0.0, 1, 0], [2.0, 1, 0], [2.0, 0, 0]])  # up 1, across 2, down 1
    assert path_length(executed) == pytest.approx(4.0)
    assert path_efficiency(executed, ideal) == pytest.approx(0.5)
    # distances of the four points to the line: 0, 1, 1, 0
    assert path_deviation(executed, ideal) == pytest.approx(np.sqrt(0.5))


def test_parallel_offset_of_known_distance():
    xs = np.linspace(0, 1, 21)
    ideal = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    executed = np.column_stack([xs, np.full(21, 0.03), np.full(21, 0.04)])  # 5 cm away, parallel
    assert path_deviation(executed, ideal) == pytest.approx(0.05)
    assert path_efficiency(executed, ideal) == pytest.approx(1.0)


def test_projection_beyond_the_ends_and_arclength():
    distance, arclength = project_onto_polyline(np.array([[-1.0, 0, 0], [1.5, 0.5, 0], [1.0, 2.0, 0]]), IDEAL)
    np.testing.assert_allclose(distance, [1.0, 0.5, 1.0])
    np.testing.assert_allclose(arclength, [0.0, 1.5, 2.0])


def test_no_motion_and_counts():
    still = np.zeros((5, 3))
    assert path_efficiency(still, IDEAL) == 0.0
    assert path_deviation(still, IDEAL) == pytest.approx(0.0)
    assert collision_steps(np.array([0, 1, 1, 0, 1], bool)) == 3
    assert minimum_clearance(np.array([[0.3, 0.2], [0.05, 0.4]])) == pytest.approx(0.05)
    assert minimum_clearance(np.zeros((0, 2))) == float("inf")


def test_projection_agrees_with_dense_sampling():
    rng = np.random.default_rng(4)
    polyline = rng.normal(size=(6, 3))
    points = rng.normal(size=(40, 3)) * 2
    dense = np.concatenate([a + np.linspace(0, 1, 4000)[:, None] * (b - a) for a, b in zip(polyline[:-1], polyline[1:])])
    brute = np.linalg.norm(points[:, None] - dense[None], axis=2).min(axis=1)
    distance, _ = project_onto_polyline(points, polyline)
    np.testing.assert_allclose(distance, brute, atol=2e-3)
    assert np.all(distance <= brute + 1e-12)  # exact projection is never farther than a sample
