# An active wall: the reflections of an anechoic chamber's wall at low frequency, cancelled where its wedges
# stop absorbing (the paper's last section, and Pinhede et al., "Towards an active semi-anechoic room", Acta
# Acustica 8, 56, 2024). The wall cannot be removed: the calibration identifies in place
# (calibration.separation: in_situ), subtracting each loudspeaker's direct field as its model predicts it.
#
# - The wall: the plane x = 0, the room on +x, lined with 0.9 m of a porous absorber of 3 kPa s/m^2 on its rigid
#   backing (Miki's model: Y. Miki, J. Acoust. Soc. Jpn (E) 11, 19-24, 1990; valid for f / sigma between 0.01
#   and 1, here 30-300 Hz). A wedge lining of that depth stops absorbing below about c / (4 x 0.9 m) = 95 Hz
#   (Beranek and Sleeper, "The design and construction of anechoic sound chambers", JASA 18, 140, 1946): this
#   layer reflects 47 % of a normal wave at 60 Hz, 43 % at 80 Hz, 38 % at 120 Hz (a wedge reflects less above
#   its cut-off; the layer's slow fall is what a locally reacting model gives).
# - 49 inner mics 0.15 m off the lining, 49 loudspeakers 0.4 m off, each a 7 x 7 grid over 3 x 3 m, 0.5 m apart:
#   a quarter of a wavelength at 170 Hz (the paper asks three inner mics per wavelength at least; a wall's
#   reflection is the Rayleigh integral of the field over the plane, which a sparser grid aliases).
# - 25 outer (error) mics in the room's measurement zone, a 5 x 5 grid over 2 x 2 m, 2 m from the wall.
# - A primary loudspeaker 5 m out, off the axis; three tones at once, 60, 80 and 120 Hz (the issue's), below and
#   around the lining's cut-off.
# - Closed-box loudspeakers of 40 Hz resonance and Q 0.7 (R. H. Small, "Closed-box loudspeaker systems", JAES 20,
#   1972: Q 0.5-1.2), since the band goes down to 30 Hz.
# The source model's errors (scene.source_model_error, scene.position_error_m) are the simulator's defaults.
name: active-wall
description: >
  A lined chamber wall that reflects below 100 Hz, identified in place: 49 inner mics 0.15 m off it, 49
  loudspeakers 0.4 m off, 25 outer mics 2 m off in the room's measurement zone, a primary 5 m out; 60, 80 and
  120 Hz together.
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
  frequency_hz: [60, 80, 120]
  rate_hz: 1200          # 48000 / 40, as paper-config3
  taps: 12               # two per tone at least
  path_taps: 12
  update: 60             # W changes every 50 ms: a block holding whole periods of the tones' beats (20, 40 and
                         # 60 Hz), so that each update tells the tones apart; in 32 samples 60 and 80 Hz are half
                         # a beat apart and leak into each other's gradients (measured: a weak mode diverged at
                         # 10 s, the retry recovered it; with 60, none in 40 s)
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
