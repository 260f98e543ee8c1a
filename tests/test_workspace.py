"""Unreachable points and (near-)singular configurations are refused with a clear message."""

import numpy as np
import pytest

from uncertainty.model import workspace


def test_unreachable_point_names_the_point_and_chain(paper):
    with pytest.raises(workspace.WorkspaceError, match=r"unreachable point at P = \(0\.3, 0\.1\) m.*chain 1"):
        workspace.inverse_kinematics([0.3, 0.1], paper)


def test_point_beyond_both_chains(paper):
    with pytest.raises(workspace.WorkspaceError, match="unreachable"):
        workspace.inverse_kinematics([0.0, 0.6], paper)


def test_parallel_singularity_is_refused_with_its_kind(paper):
    # Symmetric robot, qa = (theta, pi - theta): the distal links align when |B1 B2| = l2_1 + l2_2.
    theta = np.arccos((0.25 - 0.244) / 0.244)
    qa_near_parallel = np.array([theta - 1e-6, np.pi - theta + 1e-6])
    with pytest.raises(workspace.WorkspaceError, match=r"parallel .* singularity at qa = \("):
        workspace.check_configuration(qa_near_parallel, paper)


def test_margin_is_a_stated_threshold(paper):
    qa = workspace.inverse_kinematics([0.0, 0.1], paper)
    measures = workspace.check_configuration(qa, paper, margin=0.1)
    assert measures.min() == pytest.approx(0.920338, abs=1e-6)
    with pytest.raises(workspace.WorkspaceError, match=r"margin 0\.95"):
        workspace.check_configuration(qa, paper, margin=0.95)


def test_serial_singularity_chain_stretched(paper):
    # P at distance l1 + l2 (less a hair) from A1, well within reach of chain 2: chain 1 stretched.
    reach = (0.244 * 2) * (1 - 1e-6)
    point = np.array([-0.25 + reach * np.cos(0.6), reach * np.sin(0.6)])
    with pytest.raises(workspace.WorkspaceError, match=r"serial, chain 1 .* singularity at P = \(0\.15"):
        workspace.inverse_kinematics(point, paper)


def test_configuration_that_cannot_close(paper):
    with pytest.raises(workspace.WorkspaceError, match="cannot be closed"):
        workspace.check_configuration([3.0, 0.1], paper)
