"""The firmware blob and its C header (firmware_model/blob.py, export.py), and the policy nets
run in C from the blob, bit for bit against the Python fixed-point model."""

import shutil
import struct
import subprocess
import zlib

import numpy as np
import pytest

from aec_events.policy_file import load_policy
from firmware_model.blob import (ALIGN, ENTRY_FIELDS, ENTRY_SIZE, HEADER_FIELDS, HEADER_SIZE,
                                 MAGIC, BlobError, Region, c_header, layout, read_blob, write_blob)
from firmware_model.export import export, golden_states, policy_from_regions, policy_regions
from firmware_model.policy import quantize_policy, torsion

SHIPPED = "events-o+15-seed0"


def sample_regions():
    rng = np.random.default_rng(0)
    return [Region("a", rng.integers(-128, 127, (3, 5), dtype=np.int8), 7, "int8 matrix"),
            Region("b_long_name_16ch", rng.integers(0, 60000, 17).astype(np.uint16), 0),
            Region("c", np.array([-(2 ** 31), 2 ** 31 - 1, 0], np.int32), 24),
            Region("d", rng.integers(-5, 5, (2, 3, 4, 2), dtype=np.int64), -3),
            Region("e", np.zeros(0, np.int16)),
            Region("f", np.array(7, np.uint32))]


def entry_at(k: int, field: str) -> int:
    return HEADER_SIZE + k * ENTRY_SIZE + ENTRY_FIELDS[field]


def patch(blob: bytes, at: int, fmt: str, value, fix_crc: bool = True) -> bytes:
    """The blob with one field rewritten (and its CRC fixed, so that the check under test is
    the one that fires)."""
    out = bytearray(blob)
    struct.pack_into(fmt, out, at, value)
    if fix_crc:
        struct.pack_into("<I", out, HEADER_FIELDS["CRC32"], zlib.crc32(bytes(out[HEADER_SIZE:])))
    return bytes(out)


def test_round_trip_and_alignment():
    regions = sample_regions()
    blob = write_blob(regions)
    offsets, total = layout(regions)
    assert len(blob) == total and total % ALIGN == 0 and all(o % ALIGN == 0 for o in offsets)
    assert blob[:8] == MAGIC
    back = read_blob(blob)
    assert list(back) == [r.name for r in regions]
    for r in regions:
        assert back[r.name].array.dtype == r.array.dtype
        assert back[r.name].array.shape == r.array.shape
        assert np.array_equal(back[r.name].array, r.array)
        assert back[r.name].frac_bits == r.frac_bits
    assert write_blob(back.values()) == blob                      # deterministic


def test_little_endian_on_disk():
    blob = write_blob([Region("x", np.array([0x0102], np.int16)),
                       Region("y", np.array([0x01020304], np.dtype(">i4")))])
    offsets, _ = layout(read_blob(blob).values())
    assert blob[offsets[0]:offsets[0] + 2] == b"\x02\x01"
    assert blob[offsets[1]:offsets[1] + 4] == b"\x04\x03\x02\x01"


@pytest.mark.parametrize("corrupt, problem", [
    (lambda b: b"XECFIRM\0" + b[8:], "magic"),
    (lambda b: patch(b, HEADER_FIELDS["VERSION"], "<I", 2, fix_crc=False), "version"),
    (lambda b: b[:-16], "truncated"),
    (lambda b: b[:20], "truncated"),
    (lambda b: b + bytes(16), "too long"),
    (lambda b: b[:-1] + b"\x01", "CRC32"),
    (lambda b: patch(b, HEADER_FIELDS["CRC32"], "<I", 0, fix_crc=False), "CRC32"),
    (lambda b: patch(b, entry_at(0, "DTYPE"), "<B", 99), "unknown dtype code 99"),
    (lambda b: patch(b, entry_at(1, "OFFSET"), "<I", layout(sample_regions())[0][0]), "overlap"),
    (lambda b: patch(b, entry_at(2, "OFFSET"), "<I", len(b) - 0), "out of range"),
    (lambda b: patch(b, entry_at(0, "OFFSET"), "<I", 16), "out of range"),
    (lambda b: patch(b, entry_at(0, "OFFSET"), "<I", layout(sample_regions())[0][0] + 4), "aligned"),
    (lambda b: patch(b, entry_at(0, "SIZE"), "<I", 14), "does not match"),
    (lambda b: patch(b, entry_at(0, "NDIM"), "<B", 5), "ndim"),
    (lambda b: patch(b, entry_at(0, "SHAPE") + 8, "<I", 3), "unused shape"),
    (lambda b: patch(b, entry_at(0, "NAME"), "<16s", b"1bad"), "bad name"),
    (lambda b: patch(b, entry_at(1, "NAME"), "<16s", b"a"), "duplicate"),
    (lambda b: patch(b, HEADER_FIELDS["N_REGIONS"], "<I", 1000), "region table"),
    (lambda b: patch(b, HEADER_FIELDS["RESERVED"], "<B", 1), "reserved"),
])
def test_read_blob_rejects(corrupt, problem):
    blob = write_blob(sample_regions())
    with pytest.raises(BlobError, match=problem):
        read_blob(corrupt(blob))
    assert issubclass(BlobError, ValueError)


@pytest.mark.parametrize("make, problem", [
    (lambda: Region("x" * 17, np.zeros(1, np.int8)), "C identifier"),
    (lambda: Region("a-b", np.zeros(1, np.int8)), "C identifier"),
    (lambda: Region("x", np.zeros(1, np.float32)), "integer"),
    (lambda: Region("x", np.zeros(1, bool)), "integer"),
    (lambda: Region("x", [1, 2]), "integer"),
    (lambda: Region("x", np.zeros((1,) * 5, np.int8)), "dims"),
    (lambda: Region("x", np.zeros(1, np.int8), 200), "frac_bits"),
    (lambda: write_blob([Region("x", np.zeros(1, np.int8))] * 2), "duplicate"),
])
def test_bad_regions(make, problem):
    with pytest.raises(BlobError, match=problem):
        make()


def test_c_header_refuses_clashing_defines():
    regions = [Region("t", np.zeros(3, np.int16))]
    with pytest.raises(BlobError, match="AEC_T_SIZE"):
        c_header(regions, constants={"t_size": 3})


def test_policy_regions_round_trip_through_the_blob():
    policy = load_policy(SHIPPED)
    regions = policy_regions(policy)
    names = [r.name for r in regions]
    assert names == [f"{p}_{k}" for p in ("cs", "cg") for k in ("w1", "b1", "w2", "b2", "anchor")] \
        + ["tanh_table"]
    back = policy_from_regions(read_blob(write_blob(regions)))
    states = golden_states()
    for name, qnet in quantize_policy(policy).items():
        assert np.array_equal(torsion(back[name], states), torsion(qnet, states))


def test_export_files_and_summary(tmp_path):
    summary = export(SHIPPED, tmp_path / "out", extra_regions=[Region("enc_basis", np.ones((4, 8), np.int8), 6)])
    blob = (tmp_path / "out" / "firmware.bin").read_bytes()
    assert summary["total_bytes"] == len(blob) and summary["crc32"] == zlib.crc32(blob[HEADER_SIZE:])
    assert summary["regions"]["enc_basis"] == 32 and summary["regions"]["tanh_table"] == 513 * 2
    assert "enc_basis" in read_blob(blob)
    header = (tmp_path / "out" / "aec_firmware.h").read_text()
    assert "#define AEC_ENC_BASIS_FRAC_BITS 6" in header and "aec_golden_states" in header
    export(SHIPPED, tmp_path / "bare", golden={})
    assert "aec_golden" not in (tmp_path / "bare" / "aec_firmware.h").read_text()


# --- the C side ---------------------------------------------------------------------------------

C_PROGRAM = r"""
/* Firmware self-test: read the blob, check it, run the policy nets from it on the golden
 * states, print each state's outputs (cs cg), then the number of golden mismatches. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdint.h>
#include "aec_firmware.h"

static uint32_t crc32(const uint8_t *p, size_t n) {          /* reflected, poly 0xEDB88320 */
    uint32_t c = 0xFFFFFFFFu;
    size_t i;
    int k;
    for (i = 0; i < n; i++) {
        c ^= p[i];
        for (k = 0; k < 8; k++) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
    }
    return ~c;
}

static uint32_t u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static int32_t i32(const uint8_t *p) { return (int32_t)u32(p); }
static int16_t i16(const uint8_t *p) { return (int16_t)(uint16_t)((uint32_t)p[0] | ((uint32_t)p[1] << 8)); }

/* floor(x / 2^n) without relying on how >> treats negative ints */
static int32_t asr(int32_t x, int n) { return x >= 0 ? (x >> n) : ~((~x) >> n); }
static int32_t rshift_round(int32_t x, int n) { return n ? asr(x + (1 << (n - 1)), n) : x; }

static const uint8_t *blob;

/* a region by name from the blob's table; checks it against the header's defines */
static const uint8_t *region(const char *name, uint32_t offset, uint32_t size, uint32_t dtype,
                             int frac_bits, int *frac_out) {
    uint32_t k, n = u32(blob + AEC_BLOB_HDR_N_REGIONS_AT);
    for (k = 0; k < n; k++) {
        const uint8_t *e = blob + AEC_BLOB_HEADER_SIZE + k * AEC_BLOB_ENTRY_SIZE;
        char entry_name[17];
        memcpy(entry_name, e + AEC_BLOB_ENTRY_NAME_AT, 16);
        entry_name[16] = 0;
        if (strcmp(entry_name, name)) continue;
        if (u32(e + AEC_BLOB_ENTRY_OFFSET_AT) != offset || u32(e + AEC_BLOB_ENTRY_SIZE_AT) != size
            || e[AEC_BLOB_ENTRY_DTYPE_AT] != dtype || (int8_t)e[AEC_BLOB_ENTRY_FRAC_BITS_AT] != frac_bits) {
            fprintf(stderr, "region %s: table disagrees with the header\n", name);
            exit(3);
        }
        *frac_out = frac_bits;
        return blob + offset;
    }
    fprintf(stderr, "region %s: not in the blob\n", name);
    exit(3);
}
#define REGION(NAME, name, frac) region(#name, AEC_##NAME##_OFFSET, AEC_##NAME##_SIZE, \
                                        AEC_##NAME##_DTYPE, AEC_##NAME##_FRAC_BITS, frac)

typedef struct { const uint8_t *w1, *b1, *w2, *b2; int w1_frac, w2_frac, anchor; } net_t;

static const uint8_t *tanh_table;

static int32_t tanh_q15(int32_t acc1, int shift) {
    const int32_t position_max = (AEC_TANH_TABLE_LEN - 1) << AEC_TANH_INTERP_BITS;
    int32_t u = rshift_round(acc1, shift) + (AEC_TANH_RANGE << (AEC_TANH_STEP_BITS + AEC_TANH_INTERP_BITS));
    int32_t k, f, lo, hi;
    if (u < 0) u = 0;
    if (u > position_max) u = position_max;
    k = u >> AEC_TANH_INTERP_BITS;
    if (k > AEC_TANH_TABLE_LEN - 2) k = AEC_TANH_TABLE_LEN - 2;
    f = u - (k << AEC_TANH_INTERP_BITS);
    lo = i16(tanh_table + 2 * k);
    hi = i16(tanh_table + 2 * (k + 1));
    return lo + rshift_round((hi - lo) * f, AEC_TANH_INTERP_BITS);
}

/* the net without anchoring: Q8 deg state -> Q12 deg; int32 accumulators */
static int32_t raw(const net_t *net, const int32_t s[3]) {
    int shift1 = AEC_POLICY_STATE_FRAC_BITS + net->w1_frac - AEC_TANH_STEP_BITS - AEC_TANH_INTERP_BITS;
    int shift2 = AEC_TANH_FRAC_BITS + net->w2_frac - AEC_POLICY_TORSION_FRAC_BITS;
    int32_t acc2 = i32(net->b2);
    int i, j;
    for (i = 0; i < AEC_POLICY_HIDDEN; i++) {
        int32_t acc1 = i32(net->b1 + 4 * i);
        for (j = 0; j < 3; j++) acc1 += (int32_t)i16(net->w1 + 2 * (3 * i + j)) * s[j];
        acc2 += (int32_t)i16(net->w2 + 2 * i) * tanh_q15(acc1, shift1);
    }
    return rshift_round(acc2, shift2);
}

static int32_t net_torsion(const net_t *net, const int32_t s[3]) {
    int32_t out = raw(net, s);
    if (net->anchor) {
        int32_t primary[3];
        primary[0] = 0; primary[1] = 0; primary[2] = s[2];
        out -= raw(net, primary);
    }
    return out;
}

int main(int argc, char **argv) {
    static uint8_t buffer[AEC_BLOB_TOTAL_SIZE + 1];
    FILE *file;
    size_t n;
    uint32_t k;
    int unused, mismatches = 0;
    net_t cs, cg;
    if (argc != 2 || !(file = fopen(argv[1], "rb"))) { fprintf(stderr, "usage: selftest BLOB\n"); return 2; }
    n = fread(buffer, 1, sizeof buffer, file);
    fclose(file);
    blob = buffer;
    if (n != AEC_BLOB_TOTAL_SIZE || u32(blob + AEC_BLOB_HDR_TOTAL_SIZE_AT) != n) { fprintf(stderr, "size\n"); return 4; }
    if (memcmp(blob + AEC_BLOB_HDR_MAGIC_AT, AEC_BLOB_MAGIC, AEC_BLOB_MAGIC_SIZE)) { fprintf(stderr, "magic\n"); return 4; }
    if (u32(blob + AEC_BLOB_HDR_VERSION_AT) != AEC_BLOB_VERSION) { fprintf(stderr, "version\n"); return 4; }
    if (u32(blob + AEC_BLOB_HDR_N_REGIONS_AT) != AEC_BLOB_N_REGIONS) { fprintf(stderr, "regions\n"); return 4; }
    if (crc32(blob + AEC_BLOB_HEADER_SIZE, n - AEC_BLOB_HEADER_SIZE) != u32(blob + AEC_BLOB_HDR_CRC32_AT)) {
        fprintf(stderr, "crc\n");
        return 4;
    }
    cs.w1 = REGION(CS_W1, cs_w1, &cs.w1_frac); cs.b1 = REGION(CS_B1, cs_b1, &unused);
    cs.w2 = REGION(CS_W2, cs_w2, &cs.w2_frac); cs.b2 = REGION(CS_B2, cs_b2, &unused);
    cs.anchor = i32(REGION(CS_ANCHOR, cs_anchor, &unused));
    cg.w1 = REGION(CG_W1, cg_w1, &cg.w1_frac); cg.b1 = REGION(CG_B1, cg_b1, &unused);
    cg.w2 = REGION(CG_W2, cg_w2, &cg.w2_frac); cg.b2 = REGION(CG_B2, cg_b2, &unused);
    cg.anchor = i32(REGION(CG_ANCHOR, cg_anchor, &unused));
    tanh_table = REGION(TANH_TABLE, tanh_table, &unused);
    for (k = 0; k < AEC_GOLDEN_STATES_SHAPE0; k++) {
        const int32_t *s = aec_golden_states + 3 * k;
        int32_t a = net_torsion(&cs, s), b = net_torsion(&cg, s);
        printf("%ld %ld\n", (long)a, (long)b);
        mismatches += (a != aec_golden_cs[k]) + (b != aec_golden_cg[k]);
    }
    printf("mismatches %d\n", mismatches);
    return 0;
}
"""


def compiler():
    return shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


@pytest.mark.parametrize("name", [SHIPPED, "recorded-o+10-seed0"])
def test_c_program_runs_the_blob_bit_for_bit(tmp_path, name):
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler (cc, gcc or clang) on PATH")
    policy = load_policy(name)
    qnets = quantize_policy(policy)
    rng = np.random.default_rng(1)
    states = np.concatenate([golden_states(),
                             rng.integers(-(64 << 8), 64 << 8, (200, 3), dtype=np.int32)])
    golden = {"states": states, "cs": torsion(qnets["cycloversion"], states),
              "cg": torsion(qnets["cyclovergence"], states)}
    export(name, tmp_path, golden=golden)
    (tmp_path / "selftest.c").write_text(C_PROGRAM)
    build = subprocess.run([cc, "-std=c99", "-Wall", "-Werror", "-pedantic", "-O2", "-I", str(tmp_path),
                            "-o", str(tmp_path / "selftest"), str(tmp_path / "selftest.c")],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(tmp_path / "selftest"), str(tmp_path / "firmware.bin")],
                         capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.split("\n")
    outputs = np.array([list(map(int, line.split())) for line in lines[:len(states)]])
    assert np.array_equal(outputs[:, 0], golden["cs"])
    assert np.array_equal(outputs[:, 1], golden["cg"])
    assert lines[len(states)] == "mismatches 0"
    # the C program refuses a damaged blob
    blob = bytearray((tmp_path / "firmware.bin").read_bytes())
    blob[-1] ^= 1
    (tmp_path / "bad.bin").write_bytes(bytes(blob))
    bad = subprocess.run([str(tmp_path / "selftest"), str(tmp_path / "bad.bin")], capture_output=True, text=True)
    assert bad.returncode == 4 and "crc" in bad.stderr


def test_c_header_alone_compiles(tmp_path):
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler (cc, gcc or clang) on PATH")
    (tmp_path / "h.h").write_text(c_header(sample_regions(), golden={"g": np.array([[1, -2], [3, 4]], np.int16)},
                                           guard="H_H", constants={"answer": 42}))
    (tmp_path / "m.c").write_text('#include "h.h"\n#include "h.h"\n'
                                  "int main(void) { return (int)(AEC_C_OFFSET % 16u) + aec_golden_g[0] - 1"
                                  " + (AEC_ANSWER - 42) + (int)(AEC_D_SHAPE3 - 2u); }\n")
    build = subprocess.run([cc, "-std=c99", "-Wall", "-Werror", "-pedantic", "-I", str(tmp_path),
                            "-o", str(tmp_path / "m"), str(tmp_path / "m.c")], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    assert subprocess.run([str(tmp_path / "m")]).returncode == 0
