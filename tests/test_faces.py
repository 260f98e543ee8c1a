"""The face grids: which coordinates an uncertified incumbent could still move, which faces gather enough of them,
the grid on a face, and the search on a response whose maximum at every instant sits at a point of its own inside
a face (as a robot's hunting at rest puts it), against the analytic maxima."""

import numpy as np
import pytest

from uncertainty.search.certify import first_order_gains
from uncertainty.search.envelope import Envelope
from uncertainty.search.faces import (
    DENSE_VOTES,
    FACE_MIN_VOTES,
    FREE,
    GRID_SIDE,
    LOWER,
    SPARSE_GRID_SIDE,
    UPPER,
    face_grid,
    grid_side,
    held_faces,
    search_faces,
)
from uncertainty.search.refine_steps import free_coordinates

BOX = np.array([[0.0, 1.0], [10.0, 20.0], [-1.0, 1.0], [5.0, 5.0]])


def test_a_coordinate_is_held_at_an_end_its_gradient_pushes_out_of_and_where_it_has_no_width():
    points = np.array([[0.0, 20.0, 0.3, 5.0],    # x0 at lower, x1 at upper, x2 inside, x3 of zero width
                       [0.0, 20.0, 1.0, 5.0]])   # x2 at upper
    gradients = np.array([[-1.0, 2.0, 5.0, 1.0],   # x0 pushed out (down), x1 pushed out (up)
                          [1.0, -2.0, 5.0, -1.0]])  # x0, x1 pushed in; x2 pushed out (up)
    boxes = np.broadcast_to(BOX, (2,) + BOX.shape)
    assert free_coordinates(points, gradients, boxes, np.array([1.0, 1.0])).tolist() == [
        [False, False, True, False], [True, True, False, False]]
    # For a minimum the ascent direction of its objective is the other way.
    assert free_coordinates(points, gradients, boxes, np.array([-1.0, -1.0])).tolist() == [
        [True, True, True, False], [False, False, True, False]]


def test_a_face_grid_holds_the_fixed_coordinates_at_their_ends_and_spans_the_free_ones():
    key = np.array([FREE, UPPER, FREE, LOWER])
    grid = face_grid(BOX, key, side=5)
    assert grid.shape == (25, 4)
    assert np.all(grid[:, 1] == 20.0) and np.all(grid[:, 3] == 5.0)
    assert sorted(set(grid[:, 0])) == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert sorted(set(grid[:, 2])) == [-1.0, -0.5, 0.0, 0.5, 1.0]
    assert len(np.unique(grid, axis=0)) == 25
    assert face_grid(BOX, key).shape == (GRID_SIDE ** 2, 4)
    with pytest.raises(ValueError, match="two free coordinates; this key has 1"):
        face_grid(BOX, np.array([FREE, UPPER, LOWER, LOWER]))


class _Certifier:
    """Gains and gradients, as ``uncertainty.search.certify.BoundCertifier`` holds them (one output, one level)."""

    def __init__(self, gains, gradients):
        self.gains, self.gradients = gains, gradients


def test_the_faces_searched_are_those_many_uncertified_bounds_would_climb_on():
    box = BOX[:3]
    n_t = 60
    envelope = Envelope(box[None], 1, n_t)
    gains = np.zeros((1, 1, 2, n_t))
    gradients = np.zeros((1, 1, 2, n_t, 3))
    corner = np.array([0.0, 20.0, -1.0])
    envelope.arguments[0, 0, :, 1] = corner
    # Instants 0-29: uncertified maxima at the corner whose gradients point into the box along x0 and x2 and
    # out of it along x1: they would climb on the face (x0, x2 free; x1 at its upper end).
    gradients[0, 0, 1, :30] = [1.0, 1.0, 1.0]
    # Instants 30-39: along x0 alone (an edge, not a face); 40-49: along all three (not a face either).
    gradients[0, 0, 1, 30:40] = [1.0, 1.0, -1.0]
    gradients[0, 0, 1, 40:50] = [1.0, -1.0, 1.0]
    # Instants 50-59: another face (x1, x2 free, x0 at its lower end).
    gradients[0, 0, 1, 50:] = [-1.0, -1.0, 1.0]
    gains[0, 0, 1, :] = 1.0
    # A certified bound does not vote, whatever its gradient says: 5 votes are left for the second face.
    gains[0, 0, 1, 50 + FACE_MIN_VOTES:] = 0.0
    faces = held_faces(envelope, _Certifier(gains, gradients), box[None], [0], tolerance=1e-4)
    assert [(level, key.tolist(), votes) for level, key, votes in faces] == [
        (0, [FREE, UPPER, FREE], 30), (0, [LOWER, FREE, FREE], FACE_MIN_VOTES)]
    # The face of many votes gets the dense grid, the other the sparse one.
    assert [grid_side(votes) for _, _, votes in faces] == [GRID_SIDE, SPARSE_GRID_SIDE]
    assert grid_side(DENSE_VOTES - 1) == SPARSE_GRID_SIDE and grid_side(DENSE_VOTES) == GRID_SIDE
    # Below the least number of votes a face is not searched.
    gains[0, 0, 1, 50 + FACE_MIN_VOTES - 1] = 0.0
    faces = held_faces(envelope, _Certifier(gains, gradients), box[None], [0], tolerance=1e-4)
    assert [key.tolist() for _, key, _ in faces] == [[FREE, UPPER, FREE]]


class _HuntingStudy:
    """One output over the box [0, 1]^3 whose maximum at instant k is 1 + x2 at (x0, x1) = centre(k).

    f(x, k) = x2 - ((x0 - c0(k))^2 + (x1 - c1(k))^2) / 2, the centre circling inside the face x2 = 1 as
    time goes on (the phase of a hunting moves with the parameters).  Its maximum over the box at instant k
    is 1, at (c0(k), c1(k), 1); the corners are all below it.
    """

    outputs = ("xp",)
    indices = [0, 1, 2]
    n_t = 40

    def __init__(self, box):
        self.box = box
        self.envelope = Envelope(box[None], 1, self.n_t)
        self.n_simulations = 0
        phase = np.linspace(0.0, 2 * np.pi, self.n_t)
        self.centre = np.stack([0.5 + 0.3 * np.cos(phase), 0.5 + 0.3 * np.sin(phase)], axis=-1)

    def values(self, points):
        points = np.atleast_2d(points)
        offset = points[:, None, :2] - self.centre[None]
        return points[:, None, 2] - 0.5 * np.sum(offset ** 2, axis=-1)

    def gradients(self, point):
        offset = point[:2] - self.centre
        return np.column_stack([-offset, np.ones(self.n_t)])  # (instant, variable)

    def simulate_batches(self, batches):
        for points in batches:
            values = self.values(points)[:, None, :]
            self.envelope.update(points, values)
            self.n_simulations += len(points)
            yield points, values, None


class _HuntingCertifier:
    """The first-order test of ``uncertainty.search.certify.BoundCertifier``, from the analytic gradients."""

    def __init__(self, study):
        self.study = study
        self.scale = np.ones(1)
        self.gains = np.zeros((1, 1, 2, study.n_t))
        self.gradients = np.zeros(self.gains.shape + (3,))
        self.refreshed = np.zeros(self.gains.shape, dtype=bool)

    def refresh(self, mask=None):
        mask = np.ones(self.gains.shape, dtype=bool) if mask is None else mask
        for o, a, side, k in np.argwhere(mask):
            point = self.study.envelope.arguments[o, a, k, side]
            gradient = self.study.gradients(point)[k]
            self.gradients[o, a, side, k] = gradient
            direction = 1.0 if side else -1.0
            self.gains[o, a, side, k] = first_order_gains(point[None], gradient[None], self.study.box,
                                                          direction)[0]
        self.refreshed |= mask


def test_the_face_grid_finds_maxima_that_move_inside_a_face_with_time():
    box = np.array([[0.0, 1.0]] * 3)
    study = _HuntingStudy(box)
    corners = np.array(np.meshgrid(*box, indexing="ij")).reshape(3, -1).T
    list(study.simulate_batches([corners]))
    certifier = _HuntingCertifier(study)
    certifier.refresh()
    assert np.all(study.envelope.bounds[0, 0, :, 1] < 0.93)  # the corners fall short of 1 by at least 0.07
    tolerance = 1e-4
    counts = search_faces(study, certifier, box[None], [0], tolerance)
    assert counts == {"face_grids": 1, "face_simulations": GRID_SIDE ** 2}
    # Every maximum within the grid's resolution of the true one: half a spacing in each free coordinate.
    half_spacing = 0.5 / (GRID_SIDE - 1)
    assert np.all(study.envelope.bounds[0, 0, :, 1] >= 1.0 - half_spacing ** 2)
    assert np.all(study.envelope.arguments[0, 0, :, 1, 2] == 1.0)
    # The bounds bettered are certified again at their new incumbents: their gradients are those there.
    for k in range(study.n_t):
        point = study.envelope.arguments[0, 0, k, 1]
        assert np.array_equal(certifier.gradients[0, 0, 1, k], study.gradients(point)[k])
