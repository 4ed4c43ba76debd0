"""What counts as an xrun in a block's status, for every callback (the controller's and a calibration take's).

PortAudio's four flags each mean samples lost or invented: input overflow (input dropped: the callback came
late), output underflow (silence played: the same), input underflow (zeros handed in) and output overflow
(output discarded). A status is sounddevice's ``CallbackFlags`` or the loopback's
:class:`~anc_audio.backends.stream.CallbackFlags`.
"""

FLAGS = ("input_overflow", "output_underflow", "input_underflow", "output_overflow")


def is_xrun(status):
    """True when a block's status reports lost or invented samples."""
    return any(getattr(status, f, False) for f in FLAGS)
