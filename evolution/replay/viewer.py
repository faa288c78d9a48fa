"""An interactive 3-D replay of a walk in one self-contained, offline HTML file.

The page is meshcat's browser viewer (three.js, orbit camera, grid, lights), whose bundle ships
inside the `meshcat` Python package and is inlined here, so nothing is fetched. The robot is
drawn from its URDF geometry as Pinocchio reads it (visual shapes, the collision shapes of links
that have none); each link is placed per frame by Pinocchio's forward kinematics on the
recorded base pose and joint angles. Over that, a small player: play/pause, a time slider,
time and distance readouts, the ground forces on the feet as arrows and the body's path traced
on the ground.

The page's URL fragment can set it up: `#t=7.5` (or `#t=end`) opens paused at that time and
`#hide=robot` hides the robot (both are also how the tests look at it). A hidden element
`#replay-status` holds what the page shows, as JSON, with any script error it caught.
"""
from __future__ import annotations

import base64
import json
import re
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

from dynamics.collision import mesh_file
from dynamics.damage import frames_below
from dynamics.urdf import captured_stderr, drop_bad_visuals, read_urdf

__all__ = ["Part", "robot_parts", "link_poses", "replay_html", "write_html"]

GRAVITY = 9.81
FORCE_ARROW = 0.4   # arrow length of a foot force equal to the robot's weight, in units of its reach
ROOT_COLOUR, LINK_COLOUR, DAMAGED_COLOUR = 0x3d5a80, 0xc8ccd4, 0xd62828   # damaged: below a damaged joint


@dataclass(frozen=True)
class Part:
    """One shape of the robot, fixed in its link's frame."""
    link: str
    frame: int            # Pinocchio frame id of the link
    shape: object         # meshcat geometry
    placement: pin.SE3    # shape in the link frame, three.js shape axes


def _meshcat():
    """meshcat's geometry and commands (its package also imports its server, which warns)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.commands
        import meshcat.geometry
        import umsgpack  # noqa: F401  (meshcat's wire format)
    return meshcat


def _meshcat_shape(geometry, name: str):
    try:
        import coal
    except ImportError:   # older Pinocchio releases use hpp-fcl, coal's former name
        import hppfcl as coal
    mg = _meshcat().geometry

    if isinstance(geometry, coal.Box):
        return mg.Box(list(2 * np.asarray(geometry.halfSide)))
    if isinstance(geometry, coal.Sphere):
        return mg.Sphere(geometry.radius)
    if isinstance(geometry, coal.Cylinder):
        return mg.Cylinder(2 * geometry.halfLength, geometry.radius)
    if isinstance(geometry, coal.Capsule):   # drawn as its cylinder: meshcat has no capsule
        return mg.Cylinder(2 * geometry.halfLength + 2 * geometry.radius, geometry.radius)
    if isinstance(geometry, coal.BVHModelBase):  # a mesh Pinocchio loaded (scaled)
        triangles = [geometry.tri_indices(i) for i in range(geometry.num_tris)]
        faces = np.array([[t[0], t[1], t[2]] for t in triangles], dtype=np.uint32)
        return mg.TriangularMeshGeometry(np.asarray(geometry.vertices(), dtype=float), faces)
    raise ValueError(f"geometry {name!r}: shape {type(geometry).__name__} cannot be drawn")


def _drawable_xml(path: Path) -> str:
    """The URDF as Pinocchio's geometry reader gets it: the <visual> elements load_robot keeps,
    and of the shapes' meshes only those found (named by their absolute path, so Pinocchio
    finds what the contact found): what is missing is left undrawn, the robot's notes name it."""
    root = read_urdf(path)          # refuses any DTD or entity
    drop_bad_visuals(root)
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for item in link.findall(tag):
                mesh = item.find("geometry/mesh")
                if mesh is None:
                    continue
                found = mesh_file(mesh.get("filename", ""), path)
                if found is None:
                    link.remove(item)
                else:
                    mesh.set("filename", str(found.resolve()))
    return ET.tostring(root, encoding="unicode")


def robot_parts(robot) -> list[Part]:
    """The robot's shapes: each link's <visual> shapes, or its <collision> shapes if it has none.
    What cannot be drawn (a mesh not found, or one Pinocchio cannot read) is left out."""
    model, xml = robot.model, _drawable_xml(Path(robot.path))
    by_link: dict[int, list] = {}
    for kind in (pin.GeometryType.VISUAL, pin.GeometryType.COLLISION):
        with captured_stderr():   # a mesh reader's complaints: the shapes it could not read are left out
            try:
                objects = pin.buildGeomFromUrdfString(model, xml, kind).geometryObjects
            except (RuntimeError, ValueError) as err:
                warnings.warn(f"{robot.path}: the {kind.name.lower()} shapes are not drawn: {err}", stacklevel=2)
                objects = []
        found: dict[int, list] = {}
        for g in objects:
            found.setdefault(g.parentFrame, []).append(g)
        for frame, shapes in found.items():
            by_link.setdefault(frame, shapes)
    # meshcat's cylinders lie along y, URDF's along z
    upright = pin.SE3(pin.rpy.rpyToMatrix(np.pi / 2, 0, 0), np.zeros(3))
    parts = []
    for frame, shapes in by_link.items():
        for g in shapes:
            shape = _meshcat_shape(g.geometry, g.name)
            local = model.frames[frame].placement.inverse() * g.placement
            if type(shape).__name__ == "Cylinder":
                local = local * upright
            parts.append(Part(model.frames[frame].name, frame, shape, local))
    return parts


def _root_frame(model) -> int:
    """The root link's frame: the first body frame, which Pinocchio's URDF parser adds first."""
    return next(i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY)


def link_poses(robot, frames, base_pose, joint_positions) -> np.ndarray:
    """(T, len(frames), 7): world position and quaternion (x, y, z, w) of each frame per time."""
    model = robot.model
    data = model.createData()
    q = pin.neutral(model)
    out = np.empty((len(base_pose), len(frames), 7))
    for t, (pose, joints) in enumerate(zip(np.asarray(base_pose, float), np.asarray(joint_positions, float))):
        q[:7] = pose
        q[robot.q_index] = joints
        pin.framesForwardKinematics(model, data, q)
        for k, f in enumerate(frames):
            out[t, k, :3] = data.oMf[f].translation
            out[t, k, 3:] = pin.Quaternion(data.oMf[f].rotation).coeffs()
    return out


def _packed(array) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype="<f8").tobytes()).decode()


def _scene_commands(parts, names, ground, damaged=frozenset()) -> list[str]:
    import umsgpack
    mg, SetObject, SetTransform = _meshcat().geometry, _meshcat().commands.SetObject, _meshcat().commands.SetTransform

    def set_object(shape, material, path):
        # meshcat names each element by uuid1 (the clock and the host); named by its path instead,
        # the same replay is the same bytes
        command = SetObject(shape, material, path)
        for role, element in (("object", command.object), ("geometry", command.object.geometry),
                              ("material", command.object.material)):
            element.uuid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"{path}#{role}"))
        return command.lower()

    commands = []
    centre, size = ground
    slab = 0.02
    commands.append(set_object(mg.Box([size, size, slab]), mg.MeshLambertMaterial(color=0xb7c4a8), "/replay/ground"))
    commands.append(SetTransform(pin.SE3(np.eye(3), np.array([*centre, -slab / 2 - 0.003])).homogeneous,
                                 "/replay/ground").lower())
    for k, part in enumerate(parts):
        link = names.index(part.link)   # meshcat lower-cases paths: links go by their index
        path = f"/replay/robot/link{link}/{k}"
        colour = ROOT_COLOUR if link == 0 else DAMAGED_COLOUR if part.frame in damaged else LINK_COLOUR
        commands.append(set_object(part.shape, mg.MeshLambertMaterial(color=colour), path))
        commands.append(SetTransform(part.placement.homogeneous, path).lower())
    # meshcat's own wire format (msgpack, arrays as binary), as its viewer reads from its server
    return [base64.b64encode(umsgpack.packb(c)).decode() for c in commands]


def replay_html(robot, recording: dict, title: str = "", damaged=()) -> str:
    """The page for `recording`: times (T,), base_pose (T, 7), joint_positions (T, n_joints) and,
    where recorded, contact_forces (T, n_feet, 3); the links below the joints `damaged` in red."""
    times = np.asarray(recording["times"], float)
    base_pose = np.asarray(recording["base_pose"], float)
    joints = np.asarray(recording["joint_positions"], float)
    T = len(times)
    if T < 1 or base_pose.shape != (T, 7) or joints.shape != (T, robot.n_joints):
        raise ValueError(f"recording: need times (T,), base_pose (T, 7) and joint_positions (T, {robot.n_joints}); "
                         f"got {times.shape}, {base_pose.shape}, {joints.shape}")
    parts = robot_parts(robot)
    root = _root_frame(robot.model)
    frames = [root] + sorted({p.frame for p in parts} - {root})
    names = [robot.model.frames[f].name for f in frames]
    poses = link_poses(robot, frames, base_pose, joints)
    feet = link_poses(robot, robot.foot_frames, base_pose, joints)[..., :3]
    feet[..., 2] -= robot.foot_radius            # forces act where the sphere meets the ground
    forces = recording.get("contact_forces")
    forces = np.zeros_like(feet) if forces is None else np.asarray(forces, float)
    if forces.shape != feet.shape:
        raise ValueError(f"recording: contact_forces must have shape {feet.shape}, got {forces.shape}")
    xy = base_pose[:, :2]
    low, high = xy.min(0), xy.max(0)
    # reach: how far the links spread around the base; the scene's sizes follow it
    reach = float(np.linalg.norm(poses[0, :, :2] - base_pose[0, :2], axis=1).max() + robot.foot_radius.max())
    reach = max(reach, 0.1)
    cell = 0.5 * 10.0 ** np.floor(np.log10(reach / 2))   # 0.5 m for the Mantis, 5 cm for a small robot
    size = 2 * cell * np.ceil((np.ptp(xy, 0).max() + 6 * reach) / (2 * cell))
    centre = cell * np.round((low + high) / 2 / cell)
    data = {
        "title": title, "frames": T, "times": _packed(times - times[0]), "base": _packed(base_pose[:, :3]),
        "links": names, "poses": _packed(poses), "feet": _packed(feet), "forces": _packed(forces),
        "reach": reach, "force_length": FORCE_ARROW * reach / (robot.mass * GRAVITY),
        "grid": {"centre": list(centre), "size": float(size), "cell": float(cell)},
        "scene": _scene_commands(parts, names, (centre, size), frames_below(robot, damaged)),
    }
    bundle = (Path(_meshcat().viewer_assets_path()) / "dist" / "main.min.js").read_text()
    if "</script" in bundle.lower():
        raise RuntimeError("meshcat's bundle contains '</script' and cannot be inlined")
    fills = {"TITLE": _escape(title or "replay"), "BUNDLE": bundle, "DATA": _script_json(data), "PLAYER": _PLAYER}
    # one pass: what one fill brings in (a title or link name such as "@DATA@") is never filled again
    return _SLOT.sub(lambda slot: fills[slot[1]], _PAGE)


_SLOT = re.compile(r"@(TITLE|BUNDLE|DATA|PLAYER)@")


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _script_json(data) -> str:
    """data as JSON that cannot end or change the <script> element holding it: every <, > and &
    (found only inside JSON strings) written as its \\u escape, which JSON.parse reads back."""
    text = json.dumps(data, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def write_html(path, robot, recording: dict, title: str = "", damaged=()) -> int:
    """Write the replay page to `path` (damaged: as replay_html); returns its size in bytes."""
    from ..io.files import write_text

    page = replay_html(robot, recording, title, damaged)
    write_text(Path(path), page)
    return len(page.encode())


_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>@TITLE@</title>
<style>
body { margin: 0; font: 14px sans-serif; }
#meshcat-pane { width: 100vw; height: 100vh; overflow: hidden; }
#player { position: absolute; left: 0; bottom: 0; right: 0; padding: 8px 12px; display: flex; gap: 12px;
          align-items: center; background: rgba(255,255,255,0.85); }
#player input[type=range] { flex: 1; }
#readout { font-variant-numeric: tabular-nums; white-space: pre; }
#title { position: absolute; left: 12px; top: 8px; color: white; text-shadow: 0 0 3px black; }
</style>
<script>
// Before anything else: keep every script error, so that the page can report it.
window.replayErrors = [];
window.addEventListener("error", function (e) {
  replayErrors.push(String(e.message || (e.target && (e.target.src || e.target.href)) || e));
}, true);
window.addEventListener("unhandledrejection", function (e) { replayErrors.push(String(e.reason)); });
(function () {
  var original = console.error;
  console.error = function () { replayErrors.push(Array.prototype.join.call(arguments, " ")); original.apply(console, arguments); };
})();
</script>
</head><body>
<div id="meshcat-pane"></div>
<div id="title">@TITLE@</div>
<div id="player">
  <button id="play" type="button">Play</button>
  <input id="slider" type="range" min="0" value="0" step="1" aria-label="time">
  <label>speed <select id="speed"><option>0.25</option><option>0.5</option><option selected>1</option><option>2</option><option>4</option></select></label>
  <label><input id="follow" type="checkbox" checked> follow</label>
  <span id="readout"></span>
</div>
<pre id="replay-status" hidden></pre>
<script>@BUNDLE@</script>
<script id="replay-data" type="application/json">@DATA@</script>
<script>@PLAYER@</script>
</body></html>
"""

_PLAYER = r"""
(function () {
  var THREE = MeshCat.THREE;
  var data = JSON.parse(document.getElementById("replay-data").textContent);
  function unpack(text) {
    var bytes = Uint8Array.from(atob(text), function (c) { return c.charCodeAt(0); });
    return new Float64Array(bytes.buffer);
  }
  var T = data.frames, L = data.links.length;
  var times = unpack(data.times), base = unpack(data.base), poses = unpack(data.poses);
  var feet = unpack(data.feet), forces = unpack(data.forces), F = feet.length / (3 * T);
  var dt = T > 1 ? times[T - 1] / (T - 1) : 0.032;

  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  data.scene.forEach(function (command) {
    viewer.handle_command_bytearray(Uint8Array.from(atob(command), function (c) { return c.charCodeAt(0); }));
  });
  var grid = new THREE.GridHelper(data.grid.size, Math.round(data.grid.size / data.grid.cell), 0x444444, 0x888888);
  grid.rotateX(Math.PI / 2);
  grid.position.set(data.grid.centre[0], data.grid.centre[1], 0);
  viewer.set_object(["Grid"], grid);

  // A force arrow: a shaft and a head along y, from the contact point.
  var red = new THREE.MeshLambertMaterial({color: 0xd62828});
  var shaftShape = new THREE.CylinderGeometry(0.011 * data.reach, 0.011 * data.reach, 1, 12).translate(0, 0.5, 0);
  var headShape = new THREE.ConeGeometry(0.03 * data.reach, 1, 16).translate(0, 0.5, 0);
  var arrows = [];
  for (var f = 0; f < F; f++) {
    var arrow = new THREE.Group(), shaft = new THREE.Mesh(shaftShape, red), head = new THREE.Mesh(headShape, red);
    arrow.add(shaft); arrow.add(head);
    arrow.shaft = shaft; arrow.head = head;
    viewer.set_object(["replay", "forces", "foot" + f], arrow);
    arrows.push(arrow);
  }
  var up = new THREE.Vector3(0, 1, 0);
  var track = new THREE.BufferGeometry();
  var points = new Float32Array(3 * T);
  for (var t = 0; t < T; t++) { points[3 * t] = base[3 * t]; points[3 * t + 1] = base[3 * t + 1]; points[3 * t + 2] = 0.01; }
  track.setAttribute("position", new THREE.BufferAttribute(points, 3));
  viewer.set_object(["replay", "path"], new THREE.Line(track, new THREE.LineBasicMaterial({color: 0xf77f00})));

  // The camera sits in meshcat's y-up frame: world (x, y, z) is (x, z, -y) there.
  function upFrame(x, y, z) { return new THREE.Vector3(x, z, -y); }
  var camera = viewer.camera, controls = viewer.controls;
  var r = data.reach;
  camera.position.copy(upFrame(base[0] - 0.9 * r, base[1] - 1.9 * r, base[2] + 1.1 * r));
  controls.target.copy(upFrame(base[0], base[1], base[2] * 0.5));
  controls.update();

  var matrix = new THREE.Matrix4(), one = new THREE.Vector3(1, 1, 1);
  var position = new THREE.Vector3(), quaternion = new THREE.Quaternion(), direction = new THREE.Vector3();
  var slider = document.getElementById("slider"), button = document.getElementById("play");
  var readout = document.getElementById("readout"), follow = document.getElementById("follow");
  slider.max = T - 1;
  var shown = -1, playing = false, clock = 0, last = null;

  function show(k) {
    k = Math.max(0, Math.min(T - 1, k | 0));
    if (follow.checked && shown >= 0) {
      var shift = upFrame(base[3 * k] - base[3 * shown], base[3 * k + 1] - base[3 * shown + 1], 0);
      camera.position.add(shift);
      controls.target.add(shift);
    }
    for (var l = 0; l < L; l++) {
      var o = 7 * (k * L + l);
      position.set(poses[o], poses[o + 1], poses[o + 2]);
      quaternion.set(poses[o + 3], poses[o + 4], poses[o + 5], poses[o + 6]);
      viewer.handle_command({type: "set_transform", path: "/replay/robot/link" + l,
                             matrix: matrix.compose(position, quaternion, one).toArray()});
    }
    for (var f = 0; f < F; f++) {
      var o3 = 3 * (k * F + f);
      direction.set(forces[o3], forces[o3 + 1], forces[o3 + 2]);
      var size = direction.length() * data.force_length;
      arrows[f].visible = size > 0.004 * data.reach;
      if (arrows[f].visible) {
        var head = Math.min(0.09 * data.reach, 0.5 * size);
        arrows[f].position.set(feet[o3], feet[o3 + 1], feet[o3 + 2]);
        arrows[f].quaternion.setFromUnitVectors(up, direction.normalize());
        arrows[f].shaft.scale.set(1, size - head, 1);
        arrows[f].head.scale.set(1, head, 1);
        arrows[f].head.position.set(0, size - head, 0);
      }
    }
    track.setDrawRange(0, k + 1);
    var moved = Math.hypot(base[3 * k] - base[0], base[3 * k + 1] - base[1]);
    readout.textContent = "t = " + times[k].toFixed(2) + " / " + times[T - 1].toFixed(2) + " s   " +
                          moved.toFixed(2) + " m from the start";
    slider.value = k;
    shown = k;
    viewer.set_dirty();
    report();
  }

  function report() {
    viewer.render();
    var robot = viewer.scene_tree.find(["replay", "robot"]).object;
    var root = viewer.scene_tree.find(["replay", "robot", "link0"]).object;
    robot.updateMatrixWorld(true);
    var box = new THREE.Box3().setFromObject(robot), corners = [];
    [box.min.x, box.max.x].forEach(function (x) { [box.min.y, box.max.y].forEach(function (y) {
      [box.min.z, box.max.z].forEach(function (z) { corners.push(new THREE.Vector3(x, y, z).project(camera)); }); }); });
    var canvas = viewer.renderer.domElement.getBoundingClientRect();
    var xs = corners.map(function (c) { return canvas.left + (c.x + 1) / 2 * canvas.width; });
    var ys = corners.map(function (c) { return canvas.top + (1 - c.y) / 2 * canvas.height; });
    // in meshcat's z-up world, the frame of the scene object
    var at = viewer.scene.worldToLocal(new THREE.Vector3().setFromMatrixPosition(root.matrixWorld));
    document.getElementById("replay-status").textContent = JSON.stringify({
      frame: shown, time: times[shown], frames: T, playing: playing, base: [at.x, at.y, at.z],
      recorded_base: [base[3 * shown], base[3 * shown + 1], base[3 * shown + 2]],
      robot_visible: robot.visible,
      robot_box: [Math.min.apply(null, xs), Math.min.apply(null, ys), Math.max.apply(null, xs), Math.max.apply(null, ys)],
      errors: window.replayErrors});
  }

  function setPlaying(on) {
    playing = on;
    if (on && shown >= T - 1) { clock = 0; }
    else { clock = times[shown]; }
    last = null;
    button.textContent = on ? "Pause" : "Play";
  }
  function tick(now) {
    if (playing) {
      if (last !== null) { clock += (now - last) / 1000 * parseFloat(document.getElementById("speed").value); }
      last = now;
      var k = Math.min(T - 1, Math.floor(clock / dt + 1e-9));
      if (k !== shown) { show(k); }
      if (k >= T - 1) { setPlaying(false); }
    }
    requestAnimationFrame(tick);
  }
  button.addEventListener("click", function () { setPlaying(!playing); });
  slider.addEventListener("input", function () { show(parseInt(slider.value, 10)); clock = times[shown]; last = null; });
  document.addEventListener("keydown", function (e) {
    if (e.code === "Space" && e.target.tagName !== "INPUT" && e.target.tagName !== "SELECT") { e.preventDefault(); setPlaying(!playing); }
  });

  var options = {};
  location.hash.replace(/^#/, "").split("&").forEach(function (item) {
    var kv = item.split("="); if (kv[0]) { options[kv[0]] = decodeURIComponent(kv[1] || ""); }
  });
  if (options.hide === "robot") {
    viewer.scene_tree.find(["replay", "robot"]).object.visible = false;
    viewer.scene_tree.find(["replay", "forces"]).object.visible = false;
  }
  var start = 0;
  if (options.t !== undefined) {
    var seconds = options.t === "end" ? times[T - 1] : parseFloat(options.t);
    start = Math.max(0, Math.min(T - 1, Math.round((isFinite(seconds) ? seconds : 0) / dt)));
  }
  show(start);
  if (options.t === undefined) { setPlaying(true); }
  requestAnimationFrame(function () { report(); requestAnimationFrame(tick); });  // after meshcat sizes the canvas
  window.addEventListener("resize", function () { requestAnimationFrame(report); });
})();
"""
