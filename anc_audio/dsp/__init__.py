"""Signal processing shared by the simulator, calibration and the controller."""

# The controller's pass band, set by its resampling filter (multirate.control_lowpass): flat to PASS_FRACTION
# of the control rate, stopped from STOP_FRACTION of it, where the aliases of that band begin. Here, without
# the kernels, so that the rig's validation can use them without loading numba.
PASS_FRACTION = 0.4
STOP_FRACTION = 0.6

# The loudspeakers' fade-out on a stop, a divergence or Ctrl+C (the controller's and a calibration take's):
# short enough to cut a diverging drive at once, long enough not to click.
FADE_S = 0.05
