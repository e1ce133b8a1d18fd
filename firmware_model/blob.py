"""The firmware blob: named integer arrays in one binary file, and the C header that goes with it.

Layout (docs/firmware-blob.md), all little-endian:

* header, 32 bytes: magic ``AECFIRM\\0`` (8), format version u32, number of regions u32, total
  size u32 (the whole blob), CRC32 u32 of the payload (bytes 32 .. total size: the region
  table and the regions, padding included), 8 reserved bytes (zero);
* region table, 48 bytes an entry: name (16 bytes, NUL-padded ASCII, a C identifier), dtype
  code u8, ndim u8, fraction bits i8, reserved u8, shape u32 x 4 (unused dims 0), byte offset
  u32 (from the blob's start), byte size u32, 4 reserved bytes (zero);
* the regions' bytes, each at an offset that is a multiple of 16, zero padding between them and
  to the end (the total size is a multiple of 16).

``write_blob`` / ``read_blob`` are exact inverses; ``read_blob`` validates everything and
raises ``BlobError`` naming the problem. ``c_header`` writes the layout as C99 ``#define``s
(no struct: no padding or packing questions) and optional golden vectors for a self-test.
"""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"AECFIRM\0"
VERSION = 1
ALIGN = 16
MAX_NAME = 16
MAX_DIMS = 4
HEADER = struct.Struct("<8sIIII8s")                  # magic, version, n, total, crc, reserved
ENTRY = struct.Struct("<16sBBbB4III4s")             # name, dtype, ndim, frac, res, shape, off, size, res
HEADER_SIZE = HEADER.size
ENTRY_SIZE = ENTRY.size
assert HEADER_SIZE == 32 and ENTRY_SIZE == 48

# byte offsets of the fields, for the C header and the docs
HEADER_FIELDS = {"MAGIC": 0, "VERSION": 8, "N_REGIONS": 12, "TOTAL_SIZE": 16, "CRC32": 20,
                 "RESERVED": 24}
ENTRY_FIELDS = {"NAME": 0, "DTYPE": 16, "NDIM": 17, "FRAC_BITS": 18, "RESERVED0": 19,
                "SHAPE": 20, "OFFSET": 36, "SIZE": 40, "RESERVED1": 44}

# dtype code -> (numpy dtype, C type)
DTYPES = {1: (np.dtype("<i1"), "int8_t"), 2: (np.dtype("<u1"), "uint8_t"),
          3: (np.dtype("<i2"), "int16_t"), 4: (np.dtype("<u2"), "uint16_t"),
          5: (np.dtype("<i4"), "int32_t"), 6: (np.dtype("<u4"), "uint32_t"),
          7: (np.dtype("<i8"), "int64_t"), 8: (np.dtype("<u8"), "uint64_t")}
DTYPE_CODES = {dtype: code for code, (dtype, _) in DTYPES.items()}
NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class BlobError(ValueError):
    """A blob (or a region meant for one) that is not valid: the message names the problem."""


@dataclass(frozen=True, eq=False)
class Region:
    """A named integer array of the blob: values are ``array / 2^frac_bits``; ``doc`` says what
    it is (a comment in the C header, not stored in the blob)."""
    name: str
    array: np.ndarray
    frac_bits: int = 0
    doc: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not NAME_RE.match(self.name) \
                or len(self.name.encode("ascii")) > MAX_NAME:
            raise BlobError(f"region name {self.name!r}: want a C identifier of at most "
                            f"{MAX_NAME} ASCII bytes")
        if not isinstance(self.array, np.ndarray) or self.array.dtype.kind not in "iu":
            raise BlobError(f"region {self.name}: array must be a numpy integer array, got "
                            f"{getattr(self.array, 'dtype', type(self.array).__name__)}")
        if self.array.ndim > MAX_DIMS:
            raise BlobError(f"region {self.name}: {self.array.ndim} dims, at most {MAX_DIMS}")
        if not -128 <= int(self.frac_bits) <= 127:
            raise BlobError(f"region {self.name}: frac_bits {self.frac_bits} not in int8")

    @property
    def code(self) -> int:
        return DTYPE_CODES[self.array.dtype.newbyteorder("<")]

    @property
    def c_type(self) -> str:
        return DTYPES[self.code][1]


def _aligned(n: int) -> int:
    return -(-n // ALIGN) * ALIGN


def layout(regions) -> tuple[list[int], int]:
    """Byte offsets of the regions and the blob's total size."""
    offset = _aligned(HEADER_SIZE + ENTRY_SIZE * len(regions))
    offsets = []
    for region in regions:
        offsets.append(offset)
        offset = _aligned(offset + region.array.nbytes)
    return offsets, offset


def _check_names(regions) -> None:
    names = [r.name for r in regions]
    if len(set(names)) != len(names):
        raise BlobError(f"duplicate region names: {sorted({n for n in names if names.count(n) > 1})}")


def write_blob(regions) -> bytes:
    """The blob of these regions, in their order."""
    regions = list(regions)
    _check_names(regions)
    offsets, total = layout(regions)
    out = bytearray(total)
    for k, (region, offset) in enumerate(zip(regions, offsets)):
        shape = list(region.array.shape) + [0] * (MAX_DIMS - region.array.ndim)
        out[HEADER_SIZE + k * ENTRY_SIZE:HEADER_SIZE + (k + 1) * ENTRY_SIZE] = ENTRY.pack(
            region.name.encode("ascii"), region.code, region.array.ndim, int(region.frac_bits), 0,
            *shape, offset, region.array.nbytes, b"\0" * 4)
        data = np.ascontiguousarray(region.array, dtype=region.array.dtype.newbyteorder("<"))
        out[offset:offset + data.nbytes] = data.tobytes()
    crc = zlib.crc32(bytes(out[HEADER_SIZE:]))
    out[:HEADER_SIZE] = HEADER.pack(MAGIC, VERSION, len(regions), total, crc, b"\0" * 8)
    return bytes(out)


def _entry(data: bytes, k: int, table_end: int, total: int) -> tuple[Region, int, int]:
    """Region k of the table, validated against the blob's bounds, with its offset and size."""
    (name, code, ndim, frac, res0, *rest) = ENTRY.unpack_from(data, HEADER_SIZE + k * ENTRY_SIZE)
    shape, offset, size, res1 = rest[:MAX_DIMS], rest[MAX_DIMS], rest[MAX_DIMS + 1], rest[MAX_DIMS + 2]
    try:
        name = name.rstrip(b"\0").decode("ascii")
    except UnicodeDecodeError:
        raise BlobError(f"region {k}: name is not ASCII") from None
    if not NAME_RE.match(name):
        raise BlobError(f"region {k}: bad name {name!r}")
    if code not in DTYPES:
        raise BlobError(f"region {name}: unknown dtype code {code}")
    if ndim > MAX_DIMS:
        raise BlobError(f"region {name}: ndim {ndim} > {MAX_DIMS}")
    if any(shape[ndim:]):
        raise BlobError(f"region {name}: unused shape dims not zero: {shape}")
    if res0 or any(res1):
        raise BlobError(f"region {name}: reserved bytes not zero")
    dtype = DTYPES[code][0]
    shape = tuple(shape[:ndim])
    if size != int(np.prod(shape, dtype=np.int64)) * dtype.itemsize:
        raise BlobError(f"region {name}: byte size {size} does not match shape {shape} of {dtype}")
    if offset % ALIGN:
        raise BlobError(f"region {name}: offset {offset} not aligned to {ALIGN}")
    if offset < table_end or offset + size > total:
        raise BlobError(f"region {name}: bytes {offset}..{offset + size} out of range "
                        f"({table_end}..{total})")
    array = np.frombuffer(data, dtype, count=size // dtype.itemsize, offset=offset).reshape(shape)
    return Region(name, array.astype(dtype.newbyteorder("=")), int(frac)), offset, size


def read_blob(data: bytes) -> dict[str, Region]:
    """The regions of a blob, by name, in table order; ``BlobError`` for anything invalid:
    wrong magic, unknown version, truncated or too long, CRC mismatch, a bad table entry
    (unknown dtype code, size not matching the shape, misaligned, out of range, overlapping)."""
    data = bytes(data)
    if len(data) < HEADER_SIZE:
        raise BlobError(f"truncated: {len(data)} bytes, the header alone is {HEADER_SIZE}")
    magic, version, n, total, crc, reserved = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BlobError(f"wrong magic {magic!r}, want {MAGIC!r}")
    if version != VERSION:
        raise BlobError(f"unknown format version {version}, this reader knows {VERSION}")
    if len(data) < total:
        raise BlobError(f"truncated: {len(data)} bytes, the header says {total}")
    if len(data) > total:
        raise BlobError(f"too long: {len(data)} bytes, the header says {total}")
    if any(reserved):
        raise BlobError("header reserved bytes not zero")
    table_end = HEADER_SIZE + n * ENTRY_SIZE
    if table_end > total:
        raise BlobError(f"region table ({n} entries) runs past the end ({total} bytes)")
    if zlib.crc32(data[HEADER_SIZE:]) != crc:
        raise BlobError(f"CRC32 mismatch: payload {zlib.crc32(data[HEADER_SIZE:]):#010x}, "
                        f"header {crc:#010x}")
    entries = [_entry(data, k, table_end, total) for k in range(n)]
    spans = sorted((offset, offset + size, region.name) for region, offset, size in entries)
    for (a0, a1, a), (b0, b1, b) in zip(spans, spans[1:]):
        if b0 < a1:
            raise BlobError(f"regions {a} ({a0}..{a1}) and {b} ({b0}..{b1}) overlap")
    regions = [region for region, _, _ in entries]
    _check_names(regions)
    return {region.name: region for region in regions}


# --- the C header ------------------------------------------------------------------------------

def _c_literal(value: int, c_type: str) -> str:
    """A C integer literal of a value of this type (INT32_MIN and friends written so that
    the literal's type is right)."""
    bits = int(re.sub(r"\D", "", c_type))
    if c_type.startswith("u"):
        return f"{value}u" if bits < 64 else f"{value}ull"
    if value == -(1 << (bits - 1)):
        return f"(-{-(value + 1)}{'ll' if bits == 64 else ''} - 1)"
    return f"{value}{'ll' if bits == 64 else ''}"


def _c_array(name: str, array: np.ndarray, c_type: str, per_line: int = 12) -> str:
    flat = [_c_literal(int(v), c_type) for v in np.asarray(array).ravel()]
    lines = [", ".join(flat[k:k + per_line]) for k in range(0, len(flat), per_line)] or ["0"]
    body = ",\n    ".join(lines)
    return f"static const {c_type} {name}[{max(len(flat), 1)}] = {{\n    {body}\n}};"


def c_header(regions, golden: dict | None = None, guard: str = "AEC_FIRMWARE_H",
             constants: dict | None = None) -> str:
    """A C99 header for the blob of these regions (as ``write_blob`` lays them out).

    It defines the format (magic, version, header and entry sizes, the field offsets), the
    blob's total size and region count, and per region ``AEC_<NAME>_OFFSET``, ``_SIZE``,
    ``_TYPE`` (a C type), ``_NDIM``, ``_SHAPE0..``, ``_LEN`` (elements) and ``_FRAC_BITS``.
    ``constants`` (name -> int) become ``AEC_<NAME>`` defines (the formats firmware needs that
    are not a region's, e.g. the tanh table's range). ``golden`` (name -> integer array) become
    ``static const`` arrays ``aec_golden_<name>`` with ``AEC_GOLDEN_<NAME>_LEN`` (and shape), so
    that firmware can check itself against the host model."""
    regions = list(regions)
    _check_names(regions)
    offsets, total = layout(regions)
    if not NAME_RE.match(guard):
        raise BlobError(f"guard {guard!r} is not a C identifier")
    out = ["/* Generated by firmware_model/blob.py: the layout of the firmware blob",
           " * (docs/firmware-blob.md). Little-endian; values are integer / 2^FRAC_BITS. */",
           f"#ifndef {guard}", f"#define {guard}", "", "#include <stdint.h>", "",
           f'#define AEC_BLOB_MAGIC "{MAGIC.rstrip(bytes(1)).decode()}"  /* 8 bytes with its NUL */',
           f"#define AEC_BLOB_MAGIC_SIZE {len(MAGIC)}u",
           f"#define AEC_BLOB_VERSION {VERSION}u",
           f"#define AEC_BLOB_ALIGN {ALIGN}u",
           f"#define AEC_BLOB_HEADER_SIZE {HEADER_SIZE}u",
           f"#define AEC_BLOB_ENTRY_SIZE {ENTRY_SIZE}u"]
    out += [f"#define AEC_BLOB_HDR_{k}_AT {v}u" for k, v in HEADER_FIELDS.items()]
    out += [f"#define AEC_BLOB_ENTRY_{k}_AT {v}u" for k, v in ENTRY_FIELDS.items()]
    out += [f"#define AEC_BLOB_DTYPE_{c[:-2].upper()} {code}u" for code, (_, c) in DTYPES.items()]
    out += ["", "/* this blob */", f"#define AEC_BLOB_TOTAL_SIZE {total}u",
            f"#define AEC_BLOB_N_REGIONS {len(regions)}u"]
    for name, value in (constants or {}).items():
        if not NAME_RE.match(name):
            raise BlobError(f"constant name {name!r} is not a C identifier")
        out.append(f"#define AEC_{name.upper()} {int(value)}")
    for k, (region, offset) in enumerate(zip(regions, offsets)):
        p = f"AEC_{region.name.upper()}"
        doc = " ".join((region.doc or "region").replace("*/", "* /").split())
        out += ["", f"/* {region.name}: {doc} */",
                f"#define {p}_INDEX {k}u", f"#define {p}_OFFSET {offset}u",
                f"#define {p}_SIZE {region.array.nbytes}u", f"#define {p}_TYPE {region.c_type}",
                f"#define {p}_DTYPE {region.code}u", f"#define {p}_NDIM {region.array.ndim}u"]
        out += [f"#define {p}_SHAPE{d} {n}u" for d, n in enumerate(region.array.shape)]
        out += [f"#define {p}_LEN {region.array.size}u", f"#define {p}_FRAC_BITS {int(region.frac_bits)}"]
    if golden:
        out += ["", "/* golden vectors: inputs and the host model's integer outputs */"]
        for name, array in golden.items():
            array = np.asarray(array)
            if not NAME_RE.match(name) or array.dtype.kind not in "iu":
                raise BlobError(f"golden {name!r}: want a C identifier and an integer array")
            c_type = DTYPES[DTYPE_CODES[array.dtype.newbyteorder("<")]][1]
            p = f"AEC_GOLDEN_{name.upper()}"
            out += [f"#define {p}_LEN {array.size}u", f"#define {p}_NDIM {array.ndim}u"]
            out += [f"#define {p}_SHAPE{d} {n}u" for d, n in enumerate(array.shape)]
            out.append(_c_array(f"aec_golden_{name}", array, c_type))
    out += ["", f"#endif /* {guard} */", ""]
    _check_defines(out)
    return "\n".join(out)


def _check_defines(lines) -> None:
    """A name defined twice (a constant named like a region's define) would not compile."""
    names = [line.split()[1] for line in lines if line.startswith("#define ")]
    clashes = sorted({n for n in names if names.count(n) > 1})
    if clashes:
        raise BlobError(f"C header: defined twice: {', '.join(clashes)}")
