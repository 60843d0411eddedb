"""The Barrett hand MJCF against the reference kinematics (shared/reference/barrett_hand.md)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from cgdb_mj import CgdbInputError
from cgdb_mj.hands import barrett

DEG = np.pi / 180


def reference_fingertips(dofs):
    """Fingertips (3, 3) m in the palm frame, from the reference numbers alone (GraspIt! BH8-280):
    knuckles at (+-25, 0, -1) mm, F3's proximal joint at (0, -50, -1), 50 mm knuckle arm, 70 mm
    proximal and 55 mm distal links, proximal = q - 2.46 deg, distal = q/3 + 42.46 deg."""
    s = dofs[0]
    out = []
    for i, q in enumerate(dofs[1:]):
        t1, t2 = q - 2.46 * DEG, q / 3 + 42.46 * DEG
        if i == 0:
            r, base = np.array([np.sin(s), np.cos(s), 0]), np.array([0.025, 0, -0.001])
        elif i == 1:
            r, base = np.array([-np.sin(s), np.cos(s), 0]), np.array([-0.025, 0, -0.001])
        else:
            r, base = np.array([0, -1.0, 0]), np.array([0, 0, -0.001])
        z = np.array([0, 0, 1.0])
        p0 = base + 0.05 * r
        out.append(p0 + 0.07 * (np.cos(t1) * r + np.sin(t1) * z) + 0.055 * (np.cos(t1 + t2) * r + np.sin(t1 + t2) * z))
    return np.array(out)


@pytest.mark.parametrize(
    "dofs_deg",
    [(0, 0, 0, 0), (90, 0, 0, 0), (180, 0, 0, 0), (60, 45, 90, 140), (30, 140, 10, 70), (180, 140, 140, 140)],
)
def test_fingertips_match_reference_within_1mm(hand, dofs_deg):
    dofs = np.array(dofs_deg, float) * DEG
    np.testing.assert_allclose(hand.fingertips(dofs), reference_fingertips(dofs), atol=1e-3)


def test_fingertips_in_object_frame(hand):
    dofs = np.array([0.3, 0.5, 0.7, 0.9])
    T = np.eye(4)
    T[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    T[:3, 3] = [0.1, -0.2, 0.3]
    np.testing.assert_allclose(hand.fingertips(dofs, T), reference_fingertips(dofs) @ T[:3, :3].T + T[:3, 3], atol=1e-9)


def test_open_fingers_oppose_and_spread_turns_f1_f2_beside_f3(hand):
    tips0 = hand.fingertips(np.zeros(4))
    assert tips0[0, 1] > 0.1 and tips0[1, 1] > 0.1 and tips0[2, 1] < -0.1  # F1, F2 opposite F3
    tips180 = hand.fingertips(np.array([np.pi, 0, 0, 0]))
    assert np.all(tips180[:, 1] < -0.1)  # all three side by side


def test_joint_limits_in_mjcf_match_the_reference(hand):
    m = hand.model
    rng = {n: m.joint(n).range for n in barrett.JOINT_NAMES}
    for f in ("f1", "f2"):
        np.testing.assert_allclose(rng[f"{f}_spread"], [0, np.pi], atol=1e-9)
    for f in ("f1", "f2", "f3"):
        np.testing.assert_allclose(rng[f"{f}_proximal"], [-2.46 * DEG, 137.54 * DEG], atol=1e-6)
        np.testing.assert_allclose(rng[f"{f}_distal"], [42.46 * DEG, (140 / 3 + 42.46) * DEG], atol=1e-6)
    # Every DOF within limits maps to joint angles within the MJCF's joint ranges.
    for dofs in np.random.default_rng(0).uniform(barrett.DOF_LOWER, barrett.DOF_UPPER, (200, 4)):
        q = barrett.joint_angles(dofs)
        lo = np.array([rng[n][0] for n in barrett.JOINT_NAMES])
        hi = np.array([rng[n][1] for n in barrett.JOINT_NAMES])
        assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)


# Four values in another shape are not the four DOFs either.
@pytest.mark.parametrize("bad", [[0, 0, 0, 2.6], [-0.1, 0, 0, 0], [3.2, 0, 0, 0], [0, 0, 0], [0, np.nan, 0, 0],
                                 [[0, 0], [0, 0]], [[0], [0], [0], [0]]])
def test_dofs_outside_limits_are_rejected(hand, bad):
    with pytest.raises(CgdbInputError):
        hand.fingertips(np.array(bad, float))


def test_distal_moves_a_third_of_the_dof(hand):
    q = np.linspace(0, 140 * DEG, 15)
    ang = np.array([barrett.joint_angles([0, x, x, x]) for x in q])
    np.testing.assert_allclose(np.diff(ang[:, 2]), np.diff(q) / 3)
    np.testing.assert_allclose(np.diff(ang[:, 1]), np.diff(q))
    # The MJCF's coupling constraints say the same (used by dynamic analysis).
    m = hand.model
    for f in ("f1", "f2", "f3"):
        eq = m.equality(f"{f}_coupling")
        a0, a1 = eq.data[:2]
        prox = barrett.proximal_angle(q)
        np.testing.assert_allclose(a0 + a1 * prox, barrett.distal_angle(q), atol=1e-6)


def test_masses_from_reference(hand):
    m = hand.model
    assert m.body("f1_proximal").mass[0] == pytest.approx(0.062)
    assert m.body("f3_distal").mass[0] == pytest.approx(0.041)
    assert m.body_subtreemass[m.body("palm").id] == pytest.approx(0.506 + 4 * 0.141 - 0.141 + 3 * (0.062 + 0.041))


def test_eigengrasps(hand):
    assert hand.eigengrasps.shape == (2, 4)
    np.testing.assert_allclose(hand.dofs_from_eigen([0, 0]), barrett.EIGENGRASP_ORIGIN)
    d = hand.dofs_from_eigen([0.2, 0.3])
    np.testing.assert_allclose(d, barrett.EIGENGRASP_ORIGIN + [0.2, 0.3, 0.3, 0.3])
    assert np.all(hand.dofs_from_eigen([10, 10]) <= barrett.DOF_UPPER)


def test_bad_pose_rejected(hand):
    from cgdb_mj.hands.barrett import check_pose

    with pytest.raises(CgdbInputError, match="rigid"):
        check_pose(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(CgdbInputError, match="4x4"):
        check_pose(np.eye(3))
    # A mirror image, a projective last row and a 0.1% stretch are not rigid either.
    for T in (np.diag([1.0, 1, -1, 1]), np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0.5, 1]]),
              np.diag([1.001, 1, 1, 1])):
        with pytest.raises(CgdbInputError, match="rigid"):
            check_pose(T)


def test_palm_frame_is_graspit(hand):
    d = mujoco.MjData(hand.model)
    mujoco.mj_kinematics(hand.model, d)
    np.testing.assert_allclose(d.site("palm").xpos, 0)
    # Open fingers lie at the palm surface; closing sweeps the tips towards +z.
    assert np.all(hand.fingertips(np.array([0, 1.5, 1.5, 1.5]))[:, 2] > 0.05)


def test_planner_postures_stay_in_the_eigengrasp_search_space(hand):
    """The Barrett's search space is (spread, closure): EG1 moves the spread alone and EG2 every
    finger together, so a posture (s, c) is the DOFs (s, c, c, c) whatever the eigengrasp origin;
    random and perturbed postures stay within spread [0, pi] and closure [0, max_pregrasp_closure],
    and `sample_pregrasps`' open hands draw every spread in [0, pi] with the fingers open."""
    from cgdb_mj import PlannerConfig

    config = PlannerConfig()
    for s, c in ((0.0, 0.0), (0.3, 0.2), (2.5, 0.45), (np.pi, config.max_pregrasp_closure)):
        np.testing.assert_allclose(hand.dofs_from_posture((s, c)), [s, c, c, c], atol=1e-12)
    rng = np.random.default_rng(0)
    postures = [hand.random_posture(rng, config) for _ in range(200)]
    postures += [hand.perturb_posture(p, rng, config) for p in postures + [(np.pi, config.max_pregrasp_closure)] * 200]
    p = np.array(postures)
    assert np.all(p >= 0) and np.all(p[:, 0] <= np.pi) and np.all(p[:, 1] <= config.max_pregrasp_closure)
    open_ = np.array([hand.open_dofs(rng) for _ in range(200)])
    np.testing.assert_array_equal(open_[:, 1:], 0.0)
    assert open_[:, 0].min() < 0.1 * np.pi and open_[:, 0].max() > 0.9 * np.pi and open_[:, 0].max() <= np.pi


def test_footprint_is_the_widest_open_hand_and_reach_the_furthest_fingertip(hand):
    """The planner starts approaches clear of the object from these: the footprint is the widest
    the open hand gets around its approach axis over every spread (F1/F2 straight out sideways, at
    spread 90 deg), the reach how far the furthest fingertip gets past the palm (never less than
    the palm itself), each with the tip clearance; the reference kinematics give both."""
    widest = max(np.linalg.norm(reference_fingertips(np.array([s, 0, 0, 0]))[:, :2], axis=1).max()
                 for s in np.linspace(0, np.pi, 37))
    assert hand.footprint() == pytest.approx(widest + barrett.TIP_CLEARANCE, abs=1e-3)
    for dofs in ([0.5, 0.2, 1.0, 2.0], [2.0, 2.4, 0.0, 0.3], [0, 0, 0, 0]):
        furthest = max(reference_fingertips(np.array(dofs))[:, 2].max(), 0.0)
        assert hand.reach(np.array(dofs, float)) == pytest.approx(furthest + barrett.TIP_CLEARANCE, abs=1e-3)
