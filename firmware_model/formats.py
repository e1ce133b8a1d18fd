"""Every number format of the firmware model, in one place (docs/firmware.md).

A format is an integer dtype and a scale: "Q n" means the integer is the value times 2^n.
Nothing on the event path of the model is a float; floats appear only where the host prepares
a table or a weight once (at configuration or re-quantization) and where a result leaves the
chip (a Reward message).
"""

from __future__ import annotations

import numpy as np

# --- time ------------------------------------------------------------------------------------
# The integrators' clock: an event's timestamp (us) >> TICK_SHIFT. 32 us is 0.06% of the
# default decay time, the largest error an event's decay weight can carry. (A block near its
# threshold fires earlier or later for any error in its sum: with 128 us ticks the firings
# agreed with the float encoder's winners on 97.7% of firings, with 32 us on 98.2%, 16 us
# 98.3%: tests/test_firmware_encoder.py, docs/firmware.md.)
TICK_SHIFT = 5
TICK_US = 1 << TICK_SHIFT
# A block's firing sum is kept undecayed within an epoch of EPOCH_TICKS ticks (weights grow by
# the growth table instead) and decayed once at each epoch's end: one multiply per block per
# epoch instead of one per event.
EPOCH_TICKS = 1024
# The decay weight of an event of age k ticks, exp(-k TICK_US / decay_us) in Q15, for ages up
# to AGE_DECAYS decay times (an older event weighs 0, counted: "aged_out"), as the product of
# two tables, AGE_HIGH[k >> AGE_LOW_BITS] AGE_LOW[k & (2^AGE_LOW_BITS - 1)] (a few hundred
# entries instead of 12 500).
AGE_DECAYS = 8
AGE_LOW_BITS = 7
DECAY_FRAC_BITS = 15            # AGE_DECAY, GROWTH: Q15 (int32)
EPOCH_DECAY_FRAC_BITS = 16      # the decay over one epoch: Q16

# --- event buffers ---------------------------------------------------------------------------
# A buffered event is 8 bytes: x and y uint16, and a uint32 holding the polarity in its top bit
# and the time in us since the buffer's base in the other 31 (35 min). The base is the first
# event's time rounded down to a multiple of one epoch (EPOCH_TICKS ticks), so an event's tick
# and its place in an epoch are those of its absolute time.
BUFFER_TIME_BITS = 31
BUFFER_POLARITY_BIT = 31
BUFFER_EVENT_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("tp", "<u4")])

# --- addresses -------------------------------------------------------------------------------
# Remapped addresses and window centres: int32 in 1/4096 px (Q12), cos and sin in Q20, their
# products int64 (a 32 x 32 -> 64 bit multiply). An event near the edge of a sub-position (a
# third of a pixel) lands on the other side for any error in its address, and its firing's
# vector changes: with Q8 addresses and Q14 cos and sin the winners agreed with the float
# encoder's on 98.1% of firings, with Q12 and Q20 on 99.1% (tests/test_firmware_encoder.py).
ADDRESS_FRAC_BITS = 12
# Torsion angles arrive as int32 in 1/2^24 rad (Q24); cos and sin are computed once per sample
# by their Taylor series (error < 2^-30 for |angle| <= 45 deg).
ANGLE_FRAC_BITS = 24
TRIG_FRAC_BITS = 20
MAX_TORSION_DEG = 45.0

# --- block integrators -----------------------------------------------------------------------
# An event's weight in a block: a fine pixel 4, a coarse one 1 (a coarse pixel is the mean of
# 2 x 2 window pixels), so weights are integers.
EVENT_WEIGHT = (1, 4)           # per scale, in the order of aec_events.input_vectors.SCALES
# A block's firing sum: int64 on the host model (int32 suffices on a chip: it stays below
# (threshold + one event) x EVENT_WEIGHT[1] x 2^DECAY_FRAC_BITS x growth < 2^31 for
# threshold <= 4000; FirmwareParams checks it).
# A bin (sub-position) of a block's post or pre half at a firing: the sum of its events'
# decay weights, Q15 per unit of EVENT_WEIGHT, int32; it saturates at INT32 (counted).
BIN_DTYPE = np.int32
# The deposit (sub-positions -> pixels, one axis): Q8 int16.
DEPOSIT_FRAC_BITS = 8
# Bins are shifted down by BIN_SHIFT before the deposit (a fine event is then 2^11, a coarse
# one 2^9) so that the two deposit products, each accumulated in int32, do not saturate on
# busy blocks (checked and counted).
BIN_SHIFT = 6

# --- input vectors ---------------------------------------------------------------------------
# The standardized, unit-norm 400-dimensional vector: int16 Q14 (|x_i| <= 1, so it fits).
X_FRAC_BITS = 14

# --- GASSOM ----------------------------------------------------------------------------------
# Basis vectors: int16 (or int8) with one power-of-two scale per scale's GASSOM (basis_shift
# chosen at quantization so that the largest |component| fits); projections int32. int16, not
# int8: int8 rounding moves the energies by ~1e-4 (rms), and 1.5-2.5% of real firings have their
# two best subspaces closer than that, so int8 agrees with the float winners on 97.4-98.6% of
# firings (target 98%), int16 on 99.7-99.9% (with Q12 inputs; Q14 gains ~0.1%).
# tests/test_firmware_gassom.py measures both.
BASIS_BITS = 16
BASIS_BITS_CHOICES = (8, 16)
# Projections are shifted to Q14 (int16 range) before squaring: two squares then sum below 2^31.
PROJECTION_FRAC_BITS = 14
# Energies (squared projection lengths) and ||x||^2: Q24 int32; the reconstruction error too.
ENERGY_FRAC_BITS = 24
# Emission exp(gain (E - E_max)) over d = E_max - E in [0, D), D the smallest power of two where
# the emission has fallen below Q15's resolution, d rounded to the step D / SIZE^2, as the
# product of two tables of SIZE = EMISSION_TABLE_SIZE entries (high and low half of the index:
# exp(-g (h + l)) = exp(-g h) exp(-g l)); d >= D emits 0. Q15. (Was one table of 1024: its
# step, 1.2% in emission at the default gain, cost 1-3% of winner agreement; 256 x 256 steps
# cost ~0.1%, with 512 entries instead of 1024 and one multiply more per subspace.)
EMISSION_TABLE_SIZE = 256
EMISSION_FRAC_BITS = 15
# Posterior, transition kernel (with the map's 1/rowsum folded in) and stay weight: Q15. The
# posterior is kept up to a factor per firing, scaled so that its largest entry is 1: scaled to
# its sum, a flat posterior over 900 subspaces would keep 5 bits per entry (winner agreement
# 94% instead of 99+% with exact energies).
POSTERIOR_FRAC_BITS = 15
KERNEL_FRAC_BITS = 15
STAY_FRAC_BITS = 15
# The stay weight's table is indexed by the time since a block's last firing in ticks >>
# STAY_TICK_SHIFT (256 us steps, 0.5% of the default stay decay).
STAY_TICK_SHIFT = 3
# Normalization: the unnormalized posterior is shifted so that its maximum has NORM_BITS bits,
# then multiplied by one reciprocal 2^RECIPROCAL_BITS // maximum, so that value x reciprocal
# stays <= 2^30.
NORM_BITS = 15
RECIPROCAL_BITS = 30

# --- reward ----------------------------------------------------------------------------------
# A sample's reward: minus the mean reconstruction error of its firings, Q24 int32.
REWARD_FRAC_BITS = ENERGY_FRAC_BITS

# --- policy nets -----------------------------------------------------------------------------
# (firmware_model/policy.py)
# The efference copy s = (P, T, V) arrives as int32 in 1/256 deg (Q8); every |angle| must be
# <= POLICY_STATE_MAX_DEG (else ValueError): the bound that keeps the first layer's int32
# accumulator from overflowing for any accepted state (checked when a net is quantized).
POLICY_STATE_FRAC_BITS = 8
POLICY_STATE_MAX_DEG = 64
# The mean torsion leaves as int32 in 1/4096 deg (Q12): rounding costs <= 1.2e-4 deg.
POLICY_TORSION_FRAC_BITS = 12
# Weights int16, biases int32 in their accumulator's format, accumulators int32. The fraction
# bits of W1 (the normalization (s - centre) / scale folded in: per degree of state) and of W2
# are chosen per net at quantization: the most that fit int16 and keep the worst-case
# accumulator below 2^31 - so no accepted input can saturate one (the clamp is still there, and
# counted). The first layer's accumulator is Q(POLICY_STATE_FRAC_BITS + w1_frac), the second's
# Q(TANH_FRAC_BITS + w2_frac).
POLICY_WEIGHT_DTYPE = np.int16
POLICY_ACC_DTYPE = np.int32
POLICY_MAX_WEIGHT_FRAC_BITS = 20
# tanh by table: TANH_TABLE_SIZE int16 entries, Q15, tanh(x) for x = -TANH_RANGE .. +TANH_RANGE
# in steps of 2^-TANH_STEP_BITS (1/32), linear interpolation between neighbours with
# TANH_INTERP_BITS bits of the position (error < 1.2e-4); x outside the range reads the end
# entries (+-tanh(8), within 2.3e-7 of +-1): the table's saturation, counted ("tanh_clamped").
TANH_RANGE = 8
TANH_STEP_BITS = 5
TANH_INTERP_BITS = 10
TANH_FRAC_BITS = 15
TANH_TABLE_SIZE = 2 * TANH_RANGE * (1 << TANH_STEP_BITS) + 1
