"""Acoustic physics of a scene, in the frequency domain.

Time convention (docs/design.md section 3): H(f) = sum_n h[n] exp(-j 2 pi f n / fs),
a delay tau is exp(-j w tau), the free-field Green's function is
exp(-j k r) / (4 pi r). bempp-cl and the textbook series use exp(-i w t); their
results are conjugated inside :mod:`.bem` and :mod:`.sphere`, nowhere else.
"""
