"""Pictures of grasps: a hand (`cgdb_mj.hands`) at poses and DOFs beside an object mesh or a point cloud, lit
and coloured, rendered with MuJoCo's offscreen renderer (the GL backend of `cgdb_mj.views`).

`render_scene` returns an RGB image (H, W, 3) uint8; `plan_picture` draws a plan's best grasps on
its scan with the first neighbour overlaid after alignment (``plan.png`` of ``python -m cgdb_mj.plan``).
All poses are in one frame (the sensor frame for a plan, the object frame for a stored grasp).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cgdb_mj.hands.base import PALM_BODY, Hand, check_pose, pose_to_mocap
from cgdb_mj.views import _gl_context_class, gl_backend

HAND_COLOURS = ((0.85, 0.45, 0.15, 1.0), (0.2, 0.5, 0.85, 1.0), (0.3, 0.7, 0.3, 1.0), (0.7, 0.3, 0.7, 1.0))


def render_scene(
    hand: Hand,
    grasps: Sequence = (),
    *,
    meshes: Sequence[tuple[np.ndarray, np.ndarray, tuple[float, float, float, float]]] = (),
    points: np.ndarray | None = None,
    width: int = 640,
    height: int = 480,
    azimuth: float = 135.0,
    elevation: float = -25.0,
    view_direction: np.ndarray | None = None,
    max_points: int = 3000,
) -> np.ndarray:
    """RGB image (height, width, 3) uint8 of the hand at each of ``grasps`` (one hand per grasp,
    coloured in turn): a (T_frame_palm (4, 4), DOFs (n_dofs,)) pair for a pre-grasp, or a closed
    grasp's result (a `GraspResult` or `DynamicResult`), drawn at its own joint angles (its DOFs do
    not give them where a Barrett finger's clutch broke away), ``meshes`` ((vertices (V, 3), faces
    (F, 3), rgba) in the same frame) and ``points`` (n, 3) (at most ``max_points`` drawn, as small
    spheres). The camera looks at the centre of the meshes and points from ``view_direction`` (3,)
    (from the centre towards the camera) or else ``azimuth``, ``elevation`` (degrees, MuJoCo's free
    camera), at a distance that frames them."""
    import mujoco

    placed = [_pose_and_joints(hand, g) for g in grasps]
    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth, spec.visual.global_.offheight = width, height
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    spec.worldbody.add_light(pos=[0, 0, 2.0], dir=[0, 0, -1], diffuse=[0.5, 0.5, 0.5])
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.95, 0.95, 0.97], rgb2=[0.75, 0.78, 0.82], width=64, height=64)
    extent = [np.zeros((0, 3))]
    for i, (v, f, rgba) in enumerate(meshes):
        v = np.asarray(v, float)
        extent.append(v)
        spec.add_mesh(name=f"mesh{i}", uservert=v.ravel().tolist(), userface=np.asarray(f, np.int64).ravel().tolist()).inertia = \
            mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"mesh{i}", rgba=list(rgba), contype=0, conaffinity=0)
    if points is not None and len(points):
        p = np.asarray(points, float)
        p = p[np.linspace(0, len(p) - 1, min(len(p), max_points)).astype(int)]
        extent.append(p)
        size = 0.006 * max(np.ptp(p, axis=0).max(), 1e-3)
        for x in p:
            spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[size, 0, 0], pos=x.tolist(),
                                    rgba=[0.2, 0.2, 0.25, 1.0], contype=0, conaffinity=0)
    for i in range(len(placed)):
        spec.attach(hand.spec(), prefix=f"hand{i}/", frame=spec.worldbody.add_frame())
    for g in spec.geoms:
        g.contype = g.conaffinity = 0
    model = spec.compile()
    data = mujoco.MjData(model)
    for i, (T, joints) in enumerate(placed):
        body = model.body(f"hand{i}/{PALM_BODY}")
        pos, quat = pose_to_mocap(check_pose(T, "grasp pose"))
        data.mocap_pos[body.mocapid[0]], data.mocap_quat[body.mocapid[0]] = pos, quat
        for name, q in zip(hand.joint_names, joints):
            data.qpos[model.joint(f"hand{i}/{name}").qposadr[0]] = q
        colour = HAND_COLOURS[i % len(HAND_COLOURS)]
        for g in range(model.ngeom):
            if model.body(model.geom_bodyid[g]).name.startswith(f"hand{i}/"):
                model.geom_rgba[g] = colour
                model.geom_matid[g] = -1
    mujoco.mj_kinematics(model, data)
    pts = np.concatenate(extent + [np.asarray(T, float)[None, :3, 3] for T, _ in placed])
    centre = pts.mean(axis=0) if len(pts) else np.zeros(3)
    radius = float(np.linalg.norm(pts - centre, axis=1).max()) if len(pts) else 0.1

    gl = _gl_context_class(gl_backend())(width, height)
    gl.make_current()
    con = None
    try:
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scene = mujoco.MjvScene(model, maxgeom=2 * model.ngeom + 100)
        cam = mujoco.MjvCamera()
        if view_direction is not None:
            u = np.asarray(view_direction, float) / np.linalg.norm(view_direction)
            azimuth, elevation = np.degrees(np.arctan2(-u[1], -u[0])), np.degrees(np.arcsin(np.clip(-u[2], -1, 1)))
        cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = centre, 2.5 * max(radius, 0.05) + 0.25, azimuth, elevation
        opt = mujoco.MjvOption()
        opt.sitegroup[:] = 0  # a hand file's sites are markers (robosuite's grip-axis cylinders), not the hand
        mujoco.mjv_updateScene(model, data, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
        rect = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(rect, scene, con)
        rgb = np.empty((height, width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, rect, con)
    finally:
        if con is not None:
            con.free()
        gl.free()
    return rgb[::-1].copy()


def _pose_and_joints(hand: Hand, grasp) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(grasp, "joint_angles") and hasattr(grasp, "T_object_palm"):
        return np.asarray(grasp.T_object_palm, float), np.asarray(grasp.joint_angles, float)
    T, dofs = grasp
    return np.asarray(T, float), hand.joint_angles(hand.check_dofs(dofs))


def plan_picture(plan, sensor, *, path: str | Path | None = None, top: int = 3, hand: Hand | None = None) -> np.ndarray:
    """The ``top`` best grasps of ``plan`` on the scan's points, with the first aligned neighbour's
    mesh overlaid (translucent), sensor frame; written to ``path`` (PNG) when given."""
    if hand is None:
        from cgdb_mj.hands import load

        hand = load()
    h = hand
    grasps = [(c.T_sensor_palm, c.pregrasp_dofs) for c in plan.candidates[:top]]
    meshes = []
    if plan.models:
        m = plan.models[0]
        T = np.asarray(m.T_sensor_model)
        v = np.asarray(m.payload.mesh.vertices) @ T[:3, :3].T + T[:3, 3]
        meshes.append((v, np.asarray(m.payload.mesh.faces), (0.6, 0.6, 0.65, 0.35)))
    rgb = render_scene(h, grasps, meshes=meshes, points=sensor.points, view_direction=beside_sensor(sensor))
    if path is not None:
        import cv2

        cv2.imwrite(str(path), rgb[..., ::-1])
    return rgb


def beside_sensor(sensor) -> np.ndarray:
    """A unit view direction (3,) (from the scan's centre towards the viewer) 70 degrees beside the
    sensor's first camera: the hands approach from the seen side and would hide the object from
    the sensor's own viewpoint."""
    u = np.asarray(sensor.T_frame_camera)[0, :3, 3] - np.asarray(sensor.center)
    u /= np.linalg.norm(u)
    side = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    return np.cos(np.radians(70)) * u + np.sin(np.radians(70)) * side
