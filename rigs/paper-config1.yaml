# The paper's "configuration (1)" (section 3.2), simulated: full 3D control.
# Sensors and actuators on three box-shaped surfaces around the rigid
# 1.56 x 0.94 x 0.5 m box, at most lambda/3 = 0.41 m apart at 280 Hz, and the
# paper's incident plane wave from +x with a 1 Pa peak.
#
# Our reconstruction of the positions, from the paper's counts:
# - 54 inner mics: a 5 x 4 x 3 lattice (corners included) on a box 0.035 m off
#   the surface, spacings 0.4075 x 0.3367 x 0.2917 m; 54 is the only lattice count
#   that keeps every spacing under lambda/3 this close to the body;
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
  inner:
    lattice: {offset: 0.035, counts: [5, 4, 3]}
  actuators:
    - lattice: {offset: 0.40, counts: [12, 8, 5]}
    - [1.18, 0, 0]
    - [-1.18, 0, 0]
  outer:
    lattice: {offset: 0.80, counts: [9, 8, 8]}
  primary:
    plane_wave: {from_azimuth_deg: 0, from_elevation_deg: 0}
    level_pa: 1.0
