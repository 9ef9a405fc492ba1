"""Contacts: broad phase, narrow phase on surface points, penalty and attachment springs."""

import numpy as np
import pytest

from simsched.physics.contact import (
    attachment_springs,
    broad_phase,
    concat,
    contact_springs,
    narrow_phase,
)


def boxes_of(*corners):
    return np.array([[lo, hi] for lo, hi in corners], dtype=float)


@pytest.mark.parametrize(
    "boxes, margin, expected",
    [
        pytest.param(boxes_of(([0, 0, 0], [1, 1, 1]), ([2, 0, 0], [3, 1, 1])), 0.0, [],
                     id="apart"),
        pytest.param(boxes_of(([0, 0, 0], [1, 1, 1]), ([2, 0, 0], [3, 1, 1])), 2.0, [[0, 1]],
                     id="margin bridges the gap"),
        pytest.param(boxes_of(([0, 0, 0], [1, 1, 1]), ([0.5, 0.5, 0.5], [2, 2, 2]),
                              ([1.5, 1.5, 1.5], [3, 3, 3])), 0.0, [[0, 1], [1, 2]],
                     id="chain, not transitive"),
        pytest.param(boxes_of(([0, 0, 0], [1, 1, 1]), ([0, 0, 2], [1, 1, 3])), 0.0, [],
                     id="apart in z only"),
    ],
)
def test_broad_phase(boxes, margin, expected):
    assert broad_phase(boxes, margin).tolist() == expected


def two_grids(gap: float):
    """Two 3x3 point grids in planes z = 0 and z = gap (object 0 and 1)."""
    g = np.stack(np.meshgrid(np.arange(3.0), np.arange(3.0), indexing="ij"), -1).reshape(-1, 2)
    a = np.c_[g, np.zeros(9)]
    b = np.c_[g, np.full(9, gap)]
    x = np.r_[a, b]
    return x, [np.arange(9), np.arange(9, 18)]


def test_narrow_phase_pairs_facing_points_only():
    x, surface = two_grids(0.05)
    i, j, a, b = narrow_phase(x, surface, np.array([[0, 1]]), distance_m=0.1)
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == [(k, k + 9) for k in range(9)]
    assert set(a.tolist()) == {0} and set(b.tolist()) == {1}


def test_narrow_phase_beyond_distance_finds_nothing():
    x, surface = two_grids(0.5)
    i, *_ = narrow_phase(x, surface, np.array([[0, 1]]), distance_m=0.1)
    assert i.size == 0


def test_contact_springs_push_apart_with_psd_blocks_and_balanced_forces():
    x, surface = two_grids(0.04)
    i, j, a, b = narrow_phase(x, surface, np.array([[0, 1]]), distance_m=0.1)
    k = np.full(i.size, 100.0)
    cen = np.array([x[:9].mean(0), x[9:].mean(0)])
    s = contact_springs(x, i, j, a, b, k, 0.1, cen)
    f = np.zeros_like(x)
    s.add_forces(f)
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(f[:9, 2], -100.0 * 0.06)  # lower grid pushed down
    np.testing.assert_allclose(f[9:, 2], 100.0 * 0.06)
    np.testing.assert_allclose(s.depth, 0.06)
    assert s.pairs()[2].tolist() == [9]
    eig = np.linalg.eigvalsh(s.blocks)
    assert eig.min() >= -1e-12 and eig.max() == pytest.approx(100.0)


def test_stiffness_product_is_minus_force_derivative_for_normal_motion():
    # Move the upper grid along the normal: the product must equal -df exactly (linear case).
    x, surface = two_grids(0.04)
    i, j, a, b = narrow_phase(x, surface, np.array([[0, 1]]), distance_m=0.1)
    k = np.full(i.size, 50.0)
    cen = np.array([x[:9].mean(0), x[9:].mean(0)])
    s0 = contact_springs(x, i, j, a, b, k, 0.1, cen)
    dx = np.zeros_like(x)
    dx[9:, 2] = 1e-3
    s1 = contact_springs(x + dx, i, j, a, b, k, 0.1, cen)
    f0, f1 = np.zeros_like(x), np.zeros_like(x)
    s0.add_forces(f0)
    s1.add_forces(f1)
    np.testing.assert_allclose(s0.stiffness_product(dx), -(f1 - f0), atol=1e-12)


def test_attachment_springs_restore_rest_offset_symmetrically():
    x = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    one = np.array([0])
    s = attachment_springs(x, one, one + 1, one, one + 1, np.array([[-0.5, 0, 0]]),
                           np.array([10.0]))
    f = np.zeros_like(x)
    s.add_forces(f)
    np.testing.assert_allclose(f, [[5.0, 0, 0], [-5.0, 0, 0]])
    p = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(s.stiffness_product(p), [[0, 10.0, 0], [0, -10.0, 0]])


def test_quadratic_form_of_concatenated_batches_is_nonnegative():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(20, 3))
    i, j = np.arange(10), np.arange(10, 20)
    z = np.zeros(10, dtype=np.int64)
    cen = np.zeros((2, 3))
    both = concat([
        contact_springs(x, i, j, z, z + 1, np.full(10, 3.0), 5.0, cen),
        attachment_springs(x, i, j, z, z + 1, np.zeros((10, 3)), np.full(10, 2.0)),
    ])
    for _ in range(5):
        p = rng.normal(size=(20, 3))
        assert np.sum(p * both.stiffness_product(p)) >= 0.0


def test_surface_spacing_is_the_median_nearest_surface_neighbour():
    from simsched.physics.contact import surface_spacing

    # a 3 x 3 grid of surface nodes 0.05 m apart, and one object of a single node
    g = np.stack(np.meshgrid(np.arange(3) * 0.05, np.arange(3) * 0.05, [0.0]), -1).reshape(-1, 3)
    x = np.vstack([g, [[1.0, 1.0, 1.0]]])
    spacing = surface_spacing(x, [np.arange(9), np.array([9])])
    assert spacing == pytest.approx([0.05, 0.0])


@pytest.mark.parametrize("margin, touching", [
    pytest.param(1.0, True, id="grown by half the margin each: the 1 m gap just closes"),
    pytest.param(0.99, False, id="a hair less: still apart"),
])
def test_broad_phase_grows_each_box_by_half_the_margin(margin, touching):
    boxes = boxes_of(([0, 0, 0], [1, 1, 1]), ([2, 0, 0], [3, 1, 1]))
    assert broad_phase(boxes, margin).tolist() == ([[0, 1]] if touching else [])


def test_narrow_phase_matches_both_ways():
    """One point of object 0 between two of object 1, 0.05 and 0.08 m away:
    matched from object 0 it finds only the nearer; matched from object 1,
    each finds it; the contacts are both pairs."""
    x = np.array([[0.0, 0, 0], [0, 0, 0.05], [0, 0, -0.08]])
    i, j, a, b = narrow_phase(x, [np.array([0]), np.array([1, 2])], np.array([[0, 1]]),
                              distance_m=0.1)
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 1), (0, 2)]
    assert a.tolist() == [0, 0] and b.tolist() == [1, 1]


def test_coincident_contact_points_push_the_objects_apart_along_their_centres():
    x = np.zeros((2, 3))  # node 0 of object 0 and node 1 of object 1 at one place
    centroids = np.array([[0.0, 0, -1], [0.0, 0, 1]])  # object 0 below object 1
    s = contact_springs(x, np.array([0]), np.array([1]), np.array([0]), np.array([1]),
                        np.array([100.0]), 0.1, centroids)
    f = np.zeros_like(x)
    s.add_forces(f)
    np.testing.assert_allclose(f, [[0, 0, -10.0], [0, 0, 10.0]])  # k d = 100 x 0.1
