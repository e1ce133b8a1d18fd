"""The firmware model's resources (``aec-events firmware report``; docs/firmware.md): the memory
a chip running it needs, region by region, sized from the configuration and the formats, and the
operations the model counted on a real stream, per event, per firing and per fixation.

The memory is that of a chip that runs the model as the model runs: the samples one after
another over the buffered post-saccadic events, each block's firing sum and posterior kept for
the fixation, one firing's workspace at a time, the weights and tables resident.
"""

from __future__ import annotations

from collections import Counter

from aec_events.bench import deliveries
from aec_events.build import build_address_filter
from aec_events.event_encoder import BINS, BLOCKS, PART, EventEncoderParams
from aec_events.input_vectors import INPUT_DIM
from aec_events.policy import HIDDEN as POLICY_HIDDEN

from . import formats as F
from .blocks import BlockTables
from .encoder import FirmwareEncoder

EVENT_BYTES = F.BUFFER_EVENT_DTYPE.itemsize   # a buffered event on the chip (firmware_model.buffers)
# published capacities of two real targets (docs/firmware.md gives the sources)
TARGETS = {
    "STM32H743 (Cortex-M7 microcontroller)": {"ram": 1 << 20, "flash": 2 << 20,
                                              "source": "ST STM32H743 datasheet DS12110: 2 MB flash, 1 MB RAM"},
    "Intel Loihi (neuromorphic chip)": {"ram": 16 << 20, "flash": 0,
                                        "source": "Davies et al., IEEE Micro 38(1), 2018: 128 cores, "
                                                  "16 MB synaptic memory in all"},
}


def memory_map(quantized: dict, samples: int, buffer_capacity: int, tables: BlockTables) -> list[dict]:
    """Bytes per region: name, bytes, kind ("state" is written while the chip runs, "weights"
    and "tables" by the host) and layout, from the chip's GASSOMs (``quantized``, per scale),
    the blocks' tables and the configuration."""
    q = next(iter(quantized.values()))
    n = q.n_subspaces
    per_scale = lambda name: sum(getattr(g, name).nbytes for g in quantized.values())
    regions = [
        ("event buffers", 4 * buffer_capacity * EVENT_BYTES, "state",
         f"pre and post rings, both eyes: 4 x {buffer_capacity} events x {EVENT_BYTES} B"),
        ("firing sums", 2 * BLOCKS * 4, "state", f"{BLOCKS} blocks x (int32 sum + int32 first event of its segment)"),
        ("pre halves", BLOCKS * 2 * PART * 4, "state", f"one sample's {BLOCKS} blocks x {2 * PART} int32 pixels"),
        ("posteriors", BLOCKS * n * 2, "state", f"{BLOCKS} blocks x {n} Q15 (int16): each block's forward filter"),
        ("firing workspace", max(BINS) * 4 + 2 * PART * 4 + INPUT_DIM * 2 + 2 * n * 4, "state",
         f"one firing: {max(BINS)} int32 bins, {2 * PART} int32 pixels, {INPUT_DIM} int16 x, "
         f"{n} int32 energies and emissions"),
        ("rewards", samples * 3 * 2 * 4, "state", f"{samples} samples x (all, 2 scales) x (error sum, firings), int32"),
        ("GASSOM bases", per_scale("bases"), "weights",
         f"{len(quantized)} scales x {q.dim} x 2 x {n} int{q.bits}"),
        ("transition", per_scale("kernel") + per_scale("stay_table"), "tables",
         f"per scale a {q.side} x {q.side} Q15 kernel (1/rowsum folded in) and {len(q.stay_table)} stay weights"),
        ("emission tables", per_scale("emission_high") + per_scale("emission_low"), "tables",
         f"per scale {len(q.emission_high)} + {len(q.emission_low)} int32 Q15"),
        ("decay tables", tables.growth.nbytes + tables.age_high.nbytes + tables.age_low.nbytes, "tables",
         f"{len(tables.growth)} growth + {len(tables.age_high)} + {len(tables.age_low)} age decay, int32 Q15"),
        ("deposit", sum(d.nbytes for d in tables.deposit), "tables", f"2 scales, Q{F.DEPOSIT_FRAC_BITS} int16"),
        ("policy nets", 2 * (3 * POLICY_HIDDEN + 2 * POLICY_HIDDEN + 1) * 4, "weights",
         f"2 nets x (3 x {POLICY_HIDDEN} + {POLICY_HIDDEN} + {POLICY_HIDDEN} + 1) int16 weights, int32 biases"),
        ("tanh table", F.TANH_TABLE_SIZE * 2, "tables", f"{F.TANH_TABLE_SIZE} int16 Q15"),
    ]
    return [{"region": name, "bytes": int(size), "kind": kind, "layout": what} for name, size, kind, what in regions]


def operation_counts(ops: dict, events: int, firings: int, fixations: int) -> dict:
    """Operations per post-saccadic event (the stream's, all samples), per firing and per fixation (all), from the
    model's counters (``FirmwareEncoder.ops``)."""
    every = Counter()
    for part in ops.values():
        every.update(part)
    kinds = ("mac", "mul", "add", "compare", "shift", "table_read", "divide")
    per = {
        "per event": {k: ops["stream"][k] / max(events, 1) for k in kinds},
        "per firing": {k: ops["firing"][k] / max(firings, 1) for k in kinds},
        "per fixation": {k: every[k] / max(fixations, 1) for k in kinds},
    }
    return per


def fits(memory: list[dict]) -> list[dict]:
    """Which regions fit each target: the state in RAM; weights and tables in flash where the
    target has it, else in RAM too."""
    state = sum(r["bytes"] for r in memory if r["kind"] == "state")
    fixed = sum(r["bytes"] for r in memory if r["kind"] != "state")
    buffers = sum(r["bytes"] for r in memory if r["region"] == "event buffers")
    out = []
    for name, target in TARGETS.items():
        ram_need = state + (0 if target["flash"] else fixed)
        out.append({"target": name, "ram_bytes": target["ram"], "flash_bytes": target["flash"],
                    "ram_needed": ram_need, "flash_needed": fixed if target["flash"] else 0,
                    "fits": ram_need <= target["ram"] and (not target["flash"] or fixed <= target["flash"]),
                    "fits_without_buffers": ram_need - buffers <= target["ram"]
                    and (not target["flash"] or fixed <= target["flash"]),
                    "source": target["source"]})
    return out


def format_report(report: dict) -> str:
    """The report as text: the memory map, the operation counts, the targets."""
    lines = ["memory map (bytes)"]
    for r in report["memory"]:
        lines.append(f"  {r['region']:<18} {r['bytes']:>10,}  {r['kind']:<8} {r['layout']}")
    total = sum(r["bytes"] for r in report["memory"])
    lines.append(f"  {'total':<18} {total:>10,}")
    stream = report["stream"]
    lines.append(f"  (the fullest buffer held {stream['peak_buffer_events']:,} of its {stream['buffer_capacity']:,} events)")
    lines.append(f"operations, counted on {stream['fixations']} fixations of {stream['source']} "
                 f"({stream['events']:,} post-saccadic events, {stream['firings']:,} firings, "
                 f"{stream['samples']} samples each)")
    kinds = list(next(iter(report["operations"].values())))
    lines.append("  " + " " * 14 + "".join(f"{k:>16}" for k in kinds))
    for where, counts in report["operations"].items():
        lines.append(f"  {where:<14}" + "".join(f"{counts[k]:>16,.1f}" for k in kinds))
    lines.append("targets")
    for t in report["targets"]:
        verdict = "fits" if t["fits"] else ("fits without the event buffers" if t["fits_without_buffers"]
                                            else "does not fit")
        lines.append(f"  {t['target']}: RAM {t['ram_needed']:,} of {t['ram_bytes']:,} B"
                     + (f", flash {t['flash_needed']:,} of {t['flash_bytes']:,} B" if t["flash_bytes"] else "")
                     + f": {verdict} ({t['source']})")
    return "\n".join(lines)


def measure(config, fixations: int, gassoms: dict | None = None, controller=None, progress=None) -> dict:
    """The resource report of the firmware encoder run on ``fixations`` fixations of the
    config's source (GASSOMs learning as in training, from ``gassoms`` if given)."""
    encoder = FirmwareEncoder(config.n_subspaces, config.gassom, config.seed,
                              EventEncoderParams(**config.event_encoder))
    if gassoms:
        encoder.load_state_dict({"gassoms": gassoms})
    peak = 0
    for k, (delivery, commands, _) in enumerate(deliveries(config, fixations, controller)):
        encoder.score(delivery.events, commands, 0)
        peak = max(peak, *(len(getattr(delivery.events, b)) for b in
                           ("pre_left", "pre_right", "post_left", "post_right")))
        if progress:
            progress(k + 1, fixations)
    stats = encoder.statistics()
    firings = sum(stats["firings"].values())
    capacity = build_address_filter(config).pre["left"].capacity
    samples = config.iterations_per_fixation
    memory = memory_map(encoder.quantized, samples, capacity, encoder.tables)
    source = f"the recording {config.recording}" if config.recording else "the emulated head"
    return {"memory": memory, "targets": fits(memory),
            "operations": operation_counts(encoder.ops, stats["events"], firings, stats["fixations"]),
            "stream": {"source": source, "fixations": stats["fixations"], "events": stats["events"],
                       "firings": firings, "samples": samples, "peak_buffer_events": peak,
                       "buffer_capacity": capacity, "saturated": stats["saturated"],
                       "aged_out": stats["aged_out"], "dropped": stats["dropped"]}}
