# active-wall with a broadband primary: band-limited noise over 50-140 Hz, inside the band where its in-situ
# separation holds (30-145 Hz: calibrate says so); everything else is active-wall's (see its file).
name: active-wall-broadband
description: >
  active-wall with broadband noise over 50-140 Hz (the band where its in-situ separation holds).
backend: sim
device:
  samplerate_hz: 48000
  blocksize: 256
  latency: low
channels:
  inner: ["1-49"]
  outer: ["50-74"]
  reference: 75          # electric drive of the primary, looped back
  actuators: ["1-49"]
  primary: 50
control:
  reference: broadband
  band_hz: [50, 140]
  frequency_hz: 80       # where calibrate validates G
  rate_hz: 1200
  taps: 32
  path_taps: 32
  update: 32
  precision: float32
  step: auto
  leakage: 0.0
safety:
  output_limit: 0.5
  ramp_s: 1.0
calibration:
  separation: in_situ    # the wall stays: each loudspeaker's direct field from its model
  band_hz: [30, 250]
scene:
  body:
    shape: wall
    point: [0, 0, 0]
    normal: [1, 0, 0]
    absorber: {flow_resistivity_pa_s_m2: 3000, thickness_m: 0.9}
  inner:
    lattice: {size: [0, 3, 3], counts: [1, 7, 7], center: [0.15, 0, 0]}
  actuators:
    lattice: {size: [0, 3, 3], counts: [1, 7, 7], center: [0.4, 0, 0]}
  outer:
    lattice: {size: [0, 2, 2], counts: [1, 5, 5], center: [2.0, 0, 0]}
  primary:
    point: [5.0, 0.7, 0.4]
    level_pa: 1.0
  temperature_c: 20
  noise:
    background_db_spl: 30
    mic_self_db_spl: 25
  latency_s: 0.006       # the resampling filters of a band down to 30 Hz delay 4.9 ms
  mic_full_scale_pa: 40    # 126 dB SPL peak, within a 1/2" free-field measurement mic's range (146 dB SPL,
                           # Bruel & Kjaer 4189 product data), as paper-lab's: an inner mic 0.25 m in front of
                           # a loudspeaker and 0.15 m off the wall clipped at 10 Pa 3 s into control (measured)
  loudspeaker: {resonance_hz: 40, q: 0.7}
  band_hz: [30, 300]
  frequency_step_hz: 5
