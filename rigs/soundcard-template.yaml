# A rig for a real multichannel audio interface. Copy this file, then edit the
# device and the channel map to match your wiring.
#
# Channel numbers are 1-based, as printed on the interface. Inputs and outputs
# are numbered separately. `anc-audio devices` lists the devices that
# PortAudio sees, with their channel counts and default rates.
name: my-interface
description: >
  Template: 8 inner mics, 8 outer mics and 6 loudspeakers on a 24-in/8-out
  interface, primary loudspeaker on output 7, its drive looped back to input 17.
backend: soundcard
device:
  name: "Fireface"       # substring of the device name, or its index; null = default device
  samplerate_hz: 48000
  blocksize: 256         # frames per callback
  latency: low           # low, high, or seconds
  inputs: 24             # input channels of the device
  outputs: 8             # output channels of the device
channels:
  inner: ["1-8"]         # mics close to the body (total pressure p)
  outer: ["9-16"]        # error mics (used only for calibration and evaluation)
  actuators: ["1-6"]     # control loudspeakers (u)
  primary: 7             # the primary loudspeaker, when anc-audio drives it
  reference: 17          # primary's electric drive, looped back (measures latency too)
control:
  frequency_hz: 280      # tone to cancel
  rate_hz: 1200          # control rate; must divide samplerate_hz
  taps: 6                # taps of the control filters W and of the fitted paths
  step: auto             # FELMS step, or a number
  leakage: 0.0           # leakage beta (0 = none)
safety:
  output_limit: 0.5      # no loudspeaker sample exceeds this (full scale = 1)
  ramp_s: 1.0            # ramp-in and fade-out time
# A scene is optional on hardware: give one (body, positions, primary) to run
# `anc-audio study` on the same arrangement before building it.
