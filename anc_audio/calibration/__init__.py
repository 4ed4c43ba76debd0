"""Calibration: measuring the paths with and without the body, and identifying G, H_i and H_p."""
