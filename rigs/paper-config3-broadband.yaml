# paper-config3 with a broadband primary: band-limited noise instead of the
# 280 Hz tone. Everything physical is paper-config3's (it shares its scene);
# the controller fits and adapts over the band.
#
# - reference: broadband: anc-audio drives the primary (output 15) with noise
#   band-limited to control.band_hz at the control rate, and takes that drive
#   as the reference x; calibration fits G, H_i, H_p by least squares over the
#   band instead of matching them at f0.
# - 32-tap paths and control filters at 1.2 kHz (27 ms): broadband paths need
#   their whole impulse response, not one complex gain.
# - the evaluation is the band's power of the scattered field that is
#   coherent with the reference (frequency_hz only names the middle of the
#   band in the tables).
name: paper-config3-broadband
description: >
  Friot et al. configuration (3) with a broadband primary (40-480 Hz noise):
  14 loudspeakers, 18 inner and 16 outer mics in the bright zone of the box.
backend: sim
device:
  samplerate_hz: 48000
  blocksize: 256
  latency: low
channels:
  inner: ["1-18"]
  outer: ["19-34"]
  reference: 35
  actuators: ["1-14"]
  primary: 15
control:
  reference: broadband
  band_hz: [40, 480]
  frequency_hz: 280
  rate_hz: 1200
  taps: 32
  path_taps: 32
  update: 32             # W changes every 32 control samples (27 ms): each product runs over many
                         # samples at once (BLAS); converges like the per-sample form
  precision: float32     # paths and filters: half the memory, twice the BLAS speed
  step: auto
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
