"""Signal processing shared by the simulator, calibration and the controller."""
