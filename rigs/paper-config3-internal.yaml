# The paper's real-time experiment (its section 4, "configuration (3)"), simulated.
#
# A rigid 1.56 x 0.94 x 0.5 m box; 18 inner microphones, 14 loudspeakers and 16
# outer (error) microphones, all in the plane z = 0, inside a limited angular
# sector of the bright zone facing the primary loudspeaker on the +x side.
# Order outward: body, inner mics, loudspeakers, outer mics.
#
# The paper's drawing of the positions is not available; this is our
# reconstruction from its text:
# - every group lies on a curve parallel to the box's cross-section (a
#   "contour"), in the sector -50..+50 deg seen from the box centre
#   (loudspeakers -45..+45 deg), so the body can be removed without moving
#   anything, as the paper required;
# - inner mics 0.10 m off the surface (about 0.11 m apart, far below the
#   lambda/3 = 0.41 m of 280 Hz);
# - loudspeakers 0.45 m off, outer mics 1.0 m off (the real size of the
#   loudspeakers kept the outer mics away from the body);
# - the primary loudspeaker 5 m from the box centre on the +x axis, set to the
#   paper's 1 Pa peak (91 dB SPL) at the body.
#
# This variant has no reference at all, as a machine's hum would not (control.reference:
# internal): the tone's frequency is tracked from the inner mics and the reference
# synthesised; the paths are fitted over 280 +- 15 Hz so that they stay valid while the
# tone moves. The simulator plays the primary (the rig has no output for it).
name: paper-config3-internal
description: >
  Friot et al. configuration (3) without a reference: the tone (280 Hz, or
  anywhere within 15 Hz of it) tracked from the inner mics.
backend: sim
device:
  samplerate_hz: 48000
  blocksize: 256
  latency: low
channels:
  inner: ["1-18"]
  outer: ["19-34"]
  actuators: ["1-14"]
control:
  reference: internal    # no reference input: the tone tracked from the inner mics, the reference synthesised
  track_hz: 15           # the tone may move this far: the paths are fitted over 265-295 Hz
  frequency_hz: 280
  rate_hz: 1200          # 48000 / 40; the paper used 1100 Hz
  taps: 6                # the paper's 6-coefficient FIRs
  update: 32             # W changes every 32 control samples (27 ms): each product runs over many
                         # samples at once (BLAS); converges like the per-sample form
  precision: float32     # paths and filters: half the memory, twice the BLAS speed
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
