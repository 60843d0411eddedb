"""Interactive 3D pages (cgdb_mj.view3d): what they draw is where the library says it is, and each
kind of page loads in a real browser (headless Chromium) without a script error and draws the
object, the hands and the figures a user steps through."""

from __future__ import annotations

import html
import json
import re

import numpy as np
import pytest
import trimesh

from cgdb_mj import view3d
from cgdb_mj.database import Database, main
from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.errors import CgdbInputError
from tests.browser import CHROMIUM, Browser

needs_browser = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (scripts/install.sh test installs Debian's)")
BACKGROUND = 255  # trimesh's viewer draws on white
READY = "document.body && document.body.dataset.cgdbStatus === 'ready'"


@pytest.fixture(scope="module")
def db():
    return Database(DEFAULT_DATABASE)


def _meta(page: view3d.Page) -> dict:
    return json.loads(re.search(r"var META=(.*?);\n", page.html).group(1))


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    b = Browser(tmp_path_factory.mktemp("chromium"))
    yield b
    b.close()


def show(browser: Browser, path, fragment: str = "") -> np.ndarray:
    """Open a page, check it loaded without a script error, and return its screenshot."""
    browser.open(path.resolve().as_uri() + fragment, READY)
    errors = browser.errors + [e for e in [browser.evaluate("document.documentElement.dataset.cgdbErrors")] if e]
    assert not errors, f"the page's scripts failed: {errors}"
    online = [u for u in browser.requests if not u.startswith(("file:", "data:", "about:"))]
    assert not online, f"the page asked the network for {online}"  # self-contained: opens offline
    assert browser.evaluate("+document.body.dataset.cgdbNodes") > 0
    return browser.screenshot()


def click(browser: Browser, element: str) -> None:
    browser.evaluate(f"document.getElementById({json.dumps(element)}).click()")


def label(browser: Browser) -> str:
    return browser.evaluate("document.getElementById('cgdb-label').textContent")


def _drawn(rgb: np.ndarray) -> np.ndarray:
    return (np.abs(rgb.astype(int) - BACKGROUND).max(axis=2) > 30)


def _share(rgb: np.ndarray, colour, tol: int = 70) -> float:
    """Share of pixels whose colour is within ``tol`` of ``colour`` up to shading (compared as chromaticity)."""
    c = np.asarray(colour[:3], float)
    px = rgb.reshape(-1, 3).astype(float)
    lit = px.sum(axis=1) > 60
    chroma = px / np.maximum(px.sum(axis=1, keepdims=True), 1) * c.sum()
    return float(((np.abs(chroma - c).max(axis=1) < tol * 0.5) & lit & _drawn(rgb).ravel()).mean())


def _distance_to_surface(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    samples, _ = trimesh.sample.sample_surface(mesh, 60_000, seed=0)
    return cKDTree(np.vstack([samples, mesh.vertices])).query(points)[0]


def _deepest_inside(parts, points: np.ndarray) -> float:
    """How deep (m) the deepest of ``points`` lies inside any of the convex ``parts`` (0 when none is)."""
    from scipy.spatial import ConvexHull

    deepest = 0.0
    for v, _ in parts:
        eq = ConvexHull(v).equations  # outward normals and offsets: n·x + d < 0 inside
        depth = -(points @ eq[:, :3].T + eq[:, 3]).max(axis=1)
        deepest = max(deepest, float(depth.max()))
    return deepest


# --- what the pages draw, without a browser ---------------------------------------------------

def _nodes(page: view3d.Page, layer: str, item: int | str) -> list[tuple[np.ndarray, trimesh.Trimesh]]:
    """(transform, geometry before it) of each node a page draws in the layer whose label starts
    with ``layer``, for one item ("n": those drawn for every item)."""
    index = next(i for i, la in enumerate(_meta(page)["layers"]) if la["label"].startswith(layer))
    return [(page.scene.graph[n][0], page.scene.geometry[page.scene.graph[n][1]])
            for n in page.scene.graph.nodes_geometry if n.startswith(f"L{index}_{item}_")]


def _drawn_at(page: view3d.Page, layer: str, item: int | str) -> list[trimesh.Trimesh]:
    """The meshes of `_nodes`, placed."""
    return [geom.copy().apply_transform(T) for T, geom in _nodes(page, layer, item)]


def test_a_grasps_page_draws_each_hand_on_its_contacts(db):
    # What the page draws for a grasp: its contacts (the centres of the drawn contact balls) on the
    # drawn hand and on the object's parts. A hand drawn at the stored DOFs instead of closed again
    # (a Barrett finger whose clutch broke away), a transposed rotation, a wrong joint order or a
    # palm pose applied twice puts the fingers millimetres to centimetres off the contacts or into
    # the object. The
    # Barrett is drawn with its collision geoms; the Panda with its visual meshes (which differ from
    # its collision meshes by up to 1.5 cm) and its collision geoms in a layer of their own.
    obj = db.object_model("025_mug", 1.0)
    parts = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in obj.parts])
    for hand, layer in (("barrett", "hand"), ("panda", "collision geoms")):
        page = view3d.grasps_view(db, "025_mug", 1.0, hand, max_grasps=4)
        for item in range(4):
            balls = _drawn_at(page, "contacts", item)
            assert len(balls) >= 2, (hand, item)
            points = np.array([b.bounds.mean(axis=0) for b in balls])
            drawn = trimesh.util.concatenate(_drawn_at(page, layer, item))
            to_hand = _distance_to_surface(drawn, points)
            assert to_hand.max() < 0.004, (hand, item, to_hand)
            assert _distance_to_surface(parts, points).max() < 0.004, (hand, item)
            # ...and the drawn hand stays out of the object, as the closing left it.
            assert _deepest_inside(obj.parts, trimesh.sample.sample_surface(drawn, 20_000, seed=0)[0]) < 0.003, (hand, item)
        assert _drawn_at(page, "hand", 0) and len(_meta(page)["layers"]) == 5 - (hand == "barrett")


def test_hand_meshes_sit_where_the_grasps_contacts_are(db):
    # The contacts of a stored grasp lie on the drawn hand (a transposed rotation, a wrong joint
    # order or a palm pose applied twice puts the fingers centimetres away) and on the object's parts.
    from cgdb_mj.grasping import static_grasp
    from cgdb_mj.hands import load

    for name in ("barrett", "panda"):
        hand = load(name)
        g = db.grasps("025_mug", 1.0, name)
        obj = db.object_model("025_mug", 1.0)
        r = static_grasp(hand, obj, g["T_object_palm"][0], g["pregrasp_dofs"][0])
        assert r.epsilon == pytest.approx(g["epsilon"][0], abs=1e-4)
        points = r.contact_points
        assert len(points) >= 2
        parts = [m.copy().apply_transform(Tg) for m, Tg in view3d.hand_geoms(hand, r.T_object_palm, r.joint_angles)]
        to_hand = _distance_to_surface(trimesh.util.concatenate(parts), points)
        # The simulation touches the object's convex parts, which bridge the mesh's small hollows.
        to_object = _distance_to_surface(trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in obj.parts]), points)
        assert to_hand.max() < 0.004, (name, to_hand)
        assert to_object.max() < 0.004, (name, to_object)


def test_friction_cones_open_out_of_the_object():
    # Apex at the contact, axis against the inward normal, half-angle atan(mu).
    p, n, size, mu = np.array([0.1, 0.0, 0.2]), np.array([0.0, 0.6, -0.8]), 0.02, 0.5
    T = view3d.cone_pose(p, n, size)
    cone = view3d._unit_cone(mu).apply_transform(T)
    apex = cone.vertices[np.argmin(np.linalg.norm(cone.vertices - p, axis=1))]
    assert np.linalg.norm(apex - p) < 1e-9
    base = cone.vertices[np.abs((cone.vertices - p) @ -n - size) < 1e-9]
    rim = np.linalg.norm(base - (p - size * n), axis=1)
    assert (rim > 1e-9).sum() >= 8  # the rim, around the base's centre
    assert np.allclose(rim[rim > 1e-9], mu * size, atol=1e-9)
    assert np.allclose(base[rim > 1e-9].mean(axis=0), p - size * n, atol=1e-9)


def test_settled_pose_is_where_the_simulation_left_the_object(db):
    from cgdb_mj.dynamics import dynamic_grasp
    from cgdb_mj.hands import load
    from cgdb_mj.masses import dynamic_object

    hand = load("barrett")
    # A grasp under which the bottle moves 3 cm and turns 15 degrees while the hand squeezes it.
    obj = dynamic_object(db, "021_bleach_cleanser", 1.0)
    g = db.grasps("021_bleach_cleanser", 1.0)
    r = dynamic_grasp(hand, obj, g["T_object_palm"][0], g["pregrasp_dofs"][0], protocol="squeeze")
    assert r.held and r.displacement > 0.02
    T = view3d.settled_object_pose(hand, obj, r)
    com = np.asarray(obj.center_of_mass)
    assert np.linalg.norm(T[:3, :3] @ com + T[:3, 3] - com) == pytest.approx(r.displacement, rel=1e-6, abs=1e-9)
    angle = np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))
    assert angle == pytest.approx(r.rotation, abs=1e-6)
    # The page draws the final contacts on the object where it settled.
    page = view3d.dynamic_view(hand, obj, r)
    points = np.array([b.bounds.mean(axis=0) for b in _drawn_at(page, "contacts", "n")])
    assert len(points) == r.n_contacts > 0
    settled = [(v @ T[:3, :3].T + T[:3, 3], f) for v, f in obj.parts]
    moved = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in settled])
    assert _distance_to_surface(moved, points).max() < 0.003


def test_a_grasps_page_shows_the_grasps_asked_for_with_their_mu_and_dynamic_verdicts(db):
    # max_grasps grasps and no more; friction cones as wide as the μ asked for (radius μ at unit
    # height, in every grasp); each grasp's lines say what the store's dynamic results say of it.
    page = view3d.grasps_view(db, "025_mug", 1.0, "barrett", max_grasps=2, mu=0.3)
    meta = _meta(page)
    assert [it["label"] for it in meta["items"]] == ["grasp 0 (1 of 15)", "grasp 1 (2 of 15)"]
    assert "friction cones (μ=0.3)" in [la["label"] for la in meta["layers"]]
    # Seen from OBLIQUE_VIEW: the camera on that side of the scene's centre, looking at it.
    lo, hi = page.scene.bounds
    camera = page.scene.camera_transform
    towards = camera[:3, 3] - (lo + hi) / 2
    view = np.asarray(view3d.OBLIQUE_VIEW) / np.linalg.norm(view3d.OBLIQUE_VIEW)
    np.testing.assert_allclose(towards / np.linalg.norm(towards), view, atol=1e-9)
    np.testing.assert_allclose(camera[:3, 2], view, atol=1e-9)  # a camera looks along its -z
    dyn = db.dynamic_results("025_mug", 1.0, "barrett")
    for g, it in enumerate(meta["items"]):
        cones = _nodes(page, "friction cones", g)
        assert len(cones) == len(_drawn_at(page, "contacts", g)) >= 2
        for _, cone in cones:
            v = cone.vertices
            assert np.hypot(v[:, 0], v[:, 1]).max() / np.ptp(v[:, 2]) == pytest.approx(0.3)
        for p, line in zip(("squeeze", "paper"), it["info"][2:], strict=True):
            held = bool(dyn[f"{p}_held"][g])
            assert line.startswith(f"{p}: held, {int(dyn[f'{p}_directions'][g])}/6" if held else f"{p}: not held"), line


def test_a_dynamic_page_draws_cones_and_disturbances_on_the_settled_object(db):
    # The bottle moves 3 cm and turns 15 degrees while the hand squeezes it: the friction cones
    # open out of the settled object (against its turned contact normals), and the six disturbance
    # arrows start at its settled centre of mass along +x -x +y -y +z -z, green for those it held.
    from cgdb_mj.dynamics import DIRECTIONS, disturbance_test, dynamic_grasp
    from cgdb_mj.hands import load
    from cgdb_mj.masses import dynamic_object

    hand = load("barrett")
    obj = dynamic_object(db, "021_bleach_cleanser", 1.0)
    g = db.grasps("021_bleach_cleanser", 1.0)
    r = disturbance_test(hand, obj, dynamic_grasp(hand, obj, g["T_object_palm"][0], g["pregrasp_dofs"][0],
                                                  protocol="squeeze"))
    assert r.rotation > np.radians(10) and r.directions_held > 0
    T = view3d.settled_object_pose(hand, obj, r)
    page = view3d.dynamic_view(hand, obj, r)
    points = r.contact_points @ T[:3, :3].T + T[:3, 3]
    moved = obj.mesh.copy().apply_transform(T)
    (settled,) = _drawn_at(page, "object settled", "n")
    assert _distance_to_surface(moved, settled.vertices).max() < 0.002
    outwards = -r.contact_normals @ T[:3, :3].T
    cones = _drawn_at(page, "friction cones", "n")
    assert len(cones) == r.n_contacts
    for cone in cones:
        v = cone.vertices
        i = np.argmin(np.linalg.norm(points[:, None] - v[None], axis=2).min(axis=1))
        apex = v[np.argmin(np.linalg.norm(v - points[i], axis=1))]
        assert np.linalg.norm(apex - points[i]) < 1e-6
        axis = v[np.linalg.norm(v - apex, axis=1) > 1e-9].mean(axis=0) - apex
        assert np.degrees(np.arccos(axis @ outwards[i] / np.linalg.norm(axis))) < 1.0
    com = T[:3, :3] @ obj.center_of_mass + T[:3, 3]
    arrows = _drawn_at(page, "disturbances", "n")
    length = 1.6 * obj.max_radius
    seen = []
    for arrow in arrows:
        along = (arrow.vertices - com) @ DIRECTIONS.T  # (n, 6)
        k = int(np.argmax(along.max(axis=0)))
        seen.append(k)
        assert along[:, k].min() == pytest.approx(0.0, abs=1e-6) and along[:, k].max() == pytest.approx(length)
        off_axis = np.linalg.norm(arrow.vertices - com - np.outer(along[:, k], DIRECTIONS[k]), axis=1)
        assert off_axis.max() < 0.08 * length
        colour = tuple(arrow.visual.material.baseColorFactor)
        assert colour == (view3d.HELD_RGBA if r.disturbance_held[k] else view3d.FAILED_RGBA), k
    assert sorted(seen) == list(range(6))


@pytest.fixture(scope="module")
def bleach_plan(db):
    """A plan of a simulated scan of the bleach bottle, from the other models of the store."""
    from cgdb_mj import plan_from_scan
    from cgdb_mj.hands import load
    from cgdb_mj.sensor import nearby_directions, simulated_scan

    obj = db.object_model("021_bleach_cleanser", 1.0)
    scan = simulated_scan(obj, nearby_directions(3, 0.4, seed=4), seed=4, params=db.config.views)
    hand = load("barrett")
    return plan_from_scan(scan, db, hand, k=3, exclude="021_bleach_cleanser"), scan, hand


def test_a_plan_page_draws_the_scan_its_aligned_neighbours_and_the_candidates_where_they_are(bleach_plan):
    # Sensor frame: the scan's points (a share of them, up to MAX_POINTS), each neighbour where its
    # alignment put it, on the scan (its inverse pose lies 4 cm off), and each candidate's hand at its
    # pose with the fingers at its pre-grasp.
    from scipy.spatial import cKDTree

    plan, scan, hand = bleach_plan
    page = view3d.plan_view(plan, scan, hand=hand, top=2)
    scan_points = np.asarray(scan.points)
    assert len(scan_points) > view3d.MAX_POINTS
    (cloud,) = [g for g in page.scene.geometry.values() if isinstance(g, trimesh.PointCloud)]
    drawn = np.asarray(cloud.vertices)
    assert len(drawn) == view3d.MAX_POINTS
    assert cKDTree(scan_points).query(drawn)[0].max() == 0  # the scan's own points
    np.testing.assert_allclose(drawn.min(axis=0), scan_points.min(axis=0), atol=0.01)
    np.testing.assert_allclose(drawn.max(axis=0), scan_points.max(axis=0), atol=0.01)
    neighbour = trimesh.util.concatenate(_drawn_at(page, _meta(page)["layers"][1]["label"], "n"))
    assert np.median(_distance_to_surface(neighbour, scan_points)) < 0.01
    for rank, c in enumerate(plan.candidates[:2]):
        at = [mesh.copy().apply_transform(Tg) for mesh, Tg in
              view3d.hand_geoms(hand, c.T_sensor_palm, hand.joint_angles(c.pregrasp_dofs))]
        expected = trimesh.util.concatenate(at)
        shown = trimesh.util.concatenate(_drawn_at(page, "candidates", rank))
        assert np.abs(shown.bounds - expected.bounds).max() < 1e-9 and shown.area == pytest.approx(expected.area)
        assert _distance_to_surface(expected, shown.vertices).max() < 1e-3


def test_each_primitive_geom_is_drawn_at_its_size():
    # A lab's hand file may build its links of any of MuJoCo's primitives (the shipped hands use
    # boxes, cylinders and meshes only): each is drawn as large as MuJoCo makes it.
    import mujoco

    model = mujoco.MjModel.from_xml_string("""<mujoco><worldbody>
      <geom type="box" size="0.01 0.02 0.03"/><geom type="cylinder" size="0.01 0.02"/>
      <geom type="capsule" size="0.01 0.02"/><geom type="sphere" size="0.015"/>
      <geom type="ellipsoid" size="0.01 0.02 0.03"/></worldbody></mujoco>""")
    for g in range(model.ngeom):
        mesh = view3d._geom_mesh(model, g)
        np.testing.assert_allclose(mesh.bounds, [-model.geom_aabb[g, 3:], model.geom_aabb[g, 3:]], rtol=0.03, atol=1e-4)


def test_grasps_page_lists_the_stored_grasps_and_stays_small(db):
    page = view3d.grasps_view(db, "025_mug", 1.0, "inspire")
    g = db.grasps("025_mug", 1.0, "inspire")
    meta = _meta(page)
    assert len(meta["items"]) == len(g["epsilon"]) >= 10
    for item, eps in zip(meta["items"], g["epsilon"]):
        assert f"ε {eps:.4f}" in item["info"][0]
    assert [la["label"].split(" (")[0] for la in meta["layers"]] == ["object", "hand", "contacts", "friction cones",
                                                                      "collision geoms"]
    assert len(page.html) < 5e6
    assert len(view3d.grasps_view(db, "025_mug", 1.0, "inspire", max_grasps=3).html) < len(page.html)
    inline = page._repr_html_()
    assert inline.startswith("<iframe srcdoc=") and html.unescape(inline.split('"')[1]) == page.html
    assert "MB" in repr(page) and len(repr(page)) < 100


def test_show_refuses_bad_input_before_any_work(tmp_path, capsys):
    store = str(DEFAULT_DATABASE)
    cases = {("025_mugg",): "unknown model '025_mugg'",
             ("025_mug", "--scale", "3"): "scale 3.0 is not stored",
             ("025_mug", "--hand", "allegro"): "unknown hand 'allegro'",
             ("025_mug", "--dynamic", "squeeze", "--grasp", "99"): "has 15 barrett grasps",
             ("025_mug", "--dynamic", "squeeze", "--grasp", "15"): "has 15 barrett grasps (rows 0 to 14)",
             ("025_mug", "--grasps", "0"): "at least 1"}
    for extra, message in cases.items():
        assert main(["show", store, *extra, "--out", str(tmp_path / "p.html")]) == 2
        assert message in capsys.readouterr().err, extra
        assert not (tmp_path / "p.html").exists()
    for out, message in ((tmp_path, "is a folder"), (tmp_path / "no" / "p.html", "no folder"),
                         (tmp_path / "f.txt" / "p.html", "no folder")):
        (tmp_path / "f.txt").write_text("")
        assert main(["show", store, "025_mug", "--out", str(out)]) == 2
        assert message in capsys.readouterr().err
    assert main(["show", store, "025_mug"]) == 2
    assert "needs one MODEL and --out" in capsys.readouterr().err
    with pytest.raises(CgdbInputError, match="top"):
        view3d.plan_view(None, None, top=0)
    with pytest.raises(CgdbInputError, match="--dynamic 'shake': choose one of"):  # checked before the object is made
        view3d.stored_view(Database(DEFAULT_DATABASE), "025_mug", dynamic="shake")


# --- in a real browser ------------------------------------------------------------------------

def _changed(a: np.ndarray, b: np.ndarray) -> float:
    return float((np.abs(a.astype(int) - b).max(axis=2) > 30).mean())


@needs_browser
def test_grasps_page_in_a_browser(db, browser, tmp_path):
    path = tmp_path / "page.html"
    assert main(["show", str(DEFAULT_DATABASE), "025_mug", "--hand", "inspire", "--out", str(path)]) == 0
    first = show(browser, path)
    h, w = first.shape[:2]
    assert _drawn(first[h // 3: 2 * h // 3, w // 3: 2 * w // 3]).mean() > 0.1  # the object and hand, centred
    assert _share(first, view3d.OBJECT_RGBA) > 0.01
    assert _share(first, view3d.HAND_RGBA) > 0.005
    assert label(browser).startswith("grasp 0 (1 of 15)")
    click(browser, "cgdb-next")
    assert label(browser).startswith("grasp 1 (2 of 15)")
    second = browser.screenshot()
    assert _changed(first, second) > 0.005  # another grasp is drawn
    click(browser, "cgdb-layer-0")  # the object off
    assert _share(browser.screenshot(), view3d.OBJECT_RGBA) < 0.2 * _share(second, view3d.OBJECT_RGBA)
    assert _changed(second, show(browser, path, "#item=1")) < 0.002  # a page opens at the grasp its address names
    assert label(browser).startswith("grasp 1 ")


@needs_browser
@pytest.mark.parametrize("hand", ["barrett", "panda"])
def test_every_hand_draws(db, browser, hand, tmp_path):
    page = view3d.grasps_view(db, "025_mug", 1.0, hand, max_grasps=2)
    rgb = show(browser, page.save(tmp_path / "page.html"))
    assert _share(rgb, view3d.HAND_RGBA) > 0.005 and _share(rgb, view3d.OBJECT_RGBA) > 0.01


@needs_browser
def test_plan_page_in_a_browser(bleach_plan, browser, tmp_path):
    plan, scan, hand = bleach_plan
    page = view3d.plan_view(plan, scan, hand=hand)
    meta = _meta(page)
    assert meta["items"][0]["label"].endswith("(best)")
    assert f"closed on {plan.candidates[0].votes:g} other neighbours" in meta["items"][0]["info"][1]
    assert [la["on"] for la in meta["layers"]][1:3] == [True, False]  # the first neighbour shown, the others a switch
    best = show(browser, page.save(tmp_path / "plan.html"))
    assert label(browser) == f"rank 1 of {len(plan.candidates)} (best)"
    assert _share(best, view3d.BEST_RGBA) > 0.003
    assert _share(best, view3d.POINTS_RGBA, tol=40) > 0.002
    click(browser, "cgdb-all")
    everything = browser.screenshot()
    assert _drawn(everything).mean() > _drawn(best).mean()
    click(browser, "cgdb-next")  # stepping leaves "all" for the next candidate, not the best's colour
    assert label(browser).startswith("rank 2 ")
    assert _share(browser.screenshot(), view3d.BEST_RGBA) < 0.2 * _share(best, view3d.BEST_RGBA)


@needs_browser
def test_dynamic_page_in_a_browser(db, browser, tmp_path):
    path = tmp_path / "dynamic.html"
    assert main(["show", str(DEFAULT_DATABASE), "025_mug", "--dynamic", "squeeze", "--out", str(path)]) == 0
    assert "held against 6/6 disturbances" in path.read_text()
    rgb = show(browser, path)
    assert _share(rgb, view3d.HELD_RGBA) > 0.003  # the disturbance arrows that held
    assert _share(rgb, view3d.OBJECT_RGBA) > 0.01
