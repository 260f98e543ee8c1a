"""Grids on the two-dimensional faces of the box that hold the uncertified incumbents.

The segment search samples every edge of the box; some extremes, though, sit
inside a face of it.  A robot hunting at rest (over-compensated Coulomb
friction makes a limit cycle) is the case in point: the phase of its hunting
moves with every parameter, so the extreme of each instant sits where the
phase is right, at a point of its own inside a face (the one whose fixed
coordinates set the hunting's amplitude), and it moves with time.  The
refinement climbs from where the global search left each bound, and on such
an oscillating landscape that is often the foot of another crest.

After the certification, every uncertified bound tells which face it would
climb on: the coordinates its incumbent holds at an end of the box that its
gradient pushes outward stay, the others are free.  Where exactly two are
free, the bound votes for that face (those two free, the others at their
ends).  Every face that gathers ``FACE_MIN_VOTES`` votes at a level is sampled
on a grid, of ``GRID_SIDE`` x ``GRID_SIDE`` points where ``DENSE_VOTES`` or more
bounds voted for it and of ``SPARSE_GRID_SIDE`` x ``SPARSE_GRID_SIDE`` where
fewer did, as whole runs: each updates every bound it betters at every
instant, and the bounds bettered are certified again at their new incumbents
before the refinement starts from them.  Faces of a few votes matter too: on
the pick-and-place example one of 12 (v2 and the payload free, the others at
their lower ends) holds the minimum of y_P at t = 0.146 s, which neither the
refinement nor the faces of many votes reach.
"""

import itertools

import numpy as np

from uncertainty.search.refine_steps import free_coordinates

#: A face is searched when at least this many uncertified bounds of its level, whose incumbents have
#: exactly two free coordinates, would climb on it...
FACE_MIN_VOTES = 5
#: ...on a grid of ``GRID_SIDE`` points per side (their product is the face's runs) when at least
#: ``DENSE_VOTES`` would, else of ``SPARSE_GRID_SIDE``.
DENSE_VOTES = 20
GRID_SIDE = 15
SPARSE_GRID_SIDE = 9
#: The ends of a face's fixed coordinates and its free ones, in ``held_faces``' keys.
LOWER, UPPER, FREE = 0, 1, 2
#: Runs simulated at once.
CHUNK = 256


def held_faces(envelope, certifier, boxes, levels, tolerance):
    """The two-dimensional faces that many uncertified bounds would climb on, per level.

    Parameters
    ----------
    envelope : uncertainty.search.envelope.Envelope
    certifier : uncertainty.search.certify.BoundCertifier
        Its gains and gradients at every bound's incumbent.
    boxes : ndarray (n_alpha, n_vars, 2)
    levels : sequence of int
        The levels to search.
    tolerance : float
        Gain above which a bound is uncertified.

    Returns
    -------
    list of (int, numpy.ndarray, int)
        (level, key, votes) per face, most votes first within a level; the key
        (n_vars,) holds ``LOWER`` or ``UPPER`` for each fixed coordinate (the
        end it is held at) and ``FREE`` for the two free ones.
    """
    faces = []
    for a in levels:
        o, side, k = np.nonzero(certifier.gains[:, a] > tolerance)
        if not len(o):
            continue
        box = np.broadcast_to(boxes[a], (len(o),) + boxes[a].shape)
        points = envelope.arguments[o, a, k, side]
        free = free_coordinates(points, certifier.gradients[o, a, side, k], box, np.where(side == 1, 1.0, -1.0))
        two = np.count_nonzero(free, axis=1) == 2
        if not np.any(two):
            continue
        at_upper = points[two] >= box[two][..., 1]
        keys = np.where(free[two], FREE, np.where(at_upper, UPPER, LOWER))
        # A coordinate of zero width is held at both ends at once: UPPER names it as well as LOWER.
        unique, votes = np.unique(keys, axis=0, return_counts=True)
        order = np.argsort(-votes, kind="stable")
        for key, n in zip(unique[order], votes[order]):
            if n >= FACE_MIN_VOTES:
                faces.append((int(a), key, int(n)))
    return faces


def grid_side(votes):
    """Points per side of the grid of a face that ``votes`` uncertified bounds would climb on."""
    return GRID_SIDE if votes >= DENSE_VOTES else SPARSE_GRID_SIDE


def face_grid(box, key, side=GRID_SIDE):
    """``side`` x ``side`` points on the face of ``box`` that ``key`` names (``held_faces``).

    Parameters
    ----------
    box : ndarray (n_vars, 2)
    key : ndarray (n_vars,) of int
    side : int

    Returns
    -------
    numpy.ndarray (side * side, n_vars)
        The fixed coordinates at their ends; the two free ones on an even grid
        over their intervals, ends included.
    """
    lower, upper = box[:, 0], box[:, 1]
    free = np.flatnonzero(key == FREE)
    if len(free) != 2:
        raise ValueError(f"a face has two free coordinates; this key has {len(free)}: {key.tolist()}")
    fractions = np.where(key == UPPER, 1.0, 0.0)
    steps = np.linspace(0.0, 1.0, side)
    points = np.tile(fractions, (side * side, 1))
    points[:, free] = np.array(list(itertools.product(steps, steps)))
    return lower + points * (upper - lower)


def search_faces(analysis, certifier, boxes, levels, tolerance, progress=None):
    """Simulate the grid of every face ``held_faces`` picks; certify the bounds bettered again.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
    certifier : uncertainty.search.certify.BoundCertifier
    boxes : ndarray (n_alpha, n_vars, 2)
    levels : sequence of int
    tolerance : float
    progress : callable, optional

    Returns
    -------
    dict
        ``face_grids`` (faces searched) and ``face_simulations``.
    """
    faces = held_faces(analysis.envelope, certifier, boxes, levels, tolerance)
    if not faces:
        return {"face_grids": 0, "face_simulations": 0}
    points = np.unique(np.vstack([face_grid(boxes[a], key, grid_side(votes)) for a, key, votes in faces]), axis=0)
    before = analysis.envelope.bounds.copy()
    for done, _ in enumerate(analysis.simulate_batches(points[s:s + CHUNK] for s in range(0, len(points), CHUNK)), 1):
        if progress is not None:
            progress("face grids", done, -(-len(points) // CHUNK))
    certifier.refresh((analysis.envelope.bounds != before).transpose(0, 1, 3, 2))
    return {"face_grids": len(faces), "face_simulations": len(points)}
