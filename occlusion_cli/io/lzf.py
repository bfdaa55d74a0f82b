"""LZF compression as used by PCL's ``binary_compressed`` PCD encoding.

:func:`decompress` uses occlude's compiled decoder (``occlusion_cli/_kernels/lzf.c``: block
copies, 2-3x python-lzf's byte loop on VGA frames, the GIL released) when the extension is
built, else the C ``lzf`` module (python-lzf); :func:`compress` uses python-lzf. Both fall back
to the pure-Python implementations in this module (:func:`decompress_py`, :func:`compress_py`),
which also serve the tests as an independent oracle for the C decoders and for PCD files.

LZF format (liblzf 3.x, the one PCL bundles): a sequence of tokens, each starting with a
control byte ``c``:

- ``c < 32``: a literal run; the next ``c + 1`` bytes are copied to the output.
- ``c >= 32``: a back-reference; ``length = c >> 5`` (if 7, add the next byte), then the
  offset is ``((c & 31) << 8) + next byte + 1`` bytes back from the end of the output, and
  ``length + 2`` bytes are copied from there (the copy may overlap what it writes).

Errors are reported as :class:`LZFError` (a ``ValueError``), never as a crash or an unbounded
allocation: the output size is always bounded by the caller's ``expected_size``.
"""

from __future__ import annotations

from collections.abc import Callable

try:  # the C implementation, ~100x faster than the fallback
    import lzf as _clzf
except ImportError:  # pragma: no cover - python-lzf is a declared dependency
    _clzf = None

_native_decompress: Callable[[bytes, int], bytes] | None
try:  # occlude's own decoder, built with the package
    from occlusion_cli._kernels._native import lzf_decompress as _native_decompress
except ImportError:  # pragma: no cover - an install without the compiled kernels
    _native_decompress = None

# liblzf limits: literal runs of at most 32 bytes, back-references of 3..264 bytes reaching at
# most 8192 bytes back.
_MAX_LITERAL = 32
_MAX_OFF = 1 << 13
_MAX_REF = (1 << 8) + (1 << 3)  # 264

# The largest output one input byte can produce (a 3-byte reference yields 264 bytes), used
# to reject headers claiming an uncompressed size the compressed data cannot possibly hold.
MAX_RATIO = 88


class LZFError(ValueError):
    """The compressed data is corrupt or does not decompress to the expected size."""


def have_c_lzf() -> bool:
    """Whether a C decoder (occlude's own or python-lzf) is available."""
    return _native_decompress is not None or _clzf is not None


def decompress(data: bytes, expected_size: int) -> bytes:
    """Decompress LZF ``data`` that must expand to exactly ``expected_size`` bytes.

    Raises :class:`LZFError` when the data is corrupt or expands to another size.
    """
    if expected_size < 0:
        raise LZFError(f"negative expected size {expected_size}")
    if expected_size == 0:
        if data:
            raise LZFError(f"{len(data)} bytes of compressed data for an empty output")
        return b""
    if len(data) * MAX_RATIO + _MAX_LITERAL < expected_size:
        raise LZFError(
            f"{len(data)} compressed bytes cannot expand to {expected_size} bytes (LZF expands "
            f"at most {MAX_RATIO}x)"
        )
    if _native_decompress is not None:
        try:
            return _native_decompress(data, expected_size)
        except ValueError as exc:  # its message names the fault and where it is
            raise LZFError(str(exc)) from None
    if _clzf is None:
        return decompress_py(data, expected_size)
    try:
        out = _clzf.decompress(data, expected_size)
    except ValueError as exc:  # python-lzf: "error in compressed data"
        raise LZFError(f"corrupt LZF data ({exc})") from None
    if out is None:
        raise LZFError(f"LZF data expands to more than the expected {expected_size} bytes")
    if len(out) != expected_size:
        raise LZFError(f"LZF data expands to {len(out)} bytes, expected {expected_size}")
    return out


def compress(data: bytes) -> bytes:
    """Compress ``data`` with LZF. Output may be up to ~3 % larger than the input when the
    data does not compress (the PCD writer stores it as it is: PCL does the same)."""
    if not data:
        return b""
    if _clzf is None:
        return compress_py(data)
    # Room for the worst case (incompressible data: one control byte per 32 literals).
    out = _clzf.compress(data, len(data) + len(data) // _MAX_LITERAL + 16)
    if out is None:  # pragma: no cover - cannot happen with the bound above
        raise LZFError("LZF compression overflowed its output buffer")
    return out


def decompress_py(data: bytes, expected_size: int) -> bytes:
    """Pure-Python LZF decompression (reference implementation; slow, exact).

    Raises :class:`LZFError` on any malformed token or when the output is not exactly
    ``expected_size`` bytes.
    """
    src = memoryview(data)
    n_in = len(src)
    out = bytearray()
    i = 0
    while i < n_in:
        ctrl = src[i]
        i += 1
        if ctrl < 32:
            run = ctrl + 1
            if i + run > n_in:
                raise LZFError(
                    f"literal run of {run} bytes at input byte {i - 1} runs past the end"
                )
            if len(out) + run > expected_size:
                raise LZFError(f"LZF data expands to more than the expected {expected_size} bytes")
            out += src[i : i + run]
            i += run
            continue
        length = ctrl >> 5
        if length == 7:
            if i >= n_in:
                raise LZFError("back-reference length byte missing at the end of the input")
            length += src[i]
            i += 1
        if i >= n_in:
            raise LZFError("back-reference offset byte missing at the end of the input")
        offset = ((ctrl & 0x1F) << 8) + src[i] + 1
        i += 1
        length += 2
        start = len(out) - offset
        if start < 0:
            raise LZFError(f"back-reference {offset} bytes back from output position {len(out)}")
        if len(out) + length > expected_size:
            raise LZFError(f"LZF data expands to more than the expected {expected_size} bytes")
        if offset >= length:
            out += out[start : start + length]
        else:
            # Overlapping copy: the reference repeats the last `offset` bytes.
            pattern = bytes(out[start:])
            reps = -(-length // offset)
            out += (pattern * reps)[:length]
    if len(out) != expected_size:
        raise LZFError(f"LZF data expands to {len(out)} bytes, expected {expected_size}")
    return bytes(out)


def compress_py(data: bytes) -> bytes:
    """Pure-Python LZF compression (greedy, 3-byte hash of the last position seen).

    Produces a valid LZF stream that liblzf/python-lzf and :func:`decompress_py` decode; the
    exact bytes may differ from liblzf's, which is allowed (LZF streams are not unique).
    """
    n = len(data)
    out = bytearray()
    literal = bytearray()
    table: dict[bytes, int] = {}

    def flush_literals() -> None:
        for k in range(0, len(literal), _MAX_LITERAL):
            chunk = literal[k : k + _MAX_LITERAL]
            out.append(len(chunk) - 1)
            out.extend(chunk)
        literal.clear()

    i = 0
    while i < n:
        if i + 2 < n:
            key = bytes(data[i : i + 3])
            ref = table.get(key)
            table[key] = i
            if ref is not None and i - ref <= _MAX_OFF:
                max_len = min(_MAX_REF, n - i)
                length = 3
                while length < max_len and data[ref + length] == data[i + length]:
                    length += 1
                flush_literals()
                off = i - ref - 1
                code = length - 2
                if code < 7:
                    out.append((code << 5) | (off >> 8))
                else:
                    out.append((7 << 5) | (off >> 8))
                    out.append(code - 7)
                out.append(off & 0xFF)
                # Index the positions inside the match so later data can refer to them.
                for j in range(i + 1, min(i + length, n - 2)):
                    table[bytes(data[j : j + 3])] = j
                i += length
                continue
        literal.append(data[i])
        i += 1
    flush_literals()
    return bytes(out)
