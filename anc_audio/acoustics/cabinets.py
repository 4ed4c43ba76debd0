"""Loudspeaker cabinets: the rigid closed box each source sits in (``scene.cabinets``, ``scene.primary_cabinet``).

A cabinet of size [w, h, d] (width, height, depth) has its driver on the face towards the body's centre: the
box's axis (its depth) lies along the line from the loudspeaker to the body's centre, its width stays
horizontal (across that line), and the source, the monopole of :mod:`.sources`, is FRONT_GAP_M in front of
the face's centre. The cabinets scatter in both stages: they are in the BEM with the body and stay when it is
removed (:class:`.bem.BemSolver`'s fixed elements).

What a cabinet must not touch (another cabinet, the body, a mic, another source, the floor's other side) is
found by :func:`collisions`, which the rig's reading turns into one line.
"""

from dataclasses import dataclass

import numpy as np

from ..geometry import Body

# The monopole of a driver sits this far in front of its cabinet's face (a cone's acoustic centre is near the
# baffle's plane; the BEM integrates its field on the face finely, so the gap may be small).
FRONT_GAP_M = 0.01
# Bodies, cabinets and transducers closer than this to a cabinet are taken to touch it.
CLEARANCE_M = 0.001
# Curved bodies are checked against a cabinet at points this far apart on their surface.
SAMPLING_M = 0.005


@dataclass(frozen=True)
class Cabinet:
    """A loudspeaker's cabinet: its size (width, height, depth) in metres."""

    size: tuple

    def around(self, position, target):
        """The cabinet's box (a :class:`~anc_audio.geometry.Body`) for a source at `position` facing `target`."""
        w, h, d = self.size
        axis = np.asarray(target, float) - np.asarray(position, float)
        a = axis / np.linalg.norm(axis)
        yaw = np.degrees(np.arctan2(a[1], a[0]))
        pitch = np.degrees(-np.arcsin(np.clip(a[2], -1.0, 1.0)))  # the body frame's x along a
        center = np.asarray(position, float) - (FRONT_GAP_M + d / 2) * a
        return Body("box", (float(d), float(w), float(h)), tuple(map(float, center)), (float(yaw), float(pitch), 0.0))


def of_scene(scene):
    """Every cabinet of a rig's scene, in order: a list of (what it holds, box), the actuators' then the
    primary's (``scene.actuators[i]``, ``scene.primary.point``); empty without cabinets."""
    target = scene.body.center
    out = []
    if scene.cabinets is not None:
        out += [(f"scene.actuators[{i}]", scene.cabinets.around(p, target)) for i, p in enumerate(scene.actuators)]
    if scene.primary_cabinet is not None:
        out.append(("scene.primary.point", scene.primary_cabinet.around(scene.primary.position, target)))
    return out


def boxes_apart(a, b, clearance=CLEARANCE_M):
    """Whether two boxes (Bodies) are more than `clearance` apart: the separating axis test of two oriented
    boxes (their 3 + 3 face normals and 9 edge cross products), one of them grown by `clearance`."""
    ra, rb = a.rotation(), b.rotation()
    ha, hb = 0.5 * np.asarray(a.size) + clearance, 0.5 * np.asarray(b.size)
    t = np.asarray(b.center, float) - np.asarray(a.center, float)
    axes = [ra[:, i] for i in range(3)] + [rb[:, j] for j in range(3)]
    axes += [np.cross(ra[:, i], rb[:, j]) for i in range(3) for j in range(3)]
    for axis in axes:
        n = np.linalg.norm(axis)
        if n < 1e-9:  # parallel edges: covered by the face normals
            continue
        axis = axis / n
        if abs(t @ axis) > ha @ np.abs(ra.T @ axis) + hb @ np.abs(rb.T @ axis):
            return True
    return False


def apart_from_body(box, body, clearance=CLEARANCE_M):
    """Whether a cabinet's box is more than `clearance` from a body: exact for a box and a sphere, a curved
    body's surface sampled every SAMPLING_M (and the box's corners and faces tested against it)."""
    if body.shape == "none":
        return True
    if body.shape == "box":
        return boxes_apart(body, box, clearance)
    if body.shape == "sphere":
        return float(box.distance(np.asarray(body.center, float)[None])[0]) > body.radius + clearance
    if body.shape == "mesh":
        return mesh_apart(box, body, clearance)
    from .bem import body_mesh

    surface = body_mesh(body, SAMPLING_M)[0]
    own = body_mesh(box, SAMPLING_M)[0]
    return bool(box.distance(surface).min() > clearance and body.distance(own).min() > clearance)


def mesh_apart(box, body, clearance=CLEARANCE_M):
    """Whether a box is more than `clearance` from a mesh body: no triangle of it meets the box grown by
    `clearance` (the separating axis test of a triangle and a box: the box's 3 face normals, the triangle's, and
    the 9 cross products of their edges), and the box is not inside it."""
    rotation = box.rotation()
    half = 0.5 * np.asarray(box.size) + clearance
    tri = (body.mesh.placed(body.center, body.rotation())[body.mesh.faces] - np.asarray(box.center)) @ rotation
    edges = tri[:, [1, 2, 0]] - tri  # F x 3 edges x 3 in the box's frame
    axes = [np.broadcast_to(np.eye(3)[i], (len(tri), 3)) for i in range(3)]
    axes.append(np.cross(edges[:, 0], edges[:, 1]))
    axes += [np.cross(np.eye(3)[i], edges[:, j]) for i in range(3) for j in range(3)]
    touching = np.ones(len(tri), bool)
    for axis in axes:
        reach = np.abs(axis) @ half  # the box's half extent along each triangle's axis
        along = np.einsum("fvi,fi->fv", tri, axis)
        degenerate = np.einsum("fi,fi->f", axis, axis) < 1e-24  # a parallel edge: the face normals cover it
        touching &= degenerate | ((along.min(axis=1) <= reach) & (along.max(axis=1) >= -reach))
    if touching.any():
        return False
    return bool(body.mesh.winding_number(body.to_body_frame(np.asarray(box.center, float)[None]))[0] < 0.5)


def collisions(scene, points):
    """What the cabinets of a scene touch: a list of (key, message) for the rig's errors, the first one first.

    `points` are the transducers to keep clear of: (key, position) of every mic and source (a source is not
    tested against its own cabinet, which it is FRONT_GAP_M in front of).
    """
    boxes = of_scene(scene)
    out = []
    for i, (name, box) in enumerate(boxes):
        what, key = _cabinet_of(name), "scene.primary_cabinet" if name.startswith("scene.primary") else "scene.cabinets"
        if not apart_from_body(box, scene.body):
            out.append((key, f"{what} ({_describe(box)}) overlaps the body or is within "
                              f"{1e3 * CLEARANCE_M:g} mm of it: move the loudspeaker out, or give smaller cabinets"))
        for other, box2 in boxes[i + 1:]:
            if not boxes_apart(box, box2):
                out.append((key, f"{what} overlaps {_cabinet_of(other)} (or is within {1e3 * CLEARANCE_M:g} mm of "
                                  f"it): space the loudspeakers further apart, or give smaller cabinets"))
        for where, p in points:
            if where != name and float(box.distance(np.asarray(p, float)[None])[0]) <= CLEARANCE_M:
                at = ", ".join(f"{v:.4g}" for v in p)
                out.append((key, f"{what} ({_describe(box)}) is over {where} at ({at}) m: move it out of the box"))
        if scene.floor is not None and box.lowest_z() < scene.floor.z - CLEARANCE_M:
            out.append((key, f"{what} reaches z = {box.lowest_z():.4g} m, below the floor (scene.floor.z = "
                              f"{scene.floor.z:g} m): raise the loudspeaker, or give lower cabinets"))
    return out


def _cabinet_of(name):
    return "the primary's cabinet" if name.startswith("scene.primary") else f"the cabinet of {name}"


def _describe(box):
    return f"centre ({', '.join(f'{v:.3g}' for v in box.center)}) m"
