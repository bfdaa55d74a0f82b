"""LZF: the pure-Python reference against the C decoders (occlude's own, python-lzf), hand-made
streams, and corrupt input."""

from __future__ import annotations

import lzf as clzf
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occlusion_cli.io import lzf

native = pytest.importorskip("occlusion_cli._kernels._native")


def _cpu_has(flag: str) -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return any(flag in line.split() for line in f if line.startswith("flags"))
    except OSError:
        return False


@pytest.fixture(params=[0, -1], ids=["plain", "ssse3"])
def lzf_level(request):
    """Each of the decoder's fast loops in turn (the same bytes, and the same errors, from each):
    the SSSE3 one is skipped where the CPU lacks it (the decoder would take the plain one)."""
    from occlusion_cli import _kernels

    if request.param and not _cpu_has("ssse3"):
        pytest.skip("the CPU lacks the instructions of this loop")
    was = _kernels.set_lzf_level(request.param)
    yield request.param
    _kernels.set_lzf_level(was)

# Byte strings with repetitions (so that back-references occur) and without.
_data = st.one_of(
    st.binary(max_size=3000),
    st.lists(
        st.sampled_from([b"a", b"ab", b"xyz\x00", b"\xff" * 7, bytes(range(40))]), max_size=300
    ).map(b"".join),
)


def test_hand_made_stream_decodes_to_the_hand_computed_bytes():
    # literal "ab" (ctrl 1), then a back-reference of 4 bytes 2 back (ctrl (4-2)<<5, offset 1):
    # the overlapping copy repeats "ab" twice.
    stream = bytes([1]) + b"ab" + bytes([2 << 5, 1])
    assert lzf.decompress_py(stream, 6) == b"ababab"
    assert lzf.decompress(stream, 6) == b"ababab"
    # A long reference: length byte follows a ctrl with length field 7 (7 + 10 + 2 = 19 bytes).
    long_ref = bytes([0]) + b"z" + bytes([(7 << 5), 10, 0])
    assert lzf.decompress_py(long_ref, 20) == b"z" * 20


@settings(max_examples=60, deadline=None)
@given(_data)
def test_reference_decoder_reads_what_the_c_library_writes(data):
    packed = clzf.compress(data, len(data) + len(data) // 32 + 16) if data else b""
    assert lzf.decompress_py(packed, len(data)) == data


@settings(max_examples=60, deadline=None)
@given(_data)
def test_c_library_reads_what_the_reference_encoder_writes(data):
    packed = lzf.compress_py(data)
    if data:
        assert clzf.decompress(packed, len(data)) == data
    assert lzf.decompress_py(packed, len(data)) == data
    assert lzf.decompress(lzf.compress(data), len(data)) == data


def test_reference_encoder_compresses_repetitive_data():
    data = np.zeros(10_000, dtype=np.float32).tobytes()
    assert len(lzf.compress_py(data)) < len(data) // 20


def test_both_decoders_agree_on_a_real_pcd_block(shared_data):
    raw = shared_data("pcl/milk_color.pcd").read_bytes()
    start = raw.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    compressed, uncompressed = np.frombuffer(raw, "<u4", count=2, offset=start)
    block = raw[start + 8 : start + 8 + int(compressed)]
    assert lzf.decompress_py(block, int(uncompressed)) == clzf.decompress(block, int(uncompressed))


@pytest.mark.parametrize(
    "stream, size, problem",
    [
        (bytes([5]) + b"ab", 6, "runs past the end"),  # literal of 6 with 2 bytes left
        (bytes([0]) + b"a" + bytes([2 << 5, 5]), 5, "back-reference"),  # 6 back from position 1
        (bytes([0]) + b"a" + bytes([7 << 5]), 10, "length byte missing"),
        (bytes([0]) + b"a" + bytes([1 << 5]), 10, "offset byte missing"),
        (bytes([2]) + b"abc", 2, "more than the expected"),
        (bytes([2]) + b"abc", 5, "expands to 3 bytes"),
    ],
)
def test_corrupt_streams_raise_lzf_error_in_the_reference(stream, size, problem):
    with pytest.raises(lzf.LZFError, match=problem):
        lzf.decompress_py(stream, size)


@pytest.mark.parametrize(
    "stream, size",
    [
        (bytes([5]) + b"ab", 6),
        (bytes([0]) + b"a" + bytes([2 << 5, 5]), 5),
        (bytes([2]) + b"abc", 2),
        (bytes([2]) + b"abc", 5),
        (b"", 4),
    ],
)
def test_corrupt_streams_raise_lzf_error_in_the_wrapper(stream, size):
    with pytest.raises(lzf.LZFError):
        lzf.decompress(stream, size)


def test_impossible_expansion_is_refused_before_decompressing():
    # 10 bytes can never expand to a gigabyte: refused without allocating the output.
    with pytest.raises(lzf.LZFError, match="cannot expand"):
        lzf.decompress(b"\x00" * 10, 1 << 30)


def test_pcd_reads_and_writes_with_the_pure_python_fallback(shared_data, tmp_path, monkeypatch):
    from occlusion_cli.io.pcd import read_pcd, write_pcd

    path = shared_data("pcl/milk_color.pcd")
    fast = read_pcd(path)
    monkeypatch.setattr(lzf, "_clzf", None)
    monkeypatch.setattr(lzf, "_native_decompress", None)
    assert not lzf.have_c_lzf()
    slow = read_pcd(path)
    assert slow.points.tobytes() == fast.points.tobytes()
    assert np.array_equal(slow.colors, fast.colors)
    out = tmp_path / "py.pcd"
    write_pcd(out, fast.select(np.arange(500)))  # written by compress_py
    monkeypatch.undo()
    back = read_pcd(out)  # decoded by the C library
    assert back.points.tobytes() == fast.points[:500].tobytes()


# Long outputs, so that occlude's decoder runs its block-copy loop (it finishes the last ~300
# output bytes and ~34 input bytes checked byte by byte): repeated patterns of every period
# from 1 to 40 bytes (back-references that overlap what they write), runs of one float, and
# noise (literals).
_long_data = st.lists(
    st.one_of(
        st.tuples(st.binary(min_size=1, max_size=40), st.integers(1, 300)).map(lambda t: t[0] * t[1]),
        st.binary(min_size=1, max_size=200),
        st.sampled_from([np.float32(np.nan).tobytes() * 500, bytes(1000), b"\x80\x3f" * 300]),
    ),
    min_size=1,
    max_size=30,
).map(b"".join)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_long_data)
def test_compiled_decoder_matches_the_reference_on_long_streams(lzf_level, data):
    packed = clzf.compress(data, len(data) + len(data) // 32 + 16)
    assert native.lzf_decompress(packed, len(data)) == data
    assert lzf.decompress(packed, len(data)) == data
    # and on what the reference encoder writes (other tokens for the same bytes)
    assert native.lzf_decompress(lzf.compress_py(data), len(data)) == data


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_long_data, st.lists(st.tuples(st.integers(0, 1 << 30), st.integers(0, 255)), min_size=1, max_size=4),
       st.integers(-40, 40))
def test_compiled_decoder_agrees_with_the_reference_on_corrupt_streams(lzf_level, data, flips, size_change):
    # A damaged stream (bytes changed, the announced size wrong) is refused by both decoders,
    # or decodes to the same bytes in both: never a crash, never bytes the reference would not give.
    packed = bytearray(clzf.compress(data, len(data) + len(data) // 32 + 16))
    for position, value in flips:
        packed[position % len(packed)] = value
    size = max(0, len(data) + size_change)
    try:
        expected = lzf.decompress_py(bytes(packed), size)
    except lzf.LZFError:
        with pytest.raises(ValueError):
            native.lzf_decompress(bytes(packed), size)
    else:
        assert native.lzf_decompress(bytes(packed), size) == expected


@pytest.mark.parametrize("name", ["pcl/milk_color.pcd", "mosd/learn33.pcd"])
def test_compiled_decoder_reads_real_pcd_blocks_as_python_lzf_does(shared_data, name, lzf_level):
    raw = shared_data(name).read_bytes()
    marker = b"DATA binary_compressed\n"
    start = raw.index(marker) + len(marker)
    compressed, uncompressed = (int(v) for v in np.frombuffer(raw, "<u4", count=2, offset=start))
    block = raw[start + 8 : start + 8 + compressed]
    decoded = native.lzf_decompress(block, uncompressed)
    assert decoded == clzf.decompress(block, uncompressed)
    # cut short anywhere, the stream is refused (a truncated file), naming what is wrong
    for cut in (1, 2, 33, 35, 300, len(block) // 2):
        with pytest.raises(ValueError, match="past the end|missing|expands to"):
            native.lzf_decompress(block[:-cut], uncompressed)


def test_compiled_decoder_names_a_reference_before_the_output(lzf_level):
    # a long valid prefix (the block loop runs), then a reference 8,000 bytes back from 600
    good = clzf.compress(bytes(range(200)) * 3, 700)
    bad = good + bytes([(1 << 5) | 0x1F, 0x3F]) + bytes([0]) * 40
    with pytest.raises(ValueError, match="before the start of the output"):
        native.lzf_decompress(bad, 4000)
