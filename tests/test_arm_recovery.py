"""The way back to rest for an arm found away from it: the deploy path, or the operator."""

from __future__ import annotations

import math

import pytest

from pipebotd.config.models import ArmControl
from pipebotd.control.arm import ArmJoints
from pipebotd.control.deploy import (
    DeployPoses,
    JointPath,
    check_guide_moves_lifted,
    retrieve_sequence,
)
from pipebotd.mission.arm_ops import inspection_motions, kinematics
from pipebotd.mission.arm_recovery import (
    MAX_PIPE_RADIUS_M,
    NoWayBack,
    at_rest,
    links_below_pipe_tops,
    resume_path,
    way_back,
)

CFG = ArmControl()
KIN = kinematics(CFG)
POSES = DeployPoses.from_config(CFG)
REST = ArmJoints.from_mapping(dict(POSES.rest.as_dict(), linear_guide=0.0))
PIPE_TOP_Z_0 = CFG.contour_z0_m + MAX_PIPE_RADIUS_M


def _motions(gap_y_p: float = 0.12):  # type: ignore[no-untyped-def]
    return inspection_motions(CFG, KIN, REST, 0.0, 0.0, gap_y_p, 2.0)


def _at(q: ArmJoints, d: float) -> ArmJoints:
    return ArmJoints.from_mapping(dict(q.as_dict(), linear_guide=d))


def _ends_at_rest_and_never_moves_the_guide_low(frames: list) -> None:  # type: ignore[type-arg]
    assert at_rest(CFG, frames[-1].joints)
    check_guide_moves_lifted(KIN, JointPath(frames), PIPE_TOP_Z_0)


def test_at_rest_there_is_nothing_to_do() -> None:
    assert way_back(CFG, KIN, REST, 2.0) is None


def test_every_pose_of_a_deploy_goes_back_the_way_it_came() -> None:
    m = _motions()
    path = JointPath(m.deploy_frames)
    for i in range(1, 41):
        q = path.at(path.duration_s * i / 40)
        frames = way_back(CFG, KIN, q, 2.0)
        if frames is None:
            assert at_rest(CFG, q)
            continue
        _ends_at_rest_and_never_moves_the_guide_low(frames)
        # Back through the gap at the guide's place: the guide stays where it is until the
        # arm is lifted above the array again.
        names = [f.name for f in frames]
        if links_below_pipe_tops(CFG, KIN, q):
            up = names.index("back-position")
            assert all(f.joints.linear_guide == q.linear_guide for f in frames[: up + 1]), names


def test_from_the_contour_it_folds_back_through_the_gap_pose_first() -> None:
    m = _motions()
    frames = way_back(CFG, KIN, m.operation, 2.0)  # where the contour starts and ends
    assert frames is not None
    assert [f.name for f in frames] == [
        "start",
        "back-rotate",
        "back-position",
        "back-lift",
        "back-rest",
    ]
    assert frames[1].joints == _at(POSES.through_gap, m.d0)
    _ends_at_rest_and_never_moves_the_guide_low(frames)


def test_a_pose_on_no_deploy_path_waits_for_the_operator() -> None:
    # Above the pipes, the guide off-centre, the elbow bent: no deploy passes there, and
    # a joint-space move to rest from here is what the daemon must never invent.
    odd = ArmJoints(linear_guide=0.2, shoulder_pitch=math.radians(100), elbow=math.radians(60))
    assert not links_below_pipe_tops(CFG, KIN, odd)
    with pytest.raises(NoWayBack, match="bring it to rest by hand"):
        way_back(CFG, KIN, odd, 2.0)


def test_an_interrupted_retract_goes_on_from_the_leg_it_reached() -> None:
    m = _motions()
    back = retrieve_sequence(m.deploy_frames)
    path = JointPath(back)
    # Halfway along the guide's move back (lifted, the guide between the gap and home).
    legs = [f.duration_s for f in back]
    t = sum(legs[:3]) + legs[3] / 2
    q = path.at(t)
    rest = resume_path(back, q)
    assert rest is not None
    assert [f.name for f in rest] == ["start", back[3].name, back[4].name]
    # Off every leg (the contour): no resumption, the caller starts from the gap pose.
    assert resume_path(back[1:], m.operation) is None
