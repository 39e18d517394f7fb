"""gbuftools.io on real EXR, PNG and TIFF files: exact reads, names, normalisation, atomic writes, bad files.

Nothing here mocks a reader: every file is written to disk by OpenEXR, by
OpenImageIO or by a small independent PNG encoder below, and read back through
``gbuftools.io``, the way a capture reaches the decoder.
"""

from __future__ import annotations

import io
import os
import shutil
import struct
import sys
import tempfile
import threading
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gbuftools.errors import CaptureError, ChannelMissingError, OutputError
from gbuftools.io import (
    atomic_path,
    read_label_image,
    read_raw,
    read_target,
    write_bytes_atomic,
    write_exr,
    write_image,
)
from gbuftools.io.exr import _threads_for, header_compression, io_threads
from gbuftools.profiles.ops import OPS

ROOT = Path(__file__).resolve().parents[2]
FRAME = ROOT / "sample_dumps" / "unreal-gbuffer" / "frame0000"


def png_bytes(pixels: np.ndarray) -> bytes:
    """Encode (H, W) grey or (H, W, C) uint8/uint16 pixels as PNG, without any imaging library.

    An encoder independent of OpenImageIO stores exactly the bytes given: OIIO's
    own writer un-premultiplies colour by alpha unless told otherwise, which
    would hide what the reader does with alpha.
    """
    arr = pixels[..., None] if pixels.ndim == 2 else pixels
    h, w, c = arr.shape
    colour_type = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    depth = 16 if arr.dtype == np.uint16 else 8
    raw = arr.astype(">u2" if depth == 16 else np.uint8).tobytes()
    stride = w * c * depth // 8
    scanlines = b"".join(b"\x00" + raw[y * stride:(y + 1) * stride] for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour_type, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(scanlines)) + chunk(b"IEND", b""))


def exr_window_file(path: Path, data_window: tuple[tuple[int, int], tuple[int, int]],
                    display_window: tuple[tuple[int, int], tuple[int, int]]) -> None:
    (x0, y0), (x1, y1) = data_window
    header = {
        "compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
        "dataWindow": (np.array([x0, y0], np.int32), np.array([x1, y1], np.int32)),
        "displayWindow": (np.array(display_window[0], np.int32), np.array(display_window[1], np.int32)),
    }
    pixels = {"R": np.ones((y1 - y0 + 1, x1 - x0 + 1), np.float32)}
    OpenEXR.File(header, pixels).write(str(path))


def unorm_reference(codes: np.ndarray, bits: int) -> np.ndarray:
    # Computed in float64 and rounded once, independently of the reader's float32 division.
    return (codes.astype(np.float64) / (2**bits - 1)).astype(np.float32)


# --------------------------------------------------------------------------- EXR


def test_exr_half_float_and_uint_channels_read_back_bit_exactly(tmp_path: Path) -> None:
    half = np.array([[0.0, -0.0, 6e-8, 65504.0], [0.1, 1.0 / 3.0, -2.5, np.inf]], np.float16)
    single = np.array([[1e-30, np.pi, -1e38, 1.4e-45], [0.1, 1.0 / 3.0, 7.0, -np.inf]], np.float32)
    uint = np.array([[0, 1, 2**31, 2**32 - 1], [123456789, 255, 256, 65536]], np.uint32)
    path = tmp_path / "mixed.exr"
    # Written by the OpenEXR binding directly, with a codec gbuftools never writes, so the
    # test does not only check that gbuftools agrees with itself.
    OpenEXR.File({"compression": OpenEXR.PIZ_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"H": half, "F": single, "U": uint}).write(str(path))

    data, facts = read_raw(path)
    assert {k: v.dtype for k, v in data.items()} == {"H": np.float16, "F": np.float32, "U": np.uint32}
    # Compare bit patterns: -0.0, subnormals and infinities must survive unchanged.
    assert np.array_equal(data["H"].view(np.uint16), half.view(np.uint16))
    assert np.array_equal(data["F"].view(np.uint32), single.view(np.uint32))
    assert np.array_equal(data["U"], uint)
    assert facts["compression"] == "PIZ_COMPRESSION" and facts["lossy"] == "False"

    raw = read_target(path, ("H", "F", "U"), name="T")
    # Half widens to float32 exactly; UINT stays integer (never normalised like an 8-bit PNG).
    assert raw.channels["H"].dtype == np.float32
    assert np.array_equal(raw.channels["H"], half.astype(np.float32))
    assert raw.channels["U"].dtype == np.uint32 and np.array_equal(raw.channels["U"], uint)
    assert raw.stored_types == {"H": "float16", "F": "float32", "U": "uint32"}
    assert raw.size == (2, 4) and not raw.lossy


def test_write_exr_round_trips_through_the_reader(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    channels = {"roughness": rng.random((5, 7), dtype=np.float32),
                "base_color.R": rng.random((5, 7)).astype(np.float16),
                "valid": rng.integers(0, 2, (5, 7)).astype(np.uint32),
                "stencil": rng.integers(0, 256, (5, 7)).astype(np.uint8)}
    write_exr(tmp_path / "out.exr", channels)
    data, _ = read_raw(tmp_path / "out.exr")
    assert set(data) == set(channels)
    for name, arr in channels.items():
        expect = arr.astype(np.uint32) if arr.dtype == np.uint8 else arr
        assert data[name].dtype == expect.dtype and np.array_equal(data[name], expect), name


def test_layer_prefixed_and_lower_case_channel_names_resolve(tmp_path: Path) -> None:
    # Distinct constants per channel, so a mix-up between R and G cannot pass.
    values = {"R": 0.125, "G": 0.25, "B": 0.5, "A": 1.0}
    layered = tmp_path / "layered.exr"
    write_exr(layered, {f"GBufferA.{c}": np.full((2, 3), v, np.float16) for c, v in values.items()})
    lower = tmp_path / "lower.exr"
    write_exr(lower, {c.lower(): np.full((2, 3), v, np.float16) for c, v in values.items()})
    for path in (layered, lower):
        raw = read_target(path, ("R", "G", "B", "A"), name="GBufferA")
        for c, v in values.items():
            assert np.all(raw.channels[c] == np.float32(v)), (path.name, c)


def test_a_channel_name_present_in_two_layers_is_an_error_not_a_guess(tmp_path: Path) -> None:
    path = tmp_path / "two_layers.exr"
    write_exr(path, {"diffuse.R": np.zeros((2, 2), np.float16), "specular.R": np.ones((2, 2), np.float16)})
    with pytest.raises(ChannelMissingError) as err:
        read_target(path, ("R",))
    assert str(path) in str(err.value)
    assert "diffuse.R" in str(err.value) and "specular.R" in str(err.value)


def test_single_channel_file_serves_a_one_channel_target(tmp_path: Path) -> None:
    grey = tmp_path / "stencil.png"
    write_image(grey, np.array([[0, 3], [4, 255]], np.uint8))
    assert list(read_raw(grey)[0]) == ["Y"]  # OpenImageIO names a grey PNG's channel Y
    raw = read_target(grey, ("R",), name="CustomStencil")
    assert np.array_equal(raw.channels["R"], unorm_reference(np.array([[0, 3], [4, 255]]), 8))
    assert raw.file_channels == ("Y",)

    depth = tmp_path / "depth.exr"
    write_exr(depth, {"Z": np.array([[0.5, 0.25]], np.float32)})
    assert np.array_equal(read_target(depth, ("R",)).channels["R"], np.array([[0.5, 0.25]], np.float32))

    # The fallback is for exactly one wanted and one present channel, never a guess among several.
    with pytest.raises(ChannelMissingError, match="no channel 'R'; the file has: Y"):
        read_target(grey, ("R", "G"))


# ------------------------------------------------------------ integer images


@pytest.mark.parametrize(("ext", "dtype", "bits"), [
    ("png", np.uint8, 8), ("tif", np.uint8, 8), ("png", np.uint16, 16), ("tif", np.uint16, 16)])
def test_integer_images_normalise_to_unorm_values(tmp_path: Path, ext: str, dtype: type, bits: int) -> None:
    top = 2**bits - 1
    codes = np.array([0, 1, 2, top // 2, top // 2 + 1, top - 1, top]) if bits == 16 else np.arange(256)
    pixels = np.stack([codes, codes[::-1], codes, codes[::-1]], axis=-1)[None].astype(dtype)
    path = tmp_path / f"img.{ext}"
    write_image(path, pixels)
    raw = read_target(path, ("R", "G", "B", "A"))
    assert raw.stored_types["R"] == np.dtype(dtype).name
    assert np.array_equal(raw.channels["R"][0], unorm_reference(codes, bits))
    assert np.array_equal(raw.channels["G"][0], unorm_reference(codes[::-1], bits))


@pytest.mark.parametrize("bits", [8, 10])
def test_every_storage_of_a_unorm_texel_decodes_to_the_same_value(tmp_path: Path, bits: int) -> None:
    """8/16-bit PNG and TIFF, float and half EXR of one UNORM code agree after ``quantize``."""
    top = 2**bits - 1
    codes = np.arange(top + 1)
    exact = codes.astype(np.float64) / top
    row = lambda a: np.ascontiguousarray(a.reshape(1, -1))  # noqa: E731
    files = {
        "exr_float": (tmp_path / "t_float.exr", {"R": row(exact.astype(np.float32))}),
        "exr_half": (tmp_path / "t_half.exr", {"R": row(exact.astype(np.float16))}),
        "png16": (tmp_path / "t16.png", row(np.floor(exact * 65535 + 0.5).astype(np.uint16))),
        "tif16": (tmp_path / "t16.tif", row(np.floor(exact * 65535 + 0.5).astype(np.uint16))),
    }
    if bits == 8:
        files["png8"] = (tmp_path / "t8.png", row(codes.astype(np.uint8)))
        files["tif8"] = (tmp_path / "t8.tif", row(codes.astype(np.uint8)))
    quantize, to_uint = OPS["quantize"], OPS["unorm_to_uint"]
    expected = unorm_reference(codes, bits)
    for label, (path, content) in files.items():
        if isinstance(content, dict):
            write_exr(path, content)
        else:
            write_image(path, content)
        stored = read_target(path, ("R",)).channels["R"][0]
        assert np.array_equal(quantize.decode(stored, {"bits": bits}), expected), label
        assert np.array_equal(to_uint.decode(stored, {"bits": bits}), codes.astype(np.uint32)), label


def test_rgba_png_with_zero_alpha_keeps_its_rgb(tmp_path: Path) -> None:
    # G-buffer alpha is data (GBufferB.a holds the shading model, 0 = unlit): a premultiplying
    # reader would zero the colour of every pixel whose alpha byte is 0 and scale the rest.
    pixels = np.array([[[200, 100, 50, 0], [200, 100, 50, 128], [7, 8, 9, 255]]], np.uint8)
    path = tmp_path / "GBufferB.png"
    path.write_bytes(png_bytes(pixels))
    raw = read_target(path, ("R", "G", "B", "A"))
    for i, c in enumerate("RGBA"):
        assert np.array_equal(raw.channels[c], unorm_reference(pixels[..., i], 8)), c


def test_sample_capture_png_targets_read_as_8bit_unorm() -> None:
    stored, _ = read_raw(FRAME / "GBufferB.png")
    raw = read_target(FRAME / "GBufferB.png", ("R", "G", "B", "A"), name="GBufferB")
    assert raw.stored_types == {c: "uint8" for c in "RGBA"}
    assert raw.size == (180, 320)
    for c, arr in raw.channels.items():
        assert np.array_equal(arr, unorm_reference(stored[c], 8)), c


# ------------------------------------------------------------- label images


def test_read_label_image_returns_raw_ids(tmp_path: Path) -> None:
    ids = np.array([[0, 1, 2], [300, 65535, 7]], np.uint16)
    path = tmp_path / "labels.png"
    path.write_bytes(png_bytes(ids))
    out = read_label_image(path)
    assert out.dtype == np.uint32 and np.array_equal(out, ids)  # never normalised to [0, 1]


def test_read_label_image_refuses_multi_channel_images(tmp_path: Path) -> None:
    path = tmp_path / "labels_rgb.png"
    path.write_bytes(png_bytes(np.zeros((2, 2, 3), np.uint8)))
    with pytest.raises(CaptureError) as err:
        read_label_image(path)
    msg = str(err.value)
    assert str(path) in msg and "one channel" in msg and "found 3 (R, G, B)" in msg


@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_read_label_image_refuses_float_images(tmp_path: Path, dtype: type) -> None:
    path = tmp_path / "labels.exr"
    write_exr(path, {"Y": np.ones((2, 2), dtype)})
    with pytest.raises(CaptureError) as err:
        read_label_image(path)
    msg = str(err.value)
    assert str(path) in msg and "integers" in msg and np.dtype(dtype).name in msg


# ------------------------------------------------------------- atomic writes


def _only(folder: Path) -> list[str]:
    # Temporary files start with a dot; list everything so a leftover one shows.
    return sorted(p.name for p in folder.iterdir())


def test_writers_replace_atomically_and_leave_no_temporary_file(tmp_path: Path) -> None:
    exr, png, js = tmp_path / "a.exr", tmp_path / "b.png", tmp_path / "c.json"
    for value in (1.0, 2.0):  # the second round replaces existing files
        write_exr(exr, {"R": np.full((2, 2), value, np.float32)})
        write_image(png, np.full((2, 2), int(value), np.uint8))
        write_bytes_atomic(js, f"{value}".encode())
    assert _only(tmp_path) == ["a.exr", "b.png", "c.json"]
    assert np.all(read_raw(exr)[0]["R"] == 2.0)
    assert np.all(read_raw(png)[0]["Y"] == 2)
    assert js.read_bytes() == b"2.0"


def test_atomic_path_keeps_the_extension_and_stays_in_the_folder(tmp_path: Path) -> None:
    target = tmp_path / "frame.png"
    with atomic_path(target) as tmp:
        # Image writers pick the format from the extension, and rename is atomic only
        # within one file system, hence the same folder.
        assert tmp.suffix == ".png" and tmp.parent == tmp_path and tmp != target
        tmp.write_bytes(b"x")
        assert not target.exists()  # nothing is visible under the final name before success
    assert target.read_bytes() == b"x"


def test_an_exception_inside_atomic_path_leaves_the_old_file_untouched(tmp_path: Path) -> None:
    target = tmp_path / "report.json"
    target.write_bytes(b"old")
    def write_then_fail() -> None:
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half a new fi")
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_then_fail()
    assert target.read_bytes() == b"old"
    assert _only(tmp_path) == ["report.json"]


def test_failing_image_writers_leave_the_old_file_untouched(tmp_path: Path) -> None:
    old = tmp_path / "frame.exr"
    write_exr(old, {"R": np.zeros((2, 2), np.float32)})
    before = old.read_bytes()
    # OpenEXR raises while building the file, after the temporary path was handed out.
    with pytest.raises(ValueError, match="shape"):
        write_exr(old, {"R": np.ones((2, 2), np.float32), "G": np.ones((3, 3), np.float32)})
    assert old.read_bytes() == before

    with pytest.raises(OutputError, match=r"cannot write image: .*(No such file|Could not open)"):
        write_image(tmp_path / "missing" / "a.png", np.zeros((2, 2), np.uint8))

    keep = tmp_path / "frame.xyz"
    keep.write_bytes(b"original")
    with pytest.raises(OutputError, match="cannot write image"):
        write_image(keep, np.zeros((2, 2), np.uint8))  # no writer for .xyz
    assert keep.read_bytes() == b"original"
    assert _only(tmp_path) == ["frame.exr", "frame.xyz"]


# ----------------------------------------------------------------- bad files


def _cut_in_half(src: Path, dst: Path) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: len(data) // 2])
    return dst


def _bad_file(kind: str, tmp: Path) -> tuple[Path, tuple[str, ...]]:
    """Make one broken file; return it and the phrases its error must contain."""
    rng = np.random.default_rng(7)
    if kind == "zero-byte exr":
        (tmp / "GBufferA.exr").write_bytes(b"")
        return tmp / "GBufferA.exr", ("empty", "0 bytes")
    if kind == "zero-byte png":
        (tmp / "GBufferB.png").write_bytes(b"")
        return tmp / "GBufferB.png", ("empty", "0 bytes")
    if kind == "truncated exr":
        return _cut_in_half(FRAME / "GBufferA.exr", tmp / "GBufferA.exr"), ("corrupt or truncated",)
    if kind == "truncated png":
        return _cut_in_half(FRAME / "GBufferB.png", tmp / "GBufferB.png"), ("corrupt or truncated",)
    if kind == "png bytes in exr":
        shutil.copyfile(FRAME / "GBufferB.png", tmp / "GBufferA.exr")
        return tmp / "GBufferA.exr", ("not an OpenEXR file", "PNG")
    if kind == "random bytes in exr":
        (tmp / "GBufferA.exr").write_bytes(rng.bytes(4096))
        return tmp / "GBufferA.exr", ("not an OpenEXR file",)
    if kind == "random bytes in png":
        (tmp / "GBufferB.png").write_bytes(rng.bytes(4096))
        return tmp / "GBufferB.png", ("cannot open image", "Not a PNG")
    if kind == "missing file":
        return tmp / "GBufferA.exr", ("file not found",)
    if kind == "folder instead of file":
        (tmp / "GBufferA.exr").mkdir()
        return tmp / "GBufferA.exr", ("not a file",)
    if kind == "named pipe as exr":
        # OpenEXR would wait forever on a FIFO for bytes no one writes.
        os.mkfifo(tmp / "GBufferA.exr")
        return tmp / "GBufferA.exr", ("not a file",)
    if kind == "unsupported extension":
        shutil.copyfile(FRAME / "GBufferB.png", tmp / "GBufferB.jpg")
        return tmp / "GBufferB.jpg", ("unsupported file type '.jpg'", ".exr", ".png")
    if kind == "data window differs from display window":
        exr_window_file(tmp / "SceneDepth.exr", ((0, 0), (3, 1)), ((0, 0), (7, 3)))
        return tmp / "SceneDepth.exr", ("data window", "display window", "[[0, 0], [3, 1]]",
                                        "[[0, 0], [7, 3]]")
    raise AssertionError(kind)


BAD_FILES = ["zero-byte exr", "zero-byte png", "truncated exr", "truncated png", "png bytes in exr",
             "random bytes in exr", "random bytes in png", "missing file", "folder instead of file",
             "named pipe as exr", "unsupported extension", "data window differs from display window"]


@pytest.mark.parametrize("kind", BAD_FILES)
def test_bad_files_raise_capture_error_naming_file_and_problem(
        tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    path, phrases = _bad_file(kind, tmp_path)
    with pytest.raises(CaptureError) as err:
        read_target(path, ("R",), name="T")
    msg = str(err.value)
    assert str(path) in msg
    for phrase in phrases:
        assert phrase in msg, (kind, phrase, msg)
    # A damaged file is not a missing channel: the message must say what is wrong with it.
    assert not isinstance(err.value, ChannelMissingError), msg
    # stdout carries results only; a backend's complaint about the file must not land there.
    assert capsys.readouterr().out == ""


def test_truncated_exr_is_reported_wherever_it_is_cut(tmp_path: Path) -> None:
    data = (FRAME / "SceneDepth.exr").read_bytes()
    path = tmp_path / "SceneDepth.exr"
    # Cuts inside the magic number, the header, the offset table and the pixel chunks.
    for cut in (3, 20, 300, 400, len(data) // 3, len(data) - 1):
        path.write_bytes(data[:cut])
        with pytest.raises(CaptureError) as err:
            read_raw(path)
        assert str(path) in str(err.value), cut
        assert ("truncated" in str(err.value) or "not an OpenEXR file" in str(err.value)), cut


def test_threads_reading_at_once_each_get_their_own_damage_report(tmp_path: Path, capsys) -> None:
    # OpenEXR's binding prints why a cut file's pixels could not be read instead of raising.
    # Caught by swapping sys.stdout, threads reading at once (a thread pool, a Dask worker)
    # would catch each other's reasons and the other threads' output, and could leave a
    # buffer in sys.stdout for good.
    good = FRAME / "GBufferA.exr"
    data = good.read_bytes()
    cut = tmp_path / "cut.exr"
    cut.write_bytes(data[: len(data) * 2 // 3])
    before = sys.stdout
    done = threading.Event()
    printed: list[str] = []
    failed: list[BaseException] = []

    def chatter() -> None:
        try:
            while not done.wait(0.0001):
                printed.append(f"chatter {len(printed)}")
                print(printed[-1])  # noqa: T201 - the output under test
        except BaseException as err:
            # A print through a stand-in freed under it finds its attributes gone (when it does
            # not crash the run outright).
            failed.append(err)

    def read(i: int) -> str | None:
        try:
            read_raw(cut if i % 2 else good)
        except CaptureError as err:
            return str(err)
        return None

    talker = threading.Thread(target=chatter)
    talker.start()
    try:
        with ThreadPoolExecutor(6) as pool:
            reports = list(pool.map(read, range(300)))
    finally:
        done.set()
        talker.join()
    assert not failed and sys.stdout is before
    assert all(r is None for r in reports[::2]), [r for r in reports[::2] if r][:2]
    reason = f"{cut}: corrupt or truncated EXR file (Warning: Exception raised reading pixel data for part 0"
    assert all(r is not None and r.startswith(reason) and "chatter" not in r for r in reports[1::2])
    assert capsys.readouterr().out.splitlines() == printed


def test_a_stream_swapped_in_while_another_thread_reads_gets_no_warnings(capsys) -> None:
    from gbuftools.io.exr import _printed

    before = sys.stdout
    inside, leave = threading.Event(), threading.Event()
    caught: list[str] = []

    def reader() -> None:
        with _printed() as mine:
            inside.set()
            leave.wait(10)
            print("the reader's")  # noqa: T201 - the output under test
        caught.append(mine.getvalue())

    thread = threading.Thread(target=reader)
    thread.start()
    inside.wait(10)
    theirs = io.StringIO()
    try:
        sys.stdout = theirs  # someone's redirect_stdout, with a read in flight
        with _printed() as outer:
            with _printed() as inner:
                print("inner")  # noqa: T201 - the output under test
            print("outer")  # noqa: T201 - the output under test
        print("theirs")  # noqa: T201 - the output under test
    finally:
        leave.set()
        thread.join()
        left = sys.stdout
        sys.stdout = before
    assert (inner.getvalue(), outer.getvalue(), caught) == ("inner\n", "outer\n", ["the reader's\n"])
    assert theirs.getvalue() == "theirs\n" and left is theirs
    assert capsys.readouterr().out == ""


def test_the_stand_in_for_stdout_answers_as_the_stream_does(capsys) -> None:
    from gbuftools.io.exr import _printed

    real = sys.stdout
    with _printed():
        proxy = sys.stdout
        assert proxy is not real
        assert (proxy.encoding, proxy.errors, proxy.isatty(), proxy.writable()) == (
            real.encoding, real.errors, real.isatty(), real.writable())
    assert sys.stdout is real


def test_equal_data_and_display_windows_away_from_the_origin_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "offset.exr"
    exr_window_file(path, ((10, 20), (13, 21)), ((10, 20), (13, 21)))
    assert read_target(path, ("R",)).size == (2, 4)


def test_missing_channel_lists_the_channels_present() -> None:
    with pytest.raises(ChannelMissingError) as err:
        read_target(FRAME / "GBufferA.exr", ("R", "Q"), name="GBufferA")
    msg = str(err.value)
    assert str(FRAME / "GBufferA.exr") in msg and "GBufferA" in msg and "'Q'" in msg
    assert "the file has: A, B, G, R" in msg


def _as_unprivileged(fn: Callable[[], str]) -> str:
    """``fn()`` in a forked child that has given up root for nobody's ids (root reads a file
    without read permission all the same), or in this process when it is not root. The child
    runs code already imported here, so it needs no access to the interpreter's files."""
    if os.geteuid() != 0:
        return fn()
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child reports through the pipe
        try:
            os.close(read_end)
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            try:
                text = fn()
            except BaseException as err:
                text = f"raised {type(err).__name__}: {err}"
            os.write(write_end, text.encode("utf-8", "replace"))
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        text = pipe.read().decode("utf-8")
    os.waitpid(pid, 0)
    return text


@pytest.mark.parametrize("closed", [False, True], ids=["file", "folder"])
@pytest.mark.parametrize("name", ["GBufferB.png", "GBufferA.exr"])
def test_unreadable_file_is_reported(name: str, closed: bool) -> None:
    # A file only its owner may read, or a readable one in a folder only its owner may enter.
    top = Path(tempfile.mkdtemp(prefix="gbuf-unreadable-"))
    try:
        top.chmod(0o755)
        folder = top / "closed" if closed else top
        folder.mkdir(exist_ok=True)
        path = folder / name
        shutil.copyfile(FRAME / name, path)
        (folder if closed else path).chmod(0o700 if closed else 0)

        def read() -> str:
            try:
                read_raw(path)
            except CaptureError as err:
                return f"CaptureError: {err}"
            return "read"

        why = " (a folder on its path cannot be entered)" if closed else ""
        assert _as_unprivileged(read) == f"CaptureError: {path}: permission denied{why}"
    finally:
        shutil.rmtree(top)


COMPRESSIONS = sorted((c for c in dir(OpenEXR) if c.endswith("_COMPRESSION")), key=lambda c: int(getattr(OpenEXR, c)))


def _exr_with(path: Path, compression: str, *, tiled: bool = False, attributes: dict[str, str] | None = None,
              parts: int = 1) -> Path:
    header = {"compression": getattr(OpenEXR, compression),
              "type": OpenEXR.tiledimage if tiled else OpenEXR.scanlineimage, **(attributes or {})}
    if tiled:
        tiles = OpenEXR.TileDescription()
        tiles.xSize, tiles.ySize = 4, 4
        header["tiles"] = tiles
    pixels = {"R": np.zeros((6, 7), np.float16)}
    if parts == 1:
        OpenEXR.File(header, pixels).write(str(path))
    else:
        OpenEXR.File([OpenEXR.Part({**header, "name": f"part{i}"}, pixels) for i in range(parts)]).write(str(path))
    return path


def _compression_of(path: Path) -> int:
    return int(OpenEXR.File(str(path), header_only=True).parts[0].header["compression"])


@pytest.mark.parametrize("compression", COMPRESSIONS)
@pytest.mark.parametrize("layout", ["scanline", "tiled", "two parts"])
def test_the_compression_read_off_the_header_is_openexrs(tmp_path: Path, compression: str, layout: str) -> None:
    # The thread count of every read is chosen from it: a wrong code would read an uncompressed
    # file with threads (several times slower) or a compressed one without.
    path = _exr_with(tmp_path / "x.exr", compression, tiled=layout == "tiled", parts=2 if layout == "two parts" else 1)
    assert header_compression(path) == _compression_of(path) == int(getattr(OpenEXR, compression))
    assert _threads_for(path) == (1 if compression == "NO_COMPRESSION" else io_threads())


def test_a_header_that_hides_its_compression_falls_back_on_openexr(tmp_path: Path) -> None:
    # Attributes sorting before "compression" long enough to push it past the bytes looked at.
    long = _exr_with(tmp_path / "long.exr", "NO_COMPRESSION", attributes={"aaa": "x" * 10_000})
    assert header_compression(long) is None and _threads_for(long) == 1
    for data in (b"", b"\x76\x2f\x31\x01", b"\x76\x2f\x31\x01\x02\x00\x00\x00compression\x00compression\x00",
                 b"not an exr file at all"):
        (tmp_path / "bad.exr").write_bytes(data)
        assert header_compression(tmp_path / "bad.exr") is None


@settings(max_examples=40, deadline=None)
@given(compression=st.sampled_from(COMPRESSIONS),
       attributes=st.dictionaries(st.text(st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=12),
                                  st.text(max_size=300), max_size=6),
       cut=st.integers(0, 600))
def test_the_header_compression_is_openexrs_or_nothing(tmp_path_factory: pytest.TempPathFactory, compression: str,
                                                       attributes: dict[str, str], cut: int) -> None:
    # Any string attributes, sorting before or after "compression", and the file cut anywhere
    # in its first bytes: the answer is OpenEXR's, or None (OpenEXR is asked then), never another.
    attributes = {k: v for k, v in attributes.items() if k not in ("compression", "type", "channels", "name")}
    path = tmp_path_factory.mktemp("hdr") / "x.exr"
    try:
        _exr_with(path, compression, attributes=attributes)
    except Exception:  # an attribute the binding will not write (a reserved name)
        return
    want = _compression_of(path)
    assert header_compression(path) in (want, None)
    data = path.read_bytes()
    path.write_bytes(data[:cut])
    assert header_compression(path) in (want, None)
