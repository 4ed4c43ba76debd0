"""anc-audio: real-time active control of the noise scattered by a rigid body.

Follows Friot, Guillermin and Winninger, "Active control of scattered acoustic
radiation: a real-time implementation for a three-dimensional object".
"""

__version__ = "0.1.0"
