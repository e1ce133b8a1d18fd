"""Rewrite a recording of an older wire format in the current one (docs/recordings.md): the same
messages, log and publish times, the event packets decoded in the old convention and encoded in
the current one; the metadata kept, with the format it came from.

    python scripts/upgrade_recording.py OLD.mcap NEW.mcap

Old recordings read as they are; this is for tools other than aec-events, which see only the
current convention (the shipped samples in recordings/ were upgraded so).
"""
import sys

from aec_events.recording import RecordingReader, RecordingWriter


def main() -> int:
    source, target = sys.argv[1:3]
    with RecordingReader(source) as reader:
        info = {k: v for k, v in reader.info.items() if k not in ("versions", "format")}
        info["upgraded_from"] = {"format": reader.format, "versions": reader.info.get("versions")}
        with RecordingWriter(target, info) as writer:
            for record in reader.wire_records():
                writer.write_payload(record.key, record.typename, record.payload, record.log_time_ns,
                                     record.publish_time_ns)
    print(f"{target}: {sum(writer.counts.values())} messages, format {reader.format} -> current")
    return 0


if __name__ == "__main__":
    sys.exit(main())
