"""Hostile input (docs/reliability.md): each decoder's fuzz target (aec_events.fuzz) a few hundred
times, reproducibly (derandomized); then the crashes the fuzz found, one regression test each.
``aec-events bench fuzz --examples N`` runs the same targets at 10^5 and more."""

import json
import zipfile

import numpy as np
import pytest
import torch

from aec_events import fuzz
from aec_events.checkpoint import CheckpointError, read_checkpoint
from aec_events.cli import main
from aec_events.config import ConfigError, TrainConfig
from aec_events.embedded import read_resumable
from aec_events.importers import import_recording, read_npz, read_side
from aec_events.policy_file import load_policy
from aec_events.recording import RecordingError

# a few hundred each; the slowest (a trainer restored, an SQLite bag opened each time) fewer
EXAMPLES = {name: 200 for name in fuzz.TARGETS} | {"checkpoint": 80, "sqlite": 60}


@pytest.mark.parametrize("name", list(fuzz.TARGETS))
def test_every_hostile_input_is_rejected_clearly_or_accepted(name, tmp_path):
    result = fuzz.run_target(fuzz.TARGETS[name], EXAMPLES[name], tmp_path, derandomize=True,
                             raise_crashes=True)  # a crash fails here, shrunk to a minimal input
    assert result["crashes"] == 0 and result["examples"] == EXAMPLES[name]
    # the inputs reach both sides: one that is always rejected tests the first check alone
    assert result["rejected"] > 0 and result["accepted"] > 0, result
    assert not result["memory_blowup"], result


def test_the_fuzz_counts_an_uncaught_error_and_an_unnamed_rejection_as_crashes(tmp_path):
    def index_error(example, path):
        return [][example]

    def unnamed(example, path):
        raise RecordingError("something is wrong")  # names no file

    for run in (index_error, unnamed):
        target = fuzz.Target("probe", "probe", lambda: fuzz.st.integers(0, 3), run, (RecordingError,))
        result = fuzz.run_target(target, 20, tmp_path)
        assert result["crashes"] == result["examples"] > 0
        assert ("IndexError" if run is index_error else "does not name input") in result["crash_reports"][0]


def test_a_long_run_is_drawn_in_chunks_that_start_as_a_short_run_does(tmp_path, monkeypatch):
    monkeypatch.setattr(fuzz, "CHUNK_EXAMPLES", 7)  # hypothesis's own record is bounded by a chunk

    def drawn(examples):
        seen, progress = [], []
        target = fuzz.Target("probe", "probe", lambda: fuzz.st.integers(0, 2 ** 60),
                             lambda example, path: seen.append(example), (RecordingError,))
        result = fuzz.run_target(target, examples, tmp_path, seed=3,
                                 progress=lambda done, total, wall_s: progress.append((done, total)))
        assert result["examples"] == result["accepted"] == len(seen) == examples
        assert progress == [(min(k, examples), examples) for k in range(7, examples + 7, 7)]  # after each draw
        assert result["rss_growth_after_first_mb"] <= result["rss_growth_mb"]
        return seen

    long = drawn(20)
    assert long[:7] == drawn(7)                       # the first chunk is seed 3's own draw
    assert long[7:14] != long[:7] and long[14:] != long[7:13]  # later chunks draw anew
    assert fuzz.chunk_seed(3, 0) == 3 and len({fuzz.chunk_seed(s, c) for s in range(3) for c in range(3)}) == 9


def test_the_bench_prints_the_counts_of_each_decoder(capsys):
    assert main(["bench", "fuzz", "--examples", "30", "--decoder", "blob", "--decoder", "evt3"]) == 0
    out = capsys.readouterr().out
    assert "30 examples per decoder" in out
    assert [line.split()[0] for line in out.splitlines()[2:]] == ["blob", "evt3"]
    assert main(["bench", "fuzz", "--decoder", "nope"]) == 2
    assert "--decoder nope" in capsys.readouterr().err


# --- the crashes found, each fixed at its source ------------------------------------------------
def test_an_empty_policy_file_is_a_clear_error_of_eval(tmp_path, capsys):
    (tmp_path / "empty.pt").write_bytes(b"")
    assert main(["eval", str(tmp_path / "empty.pt")]) == 2  # was an IndexError in the message
    err = capsys.readouterr().err
    assert "empty.pt: unreadable checkpoint" in err and "Traceback" not in err
    with pytest.raises(CheckpointError, match="empty.pt"):
        read_checkpoint(tmp_path / "empty.pt")


def _policy_state():
    return torch.load(fuzz.ROOT / "aec_events/pretrained/recorded-o+10-seed0.pt", weights_only=True)


@pytest.mark.parametrize("change, why", [
    (lambda s: s["policies"].update(cycloversion=torch.zeros(60)), "cycloversion parameters"),  # was accepted
    (lambda s: s["policies"].update(cyclovergence=torch.full((51,), float("nan"))), "cyclovergence"),
    (lambda s: s.update(config=[1, 2]), "config"),
    (lambda s: s["config"].update(offset_deg="ten"), "offset_deg"),
    (lambda s: s.update(visited_states=torch.zeros(4, 2)), "visited_states"),
    (lambda s: s.update(snapshots={"iteration": [1, 2], "cycloversion": torch.zeros(2, 51)}), "snapshots"),
    (lambda s: s.update(train_stats={"iterations": torch.ones(2)}), "train_stats"),
    (lambda s: s.update(actor_params="x"), "AttributeError"),
])
def test_a_damaged_policy_is_a_checkpoint_error_naming_the_file_and_entry(tmp_path, change, why):
    state = _policy_state()
    change(state)
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=f"bad.pt: damaged policy.*{why}"):
        load_policy(tmp_path / "bad.pt")


def test_a_damaged_checkpoint_is_an_error_naming_the_file():
    trainer, clean = fuzz.checkpoint_trainer()
    with pytest.raises(CheckpointError, match="ckpt.pt: damaged checkpoint"):
        trainer.restore("ckpt.pt", {**clean, "actors": {"cycloversion": {}}})  # was a KeyError
    trainer.restore("ckpt.pt", clean)


def test_a_checkpoint_whose_generator_state_no_generator_holds_names_the_file():
    trainer, clean = fuzz.checkpoint_trainer()
    schedule = clean["source"]["schedule"]
    rng = {**schedule["rng"], "state": {**schedule["rng"]["state"], "state": 2 ** 200}}
    bad = {**clean, "source": {**clean["source"], "schedule": {**schedule, "rng": rng}}}
    with pytest.raises(CheckpointError, match="ckpt.pt: damaged checkpoint .OverflowError"):
        trainer.restore("ckpt.pt", bad)  # was an OverflowError
    trainer.restore("ckpt.pt", clean)


def test_a_checkpoint_whose_config_is_no_dict_names_the_file(tmp_path):
    torch.save({"format": "aec-events-checkpoint/1", "config": [1]}, tmp_path / "c.pt")
    with pytest.raises(ConfigError, match="c.pt: config: expected an object"):
        read_resumable(tmp_path / "c.pt")


@pytest.mark.parametrize("value", [[], None, 3, {1: 2}, {("a",): 1}])
def test_a_config_that_is_no_dict_of_names_is_a_config_error(value):
    with pytest.raises(ConfigError, match="config"):  # were TypeError and AttributeError
        TrainConfig.from_dict(value)


@pytest.mark.parametrize("value, why", [({"motor_noise_deg": 10 ** 400}, "motor_noise_deg: value 10+ should be a float"),
                                        ({"n_subspaces": 10 ** 400 + 1}, "must be a square"),
                                        ({"gassom": {"tau": 10 ** 400}}, "gassom tau: value 10+ should be a float")])
def test_an_integer_no_float_holds_is_a_config_error(value, why):
    with pytest.raises(ConfigError, match=why):  # were OverflowError, a TypeError of np.sqrt, accepted
        TrainConfig.from_dict(value)


def _npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_an_npz_member_declaring_more_than_it_holds_is_refused_before_allocating(tmp_path):
    header = "{'descr': '<i8', 'fortran_order': False, 'shape': (%d,), }" % 10 ** 15  # 8 PB
    header = header.ljust(117) + "\n"
    with zipfile.ZipFile(tmp_path / "huge.npz", "w") as z:
        for k in "txyp":
            z.writestr(f"{k}.npy", b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + bytes(16))
    with pytest.raises(RecordingError, match=r"huge.npz: t.npy declares \(1000000000000000,\)"):
        read_npz(tmp_path / "huge.npz")  # was a MemoryError


def test_a_damaged_npz_member_is_a_recording_error(tmp_path):
    data = bytearray(_npz(tmp_path / "ok.npz", t=np.arange(9), x=np.arange(9), y=np.arange(9), p=np.ones(9, bool))
                     .read_bytes())
    data[100] ^= 0xFF  # inside t.npy: a bad CRC, found only when the member is read
    (tmp_path / "crc.npz").write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="crc.npz: not a readable .npz file"):
        read_npz(tmp_path / "crc.npz")  # was a zipfile.BadZipFile from the lazy load


@pytest.mark.parametrize("column, why", [
    (np.arange(9.0), "t is float64"), (np.zeros((9, 2), np.int64), "t is int64 of shape"),
    (np.arange(9) - 5, "t holds values outside"), (np.array(list("abcdefghi")), "t is <U1")])
def test_an_npz_column_of_the_wrong_kind_or_range_is_named(tmp_path, column, why):
    _npz(tmp_path / "c.npz", t=column, x=np.arange(9), y=np.arange(9), p=np.ones(9, bool))
    with pytest.raises(RecordingError, match=f"c.npz: event column {why}"):
        read_npz(tmp_path / "c.npz")  # were cast silently or a ValueError/TypeError
    _npz(tmp_path / "w.npz", t=np.arange(9), x=np.arange(9) + 65536, y=np.arange(9), p=np.ones(9, bool))
    with pytest.raises(RecordingError, match="w.npz: event column x holds values outside 0..65535"):
        read_npz(tmp_path / "w.npz")  # x would have wrapped to 0.. inside the sensor


@pytest.mark.parametrize("t, why", [
    ([0, 2 ** 62], "outside 0"), ([0, 10 ** 12], "more than the 11 h an import holds"),
    (np.arange(500_001) * 20_000, "1000001 packets of 10000 us .* more than the 1000000")])  # an event every other packet
def test_event_times_a_message_cannot_stamp_or_packets_past_the_limit_are_refused(tmp_path, t, why):
    n = len(t)
    path = _npz(tmp_path / "far.npz", t=np.array(t), x=np.zeros(n, int), y=np.zeros(n, int), p=np.ones(n, bool))
    with pytest.raises(RecordingError, match=f"far.npz: .*{why}"):  # were a struct.error, a huge arange
        import_recording(tmp_path / "out.mcap", left=path)
    with pytest.raises(RecordingError, match="--packet-us"):
        import_recording(tmp_path / "out.mcap", left=path, packet_us=0)


@pytest.mark.parametrize("text, why", [
    ("[]", "a JSON object"), ("[" * 100_000 + "]" * 100_000, "RecursionError"),
    ('{"joints": [[1e999, 0, 0, 5, 0, "pre"]]}', r"joints\[0\]"),
    ('{"joints": [[0, 0, 0, 5, 0, "sideways"]]}', "phase of pre, post"),
    ('{"joints": [[0, NaN, 0, 5, 0, "pre"]]}', "finite angles"),
    ('{"saccades": [[0, "blink", 0, 1, 1, 1, 1]]}', "kind 'blink'"),
    ('{"saccades": [[0, "plan", 0, 1, 1]]}', r"saccades\[0\] must be a row of 7"),
    ('{"joints": {"a": 1}}', "joints must be a list"), ('{"offset_deg": "ten"}', "offset_deg must be a number"),
    ('{"offset_deg": 1' + "0" * 30 + "}", "offset_deg"),  # was a TypeError of np.isfinite
    ('{"joints": [[0, 0, 0, 5, 99999999999999999999, "pre"]]}', "fixation"),
])
def test_a_bad_side_file_names_the_file_and_the_row(tmp_path, text, why):
    (tmp_path / "side.json").write_text(text)
    with pytest.raises(RecordingError, match=f"side.json: .*{why}"):  # were AttributeError,
        read_side(tmp_path / "side.json")  # RecursionError, OverflowError, or accepted


def test_a_valid_side_file_still_reads(tmp_path):
    side = tmp_path / "good.json"
    side.write_text(json.dumps({"offset_deg": 10, "joints": [[0, 1, 2, 5, 0, "pre"]],
                                "saccades": [[0, "onset", 0, float("nan"), 0, 0, 0]]}))
    messages, info = read_side(side)
    assert len(messages) == 2 and info == {"offset_deg": 10}


def test_a_decoder_that_kills_its_process_is_a_crash_of_the_bench_with_its_input(tmp_path):
    import os
    import types
    from aec_events.bench import _fuzz_in_child

    def abort(example, path):
        if example == 3:
            os.abort()  # as a native decoder's panic across its FFI does

    target = fuzz.Target("abort", "abort", lambda: fuzz.st.integers(0, 5), abort, (RecordingError,))
    stub = types.SimpleNamespace(TARGETS={"abort": target}, run_target=fuzz.run_target, HANG_S=fuzz.HANG_S,
                                 WALL_HANG_FACTOR=fuzz.WALL_HANG_FACTOR)
    result = _fuzz_in_child(stub, "abort", 200, 0, tmp_path / "abort")
    assert result["crashes"] == 1 and "the process died" in result["crash_reports"][0]
    assert result["crash_reports"][0].endswith("then 3")


def _one_slow_input(tmp_path, slow):
    """The bench's watchdog over a target whose input 3 runs ``slow``, with a 1 s hang limit."""
    import types
    from aec_events.bench import _fuzz_in_child

    def run(example, path):
        if example == 3:
            slow()

    target = fuzz.Target("slow", "slow", lambda: fuzz.st.integers(0, 5), run, (RecordingError,))
    stub = types.SimpleNamespace(TARGETS={"slow": target}, run_target=fuzz.run_target, HANG_S=1.0,
                                 WALL_HANG_FACTOR=20)
    return _fuzz_in_child(stub, "slow", 30, 0, tmp_path / "slow")


def test_a_decoder_starved_of_the_cpu_is_not_taken_for_a_hung_one(tmp_path):
    import time
    # 4 s without CPU (as under other work): past the 2 s of CPU the watchdog allows, not of wall
    result = _one_slow_input(tmp_path, lambda: time.sleep(4))
    assert result["crashes"] == 0 and result["examples"] > 3


def test_a_decoder_spinning_without_progress_is_a_hang_with_its_input(tmp_path):
    def spin():
        while True:
            pass
    result = _one_slow_input(tmp_path, spin)
    assert result["crashes"] == 1 and "no progress" in result["crash_reports"][0]
    assert "CPU s" in result["crash_reports"][0] and result["crash_reports"][0].endswith("then 3")


def test_an_aedat4_file_whose_description_is_not_utf8_is_refused_before_the_decoder(tmp_path):
    from aec_events.importers import read_aedat4
    data = bytearray((fuzz.ROOT / "tests/data/davis346-sample.aedat4").read_bytes())
    data[71] = 0xDC  # inside the XML description: the aedat package aborted the process on it
    (tmp_path / "bad.aedat4").write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="bad.aedat4: .*description is not UTF-8"):
        read_aedat4(tmp_path / "bad.aedat4")


def test_a_recording_whose_summary_is_damaged_reads_as_one_without_a_summary(tmp_path):
    import struct
    from aec_events.recording import RecordingReader
    data = bytearray((fuzz.ROOT / "recordings/up_lockstep.mcap").read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    data[summary_start + 40] ^= 0x01  # inside the summary: its channels would not be the file's
    (tmp_path / "damaged.mcap").write_bytes(bytes(data))
    with RecordingReader(tmp_path / "damaged.mcap") as reader:
        assert reader.truncated  # the footer's CRC of the summary did not match (was believed)
        with pytest.raises(RecordingError, match="damaged.mcap: no summary"):
            reader.channels()
        assert len(list(reader.records())) == 62  # the data section is whole


def test_a_record_whose_fields_claim_more_than_its_length_is_an_error_read_within_it(tmp_path, monkeypatch):
    # the 10^5 fuzz's one over-time input (2.6 CPU s): a flipped bit made the metadata record (opcode
    # 0x0c, right after the header) a chunk index (0x08), whose offsets map then claimed far more than
    # the record holds, and mcap's own reader parsed that from the file stream, ten bytes a read, to its end
    from mcap.data_stream import ReadDataStream
    from aec_events.recording import RecordingReader
    data = bytearray((fuzz.ROOT / "recordings/emulator_o10.mcap").read_bytes())
    at = 8 + 9 + int.from_bytes(data[9:17], "little")  # magic, the header's opcode, length and body
    assert data[at] == 0x0C
    data[at] ^= 0x04
    (tmp_path / "flipped.mcap").write_bytes(bytes(data))
    reads, read = [], ReadDataStream.read
    monkeypatch.setattr(ReadDataStream, "read", lambda self, n: reads.append(n) or read(self, n))
    with RecordingReader(tmp_path / "flipped.mcap") as reader:
        assert reader.info == {}  # the metadata record is gone
        with pytest.raises(RecordingError, match=r"flipped.mcap: truncated or corrupt after 0 messages "
                                                 r".*opcode 0x08.* run past its length"):
            list(reader.records())
    assert len(reads) < len(data) // 100  # each record read within its own bytes (the bug: ~len / 5)


def test_an_hdf5_file_on_which_libhdf5_spins_is_refused_after_its_cpu_limit(tmp_path):
    # found by the 10^5 fuzz: three flipped bytes of the Prophesee-layout seed, and libhdf5 spun in an
    # attribute read (of the geometry) for over 120 CPU s, where no Python signal reaches it
    from aec_events.importers import read_camera
    example = fuzz.Mutation(fuzz.camera_seeds("hdf5"), 0, ((254, 4), (391, 1), (432, 2), (5000, 7), (432, 2),
                                                         (2496, 6), (2072, 4), (254, 6)), ((254, b"\x00"), (391, b"\x00")), None)
    (tmp_path / "spins.h5").write_bytes(bytes(example))
    with pytest.raises(RecordingError, match="spins.h5: not a readable HDF5 file .its reader ran past 1 CPU s"):
        read_camera(tmp_path / "spins.h5")


def _spins():
    while True:
        pass


def _dies():
    import os
    import signal
    os.kill(os.getpid(), signal.SIGSEGV)


def _refuses(path):
    raise RecordingError(f"{path}: refused")


def test_a_reader_in_a_bounded_process_gives_its_result_or_says_how_it_ended():
    import time
    from aec_events.importers import in_bounded_process
    columns = in_bounded_process(np.arange, (5,), cpu_s=5, wall_s=60)
    assert np.array_equal(columns, np.arange(5))
    big = in_bounded_process(np.ones, (2 ** 22,), cpu_s=5, wall_s=60)  # 32 MB back through the pipe
    assert big.shape == (2 ** 22,) and big.sum() == 2 ** 22
    with pytest.raises(RecordingError, match="^x.h5: refused$"):
        in_bounded_process(_refuses, ("x.h5",), cpu_s=5, wall_s=60)
    with pytest.raises(RecordingError, match="ran past 1 CPU s"):
        in_bounded_process(_spins, (), cpu_s=1, wall_s=60)
    with pytest.raises(RecordingError, match="died of SIGSEGV"):
        in_bounded_process(_dies, (), cpu_s=5, wall_s=60)
    start = time.monotonic()
    with pytest.raises(RecordingError, match="took more than 1 s"):
        in_bounded_process(time.sleep, (30,), cpu_s=5, wall_s=1)
    assert time.monotonic() - start < 25  # the sleeper was killed, not waited for


def test_a_recording_whose_summary_lacks_a_channels_schema_is_named(tmp_path):
    from mcap.reader import make_reader
    from aec_events.recording import RecordingReader
    path = fuzz.ROOT / "recordings/up_lockstep.mcap"
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    reader = RecordingReader(path)
    summary.schemas.clear()  # as a damaged summary leaves it (was a KeyError)
    reader.summary = summary
    with pytest.raises(RecordingError, match="up_lockstep.mcap: channel .* has no schema"):
        reader.channels()
    reader.close()


# --- found once the stateful EVT 3.0 codec and the camera formats came in -------------------------
def _evt3_payload(words, frame_id="left_camera_optical_frame", time_base=0):
    from aec_events import codec
    store = codec.typestore()
    msg_type = store.types[codec.TYPES[codec.EventPacket]]
    header = store.types["std_msgs/msg/Header"](stamp=store.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                frame_id=frame_id)
    msg = msg_type(header=header, height=260, width=346, seq=0, time_base=time_base, encoding="evt3",
                   is_bigendian=False, events=np.array(words, "<u2").view(np.uint8))
    return bytes(store.serialize_cdr(msg, codec.TYPES[codec.EventPacket]))


def test_a_packet_spanning_more_than_any_packet_is_refused_before_its_words_are_allocated():
    from aec_events.codec import CodecError, encode_evt3
    events = np.zeros(1, [("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "?")])
    with pytest.raises(CodecError, match="evt3: a packet over 0..1000000000000000 us takes"):
        encode_evt3(events, 0, 10 ** 15)  # a TIME_HIGH every 4096 us: 500 GB (was a MemoryError)


def test_a_recording_whose_metadata_names_no_wire_format_is_named(tmp_path):
    from aec_events.recording import RecordingReader, RecordingWriter
    with RecordingWriter(tmp_path / "odd.mcap", {"format": "two"}):
        pass
    with pytest.raises(RecordingError, match="odd.mcap: wire format 'two' in the metadata is none"):
        RecordingReader(tmp_path / "odd.mcap")  # was a ValueError of int()


def test_an_old_recording_whose_packet_cannot_be_coded_again_is_named_by_its_replay(tmp_path):
    from aec_events import codec
    from aec_events.recording import RecordingReader, RecordingWriter
    back = [0x8000, 0x6010, 0x0001, 0x2001, 0x6005, 0x2002]  # the second event 11 us before the first
    with RecordingWriter(tmp_path / "old.mcap", {"format": 1}) as writer:
        writer.write_payload("aec/sensor/left/events", codec.TYPES[codec.EventPacket], _evt3_payload(back), 0)
    with RecordingReader(tmp_path / "old.mcap") as reader:
        with pytest.raises(RecordingError, match="old.mcap: /aec/sensor/left/events at 0 ns: evt3"):
            list(reader.wire_records())  # was a CodecError


def test_a_bag_whose_evt3_words_are_not_evt3_is_a_recording_error(tmp_path):
    from rosbags.rosbag2 import Writer
    from aec_events import codec
    from aec_events.importers import bag_typestore, read_camera
    with Writer(tmp_path / "bag", version=8) as writer:
        connection = writer.add_connection("/cam/events", codec.TYPES[codec.EventPacket], typestore=bag_typestore())
        writer.write(connection, 0, _evt3_payload([0x8000, 0x6000, 0x1000]))  # code 1: none of EVT 3.0's
    with pytest.raises(RecordingError, match="bag: topic /cam/events: evt3: word 2: code 1"):
        read_camera(tmp_path / "bag")  # was a CodecError


def test_a_record_on_a_channel_the_summary_does_not_list_is_named(tmp_path):
    from aec_events.recording import RecordingReader
    data = bytearray(fuzz.mcap_seeds()[4])  # unchunked: nothing guards a channel record in the data
    at = data.index(b"aec/sensor/saccade")
    data[at] = ord(" ")  # its topic now "/ ec/sensor/saccade"; the summary (its CRC good) lists the real one
    (tmp_path / "chan.mcap").write_bytes(bytes(data))
    with RecordingReader(tmp_path / "chan.mcap") as reader:
        assert not reader.truncated
        with pytest.raises(RecordingError, match="chan.mcap: a record on channel '/ ec/sensor/saccade'"):
            list(reader.records(["aec/sensor/joints"]))  # was read as a channel of its own, or skipped


def test_a_file_name_too_long_for_the_system_is_a_clear_error(capsys):
    from aec_events.importers import read_camera
    from aec_events.recording import RecordingReader
    name = "1" * 400
    with pytest.raises(RecordingError, match="File name too long"):
        RecordingReader(name)  # was an OSError (train --from-recording)
    with pytest.raises(RecordingError, match="File name too long"):
        read_camera(name + ".aedat4")
    with pytest.raises(CheckpointError, match="File name too long"):
        read_checkpoint(name)
    assert main(["eval", name]) == 2 and "nor the name of a shipped policy" in capsys.readouterr().err


def test_an_aedat4_packet_declaring_more_than_the_file_holds_is_refused_before_the_decoder(tmp_path):
    import struct
    from aec_events.importers import read_camera
    data = bytearray((fuzz.ROOT / "tests/data/davis346-sample.aedat4").read_bytes())
    first = 18 + struct.unpack_from("<I", data, 14)[0]  # after the magic, the header's size and the header
    struct.pack_into("<I", data, first + 4, 0xF0000000)  # faery allocated the 3.75 GB this declares
    (tmp_path / "big.aedat4").write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=f"big.aedat4: .*the packet at byte {first} declares 4026531840 bytes"):
        read_camera(tmp_path / "big.aedat4")


def test_an_aedat4_header_we_cannot_parse_still_has_its_packets_checked_before_the_decoder(tmp_path):
    from aec_events.importers import read_stereo
    stereo = fuzz.CAMERA_SEEDS["aedat4"][1]()[1]
    damaged = fuzz.Mutation((stereo,), 0, ((15, 1), (33, 3)), (), None)  # the header's size + 512, a field off
    (tmp_path / "h.aedat4").write_bytes(bytes(damaged))
    # faery parsed it and allocated 2.3 GB for a packet that declares as much (found by the fuzz)
    with pytest.raises(RecordingError, match=r"h.aedat4: .*the packet at byte \d+ declares \d+ bytes"):
        read_stereo(tmp_path / "h.aedat4")


def test_a_run_stopped_between_draws_goes_on_from_its_state_to_the_uninterrupted_counts(tmp_path, monkeypatch):
    monkeypatch.setattr(fuzz, "CHUNK_EXAMPLES", 5)
    seen = []

    def run(example, path):
        seen.append(example)
        if example % 3 == 0:
            raise RecordingError(f"{path}: a multiple of three")
    target = fuzz.Target("probe", "probe", lambda: fuzz.st.integers(0, 2 ** 60), run, (RecordingError,))
    whole = fuzz.run_target(target, 17, tmp_path / "a", seed=4)
    drawn = list(seen)

    class Stop(Exception):
        pass

    def stop_after_two(done, total, wall_s):
        if done == 10:
            raise Stop
    seen.clear()
    state = tmp_path / "state.json"
    with pytest.raises(Stop):
        fuzz.run_target(target, 17, tmp_path / "b", seed=4, state=state, progress=stop_after_two)
    assert json.loads(state.read_text())["chunks_done"] == 2
    resumed = fuzz.run_target(target, 17, tmp_path / "b", seed=4, state=state)
    assert seen == drawn                        # the same inputs, each once
    assert resumed["resumed_at_draw"] == 2 and whole["resumed_at_draw"] == 0
    assert {k: resumed[k] for k in ("examples", "rejected", "accepted", "crashes")} == \
        {k: whole[k] for k in ("examples", "rejected", "accepted", "crashes")}
    with pytest.raises(ValueError, match="the state of another run"):
        fuzz.run_target(target, 18, tmp_path / "c", seed=4, state=state)


def test_the_bench_keeps_each_decoders_state_and_a_rerun_goes_on_from_it(tmp_path, capsys):
    argv = ["bench", "fuzz", "--examples", "12", "--decoder", "blob", "--state-dir", str(tmp_path), "--json"]
    assert main(argv) == 0
    first = json.loads(capsys.readouterr().out)["decoders"][0]
    state = json.loads((tmp_path / "blob-12-seed0.json").read_text())
    assert state["chunks_done"] == 1 and sum(state["counts"].values()) == 12
    assert main(argv) == 0                           # done already: nothing is drawn again
    again = json.loads(capsys.readouterr().out)["decoders"][0]
    assert again["resumed_at_draw"] == 1 and first["resumed_at_draw"] == 0
    assert {k: again[k] for k in ("examples", "rejected", "accepted", "crashes")} == \
        {k: first[k] for k in ("examples", "rejected", "accepted", "crashes")}
