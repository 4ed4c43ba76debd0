"""The JACK process callback of the simulated interface, compiled: no GIL, no allocation, no waiting.

JACK calls :func:`process` in its real-time thread once per period. It copies
the playback ports (the loudspeaker drives) into a ring of periods, copies the
capture ports (the mics) out of another ring that a worker thread fills with
the simulator, and posts a semaphore that wakes the worker. The simulation of
period p is played ``depth`` periods later, so the worker, in Python, may be
late by up to that much without JACK ever waiting for it: a period it has not
finished in time is counted (``LATE``) and recorded as NaN, so that it cannot
pass for a measurement (takes are retaken, the controller's watchdog stops); JACK's
deadline is never missed.

All state lives in one block of memory laid out by
:class:`~anc_audio.backends.jack_sim.JackSimulator`: a header of int64 slots
(below), the ports' addresses, the two rings and a POSIX semaphore. The
callback gets its address as JACK's ``arg``.
"""

import ctypes
import ctypes.util

import numpy as np
from numba import carray, cfunc, types
from numba.core import cgutils
from numba.extending import intrinsic

# int64 slots of the header
WRITTEN = 0  # periods whose drive the callback has stored
COMPUTED = 1  # periods the worker has simulated
LATE = 2  # periods recorded as NaN: the worker had not simulated them in time
ODD = 3  # periods of another length than the rings' (recorded as NaN)
FRAMES = 4  # frames per period
SLOTS = 5  # periods in each ring
DEPTH = 6  # periods between a drive and the recording simulated from it
INPUTS = 7  # capture ports (device inputs: mics)
OUTPUTS = 8  # playback ports (device outputs: loudspeakers)
PORTS = 9  # offset in bytes of the port addresses (capture then playback, int64)
DAC = 10  # offset in bytes of the drive ring: SLOTS x FRAMES x OUTPUTS float32
ADC = 11  # offset in bytes of the recording ring: SLOTS x FRAMES x INPUTS float32
SEM = 12  # offset in bytes of the semaphore the worker waits on
HEADER = 16


def libraries():
    """(libjack, libc) through ctypes; None where JACK is not installed."""
    name = ctypes.util.find_library("jack")
    if name is None:
        return None
    jack, libc = ctypes.CDLL(name), ctypes.CDLL(None)
    jack.jack_port_get_buffer.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
    jack.jack_port_get_buffer.restype = ctypes.c_void_p
    for f in (libc.sem_post, libc.sem_wait):
        f.argtypes, f.restype = [ctypes.c_void_p], ctypes.c_int
    libc.sem_init.argtypes, libc.sem_init.restype = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint], ctypes.c_int
    libc.sem_destroy.argtypes, libc.sem_destroy.restype = [ctypes.c_void_p], ctypes.c_int
    return jack, libc


@intrinsic
def _pointer(typingctx, address):
    """An int64 address as a void pointer (numba has no cast for it)."""
    sig = types.voidptr(address)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return sig, codegen


def compile_process(jack, libc):
    """The JACK process callback ``int process(jack_nframes_t nframes, void *arg)``, compiled now.

    Not cached: the addresses of libjack's and libc's functions are compiled into it.
    """
    get_buffer, sem_post = jack.jack_port_get_buffer, libc.sem_post

    def process(nframes, arg):
        head = carray(arg, (HEADER,), np.int64)
        base = head.ctypes.data
        frames, slots, depth = head[FRAMES], head[SLOTS], head[DEPTH]
        n_in, n_out = head[INPUTS], head[OUTPUTS]
        ports = carray(_pointer(base + head[PORTS]), (n_in + n_out,), np.int64)
        dac = carray(_pointer(base + head[DAC]), (slots, frames, n_out), np.float32)
        adc = carray(_pointer(base + head[ADC]), (slots, frames, n_in), np.float32)
        p = head[WRITTEN]
        if nframes != frames:
            head[ODD] += 1
            for i in range(n_in):
                buf = carray(_pointer(get_buffer(_pointer(ports[i]), nframes)), (nframes,), np.float32)
                buf[:] = np.nan
            return 0
        slot = p % slots
        for o in range(n_out):
            buf = carray(_pointer(get_buffer(_pointer(ports[n_in + o]), nframes)), (nframes,), np.float32)
            for n in range(nframes):
                dac[slot, n, o] = buf[n]
        ready = p < depth or head[COMPUTED] >= p - depth + 1
        if not ready:
            head[LATE] += 1
        for i in range(n_in):
            buf = carray(_pointer(get_buffer(_pointer(ports[i]), nframes)), (nframes,), np.float32)
            if not ready:
                buf[:] = np.nan  # no recording for this period: never pass silence for one
            elif p >= depth:
                for n in range(nframes):
                    buf[n] = adc[slot, n, i]
            else:
                buf[:] = 0.0  # before the first drive: silence, as a just-opened interface records
        head[WRITTEN] = p + 1
        sem_post(_pointer(base + head[SEM]))
        return 0

    return cfunc(types.int32(types.uint32, types.voidptr), nopython=True)(process)
