"""Named slots of the controller's kernels: of their state arrays, the input watch's columns, the log's columns
and the codes in them (constants only: the kernels, the controller and the main thread's readers share them)."""

# slots of the FELMS's integer state: history samples filled, samples since / adapted in the update block, window
# lengths of [p u], e and x, samples per update block, windows as columns (1) or rows (0), f preconditioned (1),
# the preconditioner's delay (samples), the summed gradient times the reference's equaliser Q (1) or not (0), the
# path matrices' products through their packed copies (1, anc_audio.dsp.gemm) or BLAS (0), the summed gradient
# preconditioned tone by tone (the number of tones; 0: not)
FILLED, SINCE_UPDATE, LEAK, WIN_Z, WIN_E, TAPS_W, UPDATE, ACROSS, PRECONDITION, PRE_DELAY, EQUALISE, PACKED = range(12)
TONEWISE = 12
FELMS_SLOTS = 13

# slots of the controller's float state, which the main thread steers (`Steering.state`): the mode, the step
# alpha and leakage gamma, the output gain of the ramp and fade (0 .. 1), the smoothed |e|^2 before control (the
# watchdog's baseline) and now, control samples of adaptation still held after an xrun, why it diverged, the
# control samples and the device frames so far (the phases of the generated tone and of the primary's drive)
# ... and, after them, why adaptation is held (HELD_XRUN, HELD_CLIPPING, HELD_FLAT, HELD_LOW) and by which input
# (its position in Ports.in_cols), and the blocks so far (the log's next row)
MODE, ALPHA, GAMMA, GAIN, BASELINE, LEVEL, HOLD, REASON, CONTROL_INDEX, DEVICE_INDEX = range(10)
HOLD_CAUSE, HOLD_INPUT, BLOCKS = 10, 11, 12
STATE_SLOTS = 13
NOT_HELD, HELD_XRUN, HELD_CLIPPING, HELD_FLAT, HELD_LOW = 0, 1, 2, 3, 4

# columns of the input watch's per-input state (Watch.inputs): the last sample, the samples in a row that
# repeated it, the device frames where the current clipping began and where it last clipped (-1: not), the frame
# of the first block of the current run of blocks below the floor (-1: not), the last block's mean square, the
# frame since which no block was faulty (-1: the last one was)
IN_LAST, IN_FLAT, IN_CLIP_FROM, IN_CLIP_LAST, IN_LOW_FROM, IN_POWER, IN_OK_FROM = range(7)
INPUT_SLOTS = 7

# columns of the per-block log
LOG_FIELDS = ("mode", "reason", "e_power", "w_norm2", "peak", "control_samples", "xrun", "faults")
LOG_MODE, LOG_REASON, LOG_E_POWER, LOG_W_NORM2, LOG_PEAK, LOG_SAMPLES, LOG_XRUN, LOG_FAULTS = range(len(LOG_FIELDS))

# where the reference comes from, when not from an input (ref_col >= 0): generated (a tone, noise) or tracked from
# the inner mics (an internal reference)
REF_TONE, REF_NOISE, REF_TRACK = -1, -2, -3

# slots of the tracker's state (Tracker.state): the synthesised tone's phase (rad), its frequency and the rate of
# change the loop has learnt (rad per control sample, and per sample squared), the last frequency error
TR_PHASE, TR_OMEGA, TR_RAMP, TR_ERROR = range(4)
TRACKER_SLOTS = 4

# controller states (the MODE slot)
OFF, RAMPING, ADAPTING, FROZEN, DIVERGED, STOPPED = 0, 1, 2, 3, 4, 5
# why it diverged
NO_REASON, REASON_NAN, REASON_NORM, REASON_ERROR = 0, 1, 2, 3
