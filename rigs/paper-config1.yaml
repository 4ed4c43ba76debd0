# The paper's "configuration (1)" (section 3.2), simulated: full 3D control.
# Sensors and actuators on three box-shaped surfaces around the rigid
# 1.56 x 0.94 x 0.5 m box, at most lambda/3 = 0.41 m apart at 280 Hz, and the
# paper's incident plane wave from +x with a 1 Pa peak.
#
# Our reconstruction of the positions, from the paper's counts:
# - 54 inner mics 0.035 m off the surface, at the centres of a regular grid of
#   cells on each face of that offset box, rows staggered where the counts allow
#   (no points on the edges or corners, where a lattice puts a third of them):
#   rows of 5, 4, 5 on the two z faces, 4 + 4 on the two y faces and 3 + 2 on
#   the two x faces; neighbours at most 0.41 m apart (lambda/3 at 280 Hz).
#   `anc-audio study` at 280 Hz, estimation error and far field mean / min:
#   5 x 4 x 3 corner lattice 2.7 %, 29.1 / 13.4 dB; unstaggered cells (4 x 3,
#   5 x 2, 3 + 2) 0.7 %, 37.3 / 19.9 dB; these 0.55 %, 41.8 / 26.1 dB (minima
#   on the 5-degree grid; 25.7 dB between its directions). Over 20
#   plane waves from other directions the estimation error of these is 0.39 %
#   on average (at most 0.58 %), of the unstaggered cells 0.39 % (0.67 %): the
#   arrangement is not tuned to the primary's direction;
# - 302 actuators: a 12 x 8 x 5 lattice 0.40 m off (300 points, spacings
#   0.215 x 0.249 x 0.325 m) plus the two centres of the x faces, which that
#   lattice misses (no box lattice has exactly 302 points);
# - 324 outer mics: a 9 x 8 x 8 lattice 0.80 m off, spacings
#   0.395 x 0.363 x 0.30 m ("the real size of the secondary sources imposed a
#   minimum distance").
name: paper-config1
description: >
  Friot et al. configuration (1): 54 inner mics, 302 actuators and 324 outer
  mics on three box surfaces around the body; plane wave from +x, 1 Pa.
backend: sim
device:
  samplerate_hz: 48000
  blocksize: 1280       # 26.7 ms: one update block (32 control samples) per callback, so that the
                         # 302 x 324 products run over 32 samples at once (see anc-audio bench)
channels:
  inner: ["1-54"]
  outer: ["55-378"]
  reference: 379
  actuators: ["1-302"]
control:
  frequency_hz: 280
  rate_hz: 1200
  taps: 6
  update: 32             # W changes every 32 control samples (27 ms): each product runs over many
                         # samples at once (BLAS); converges like the per-sample form
  precision: float32     # paths and filters: half the memory, twice the BLAS speed
scene:
  body: {shape: box, size: [1.56, 0.94, 0.5]}
  inner:   # 54 cell centres, 0.035 m off the surface (see the comment at the top)
    - [-0.6520, -0.3367, -0.2850]
    - [-0.3260, -0.3367, -0.2850]
    - [0.0000, -0.3367, -0.2850]
    - [0.3260, -0.3367, -0.2850]
    - [0.6520, -0.3367, -0.2850]
    - [-0.6113, 0.0000, -0.2850]
    - [-0.2037, 0.0000, -0.2850]
    - [0.2037, 0.0000, -0.2850]
    - [0.6112, 0.0000, -0.2850]
    - [-0.6520, 0.3367, -0.2850]
    - [-0.3260, 0.3367, -0.2850]
    - [0.0000, 0.3367, -0.2850]
    - [0.3260, 0.3367, -0.2850]
    - [0.6520, 0.3367, -0.2850]
    - [-0.6113, -0.5050, -0.1425]
    - [-0.2037, -0.5050, -0.1425]
    - [0.2037, -0.5050, -0.1425]
    - [0.6112, -0.5050, -0.1425]
    - [-0.6113, -0.5050, 0.1425]
    - [-0.2037, -0.5050, 0.1425]
    - [0.2037, -0.5050, 0.1425]
    - [0.6112, -0.5050, 0.1425]
    - [-0.8150, -0.3367, -0.1425]
    - [-0.8150, 0.0000, -0.1425]
    - [-0.8150, 0.3367, -0.1425]
    - [-0.8150, -0.2525, 0.1425]
    - [-0.8150, 0.2525, 0.1425]
    - [-0.6520, -0.3367, 0.2850]
    - [-0.3260, -0.3367, 0.2850]
    - [0.0000, -0.3367, 0.2850]
    - [0.3260, -0.3367, 0.2850]
    - [0.6520, -0.3367, 0.2850]
    - [-0.6113, 0.0000, 0.2850]
    - [-0.2037, 0.0000, 0.2850]
    - [0.2037, 0.0000, 0.2850]
    - [0.6112, 0.0000, 0.2850]
    - [-0.6520, 0.3367, 0.2850]
    - [-0.3260, 0.3367, 0.2850]
    - [0.0000, 0.3367, 0.2850]
    - [0.3260, 0.3367, 0.2850]
    - [0.6520, 0.3367, 0.2850]
    - [-0.6113, 0.5050, -0.1425]
    - [-0.2037, 0.5050, -0.1425]
    - [0.2037, 0.5050, -0.1425]
    - [0.6112, 0.5050, -0.1425]
    - [-0.6113, 0.5050, 0.1425]
    - [-0.2037, 0.5050, 0.1425]
    - [0.2037, 0.5050, 0.1425]
    - [0.6112, 0.5050, 0.1425]
    - [0.8150, -0.3367, -0.1425]
    - [0.8150, 0.0000, -0.1425]
    - [0.8150, 0.3367, -0.1425]
    - [0.8150, -0.2525, 0.1425]
    - [0.8150, 0.2525, 0.1425]
  actuators:
    - lattice: {offset: 0.40, counts: [12, 8, 5]}
    - [1.18, 0, 0]
    - [-1.18, 0, 0]
  outer:
    lattice: {offset: 0.80, counts: [9, 8, 8]}
  primary:
    plane_wave: {from_azimuth_deg: 0, from_elevation_deg: 0}
    level_pa: 1.0
