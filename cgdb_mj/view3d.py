"""Interactive 3D pages: a stored model's grasps, a plan with its aligned neighbours, a dynamic
result, each one self-contained HTML file that turns, pans and zooms in any browser, offline.

The page is trimesh's three.js viewer (three.js and the scene, as GLB, embedded in the file) with a
panel of ours on top: a step through the page's items (grasps, candidates) one at a time or all
together, a line of figures per item, and a switch per layer (object, contacts, friction cones, each
neighbour...). ``#item=3`` or ``#all`` at the end of the page's address opens it there.

`grasps_view`, `plan_view` and `dynamic_view` return a `Page`: ``save(path)`` writes it, and a
notebook shows it inline (its ``_repr_html_`` is an iframe). Every pose is in the page's one frame:
the object frame for stored grasps and dynamic results, the sensor frame for a plan. The hand is
drawn with its own visual meshes (its collision geoms when it has no others), decimated for display.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.base import PALM_BODY, Hand, check_pose, pose_to_mocap
from cgdb_mj.integrity import hand_step

OBJECT_RGBA = (110, 140, 185, 255)
GHOST_RGBA = (110, 140, 185, 70)
HAND_RGBA = (220, 130, 60, 255)
BEST_RGBA = (60, 170, 80, 255)
OTHER_RGBA = (205, 170, 120, 150)
CONTACT_RGBA = (200, 30, 30, 255)
CONE_RGBA = (230, 60, 60, 90)
HELD_RGBA = (40, 160, 60, 255)
FAILED_RGBA = (200, 40, 40, 255)
NOT_RUN_RGBA = (150, 150, 150, 255)
POINTS_RGBA = (30, 30, 40, 255)
COLLISION_RGBA = (170, 90, 200, 110)
NEIGHBOUR_RGBAS = ((110, 140, 185, 110), (150, 110, 180, 110), (90, 160, 150, 110), (180, 150, 90, 110))
# Display budgets (faces): what keeps a page of 15 Inspire grasps near 1 MB and quick to draw.
OBJECT_FACES = 6000
HAND_GEOM_FACES = 800
MAX_POINTS = 4000
# Where a page of an object is seen from (from the object towards the viewer, object frame).
OBLIQUE_VIEW = (1.0, -1.2, 0.9)


@dataclass(frozen=True)
class Page:
    """A self-contained interactive HTML page (``html``) and the scene it draws (``scene``); ``save``
    writes it, notebooks show it inline."""

    html: str = field(repr=False)
    title: str
    # What the page draws, as a trimesh scene (node "L{layer}_{item or n}_{k}"); export it to GLB or
    # look at it in trimesh's own viewer.
    scene: trimesh.Scene | None = field(default=None, repr=False, compare=False)
    # The panel's content: "layers" [{label, on}] and "items" [{label, info: [lines]}].
    meta: dict = field(default_factory=dict, repr=False, compare=False)

    def __repr__(self) -> str:
        return f"Page({self.title!r}, {len(self.html) / 1e6:.1f} MB)"

    def save(self, path: str | Path) -> Path:
        """Write the page to ``path`` (a file; its folder must exist) and return the path."""
        path = _page_path(path)
        try:
            path.write_text(self.html, encoding="utf-8")
        except OSError as exc:
            raise CgdbInputError(f"cannot write {path}: {exc.strerror or exc}") from exc
        return path

    def _repr_html_(self) -> str:
        return (f'<iframe srcdoc="{html.escape(self.html, quote=True)}" title="{html.escape(self.title)}" '
                'style="width:100%;height:520px;border:1px solid #ddd" sandbox="allow-scripts"></iframe>')


def _page_path(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise CgdbInputError(f"--out {path} is a folder: give the page's file name, e.g. {path / 'page.html'}")
    if not path.parent.is_dir():
        raise CgdbInputError(f"cannot write {path}: no folder {path.parent}")
    return path


def check_out_path(path: str | Path) -> Path:
    """``path`` as a Path when a page can be written there, or CgdbInputError saying why not
    (checked before any work, so a long computation never ends in a failed write)."""
    path = _page_path(path)
    existed = path.exists()
    try:
        with open(path, "a", encoding="utf-8"):
            pass
    except OSError as exc:
        raise CgdbInputError(f"cannot write {path}: {exc.strerror or exc}") from exc
    if not existed:
        path.unlink()
    return path


def grasps_view(db, model: str | int, scale: float = 1.0, hand: str | Hand = "barrett", *,
                max_grasps: int | None = None, mu: float | None = None) -> Page:
    """A page of a stored model at ``scale`` with ``hand``'s stored grasps (best ε first, at most
    ``max_grasps``), one at a time: the object, the hand at its closed DOFs, the contacts and their
    friction cones (``mu``, the grasps' own by default), each grasp's index, ε, volume and, where the
    store has them, its dynamic results. Object frame. ``db`` a `cgdb_mj.database.Database`;
    ``hand`` what `hands.load` takes (a shipped hand's name, a description file) or a loaded
    `Hand`; its ``name``'s grasps are read."""
    from cgdb_mj.grasping import DEFAULT_MU, _check_positive, static_grasp, static_scene
    from cgdb_mj.hands import load
    from cgdb_mj.plan import _check_count

    h = hand if isinstance(hand, Hand) else load(hand)
    hand = h.name
    index = db.index(model)
    name = db.names[index]
    grasps = db.grasps(index, scale, hand)
    dyn = db.dynamic_results(index, scale, hand) if db.has(hand_step("dynamics", hand)) else None
    mu = DEFAULT_MU if mu is None else mu
    _check_positive(mu=mu)
    n = len(grasps["epsilon"])
    if max_grasps is not None:
        _check_count("max_grasps", max_grasps, "a whole number of at least 1", least=1)
        n = min(n, int(max_grasps))
    obj = db.object_model(index, scale)
    b = _Builder()
    size = cone_size(obj.max_radius)
    layer_obj, layer_hand = b.layer("object"), b.layer(f"hand ({hand})")
    layer_contacts, layer_cones = b.layer("contacts"), b.layer(f"friction cones (μ={mu:g})")
    layer_collision = b.layer("collision geoms (what the simulation touches)", on=False) if has_visual_geoms(h) else None
    b.mesh(_display_mesh(obj.mesh), OBJECT_RGBA, layer_obj, key="object")
    sc = static_scene(h, obj)
    for g in range(n):
        # Closed again from the pre-grasp: the stored DOFs do not give a Barrett finger's joint
        # angles after its clutch broke away (its DOF is then the distal joint's alone).
        r = static_grasp(h, obj, grasps["T_object_palm"][g], grasps["pregrasp_dofs"][g], mu=mu, scene=sc)
        info = [f"ε {grasps['epsilon'][g]:.4f} · GWS volume {grasps['volume'][g]:.3g}",
                f"{r.n_contacts} contacts · standoff {grasps['standoff'][g] * 1000:.1f} mm"]
        if dyn is not None:
            info += [f"{p}: " + ("held, " + f"{int(dyn[f'{p}_directions'][g])}/6 directions" if dyn[f"{p}_held"][g]
                                 else f"not held ({dyn[f'{p}_reason'][g]})") for p in ("squeeze", "paper")]
        item = b.item(f"grasp {g} ({g + 1} of {len(grasps['epsilon'])})", info)
        b.hand(h, r.T_object_palm, r.joint_angles, HAND_RGBA, layer_hand, item, layer_collision)
        b.contacts(r.contact_points, r.contact_normals, mu, size, layer_contacts, layer_cones, item)
    if n == 0:
        b.item("no grasps", [grasps["reason"] or f"the store holds no {hand} grasps of {name} at scale {scale:g}"])
    return b.page(f"{name} ×{scale:g}: {n} {hand} grasps", view=OBLIQUE_VIEW)


def stored_view(db, model: str | int, scale: float = 1.0, hand: str = "barrett", *, dynamic: str | None = None,
                grasp: int = 0, max_grasps: int | None = None) -> Page:
    """The page ``python -m cgdb_mj.database show`` writes: `grasps_view` of a stored model, or with
    ``dynamic`` ("paper" or "squeeze") `dynamic_view` of its stored grasp row ``grasp`` simulated
    under that protocol with the disturbance test (the store's dynamic mass, the grasps' μ). Every
    argument is checked before any work."""
    from cgdb_mj.dynamics import PROTOCOLS, disturbance_test, dynamic_grasp
    from cgdb_mj.grasping import DEFAULT_MU
    from cgdb_mj.hands import load
    from cgdb_mj.masses import dynamic_object

    if dynamic is None:
        return grasps_view(db, model, scale, hand, max_grasps=max_grasps)
    index = db.index(model)
    h = load(hand)
    hand = h.name
    grasps = db.grasps(index, scale, hand)
    if dynamic not in PROTOCOLS:
        raise CgdbInputError(f"--dynamic {dynamic!r}: choose one of {PROTOCOLS}")
    n = len(grasps["epsilon"])
    if isinstance(grasp, bool) or not isinstance(grasp, (int, np.integer)) or not 0 <= grasp < n:
        raise CgdbInputError(f"--grasp {grasp!r}: {db.names[index]} ×{scale:g} has {n} {hand} grasps"
                             + (f" (rows 0 to {n - 1})" if n else ""))
    obj = dynamic_object(db, db.names[index], scale)
    result = dynamic_grasp(h, obj, grasps["T_object_palm"][grasp], grasps["pregrasp_dofs"][grasp],
                           protocol=dynamic, mu=DEFAULT_MU)
    return dynamic_view(h, obj, disturbance_test(h, obj, result), title=f"{obj.name} ×{scale:g}, grasp {grasp}")


def plan_view(plan, sensor, *, hand: Hand | None = None, top: int = 10) -> Page:
    """A page of a `cgdb_mj.plan.Plan` made from ``sensor`` (its `cgdb_mj.sensor.SensorViews`): the
    scan's points, each aligned neighbour at each scale (a switch each, the first on), and the
    ``top`` ranked candidates of ``hand`` (the Barrett by default) at their pre-grasps with their
    votes, one at a time or all together, the best in green. Sensor frame, seen from beside the
    sensor's first camera."""
    from cgdb_mj.pictures import beside_sensor
    from cgdb_mj.plan import _check_count

    _check_count("top", top, "a whole number of at least 1", least=1)
    if hand is None:
        from cgdb_mj.hands import load

        hand = load()
    b = _Builder()
    layer_points = b.layer("scan points")
    p = np.asarray(sensor.points, float)
    b.points(p[np.linspace(0, len(p) - 1, min(len(p), MAX_POINTS)).astype(int)] if len(p) else p, layer_points)
    for i, m in enumerate(plan.models):
        a = plan.alignments.get((m.name, m.scale))
        fit = "" if a is None else f", fitness {a.fitness:.2f}, rms {a.inlier_rms * 1000:.1f} mm"
        layer = b.layer(f"{m.name} ×{m.scale:g}{fit}", on=i == 0)
        b.mesh(_display_mesh(m.payload.mesh), NEIGHBOUR_RGBAS[i % len(NEIGHBOUR_RGBAS)], layer,
               key=f"neighbour{i}", transform=check_pose(m.T_sensor_model, f"{m.name} pose"))
    layer_hands = b.layer("candidates")
    for r, c in enumerate(plan.candidates[:top]):
        info = [f"from {c.neighbour} ×{c.scale:g}, its grasp {c.grasp} (own ε {c.own_epsilon:.3f})",
                f"closed on {c.votes:g} other neighbours, mean ε {c.mean_epsilon:.3f}"]
        if c.dynamic_votes is not None:
            info.append(f"held dynamically on {c.dynamic_votes:g} models")
        if c.backoff:
            info.append(f"backed off {c.backoff * 1000:.1f} mm to clear the scan")
        item = b.item(f"rank {r + 1} of {len(plan.candidates)}" + (" (best)" if r == 0 else ""), info)
        b.hand(hand, check_pose(c.T_sensor_palm, "candidate pose"), hand.joint_angles(c.pregrasp_dofs),
               BEST_RGBA if r == 0 else OTHER_RGBA, layer_hands, item)
    if not plan.candidates:
        b.item("no candidates", ["the plan transferred no grasp"])
    return b.page(f"plan: {len(plan.candidates)} candidates from {', '.join(plan.neighbours.names)}",
                  view=beside_sensor(sensor))


def dynamic_view(hand: Hand, obj, result, *, physics=None, title: str | None = None) -> Page:
    """A page of a `cgdb_mj.dynamics.DynamicResult` of ``hand`` on ``obj`` (an ObjectModel): the
    object where it started (ghost) and where it settled in the hand, the hand at its final joint
    angles, the final contacts with their friction cones, and the six disturbance directions from the
    centre of mass (green held, red failed, grey not run). Object frame at the start. ``physics``:
    the `scene.PhysicsOptions` the result was simulated with (the default ones otherwise)."""
    T_settled = settled_object_pose(hand, obj, result, physics=physics)
    b = _Builder()
    layer_start, layer_settled = b.layer("object at the start"), b.layer("object settled")
    layer_hand, layer_contacts, layer_cones = b.layer(f"hand ({hand.name})"), b.layer("contacts"), b.layer("friction cones")
    layer_dist = b.layer("disturbances (green held)")
    mesh = _display_mesh(obj.mesh)
    b.mesh(mesh, GHOST_RGBA, layer_start, key="start")
    b.mesh(mesh, OBJECT_RGBA, layer_settled, key="settled", transform=T_settled)
    b.hand(hand, check_pose(result.T_object_palm, "result pose"), np.asarray(result.joint_angles, float),
           HAND_RGBA, layer_hand, None)
    size = cone_size(obj.max_radius)
    p = np.asarray(result.contact_points, float).reshape(-1, 3) @ T_settled[:3, :3].T + T_settled[:3, 3]
    nrm = np.asarray(result.contact_normals, float).reshape(-1, 3) @ T_settled[:3, :3].T
    b.contacts(p, nrm, result.mu, size, layer_contacts, layer_cones, None)
    com = T_settled[:3, :3] @ np.asarray(obj.center_of_mass, float) + T_settled[:3, 3]
    held = result.disturbance_held
    if held is not None:
        from cgdb_mj.dynamics import DIRECTIONS

        shown = np.asarray(result.disturbance_displacement, float)
        for k, direction in enumerate(DIRECTIONS):
            rgba = NOT_RUN_RGBA if not np.isfinite(shown[k]) else HELD_RGBA if held[k] else FAILED_RGBA
            b.arrow(com, direction, 1.6 * obj.max_radius, rgba, layer_dist)
    verdict = "held" if result.held else f"not held ({result.reason})"
    info = [f"{result.protocol}: {verdict}, ε {result.epsilon:.4f}, {result.n_contacts} contacts",
            f"moved {result.displacement * 1000:.1f} mm, turned {math.degrees(result.rotation):.1f}° while settling",
            f"deepest penetration {result.max_penetration * 1000:.2f} mm"]
    if result.directions_held is not None:
        info.append(f"held against {result.directions_held}/6 disturbances (+x −x +y −y +z −z: "
                    + " ".join("✓" if h else "·" if not np.isfinite(d) else "✗"
                               for h, d in zip(held, result.disturbance_displacement)) + ")")
    b.item(f"{obj.name}: {verdict}", info)
    return b.page(f"{title or obj.name}: dynamic {result.protocol} grasp ({hand.name})", view=OBLIQUE_VIEW)


def settled_object_pose(hand: Hand, obj, result, *, physics=None) -> np.ndarray:
    """The object's pose (4, 4) where ``result`` (a DynamicResult) settled, in the object frame at
    the start; the identity for a result with no settled state (not simulated)."""
    from cgdb_mj.dynamics import dynamic_scene
    from cgdb_mj.scene import PhysicsOptions

    if result.settled_state is None:
        return np.eye(4)
    physics = replace(PhysicsOptions() if physics is None else physics, mu=result.mu)
    sc = dynamic_scene(hand, obj, physics)
    data = mujoco.MjData(sc.model)
    mujoco.mj_setState(sc.model, data, np.asarray(result.settled_state, float), mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_kinematics(sc.model, data)
    T = np.eye(4)
    T[:3, :3] = data.xmat[sc.object_body].reshape(3, 3)
    T[:3, 3] = data.xpos[sc.object_body]
    return T


def cone_size(max_radius: float) -> float:
    """The height (m) of the drawn friction cones for an object of ``max_radius`` (m)."""
    return float(np.clip(0.25 * max_radius, 0.006, 0.03))


def cone_pose(point: np.ndarray, normal: np.ndarray, size: float) -> np.ndarray:
    """The pose (4, 4, scale ``size`` m included) of a drawn friction cone at a contact ``point``
    (3,) whose unit ``normal`` (3,) points into the object: the cone of forces a finger may push
    with, apex at the contact, opening out of the object (as GraspIt! draws it)."""
    T = np.eye(4)
    T[:3, :3] = size * trimesh.geometry.align_vectors([0, 0, 1], -np.asarray(normal, float))[:3, :3]
    T[:3, 3] = point
    return T


class _Builder:
    """A trimesh scene whose nodes are named for the page's panel: ``L{layer}_{item or n}_{k}``."""

    def __init__(self):
        self.scene = trimesh.Scene()
        self.layers: list[dict] = []
        self.items: list[dict] = []
        self._geometry: dict[tuple, str] = {}
        self._n = 0

    def layer(self, label: str, on: bool = True) -> int:
        self.layers.append({"label": label, "on": bool(on)})
        return len(self.layers) - 1

    def item(self, label: str, info: Sequence[str]) -> int:
        self.items.append({"label": label, "info": list(info)})
        return len(self.items) - 1

    def _add(self, key: tuple, make, layer: int, item: int | None, transform: np.ndarray | None) -> None:
        # A geometry is stored once and placed by its nodes: 15 hands are 15 sets of transforms.
        node = f"L{layer}_{'n' if item is None else item}_{self._n}"
        self._n += 1
        geom = self._geometry.get(key)
        if geom is None:
            geom = self._geometry[key] = f"g{len(self._geometry)}"
            self.scene.add_geometry(make(), geom_name=geom, node_name=node, transform=transform)
        else:
            self.scene.graph.update(frame_to=node, matrix=np.eye(4) if transform is None else transform, geometry=geom)

    def mesh(self, mesh: trimesh.Trimesh, rgba, layer: int, item: int | None = None, *, key: str,
             transform: np.ndarray | None = None) -> None:
        self._add((key, rgba), lambda: _coloured(mesh, rgba), layer, item, transform)

    def points(self, points: np.ndarray, layer: int) -> None:
        if len(points):
            cloud = trimesh.PointCloud(points, colors=np.tile(POINTS_RGBA, (len(points), 1)))
            self._add(("points", self._n), lambda: cloud, layer, None, None)

    def hand(self, hand: Hand, T_frame_palm: np.ndarray, q: np.ndarray, rgba, layer: int, item: int | None,
             collision_layer: int | None = None) -> None:
        """The hand's visual meshes in ``layer``, and its collision geoms in ``collision_layer``."""
        for collision, into in ((False, layer), (True, collision_layer)):
            if into is None:
                continue
            for k, (mesh, T) in enumerate(hand_geoms(hand, T_frame_palm, q, collision=collision)):
                colour = COLLISION_RGBA if collision else rgba
                self._add((hand.name, id(hand), collision, k, colour), lambda mesh=mesh, c=colour: _coloured(mesh, c),
                          into, item, T)

    def contacts(self, points: np.ndarray, normals: np.ndarray, mu: float, size: float, layer_points: int,
                 layer_cones: int, item: int | None) -> None:
        for p, n in zip(points, normals):
            self._add(("cone", mu), lambda: _coloured(_unit_cone(mu), CONE_RGBA), layer_cones, item, cone_pose(p, n, size))
            S = np.eye(4)
            S[:3, :3] *= 0.12 * size
            S[:3, 3] = p
            self._add(("contact",), lambda: _coloured(trimesh.creation.icosphere(1, 1.0), CONTACT_RGBA),
                      layer_points, item, S)

    def arrow(self, origin: np.ndarray, direction: np.ndarray, length: float, rgba, layer: int) -> None:
        T = np.eye(4)
        T[:3, :3] = length * trimesh.geometry.align_vectors([0, 0, 1], np.asarray(direction, float))[:3, :3]
        T[:3, 3] = origin
        self._add(("arrow", rgba), lambda: _coloured(_unit_arrow(), rgba), layer, None, T)

    def page(self, title: str, *, view: Sequence[float]) -> Page:
        if not self.scene.geometry:
            raise CgdbInputError(f"nothing to show for {title!r}")
        _frame_camera(self.scene, np.asarray(view, float))
        from trimesh.viewer.notebook import scene_to_html

        meta = {"title": title, "layers": self.layers, "items": self.items, "point_px": 3}
        page = scene_to_html(self.scene)
        head = page.index("<head>") + len("<head>")
        body = page.rindex("</body>")
        page = (page[:head] + f"<title>{html.escape(title)}</title>" + _ERRORS_JS + page[head:body]
                + _PANEL.replace("__META__", json.dumps(meta).replace("</", "<\\/")) + page[body:])
        # trimesh's template names itself in a second <title>; ours comes first and is the one shown.
        return Page(page, title, self.scene, meta)


def hand_geoms(hand: Hand, T_frame_palm: np.ndarray, q: np.ndarray, *,
               collision: bool = False) -> list[tuple[trimesh.Trimesh, np.ndarray]]:
    """The hand's display meshes (its visual geoms; its collision geoms, the ones the simulation
    touches, with ``collision`` or when it has no others), each in its geom frame, decimated, and
    each geom's pose (4, 4) in the frame of ``T_frame_palm`` with the joints at ``q``
    (``hand.joint_names`` order)."""
    model, data, qpos_adr, shown = _hand_display(hand)
    data.mocap_pos[0], data.mocap_quat[0] = pose_to_mocap(T_frame_palm)
    data.qpos[qpos_adr] = q
    mujoco.mj_kinematics(model, data)
    out = []
    for g, mesh in shown["collision" if collision else "visual"]:
        T = np.eye(4)
        T[:3, :3] = data.geom_xmat[g].reshape(3, 3)
        T[:3, 3] = data.geom_xpos[g]
        out.append((mesh, T))
    return out


def has_visual_geoms(hand: Hand) -> bool:
    """Whether the hand is drawn with visual meshes of its own, apart from its collision geoms."""
    shown = _hand_display(hand)[-1]
    return shown["visual"] is not shown["collision"]


def _hand_display(hand: Hand):
    # Kept on the hand: compiling the hand and decimating its CAD meshes is the slow part of a page.
    cached = hand.__dict__.get("_display")
    if cached is not None:
        return cached
    model = hand.spec().compile()
    data = mujoco.MjData(model)
    if model.body(PALM_BODY).mocapid[0] != 0:
        raise CgdbInputError(f"hand {hand.name}: its palm must be its only mocap body")
    visual = (model.geom_contype == 0) & (model.geom_conaffinity == 0)

    def meshes(mask):
        geoms = [g for g in np.flatnonzero(mask) if model.geom_rgba[g, 3] > 0 or not visual[g]]
        return [(g, m) for g in geoms if (m := _geom_mesh(model, g)) is not None]

    collision = meshes(~visual)
    shown = {"collision": collision, "visual": meshes(visual) if visual.any() else collision}
    qpos_adr = np.array([model.joint(n).qposadr[0] for n in hand.joint_names])
    cached = hand.__dict__["_display"] = (model, data, qpos_adr, shown)
    return cached


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """Geom ``g``'s shape as a mesh in its own frame (None for a plane or other unbounded type)."""
    t, size = mujoco.mjtGeom(model.geom_type[g]), model.geom_size[g]
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        mesh = trimesh.Trimesh(model.mesh_vert[va:va + vn].copy(), model.mesh_face[fa:fa + fn].copy(), process=False)
        return _decimated(mesh, HAND_GEOM_FACES)
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[12, 12])
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(2, size[0])
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        s = trimesh.creation.icosphere(2, 1.0)
        s.vertices *= size
        return s
    return None


def _display_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    return _decimated(trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=False), OBJECT_FACES)


def _decimated(mesh: trimesh.Trimesh, faces: int) -> trimesh.Trimesh:
    if len(mesh.faces) <= faces:
        return mesh
    return mesh.simplify_quadric_decimation(face_count=faces)


def _coloured(mesh: trimesh.Trimesh, rgba) -> trimesh.Trimesh:
    m = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    m.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        baseColorFactor=list(rgba), metallicFactor=0.1, roughnessFactor=0.7,
        alphaMode="BLEND" if rgba[3] < 255 else "OPAQUE", doubleSided=True))
    return m


def _unit_cone(mu: float) -> trimesh.Trimesh:
    """A friction cone of height 1 and radius ``mu``, apex at the origin, opening along +z."""
    cone = trimesh.creation.cone(radius=mu, height=1.0, sections=16)
    cone.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0]))
    cone.apply_translation([0, 0, 1.0])
    return cone


def _unit_arrow() -> trimesh.Trimesh:
    shaft = trimesh.creation.cylinder(radius=0.025, height=0.75, sections=12)
    shaft.apply_translation([0, 0, 0.375])
    head = trimesh.creation.cone(radius=0.07, height=0.25, sections=16)
    head.apply_translation([0, 0, 0.75])
    return trimesh.util.concatenate([shaft, head])


def _frame_camera(scene: trimesh.Scene, direction: np.ndarray) -> None:
    """Point the scene's camera at its bounds from ``direction`` (from the centre to the camera)."""
    z = direction / np.linalg.norm(direction)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    R = np.eye(4)
    R[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    lo, hi = scene.bounds
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    fov = 40.0
    scene.camera.fov = (fov, fov)
    R[:3, 3] = 0.5 * (lo + hi) + z * 1.1 * radius / math.tan(math.radians(fov / 2))
    scene.camera_transform = R


# First in <head>: every script error, rejected promise and console.error of the page (three.js
# reports a failed WebGL context that way) lands on <html data-cgdb-errors>, which tests read.
_ERRORS_JS = """<script>(function(){var d=document.documentElement;function note(m){
d.setAttribute('data-cgdb-errors',(d.getAttribute('data-cgdb-errors')||'')+String(m)+' | ');}
window.addEventListener('error',function(e){note(e.message||e);});
window.addEventListener('unhandledrejection',function(e){note('promise: '+(e.reason&&e.reason.message||e.reason));});
var ce=console.error;console.error=function(){note(Array.prototype.join.call(arguments,' '));ce.apply(console,arguments);};
})();</script>"""

# Our panel. It waits for trimesh's viewer to have loaded the scene (its globals scene, camera,
# controls, render), then finds the nodes by the names _Builder gave them.
_PANEL = """<div id="cgdb-panel" style="position:fixed;top:8px;left:8px;max-width:300px;background:rgba(255,255,255,.9);
font:12px/1.3 sans-serif;padding:8px 10px;border:1px solid #bbb;border-radius:4px;z-index:10">
<b id="cgdb-title"></b>
<div id="cgdb-step" style="margin:6px 0"><button id="cgdb-prev" title="previous (left arrow)">&#9664;</button>
<span id="cgdb-label" style="margin:0 6px"></span><button id="cgdb-next" title="next (right arrow)">&#9654;</button>
<label style="margin-left:8px"><input type="checkbox" id="cgdb-all"> all</label></div>
<div id="cgdb-info" style="white-space:pre-wrap;margin-bottom:6px"></div>
<div id="cgdb-layers"></div>
<div style="color:#777;margin-top:6px;font-size:11px">drag: turn &middot; right-drag: pan &middot; wheel: zoom</div></div>
<script>(function(){
var META=__META__;
var st={item:0,all:false,on:META.layers.map(function(l){return l.on;})};
var h=location.hash.slice(1);
if(h==='all'){st.all=true;}else{var m=/^item=(\\d+)$/.exec(h);if(m){st.item=Math.min(+m[1],Math.max(META.items.length-1,0));st.all=false;}}
var nodes=[];
function $(id){return document.getElementById(id);}
function apply(){
  nodes.forEach(function(n){n[0].visible=st.on[n[1]]&&(n[2]<0||st.all||n[2]===st.item);});
  var it=META.items[st.item]||{label:'',info:[]};
  $('cgdb-label').textContent=st.all?(META.items.length+' shown'):it.label;
  $('cgdb-info').textContent=st.all?'':it.info.join('\\n');
  $('cgdb-all').checked=st.all;
  document.body.setAttribute('data-cgdb-item',st.all?'all':String(st.item));
  render();
}
function step(d){var n=META.items.length;if(!n)return;st.all=false;st.item=(st.item+d+n)%n;apply();}
function init(){
  scene.traverse(function(o){
    var m=/^L(\\d+)_(n|\\d+)_/.exec(o.name);
    if(m)nodes.push([o,+m[1],m[2]==='n'?-1:+m[2]]);
    if(o.isPoints){o.material.size=META.point_px;o.material.sizeAttenuation=false;}
  });
  $('cgdb-title').textContent=META.title;
  if(META.items.length<2)$('cgdb-step').style.display='none';
  META.layers.forEach(function(l,i){
    var lab=document.createElement('label');lab.style.display='block';
    var box=document.createElement('input');box.type='checkbox';box.checked=st.on[i];box.id='cgdb-layer-'+i;
    box.onchange=function(){st.on[i]=box.checked;apply();};
    lab.appendChild(box);lab.appendChild(document.createTextNode(' '+l.label));$('cgdb-layers').appendChild(lab);
  });
  $('cgdb-prev').onclick=function(){step(-1);};$('cgdb-next').onclick=function(){step(1);};
  $('cgdb-all').onchange=function(){st.all=this.checked;apply();};
  window.addEventListener('keydown',function(e){if(e.key==='ArrowRight')step(1);if(e.key==='ArrowLeft')step(-1);});
  apply();
  document.body.setAttribute('data-cgdb-status','ready');
  document.body.setAttribute('data-cgdb-nodes',String(nodes.length));
}
(function wait(){if(typeof controls!=='undefined'&&controls&&typeof scene!=='undefined'&&scene)init();else setTimeout(wait,30);})();
})();</script>
"""
