"""Audio backends behind one stream contract: the loopback simulator and the sound card.

:func:`open_backend` picks the rig's backend (``backend: sim`` or
``soundcard``) unless told otherwise; see :mod:`anc_audio.backends.stream` for
the callback contract and :func:`~anc_audio.backends.stream.playrec`.
"""

from .stream import CallbackAbort, CallbackFlags, CallbackStop, Take, playrec  # noqa: F401


def open_backend(rig, backend=None, device=None, **kwargs):
    """The backend of `rig`.

    Parameters
    ----------
    rig : Rig
    backend : {'sim', 'soundcard'}, optional
        Overrides the rig's ``backend``.
    device : str or int, optional
        Sound card only: overrides ``device.name``.
    **kwargs
        Loopback only: passed to :class:`~anc_audio.backends.loopback.LoopbackBackend`.
    """
    kind = backend or rig.backend
    if kind == "sim":
        from .loopback import LoopbackBackend

        return LoopbackBackend(rig, **kwargs)
    from .soundcard import SoundcardBackend

    return SoundcardBackend(rig, device=device)
