"""Signal processing shared by the simulator, calibration and the controller."""

# The controller's pass band, set by its resampling filter (multirate.control_lowpass): flat to PASS_FRACTION
# of the control rate, stopped from STOP_FRACTION of it, where the aliases of that band begin. Here, without
# the kernels, so that the rig's validation can use them without loading numba.
PASS_FRACTION = 0.4
STOP_FRACTION = 0.6
