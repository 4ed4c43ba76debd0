# paper-config3 with three harmonics of one machine instead of one tone. Everything physical is
# paper-config3's (it shares its scene); anc-audio drives the primary (output 15) with the mean of
# the three sines, takes that as the reference x, fits the paths at each tone, and evaluates each
# tone on its own (run's `tones`) and all together.
name: paper-config3-harmonics
description: >
  paper-config3 with a machine's hum: the primary plays 140, 280 and 420 Hz at
  once, and the controller cancels the three tones together.
backend: sim
device:
  samplerate_hz: 48000
  blocksize: 256
  latency: low
channels:
  inner: ["1-18"]
  outer: ["19-34"]
  reference: 35          # electric drive of the primary, looped back
  actuators: ["1-14"]
  primary: 15
control:
  frequency_hz: [140, 280, 420]   # the tones: one reference, the mean of their sines; paths fitted at each
  rate_hz: 1200
  taps: 12               # two per tone at least (each tone needs a complex gain per loudspeaker)
  path_taps: 12
  update: 32
  precision: float32
  step: auto
  leakage: 0.0
safety:
  output_limit: 0.5
  ramp_s: 1.0
scene:
  body:
    shape: box
    size: [1.56, 0.94, 0.5]
    center: [0, 0, 0]
    rotation_deg: [0, 0, 0]
  inner:
    contour: {offset: 0.10, count: 18, z: 0, start_deg: -50, stop_deg: 50}
  actuators:
    contour: {offset: 0.45, count: 14, z: 0, start_deg: -45, stop_deg: 45}
  outer:
    contour: {offset: 1.00, count: 16, z: 0, start_deg: -50, stop_deg: 50}
  primary:
    point: [5.0, 0, 0]
    level_pa: 1.0
  temperature_c: 20
  noise:
    background_db_spl: 30
    mic_self_db_spl: 25
  latency_s: 0.003
  band_hz: [40, 600]
  frequency_step_hz: 10
  elements_per_wavelength: 10
