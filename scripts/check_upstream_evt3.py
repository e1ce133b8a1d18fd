"""Our event packets through event_camera_codecs' own evt3 decoder (the C++ header that
event_camera_py and event_camera_renderer use), one decoder per topic, as a ROS 2 consumer
would: does it read them at their emitted times? (docs/conventions.md)

    python scripts/check_upstream_evt3.py EVENT_CAMERA_CODECS_CHECKOUT [RECORDING.mcap ...]

Needs a C++17 compiler. Builds a small harness against the checkout's include/, then checks 35 s
of emitted packets on two topics (10 ms packets from 5 s; 100 ms packets with 62 ms silences
between them) and each recording's event channels. Exits 0 when every event is equal (times
but for the whole rollovers before a stream's first packet: upstream counts them from 0).
"""
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from aec_events import codec
from aec_events.events import make_events, sort_events
from aec_events.messages import EventPacket
from aec_events.recording import RecordingReader

HARNESS = r"""
#include <cstdio>
#include <cstdlib>
#include <vector>
#include <event_camera_codecs/evt3_decoder.h>
struct Msg { uint64_t time_base; std::vector<uint8_t> events; };
struct Out : event_camera_codecs::EventProcessor {
  FILE * f;
  void eventCD(uint64_t t, uint16_t x, uint16_t y, uint8_t p) override {
    fwrite(&t, 8, 1, f); fwrite(&x, 2, 1, f); fwrite(&y, 2, 1, f); fwrite(&p, 1, 1, f); }
  void eventExtTrigger(uint64_t, uint8_t, uint8_t) override {}
  void finished() override {}
  void rawData(const char *, size_t) override {}
};
int main(int, char ** argv) {  // stdin: (u64 time_base, u32 size, bytes)*; argv: out width height
  Out out; out.f = fopen(argv[1], "wb");
  event_camera_codecs::evt3::Decoder<Msg, Out> evt3;
  event_camera_codecs::Decoder<Msg, Out> & decoder = evt3;
  decoder.setGeometry(atoi(argv[2]), atoi(argv[3]));
  Msg m; uint32_t n;
  while (fread(&m.time_base, 8, 1, stdin) == 1 && fread(&n, 4, 1, stdin) == 1) {
    m.events.resize(n);
    if (n && fread(m.events.data(), 1, n, stdin) != n) return 1;
    decoder.decode(m, &out);
  }
  fclose(out.f);
}
"""
CD = np.dtype([("t", "<u8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])


def upstream(binary: Path, msgs, width: int, height: int) -> np.ndarray:
    """The events one upstream decoder gives for a topic's messages, in order."""
    data = b"".join(struct.pack("<QI", m.time_base, len(m.events)) + bytes(m.events) for m in msgs)
    out = binary.with_suffix(".out")
    subprocess.run([str(binary), str(out), str(width), str(height)], input=data, check=True)
    return np.fromfile(out, CD)


def same(cd: np.ndarray, events: np.ndarray) -> bool:
    """Equal events; the times equal but for whole rollovers before the stream's first packet,
    which only our decoder knows (from header.stamp: a sensor clock past 16.78 s at the start)."""
    if len(cd) != len(events) or not len(cd):
        return len(cd) == len(events)
    rollovers_us = int(events["t"][0]) - int(cd["t"][0]) // 1000
    return (rollovers_us % codec.EVT3_CLOCK_US == 0
            and np.array_equal(cd["t"].astype(np.int64) + rollovers_us * 1000, events["t"] * 1000)
            and all(np.array_equal(cd[k], events[k]) for k in "xy") and np.array_equal(cd["p"] == 1, events["p"]))


def emitted(eye: str, packet_us: int, silence_us: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    packets, t = [], 5_000_000
    while t < 40_000_000:
        n = int(rng.integers(0, 60))
        events = sort_events(make_events(t + rng.integers(0, packet_us, n), rng.integers(0, 346, n),
                                         rng.integers(0, 260, n), rng.random(n) < 0.5))
        packets.append(EventPacket(eye, t, t + packet_us, events))
        t += packet_us + silence_us
    return packets


def main() -> int:
    include = Path(sys.argv[1]) / "include"
    tmp = Path(tempfile.mkdtemp())
    (tmp / "harness.cpp").write_text(HARNESS)
    binary = tmp / "harness"
    subprocess.run(["g++", "-std=c++17", "-O2", f"-I{include}", str(tmp / "harness.cpp"), "-o", str(binary)],
                   check=True)
    ok = True
    encoder = codec.MessageEncoder()
    for eye, packet_us, silence_us in (("left", 10_000, 0), ("right", 100_000, 62_218)):
        packets = emitted(eye, packet_us, silence_us, len(eye))
        msgs = [codec.typestore().deserialize_cdr(encoder.encode(p)[1], codec.TYPES[EventPacket]) for p in packets]
        events = np.concatenate([p.events for p in packets])
        equal = same(upstream(binary, msgs, 346, 260), events)
        ok &= equal
        print(f"{eye}: {len(packets)} packets, {len(events)} events, {events['t'][0] / 1e6:.2f}.."
              f"{events['t'][-1] / 1e6:.2f} s: {'equal' if equal else 'DIFFERENT'}")
    for path in sys.argv[2:]:
        reader = RecordingReader(path)
        for key, (typename, _) in sorted(reader.channels().items()):
            if typename != codec.TYPES[EventPacket]:
                continue
            records = list(reader.records([key]))
            msgs = [codec.typestore().deserialize_cdr(r.payload, typename) for r in records]
            events = np.concatenate([m.events for _, m, _ in reader.messages([key])])
            equal = same(upstream(binary, msgs, msgs[0].width, msgs[0].height), events)
            ok &= equal
            print(f"{path} /{key}: {len(msgs)} packets, {len(events)} events: {'equal' if equal else 'DIFFERENT'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
