"""Writes suboff-1to4.stl: the DARPA SUBOFF bare hull at 1:4, a binary STL in millimetres (the hull-model rig's
body). Run it from anywhere: python rigs/meshes/suboff.py

The profile is the bare hull's analytic one (N. C. Groves, T. T. Huang and M. S. Chang, "Geometric
Characteristics of DARPA SUBOFF Models", DTRC/SHD-1298-01, 1989), in feet at full scale (length 14.292 ft =
4.356 m, largest diameter 1.6667 ft = 0.508 m): the forebody for 0 <= x <= 3.333 ft,

    r = R [1.126395101 x (0.3 x - 1)^4 + 0.442874707 x^2 (0.3 x - 1)^3 + 1 - (0.3 x - 1)^4 (1.2 x + 1)]^(1/2.1),

the parallel middle body r = R to x = 10.333 ft, and the afterbody to x = 13.979 ft, with xi = (13.979167 - x) /
3.646844, r_h = 0.1175, K0 = 10, K1 = 44.6244,

    r = R [r_h^2 + r_h K0 xi^2 + (20 - 20 r_h^2 - 4 r_h K0 - K1 / 3) xi^3 + (-45 + 45 r_h^2 + 6 r_h K0 + K1) xi^4
           + (36 - 36 r_h^2 - 4 r_h K0 - K1) xi^5 + (-10 + 10 r_h^2 + r_h K0 + K1 / 3) xi^6]^(1/2).

The model ends there, closed by a flat disc of radius r_h R (where the propeller's hub would be); the report's
aft cap beyond it is left out. Its axis is x, the nose at the origin's -x side: the file's origin is the hull's
middle (x = 7.146 ft at full scale), so a rig's `center` places the hull's middle.
"""

from pathlib import Path

import numpy as np

FOOT = 0.3048
SCALE = 0.25
R_FT = 1.6667 / 2
FORE_FT, MIDDLE_FT, AFT_FT = 3.333, 10.333, 13.979167
AROUND = 24  # vertices around each ring: 2.1 cm apart on the largest ring at 1:4
STEP_M = 0.025  # along the hull, by the profile's arc length


def radius_ft(x):
    """The bare hull's radius (ft) at x (ft from the nose) up to the afterbody's end."""
    x = np.asarray(x, float)
    fore = R_FT * np.maximum(1.126395101 * x * (0.3 * x - 1) ** 4 + 0.442874707 * x ** 2 * (0.3 * x - 1) ** 3
                             + 1 - (0.3 * x - 1) ** 4 * (1.2 * x + 1), 0.0) ** (1 / 2.1)
    xi = (AFT_FT - x) / 3.646844
    rh, k0, k1 = 0.1175, 10.0, 44.6244
    aft = R_FT * np.sqrt(rh ** 2 + rh * k0 * xi ** 2 + (20 - 20 * rh ** 2 - 4 * rh * k0 - k1 / 3) * xi ** 3
                         + (-45 + 45 * rh ** 2 + 6 * rh * k0 + k1) * xi ** 4
                         + (36 - 36 * rh ** 2 - 4 * rh * k0 - k1) * xi ** 5
                         + (-10 + 10 * rh ** 2 + rh * k0 + k1 / 3) * xi ** 6)
    return np.where(x <= FORE_FT, fore, np.where(x <= MIDDLE_FT, R_FT, aft))


def stations():
    """Positions along the axis (m at 1:4, from the nose) evenly spaced by the profile's arc length."""
    fine = np.linspace(0.0, AFT_FT, 20001)
    x, r = fine * FOOT * SCALE, radius_ft(fine) * FOOT * SCALE
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(r)))])
    return np.interp(np.linspace(0.0, s[-1], int(np.ceil(s[-1] / STEP_M)) + 1), s, x)


def hull():
    """The closed, outward triangle mesh (vertices in metres, faces)."""
    x = stations()
    r = radius_ft(x / (FOOT * SCALE)) * FOOT * SCALE
    theta = 2 * np.pi * np.arange(AROUND) / AROUND
    rings = x[1:]  # x[0] is the nose: one vertex
    ring = np.stack([np.repeat(rings, AROUND), np.tile(np.cos(theta), len(rings)) * np.repeat(r[1:], AROUND),
                     np.tile(np.sin(theta), len(rings)) * np.repeat(r[1:], AROUND)], axis=1)
    nose, tail = np.array([[x[0], 0.0, 0.0]]), np.array([[x[-1], 0.0, 0.0]])
    vertices = np.concatenate([nose, ring, tail])
    k = np.arange(AROUND)
    faces = [np.stack([np.zeros(AROUND, int), 1 + (k + 1) % AROUND, 1 + k], axis=1)]  # the nose's fan
    for i in range(len(rings) - 1):
        a, b = 1 + i * AROUND + k, 1 + i * AROUND + (k + 1) % AROUND
        faces += [np.stack([a, b, b + AROUND], axis=1), np.stack([a, b + AROUND, a + AROUND], axis=1)]
    last = 1 + (len(rings) - 1) * AROUND
    faces.append(np.stack([np.full(AROUND, len(vertices) - 1), last + k, last + (k + 1) % AROUND], axis=1))
    faces = np.concatenate(faces)
    middle = 0.5 * AFT_FT * FOOT * SCALE
    vertices[:, 0] -= middle
    return vertices, faces


def write_stl(path, vertices, faces, scale=1000.0):
    """A binary STL of the mesh, coordinates times `scale` (millimetres)."""
    tri = (vertices[faces] * scale).astype("<f4")
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    record = np.zeros(len(faces), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    record["n"], record["v"] = normals, tri
    with open(path, "wb") as f:
        f.write(b"DARPA SUBOFF bare hull, 1:4, mm".ljust(80, b" "))
        f.write(np.uint32(len(faces)).tobytes())
        f.write(record.tobytes())


if __name__ == "__main__":
    v, f = hull()
    out = Path(__file__).with_name("suboff-1to4.stl")
    write_stl(out, v, f)
    print(f"{out}: {len(f)} triangles, length {np.ptp(v[:, 0]):.4f} m, largest diameter "
          f"{2 * np.abs(v[:, 1:]).max():.4f} m")
