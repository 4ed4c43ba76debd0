"""Control: the FELMS kernels, the controller around them, and the frequency-domain optimum."""
