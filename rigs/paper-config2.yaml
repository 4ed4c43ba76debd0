# The paper's "configuration (2)" (section 3.3), simulated: everything in the
# plane z = 0, all around the rigid 1.56 x 0.94 x 0.5 m box, and the paper's
# incident plane wave from +x (theta = 0) with a 1 Pa peak.
#
# Our reconstruction of the positions, from the paper's counts: 54 inner mics
# 0.10 m off the surface (0.10 m apart), 56 actuators 0.30 m off (0.11 m apart),
# 58 outer mics 1.0 m off (0.20 m apart), each evenly spaced along a curve
# parallel to the box's cross-section, starting on the +x axis.
# The actuator offset is the one free choice that matters: `anc-audio study` at
# 280 Hz gives a far-field gain in the plane z = 0 of 8.2 dB with actuators
# 0.3 m off, 3.5 dB at 0.5 m and 5.6 dB at 0.7 m (estimation error 23%, 17%,
# 15%); the paper reports 5 to 10 dB there, so we keep 0.3 m.
name: paper-config2
description: >
  Friot et al. configuration (2): 54 inner mics, 56 actuators and 58 outer mics
  all around the box in the plane z = 0; plane wave from +x, 1 Pa.
backend: sim
device:
  samplerate_hz: 48000
  blocksize: 256
channels:
  inner: ["1-54"]
  outer: ["55-112"]
  reference: 113
  actuators: ["1-56"]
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
    contour: {offset: 0.10, count: 54, z: 0, start_deg: 0, stop_deg: 360}
  actuators:
    contour: {offset: 0.30, count: 56, z: 0, start_deg: 0, stop_deg: 360}
  outer:
    contour: {offset: 1.00, count: 58, z: 0, start_deg: 0, stop_deg: 360}
  primary:
    plane_wave: {from_azimuth_deg: 0, from_elevation_deg: 0}
    level_pa: 1.0
