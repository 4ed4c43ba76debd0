# A scale hull: the paper's motivating case (the noise a submarine hull scatters), as a lab would model it.
#
# The body is the DARPA SUBOFF bare hull at 1:4 (1.065 m long, 0.127 m across), the standard research hull
# (Groves, Huang and Chang, DTRC/SHD-1298-01, 1989), read from a binary STL in millimetres that
# meshes/suboff.py writes from the report's analytic profile (2112 triangles, 2.1 cm around its largest ring,
# 2.5 cm along it; the BEM needs 4.3 cm at the band's top). Its axis is x, its middle at the origin.
# Everything lies in the plane z = 0 on the bright side (+y), facing a primary loudspeaker 3 m broadside:
# - 6 inner mics 0.12 m from the axis (5.6 cm off the hull), 0.17 m apart along it (lambda/3 = 0.29 m at 400 Hz);
# - 8 loudspeakers 0.4 m from the axis, 0.15 m apart (at least as many as inner mics: each row of G has as many
#   equations as loudspeakers);
# - 8 outer (error) mics 1.0 m from the axis, 0.2 m apart.
# The tone, 400 Hz, is where the hull is about a wavelength long (its length over lambda: 1.24), so its
# scattering is directional, as the paper's box's is at 280 Hz.
name: hull-model
description: >
  The DARPA SUBOFF bare hull at 1:4 (a mesh file), 6 inner mics, 8 loudspeakers and 8 outer mics on its
  bright side, a 400 Hz primary tone 3 m broadside.
backend: sim
device:
  samplerate_hz: 48000
  blocksize: 256
  latency: low
channels:
  inner: ["1-6"]
  outer: ["7-14"]
  reference: 15          # electric drive of the primary, looped back
  actuators: ["1-8"]
  primary: 9
control:
  frequency_hz: 400
  rate_hz: 1200          # 48000 / 40, as paper-config3
  taps: 6
  update: 32
  precision: float32
  step: auto
  leakage: 0.0
safety:
  output_limit: 0.5
  ramp_s: 1.0
scene:
  body:
    shape: mesh
    file: meshes/suboff-1to4.stl
    units: mm
    center: [0, 0, 0]
    rotation_deg: [0, 0, 0]
  inner:
    lattice: {size: [0.84, 0, 0], counts: [6, 1, 1], center: [0, 0.12, 0]}
  actuators:
    lattice: {size: [1.05, 0, 0], counts: [8, 1, 1], center: [0, 0.4, 0]}
  outer:
    lattice: {size: [1.4, 0, 0], counts: [8, 1, 1], center: [0, 1.0, 0]}
  primary:
    point: [0, 3.0, 0]
    level_pa: 1.0        # the paper's 1 Pa peak at the body
  temperature_c: 20
  noise:
    background_db_spl: 30
    mic_self_db_spl: 25
  latency_s: 0.003
  band_hz: [40, 800]
  frequency_step_hz: 10
  elements_per_wavelength: 10
