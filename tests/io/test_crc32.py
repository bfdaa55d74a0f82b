"""The compiled CRC-32 of the MCAP reader (_kernels/crc32.c) against zlib.crc32: every length
around the folding's block sizes, every alignment, running values, both code paths (folded
with PCLMULQDQ and the byte table), and the real chunks of the MCAP recordings."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

native = pytest.importorskip("occlusion_cli._kernels._native", reason="compiled kernels not built")


@pytest.mark.parametrize("simd", [True, False])
def test_crc32_is_zlibs_at_every_length_alignment_and_running_value(simd):
    rng = np.random.default_rng(5)
    data = rng.integers(0, 256, 300 + 16, dtype=np.uint8).tobytes()
    for offset in (0, 1, 7, 15):
        for n in range(0, 300):
            piece = data[offset:offset + n]
            for value in (0, 0xFFFFFFFF, 0x1234ABCD):
                assert native.crc32(piece, value, simd) == zlib.crc32(piece, value), (offset, n, value)


def test_crc32_of_large_buffers_and_in_pieces():
    rng = np.random.default_rng(6)
    data = rng.integers(0, 256, (3 << 20) + 77, dtype=np.uint8).tobytes()
    want = zlib.crc32(data)
    assert native.crc32(data) == want
    assert native.crc32(memoryview(data)) == want  # any buffer, as the reader passes memoryviews
    assert native.crc32(bytearray(data)) == want
    # running value across pieces of odd sizes, as zlib chains them
    value = 0
    for lo, hi in ((0, 63), (63, 1000), (1000, 1 << 20), (1 << 20, len(data))):
        value = native.crc32(data[lo:hi], value)
    assert value == want
    assert native.crc32(b"\0" * 100_000) == zlib.crc32(b"\0" * 100_000)  # a degenerate input
    with pytest.raises(TypeError):
        native.crc32("text")


@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["mcap/ouster_os1_64_ros1.mcap", "mcap/ouster_os1_64_ros2_derived.mcap"])
def test_crc32_of_real_chunks_is_their_recorded_crc(shared_data, name):
    from occlusion_cli.io.mcap import records as rec
    from occlusion_cli.io.mcap.container import decompress_chunk

    raw = memoryview(shared_data(name).read_bytes())
    chunks = 0
    for _, op, body in rec.iter_records(raw[8:-8], base=8):
        if op != rec.OP_CHUNK:
            continue
        header = rec.parse_chunk(body)
        if header.uncompressed_crc == 0:
            continue
        data = decompress_chunk(header)  # raises on a mismatch, with the compiled CRC
        assert native.crc32(data) == zlib.crc32(data) == header.uncompressed_crc
        chunks += 1
    assert chunks > 0
