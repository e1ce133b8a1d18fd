"""The event-driven encoder (``--encoder event``; docs/event-encoder.md): GASSOM blocks that
integrate the post-saccadic events one by one and fire, instead of count windows.

Each patch of each scale (the patch grid of the dense path: 10 x 10 px at stride 5 in the coarse
and the fine 55 x 55 sub-window, the coarse one on halved addresses) is a block with a leaky
integrator per input of its 400-dimensional vector [L_pre; L_post; R_pre; R_post]:

- the pre halves integrate the pre buffers (each event remapped by the sample's pre-saccadic
  torsion, about the plan's target) and are frozen at the saccade's onset;
- the post-saccadic events of both eyes stream in, in time order, each remapped by the sample's
  post-saccadic torsion (``event_windows.remap_torsion``), and add to every block that contains
  their nearest pixel (a coarse pixel is the mean of 2 x 2 window pixels, so a coarse block's
  event adds 1/4, as in the dense path's downsampling). A block integrates each event where it
  fell, to a third of a window pixel (``PHASES``); at a firing its integrators become pixel
  values by the ``deposit``: a Gaussian of 1 px at each kept position (smooth, as the dense
  path's default counting) or all at the nearest pixel;
- every integrator decays as exp(-dt / decay_us);
- a block fires when the sum of its post integrators reaches ``threshold``: its vector is
  standardized as the dense path's (each part zero mean and unit variance, a flat part zero, the
  whole unit norm) and encoded by the scale's GASSOM: energies, the block's own forward filter
  with a transition that forgets with the time since the block's last firing, reconstruction
  error; then its post integrators are multiplied by ``reset_factor``.

A sample's reward is minus the mean reconstruction error over its firings (both scales). All
torsion samples see the same events (paired); they differ only in how the events are remapped.
Firings are queued per scale and every ``batch_firings`` of them the dense path's batch update
(``Gassom.learn``) runs on them.

Vectorized over samples and blocks: in an exponentially decaying integrator, a contribution
``w`` at time ``t_e`` is ``w exp((t_e - t0) / decay_us)`` at time t0 scaled by
``exp(-(t - t0) / decay_us)``, so a block's sum is a cumulative sum of those undecayed weights
minus an offset that each reset moves, and its firing is the first event where that difference
reaches ``threshold exp((t - t0) / decay_us)``. Each round finds the next firing of every block
at once; blocks that do not fire again leave. The work is proportional to the events times the
samples; a fixation without events costs almost nothing. ``block_step`` is the same model one
event at a time (the reference the tests hold the stream to).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from .address_filter import FixationEvents
from .event_windows import SMOOTH_SIGMA_PX, command_torsions, remap_torsion
from .gassom import Gassom, GassomParams, energies_of
from .geometry import PRINCIPAL_POINT, SENSOR_HEIGHT, SENSOR_WIDTH
from .input_vectors import (INPUT_DIM, PATCH_PX, PATCH_STRIDE_PX, PATCHES_PER_SCALE, SCALES,
                            SUB_WINDOW_PX, WINDOW_PX, standardize)
from .messages import Reward

# the encoders a run may choose: the count windows of the dense path (encoder.Encoder), this
# one, or this one in integers as a chip runs it (firmware_model.encoder.FirmwareEncoder)
ENCODERS = ("dense", "event", "firmware")
STREAMING_ENCODERS = ("event", "firmware")   # those that take the buffers' events themselves

GRID = (SUB_WINDOW_PX - PATCH_PX) // PATCH_STRIDE_PX + 1       # blocks per side of a scale (10)
BLOCKS = 2 * PATCHES_PER_SCALE                                # blocks of one sample (both scales)
PART = PATCH_PX * PATCH_PX                                    # inputs of one eye's half (100)
FINE_START_PX = (WINDOW_PX - SUB_WINDOW_PX) // 2              # the fine sub-window in the window
HALF_WINDOW_PX = (WINDOW_PX - 1) / 2.0
# weight of one event in a block of each scale: a coarse pixel is the mean of 2 x 2 pixels
SCALE_WEIGHTS = np.array([0.25, 1.0])                        # in the order of SCALES
MAX_DECAYS_PER_WINDOW = 600.0  # exp(t / decay_us) stays in float64 range over one fixation
# Where in its pixel a remapped event is kept: PHASES positions per window pixel and axis (odd,
# so that an address on a pixel, as at zero torsion, falls on one); the deposit spreads them.
PHASES = 3
SUB_POSITIONS = (2 * PHASES, PHASES)        # per block pixel and axis, coarse (2 window px) and fine
BINS = tuple(2 * PART * s * s for s in SUB_POSITIONS)   # integrators of a block's post halves
CODE_SHIFT = 16                              # a code is block << 16 | bin
# the right eye's bins sit after the left's, per slot (4 coarse, 4 fine) of block_codes
EYE_OFFSET = np.repeat([PART * s * s for s in SUB_POSITIONS], 4).astype(np.int32)
DEPOSITS = ("smooth", "nearest")
FIRINGS = ("own", "shared")
UPDATE_PROJECTIONS = ("scored", "current")
# the inputs of the pre and the post halves in a vector [L_pre; L_post; R_pre; R_post]
PRE_INPUTS = torch.cat([torch.arange(0, PATCH_PX ** 2), torch.arange(2 * PATCH_PX ** 2, 3 * PATCH_PX ** 2)])
POST_INPUTS = PRE_INPUTS + PATCH_PX ** 2


@dataclass(frozen=True)
class EventEncoderParams:
    """What a block does with events; each value and why in docs/event-encoder.md."""
    # Sum of a block's post integrators (both eyes, in events of a fine pixel) at which it
    # fires: a sample then has a few hundred firings, enough that its reward (their mean
    # error) is as noisy from fixation to fixation as the dense path's.
    threshold: float = 100.0
    # Time constant of every integrator's leak (us): about half the fixational circle (100 ms),
    # so that a firing's vector holds the events of the last few tens of ms.
    decay_us: float = 50_000.0
    # What a firing leaves of the block's post integrators: 0, a full reset (each firing sees
    # new events only, as each dense patch sees its own window).
    reset_factor: float = 0.0
    # Time constant (us) with which a block's forward filter forgets its posterior between two
    # firings: the stay weight is (1 - transition_a) exp(-dt / stay_decay_us), the rest uniform;
    # the same order as the integrators' leak, since what a block sees changes at that pace.
    stay_decay_us: float = 50_000.0
    # Firings per GASSOM update and scale: the 1000 vectors of one dense update (10 samples x
    # 100 patches), so that the learning rate and neighbourhood schedule mean the same thing.
    batch_firings: int = 1000
    # Which projections an update learns from. scored: those each firing was scored with (a
    # chip projects a firing once), the firings carried over from an earlier fixation projected
    # again; current: every batch projected again under the code as it is at the update.
    update_projections: str = "scored"
    # How a remapped event's sub-pixel address becomes pixel values at a firing. smooth: a
    # Gaussian of 1 px (the dense path's smooth counting) at its address, to a third of a pixel,
    # within the block, so that every torsion sees the same sharpness; nearest: all at the
    # nearest pixel, whose moire of holes and doubles makes the reward prefer small torsions.
    deposit: str = "smooth"
    # When the blocks fire. own: each sample's blocks fire on that sample's remapped events.
    # shared: every sample's block b fires when block b of the stream at zero torsion does, and
    # codes its own remapped events since the block's previous firing, so that all samples code
    # the same time intervals (paired as the dense path's windows are).
    firing: str = "own"
    # Firings per sample (on average over the fixation's samples) below which a fixation is
    # too quiet to score: every sample then gets the samples' mean reward, so the learner sees
    # no advantage either way (0: every fixation is scored). Firings per sample are bimodal
    # over training's fixations; 60 leaves out the third that fire about once per sample,
    # whose rewards are 2-7 times as noisy as the dense path's.
    min_firings: int = 60

    def __post_init__(self):
        if self.deposit not in DEPOSITS:
            raise ValueError(f"deposit must be one of {', '.join(DEPOSITS)}, got {self.deposit!r}")
        if self.update_projections not in UPDATE_PROJECTIONS:
            raise ValueError(f"update_projections must be one of {', '.join(UPDATE_PROJECTIONS)}, "
                             f"got {self.update_projections!r}")
        if self.firing not in FIRINGS:
            raise ValueError(f"firing must be one of {', '.join(FIRINGS)}, got {self.firing!r}")
        if not (isinstance(self.min_firings, int) and self.min_firings >= 0):
            raise ValueError(f"min_firings must be an int >= 0, got {self.min_firings}")
        for name in ("threshold", "decay_us", "stay_decay_us"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.reset_factor < 1:  # 1 would fire at every event after the first firing
            raise ValueError(f"reset_factor must be in [0, 1), got {self.reset_factor}")
        if self.firing == "shared" and self.reset_factor != 0:
            raise ValueError("shared firings take the full reset (reset_factor 0)")
        if not (isinstance(self.batch_firings, int) and self.batch_firings >= 1):
            raise ValueError(f"batch_firings must be an int >= 1, got {self.batch_firings}")


@dataclass
class EventEncoderState:
    """What the encoder carries from fixation to fixation (the integrators and the blocks'
    posteriors start afresh with each fixation: its post buffers start at the saccade's end):
    the firings queued for each scale's next update and the counters."""
    pending_x: dict = field(default_factory=lambda: {s: torch.zeros(0, INPUT_DIM) for s in SCALES})
    pending_winners: dict = field(default_factory=lambda: {s: torch.zeros(0, dtype=torch.long) for s in SCALES})
    fixations: int = 0
    samples: int = 0          # torsion samples scored
    events: int = 0           # post-saccadic events streamed (each once, whatever the samples)
    firings: dict = field(default_factory=lambda: dict.fromkeys(SCALES, 0))
    updates: int = 0
    dropped: dict = field(default_factory=lambda: {"outside_sensor": 0, "time_backwards": 0})

    def state_dict(self) -> dict:
        return {"pending_x": {s: x.clone() for s, x in self.pending_x.items()},
                "pending_winners": {s: w.clone() for s, w in self.pending_winners.items()},
                "fixations": self.fixations, "samples": self.samples, "events": self.events, "firings": dict(self.firings),
                "updates": self.updates, "dropped": dict(self.dropped)}

    @classmethod
    def from_state_dict(cls, state: dict) -> "EventEncoderState":
        return cls({s: x.clone() for s, x in state["pending_x"].items()},
                   {s: w.clone() for s, w in state["pending_winners"].items()},
                   int(state["fixations"]), int(state["samples"]), int(state["events"]), dict(state["firings"]),
                   int(state["updates"]), dict(state["dropped"]))


@dataclass(frozen=True)
class Firings:
    """The firings of one fixation, ordered by unit (sample, scale, block) then time: ``unit``
    = (sample * 2 + scale) * 100 + block, ``t_us``, and ``post`` (F, 200): the block's post
    integrators [L_post; R_post] as it fired."""
    unit: np.ndarray
    t_us: np.ndarray
    post: np.ndarray


# --- the per-event model: what a block does with one event (the reference of the fast path) ---
@dataclass(frozen=True)
class BlockState:
    """The post integrators of one sample's blocks, (200 blocks, bins) [L_post; R_post] (each
    pixel's sub-pixel positions; ``block_vectors`` makes them pixels), each block's as of its
    ``t_us`` (200,): a block decays when an event reaches it, as a chip would do it."""
    post: np.ndarray
    t_us: np.ndarray

    @classmethod
    def empty(cls, t_us: int = 0) -> "BlockState":
        return cls(np.zeros((BLOCKS, max(BINS))), np.full(BLOCKS, int(t_us), np.int64))


def block_step(params: EventEncoderParams, state: BlockState, t_us: int, units, inputs, weights):
    """One event into one sample's blocks: the blocks it reaches (``units``) decay to ``t_us``,
    the event adds ``weights`` at their ``inputs`` (bins), those whose post sum reaches the
    threshold fire and are reset. Returns (new state, fired units, their bins as they fired).
    ``post_firings`` computes the same for a whole stream at once."""
    reached = np.unique(units)
    if np.any(t_us < state.t_us[reached]):
        raise ValueError(f"event at {t_us} us before its blocks' time {state.t_us[reached].max()} us")
    post, times = state.post.copy(), state.t_us.copy()
    post[reached] *= np.exp(-(t_us - times[reached]) / params.decay_us)[:, None]
    times[reached] = t_us
    np.add.at(post, (units, inputs), weights)
    fired = reached[post[reached].sum(1) >= params.threshold]
    vectors = post[fired].copy()
    post[fired] *= params.reset_factor
    return BlockState(post, times), fired, vectors


# --- pure functions of one fixation ----------------------------------------------------------
def valid_events(events: np.ndarray, dropped: dict) -> np.ndarray:
    """The events of one eye on the sensor and in time order; the others are counted in
    ``dropped`` (an event older than one before it is dropped, as the address filter does)."""
    inside = (events["x"] < SENSOR_WIDTH) & (events["y"] < SENSOR_HEIGHT)
    t = np.where(inside, events["t"], np.iinfo(np.int64).min)
    ordered = t >= np.maximum.accumulate(t) if len(t) else inside
    dropped["outside_sensor"] += int(len(events) - inside.sum())
    dropped["time_backwards"] += int(inside.sum() - (inside & ordered).sum())
    return events[inside & ordered]


def block_codes(x, y, torsions_deg, centre_px, principal_point=PRINCIPAL_POINT) -> np.ndarray:
    """For pixels (P,) seen under n torsions: where each lands, (n, P, 8) int32 codes
    ``block << 16 | bin`` (-1: none) in the 4 blocks of each of the 2 scales that contain it
    (slots 0-3 coarse, 4-7 fine). ``block`` is the sample's block index scale * 100 + row * 10 +
    col; ``bin`` = (row * S + sub-row) * 10 S + col * S + sub-col, S = SUB_POSITIONS of the scale:
    the event's place on the block's grid of 10 S x 10 S sub-positions, a third of a window pixel
    apart. The window is centred at the remapped ``centre_px``; a remapped address belongs to
    its nearest pixel."""
    torsions = np.asarray(torsions_deg, np.float64).reshape(-1, 1)
    xr, yr = remap_torsion(x, y, torsions, principal_point)
    cx, cy = remap_torsion(centre_px[0], centre_px[1], torsions, principal_point)
    axes = []
    for address, centre in ((xr, cx), (yr, cy)):
        exact = address - (centre - HALF_WINDOW_PX)
        pixel = np.rint(exact)
        phase = np.clip(np.floor((exact - pixel + 0.5) * PHASES), 0, PHASES - 1).astype(np.int32)
        axes.append((pixel.astype(np.int32), phase))
    (col, col_phase), (row, row_phase) = axes
    return window_codes(col, col_phase, row, row_phase)


def window_codes(col, col_phase, row, row_phase) -> np.ndarray:
    """(..., 8) int32 codes (``block_codes``) of window pixels (col, row), each with its
    sub-position (phase, 0..PHASES-1) in the pixel per axis: integer arithmetic only, shared
    with the firmware model."""
    out = np.empty((*np.shape(col), 8), np.int32)
    in_window = (col >= 0) & (col < WINDOW_PX) & (row >= 0) & (row < WINDOW_PX)
    slot = 0
    for scale, sub in enumerate(SUB_POSITIONS):
        if scale == 0:  # coarse: halved addresses, the window pixel within the coarse one
            u, v = col // 2, row // 2
            su, sv = (col % 2) * PHASES + col_phase, (row % 2) * PHASES + row_phase
        else:
            u, v, su, sv = col - FINE_START_PX, row - FINE_START_PX, col_phase, row_phase
        inside = in_window & (u >= 0) & (u < SUB_WINDOW_PX) & (v >= 0) & (v < SUB_WINDOW_PX)
        # a code is a row part plus a column part; a pixel is in the block whose stride cell
        # holds it and in the one before (where those exist)
        qv, qu = v // PATCH_STRIDE_PX, u // PATCH_STRIDE_PX
        side = PATCH_PX * sub                            # sub-positions per block side
        row_here = ((qv * GRID) << CODE_SHIFT) + ((v - PATCH_STRIDE_PX * qv) * sub + sv) * side
        col_here = (qu << CODE_SHIFT) + (u - PATCH_STRIDE_PX * qu) * sub + su
        rows = ((row_here, inside & (qv < GRID)),
                (row_here - (GRID << CODE_SHIFT) + PATCH_STRIDE_PX * sub * side, inside & (qv >= 1)))
        cols = ((col_here, qu < GRID), (col_here - (1 << CODE_SHIFT) + PATCH_STRIDE_PX * sub, qu >= 1))
        base = (scale * PATCHES_PER_SCALE) << CODE_SHIFT
        for row_part, row_ok in rows:
            for col_part, col_ok in cols:
                out[..., slot] = np.where(row_ok & col_ok, base + row_part + col_part, -1)
                slot += 1
    return out


def deposit_matrix(scale: int, deposit: str) -> np.ndarray:
    """(10, 10 S) for one axis of a block: the value at pixel p of an event kept at sub-position
    s of block pixel o (column o * S + s). A coarse pixel holds 2 window pixels per axis."""
    sub = SUB_POSITIONS[scale]
    o, s_ = np.divmod(np.arange(PATCH_PX * sub), sub)
    p = np.arange(PATCH_PX)[:, None]
    if deposit == "nearest":
        return (p == o[None, :]).astype(np.float64)
    # the event's window-pixel position, relative to the block's first window pixel
    offset = (s_ % PHASES - (PHASES - 1) / 2) / PHASES
    if scale == 0:
        position = 2 * o + s_ // PHASES + offset
        targets = (2 * p, 2 * p + 1)          # the window pixels of coarse pixel p
    else:
        position, targets = o + offset, (p,)
    sigma = SMOOTH_SIGMA_PX
    return sum(np.exp(-(t - position[None, :]) ** 2 / (2 * sigma ** 2)) for t in targets) / (np.sqrt(2 * np.pi) * sigma)


_DEPOSIT_MATRICES: dict = {}


def block_vectors(bins: np.ndarray, scale: int, deposit: str) -> np.ndarray:
    """(F, 200) pixel values [left 100; right 100] of blocks' integrator bins (F, BINS[scale])."""
    key = (scale, deposit)
    if key not in _DEPOSIT_MATRICES:
        _DEPOSIT_MATRICES[key] = deposit_matrix(scale, deposit).astype(np.float32)
    a = _DEPOSIT_MATRICES[key]
    side = PATCH_PX * SUB_POSITIONS[scale]
    # in float32, as the vectors the GASSOMs code: the sums of a few hundred events lose nothing
    grid = bins[:, :BINS[scale]].astype(np.float32).reshape(-1, side, side)   # per block and eye
    return (a @ grid @ a.T).reshape(len(bins), 2 * PART)


def distinct_pixels(events: np.ndarray):
    """(x, y) of the distinct pixels of events and each event's index among them."""
    flat = events["y"].astype(np.int64) * SENSOR_WIDTH + events["x"]
    seen = np.zeros(SENSOR_WIDTH * SENSOR_HEIGHT, bool)
    seen[flat] = True
    pixels = np.flatnonzero(seen)
    index = np.cumsum(seen) - 1
    return pixels % SENSOR_WIDTH, pixels // SENSOR_WIDTH, index[flat]


def pre_integrators(params: EventEncoderParams, pre_left: np.ndarray, pre_right: np.ndarray,
                    targets, pre_torsions, n: int) -> np.ndarray:
    """(n * 200, 200) pre halves [L_pre; R_pre] of every sample's blocks, frozen at the end of
    the pre buffers (the saccade's onset): each event decayed from its time to then."""
    ends = [int(e["t"].max()) for e in (pre_left, pre_right) if len(e)]
    slots = []  # per eye: (codes (n, P, 8) with the eye's bins, the decayed sum of each pixel)
    for eye, (events, target, torsions) in enumerate(zip((pre_left, pre_right), targets, pre_torsions)):
        if len(events):
            x, y, index = distinct_pixels(events)
            # per pixel the decayed sum of its events: the remap moves pixels, not events
            value = np.bincount(index, weights=np.exp((events["t"] - max(ends)) / params.decay_us),
                                minlength=len(x))
            codes = block_codes(x, y, torsions, target)
            slots.append((np.where(codes >= 0, codes + eye * EYE_OFFSET, -1), value))
    out = np.zeros((n, BLOCKS, 2 * PART))
    for scale in range(len(SCALES)):
        mine = slice(4 * scale, 4 * scale + 4)
        keys, weights = [], []     # all samples at once: (sample, block, bin); the eyes' bins are disjoint
        for codes, value in slots:
            c = codes[:, :, mine]
            ok = c >= 0
            sample = np.broadcast_to(np.arange(n)[:, None, None], ok.shape)[ok]
            block = sample * PATCHES_PER_SCALE + (c[ok] >> CODE_SHIFT) - scale * PATCHES_PER_SCALE
            keys.append(block * BINS[scale] + (c[ok] & 0xFFFF))
            weights.append(np.broadcast_to(value[None, :, None], ok.shape)[ok] * SCALE_WEIGHTS[scale])
        bins = np.bincount(np.concatenate(keys), weights=np.concatenate(weights),
                           minlength=n * PATCHES_PER_SCALE * BINS[scale]) if keys else \
            np.zeros(n * PATCHES_PER_SCALE * BINS[scale])
        out[:, scale * PATCHES_PER_SCALE:(scale + 1) * PATCHES_PER_SCALE] = block_vectors(
            bins.reshape(n * PATCHES_PER_SCALE, BINS[scale]), scale, params.deposit).reshape(n, PATCHES_PER_SCALE, -1)
    return out.reshape(n * BLOCKS, 2 * PART)


def post_firings(params: EventEncoderParams, post_left: np.ndarray, post_right: np.ndarray,
                 post_torsions) -> Firings:
    """Stream the post-saccadic events of both eyes, in time order, through every sample's
    blocks; the firings."""
    empty = Firings(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2 * PART)))
    if not len(post_left) + len(post_right):
        return empty
    events, samples = block_entries(post_left, post_right,
                                    lambda e, x, y: block_codes(x, y, post_torsions[e], PRINCIPAL_POINT))
    t0 = int(events["t"][0])
    span = (int(events["t"][-1]) - t0) / params.decay_us
    if span > MAX_DECAYS_PER_WINDOW:
        raise ValueError(f"the post-saccadic events span {span:.0f} decay times (decay_us "
                         f"{params.decay_us:g}); at most {MAX_DECAYS_PER_WINDOW:.0f}")
    growth = np.exp((events["t"] - t0) / params.decay_us)   # undecayed weight of an event
    shared = None
    if params.firing == "shared":   # the firings of the stream at zero torsion
        _, zero = block_entries(post_left, post_right, lambda e, x, y: block_codes(x, y, [0.0], PRINCIPAL_POINT))
        unit, _, event_of = next(zero)
        fired = _fire(params, unit, growth[event_of], SCALE_WEIGHTS[(unit >= PATCHES_PER_SCALE).astype(np.int64)])
        shared = (unit[fired], event_of[fired])
    firings = []
    for s, (unit, inp, event_of) in enumerate(samples):
        w = SCALE_WEIGHTS[(unit >= PATCHES_PER_SCALE).astype(np.int64)]
        if shared is not None:
            if len(shared[0]):
                post = _shared_vectors(params, unit, event_of, inp, w, growth, *shared)
                firings.append((s * BLOCKS + shared[0], events["t"][shared[1]], post))
            continue
        fired = _fire(params, unit, growth[event_of], w)
        if len(fired):
            post = _post_vectors(params, unit, event_of, inp, w, growth, fired)
            firings.append((s * BLOCKS + unit[fired], events["t"][event_of[fired]], post))
    if not firings:
        return empty
    return Firings(*(np.concatenate(a) for a in zip(*firings)))


def block_entries(post_left, post_right, codes_of):
    """Both eyes' events in time order (left first on ties) and, one torsion sample after
    another, the entries of the blocks they reach: (events, a generator of (unit, inp,
    event_of) per sample: the block, the bin, the entry's event), sorted by block, each block's
    in time order. ``codes_of(eye, x, y)``: the (n, P, 8) codes (``block_codes``) of an eye's
    pixels under its n torsions; the right eye's bins sit after the left's."""
    events = np.concatenate([post_left, post_right])
    eye = np.repeat(np.arange(2), [len(post_left), len(post_right)])
    order = np.argsort(events["t"], kind="stable")
    events, eye = events[order], eye[order]
    return events, _sample_entries(events, eye, codes_of)


def _sample_entries(events, eye, codes_of):
    # one table for both eyes' pixels: each slot one code, block << 16 | bin, so that one
    # gather fetches both
    tables, index = [], np.empty(len(events), np.int64)
    offset = 0
    for e in range(2):
        mine = eye == e
        if not mine.any():
            continue
        x, y, pixel = distinct_pixels(events[mine])
        codes = codes_of(e, x, y)
        tables.append(np.where(codes >= 0, codes + e * EYE_OFFSET, -1))
        index[mine] = pixel + offset
        offset += len(x)
    codes = np.concatenate(tables, 1)                        # (n, pixels, 8)
    # events whose pixel no sample's block contains (the region's margin) do nothing
    useful = (codes >= 0).any(axis=(0, 2))[index]
    kept = np.flatnonzero(useful)
    index = index[kept]
    for s in range(codes.shape[0]):
        flat = codes[s][index].ravel()                        # (E * 8,)
        where = np.flatnonzero(flat >= 0)
        code = flat[where]
        order = np.argsort((code >> CODE_SHIFT).astype(np.int16), kind="stable")  # by block, each in time order
        code = code[order]
        yield (code >> CODE_SHIFT).astype(np.int64), code & 0xFFFF, kept[where[order] >> 3]


def _fire(params: EventEncoderParams, unit, growth, w) -> np.ndarray:
    """Positions (into the block-sorted entries) of every firing, in that order. ``growth``:
    each entry's exp((t - t0) / decay_us); ``w``: its weight in the block."""
    omega = w * growth                                       # undecayed contributions
    total = np.cumsum(omega)
    start = np.flatnonzero(np.r_[True, unit[1:] != unit[:-1]])
    offset = np.zeros(BLOCKS)                                 # per block: the sum is total - offset
    offset[unit[start]] = total[start] - omega[start]
    # fires where total - offset >= the threshold, undecayed
    fired = crossings(unit, total, total - params.threshold * growth, offset, params.reset_factor)
    return np.sort(np.concatenate(fired)) if fired else np.zeros(0, np.int64)


def crossings(unit, total, excess, offset, reset_factor: float = 0.0) -> list:
    """The firings of blocks whose sum is ``total - offset[unit]`` over their entries (sorted by
    unit, each unit's in time order): where ``excess`` (total minus the threshold) reaches the
    offset, round after round (each round every block's next firing); a firing moves the
    block's offset (in place) so that ``reset_factor`` of its sum remains. Integer arrays
    (the firmware model) take the full reset only. The positions, one array per round."""
    alive = np.arange(len(unit))
    hit = np.flatnonzero(excess >= offset[unit])
    fired = []
    while hit.size:
        hu = unit[hit]
        first = np.r_[True, hu[1:] != hu[:-1]]                # each block's first crossing
        fire, fu = hit[first], hu[first]
        fired.append(fire)
        if offset.dtype.kind == "i":                           # integers: the full reset
            offset[fu] = total[fire]
        else:
            offset[fu] += (1 - reset_factor) * (total[fire] - offset[fu])
        last = np.full(BLOCKS, -1)
        last[fu] = fire
        alive_unit = unit[alive]
        after = last[alive_unit]
        going_on = (after >= 0) & (alive > after)               # only blocks that fired go on
        alive, alive_unit = alive[going_on], alive_unit[going_on]
        hit = alive[excess[alive] >= offset[alive_unit]]        # in block order, as alive is
    return fired


def _post_vectors(params, unit, event_of, inp, w, growth, fired) -> np.ndarray:
    """(F, 200) post integrators of each firing, as pixels: the decayed events since the block's
    previous firing, plus what the reset left of the state then, decayed."""
    seg, ok, scales = firing_segments(unit, fired)
    fire_growth = growth[event_of[fired]]
    post = np.zeros((len(fired), 2 * PART))
    for scale, entries, firings in scales:
        count = len(fired[firings])
        if not count:
            continue
        keep = ok[entries]
        local = seg[entries][keep] - firings.start          # the firing among its scale's
        weight = w[entries][keep] * growth[event_of[entries][keep]] / fire_growth[firings][local]
        bins = np.bincount(local * BINS[scale] + inp[entries][keep], weights=weight,
                           minlength=count * BINS[scale])
        post[firings] = block_vectors(bins.reshape(count, BINS[scale]), scale, params.deposit)
    if params.reset_factor > 0:  # the deposit is linear: the reset's remainder carries as pixels
        rank = _rank(unit[fired])
        for k in range(1, int(rank.max()) + 1 if len(rank) else 0):
            i = np.flatnonzero(rank == k)
            post[i] += params.reset_factor * (fire_growth[i - 1] / fire_growth[i])[:, None] * post[i - 1]
    return post


def firing_segments(unit: np.ndarray, fired: np.ndarray):
    """Which firing each entry (sorted by unit, each unit's in time order) enters: ``seg`` (its
    block's next firing, an index into ``fired``), ``ok`` (there is one), and per scale
    (scale, its entries, its firings) as slices: the coarse scale's blocks come first."""
    marks = np.zeros(len(unit), np.int64)
    marks[fired] = 1
    seg = np.cumsum(marks) - marks          # the firings before each entry: its segment's firing
    ok = seg < len(fired)
    ok[ok] &= unit[fired[seg[ok]]] == unit[ok]
    entry_split = int(np.searchsorted(unit, PATCHES_PER_SCALE))
    fired_split = int(np.searchsorted(unit[fired], PATCHES_PER_SCALE))
    return seg, ok, ((0, slice(0, entry_split), slice(0, fired_split)),
                     (1, slice(entry_split, None), slice(fired_split, None)))


def _shared_vectors(params, unit, event_of, inp, w, growth, fired_unit, fired_event) -> np.ndarray:
    """(F, 200) post integrators of one sample's blocks at the shared firings (block
    ``fired_unit`` at the time of event ``fired_event``, sorted by block then time): each entry
    enters its block's first firing at or after it; entries after a block's last firing none.
    The full reset: a firing codes the events since its block's previous one."""
    order = np.lexsort((fired_event, fired_unit))
    if not np.array_equal(order, np.arange(len(order))):
        raise ValueError("shared firings must be sorted by block, then time")
    span = np.int64(len(growth) + 1)                        # events are in time order: index = time
    seg = np.searchsorted(fired_unit * span + fired_event, unit * span + event_of)
    ok = seg < len(fired_unit)
    ok[ok] &= fired_unit[seg[ok]] == unit[ok]
    post = np.zeros((len(fired_unit), 2 * PART))
    for scale in range(len(SCALES)):
        firings = np.flatnonzero((fired_unit >= PATCHES_PER_SCALE) == bool(scale))
        keep = ok & ((unit >= PATCHES_PER_SCALE) == bool(scale))
        if not len(firings):
            continue
        local = seg[keep] - firings[0]
        weight = w[keep] * growth[event_of[keep]] / growth[fired_event[firings]][local]
        bins = np.bincount(local * BINS[scale] + inp[keep], weights=weight, minlength=len(firings) * BINS[scale])
        post[firings] = block_vectors(bins.reshape(len(firings), BINS[scale]), scale, params.deposit)
    return post


def _rank(unit: np.ndarray) -> np.ndarray:
    """Position of each entry within its run of equal ``unit`` values (sorted by unit)."""
    start = np.r_[True, unit[1:] != unit[:-1]]
    first = np.maximum.accumulate(np.where(start, np.arange(len(unit)), 0))
    return np.arange(len(unit)) - first


def firing_vectors(pre: np.ndarray, firings: Firings) -> np.ndarray:
    """(F, 400) input vectors [L_pre; L_post; R_pre; R_post] of the firings, standardized as the
    dense path's: each part zero mean and unit variance (a flat part 0), the whole unit norm."""
    return firing_inputs(pre, firings)[0]


def firing_inputs(pre: np.ndarray, firings: Firings):
    """The firings' input vectors (``firing_vectors``) and their halves for projecting them in
    two parts: (x (F, 400), the standardized pre halves [L_pre; R_pre] (U, 200) of the U
    sample blocks that fired, each firing's among them (F,), the standardized post halves
    (F, 200), each vector's 1 / norm before it was made unit (F,; 0 for a zero vector))."""
    fired, which = np.unique(firings.unit, return_inverse=True)
    pre_parts = standardize(pre[fired].reshape(len(fired), 2, PART).astype(np.float32))
    post_parts = standardize(firings.post.reshape(len(which), 2, PART).astype(np.float32))
    p = pre_parts[which]
    raw = np.stack([p[:, 0], post_parts[:, 0], p[:, 1], post_parts[:, 1]], 1).reshape(len(which), INPUT_DIM)
    norm = np.linalg.norm(raw, axis=-1, keepdims=True)
    x = np.divide(raw, norm, out=np.zeros_like(raw), where=norm > 0)
    inverse = np.divide(1, norm[:, 0], out=np.zeros(len(which), np.float32), where=norm[:, 0] > 0)
    return (x, pre_parts.reshape(len(fired), 2 * PART), which, post_parts.reshape(len(which), 2 * PART), inverse)


def firing_projections(gassom: Gassom, pre_parts, which, post_parts, inverse) -> torch.Tensor:
    """(F, 2, N) projections of the firings' vectors (``firing_inputs``) in two parts: the
    frozen pre halves once per sample block, the post halves per firing (the projection is
    linear and the vector's norm a factor)."""
    pre = gassom.projections(torch.from_numpy(pre_parts), PRE_INPUTS)
    post = gassom.projections(torch.from_numpy(post_parts), POST_INPUTS)
    return pre[torch.from_numpy(which)].add_(post).mul_(torch.from_numpy(inverse)[:, None, None])


def forward_filter(gassom: Gassom, params: EventEncoderParams, energies: torch.Tensor,
                   unit: np.ndarray, t_us: np.ndarray) -> torch.Tensor:
    """Winners of the firings (ordered by unit, then time) under each block's own forward
    filter: at a block's first firing its emission alone; at the next ones the transition with
    stay weight (1 - a) exp(-dt / stay_decay_us), then the emission."""
    emissions = gassom.emissions(energies)
    posterior = emissions / emissions.sum(-1, keepdim=True)
    rank = _rank(unit)
    stay_full = 1 - gassom.params.transition_a
    for k in range(1, int(rank.max()) + 1 if len(rank) else 0):
        i = torch.from_numpy(np.flatnonzero(rank == k))
        dt = torch.from_numpy((t_us[i.numpy()] - t_us[i.numpy() - 1]).astype(np.float32))
        stay = (stay_full * torch.exp(-dt / params.stay_decay_us))[:, None]
        post = gassom.transition(posterior[i - 1], stay).mul_(emissions[i])
        posterior[i] = post / post.sum(-1, keepdim=True)
    return posterior.argmax(-1)


def sample_rewards(errors: np.ndarray, sample: np.ndarray, scale: np.ndarray, n: int,
                   min_firings: int = 0):
    """(rewards (n,), scale errors (n, 2)): minus the mean error over each sample's firings. A
    sample without firings gets the mean reward of the samples with firings (no advantage
    either way: it carries no information), 0 if none fired; a scale likewise. With fewer than
    ``min_firings`` firings per sample on average, every sample gets the mean of the samples'
    rewards (and of their scale errors)."""
    def means(mask_scale):
        count = np.bincount(sample[mask_scale], minlength=n)
        total = np.bincount(sample[mask_scale], weights=errors[mask_scale], minlength=n)
        value = np.divide(total, count, out=np.zeros(n), where=count > 0)
        return np.where(count > 0, value, value[count > 0].mean() if (count > 0).any() else 0.0)
    every = np.ones(len(errors), bool)
    rewards, scale_errors = -means(every), np.stack([means(scale == i) for i in range(len(SCALES))], 1)
    if len(errors) < min_firings * n:
        rewards, scale_errors = np.full(n, rewards.mean()), np.tile(scale_errors.mean(0), (n, 1))
    return rewards, scale_errors


# --- the stage -------------------------------------------------------------------------------
class EventEncoder:
    """The event-driven encoder: scores a fixation's torsion commands from its events, learns
    every ``batch_firings`` firings. ``seconds``: streaming the events through the blocks
    ("encode") and the GASSOMs ("gassom"), as the dense encoder reports them."""

    def __init__(self, n_subspaces: int, overrides: dict, seed: int, params: EventEncoderParams | None = None):
        gassom_params = GassomParams(n_subspaces=n_subspaces, dim=INPUT_DIM, **overrides)
        self.gassoms = {s: Gassom(gassom_params, seed=int(seed) + i) for i, s in enumerate(SCALES)}
        self.params = params or EventEncoderParams()
        self.state = EventEncoderState()
        self.seconds = {"encode": 0.0, "gassom": 0.0}
        self.last_firings: Firings | None = None   # the last fixation's (statistics, tests)
        self.last_winners: np.ndarray | None = None  # their winners, in the same order

    def score(self, fixation: FixationEvents, commands: list, t_us: int) -> list[Reward]:
        """The Rewards, stamped ``t_us``, of n commands from the fixation's events."""
        t0 = time.perf_counter()
        n = len(commands)
        (pre_l, pre_r), post = command_torsions(commands)
        dropped = self.state.dropped
        streams = [valid_events(e, dropped) for e in
                   (fixation.pre_left, fixation.pre_right, fixation.post_left, fixation.post_right)]
        firings = post_firings(self.params, streams[2], streams[3], post)
        pre = pre_integrators(self.params, streams[0], streams[1],
                              (fixation.target_left_px, fixation.target_right_px), (pre_l, pre_r), n)
        x, pre_parts, which, post_parts, inverse = firing_inputs(pre, firings)
        t1 = time.perf_counter()
        sample, scale = firings.unit // BLOCKS, (firings.unit % BLOCKS) // PATCHES_PER_SCALE
        errors = np.zeros(len(x))
        self.last_winners = np.zeros(len(x), np.int64)
        for i, name in enumerate(SCALES):
            mine = np.flatnonzero(scale == i)
            if not len(mine):
                continue
            g = self.gassoms[name]
            xs = torch.from_numpy(x[mine])
            c = firing_projections(g, pre_parts, which[mine], post_parts[mine], inverse[mine])
            energies = energies_of(c)
            errors[mine] = ((xs * xs).sum(-1) - energies.max(-1).values).double().numpy()
            winners = forward_filter(g, self.params, energies, firings.unit[mine], firings.t_us[mine])
            self.last_winners[mine] = winners.numpy()
            self._queue(name, xs, winners, firings.t_us[mine], firings.unit[mine], c)
            self.state.firings[name] += len(mine)
        rewards, scale_errors = sample_rewards(errors, sample, scale, n, self.params.min_firings)
        self.state.fixations += 1
        self.state.samples += n
        self.state.events += len(streams[2]) + len(streams[3])
        self.last_firings = firings
        self.seconds["encode"] += t1 - t0
        self.seconds["gassom"] += time.perf_counter() - t1
        return [Reward(t_us, c.iteration, float(r), tuple(map(float, e)))
                for c, r, e in zip(commands, rewards, scale_errors)]

    def _queue(self, scale: str, x: torch.Tensor, winners: torch.Tensor, t_us, unit,
               projections: torch.Tensor | None = None) -> None:
        """Queue firings in time order; every ``batch_firings`` of them, one batch update, from
        the ``projections`` they were scored with (``update_projections`` "scored"), or projected
        again under the code as it is then ("current", or without ``projections``). Firings
        carried over from an earlier call are always projected again: the state carries their
        vectors alone."""
        order = torch.from_numpy(np.lexsort((unit, t_us)))
        st = self.state
        carried = len(st.pending_x[scale])
        queue_x = torch.cat([st.pending_x[scale], x[order]])
        queue_winners = torch.cat([st.pending_winners[scale], winners[order]])
        scored = None if projections is None or self.params.update_projections == "current" else projections[order]
        b = self.params.batch_firings
        g = self.gassoms[scale]
        start = 0
        while len(queue_x) - start >= b:
            xb, wb = queue_x[start:start + b], queue_winners[start:start + b]
            if scored is None:
                cb = g.projections(xb)
            else:   # the carried-over part projected again, this call's as scored
                old = max(0, min(carried - start, b))
                cb = torch.cat([g.projections(xb[:old]), scored[start + old - carried:start + b - carried]])
            g.learn(xb, cb, wb)
            # the schedule advances as the dense path's: one step per 100 vectors learned
            g.t += max(1, b // PATCHES_PER_SCALE)
            st.updates += 1
            start += b
        st.pending_x[scale], st.pending_winners[scale] = queue_x[start:], queue_winners[start:]

    def state_dict(self) -> dict:
        return {"gassoms": {s: g.state_dict() for s, g in self.gassoms.items()},
                "event_encoder": {"params": asdict(self.params), **self.state.state_dict()}}

    def load_state_dict(self, state: dict) -> None:
        """From a checkpoint of this encoder, or the GASSOMs alone of any (``--gassom-from``)."""
        self.gassoms = {s: Gassom.from_state_dict(g) for s, g in state["gassoms"].items()}
        if "event_encoder" in state:
            self.state = EventEncoderState.from_state_dict(state["event_encoder"])

    def statistics(self) -> dict:
        """Counters: fixations, events, firings per scale and per sample's fixation, events per
        firing (of one sample: each sample streams every event), updates, drops."""
        st = self.state
        fired = sum(st.firings.values())
        return {"fixations": st.fixations, "events": st.events, "firings": dict(st.firings),
                "firings_per_sample": fired / max(st.samples, 1),
                "events_per_firing": st.events * st.samples / st.fixations / fired if fired else float("nan"),
                "updates": st.updates, "dropped": dict(st.dropped)}
