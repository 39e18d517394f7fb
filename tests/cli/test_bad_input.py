"""Bad input through the gbuf CLI: exit code 3 and a message naming where the problem is and what.

Every case corrupts a copy of a sample capture (or of a profile or rules file)
in tmp_path, runs one command through click's CliRunner and checks the exit
code, that the message on stderr names the file, frame, channel or key path and
what was expected or found, that stdout stays empty, and that no traceback is
shown. One case runs ``python -m gbuftools`` in a real subprocess.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gbuftools.cli import ExitCode, cli
from gbuftools.io import read_raw, write_exr, write_image

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
BUFFERVIZ = ROOT / "sample_dumps" / "unreal-bufferviz"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
PROFILE = ROOT / "engine_profiles" / "unreal-gbuffer.toml"
# The middle frame is broken, so a message that names the first frame by habit is caught.
BROKEN = "frame0012"
VIZ_FRAME = "HighresScreenshot00012"


@dataclass
class Case:
    """One bad-input run: ``cap`` and ``viz`` are fresh copies of the two sample captures."""

    cap: Path
    viz: Path
    tmp: Path

    def evaluate(self, *extra: str, capture: Path | None = None, profile: str = "unreal-gbuffer",
                 rules: Path = RULES) -> list[str]:
        # --fail-fast: a bad frame ends the run with its own error (exit 3). Without it the run
        # goes on and exits 5 (tests/cli/test_failed_frames.py).
        return ["evaluate", str(capture or self.cap), "--profile", profile, "--rules", str(rules), "--fail-fast",
                *extra]

    def text_copy(self, src: Path, name: str, old: str, new: str) -> Path:
        text = src.read_text(encoding="utf-8")
        assert old in text, f"{old!r} not in {src}: the test needs updating"
        path = self.tmp / name
        path.write_text(text.replace(old, new, 1), encoding="utf-8")
        return path


@pytest.fixture
def case(tmp_path: Path) -> Case:
    cap, viz = tmp_path / "unreal-gbuffer", tmp_path / "unreal-bufferviz"
    shutil.copytree(GBUFFER, cap)
    shutil.copytree(BUFFERVIZ, viz)
    return Case(cap, viz, tmp_path)


def run(args: list[str]) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, args)
    return result.exit_code, result.stdout, result.stderr


def assert_bad_input(args: list[str], *phrases: str) -> str:
    code, out, err = run(args)
    assert code == ExitCode.BAD_INPUT, (code, out, err)
    assert err.startswith("gbuf: error: "), err
    for phrase in phrases:
        assert phrase in err, f"{phrase!r} not in: {err}"
    assert "Traceback" not in out + err
    assert out == "", out  # nothing but results goes to stdout, and there are none
    return err


# ---------------------------------------------------------------- captures


def _cut(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _crop_png(path: Path, h: int, w: int) -> None:
    data, _ = read_raw(path)
    write_image(path, np.stack([data[c][:h, :w] for c in "RGBA"], axis=-1))


def _first_pixel(viz: Path, geometry: bool) -> tuple[int, int]:
    depth = read_raw(viz / f"{VIZ_FRAME}_SceneDepthWorldUnits.exr")[0]["R"]
    hits = np.argwhere(np.isfinite(depth) & (depth < 65504) if geometry else ~np.isfinite(depth))
    return int(hits[0][0]), int(hits[0][1])


def _nan_roughness(viz: Path, pixel: tuple[int, int]) -> None:
    path = viz / f"{VIZ_FRAME}_Roughness.exr"
    data, _ = read_raw(path)
    channels = {k: v.copy() for k, v in data.items()}
    for arr in channels.values():
        arr[pixel] = np.nan
    write_exr(path, channels)


# Each case breaks the copies and returns the command to run and the phrases its message must hold.
Broken = tuple[list[str], tuple[str, ...]]


def corrupt_target(c: Case) -> Broken:
    path = c.cap / BROKEN / "GBufferB.png"
    path.write_bytes(np.random.default_rng(1).bytes(2048))
    return c.evaluate(), (str(path), "cannot open image", "Not a PNG")


def truncated_exr_target(c: Case) -> Broken:
    path = c.cap / BROKEN / "SceneDepth.exr"
    _cut(path)
    return c.evaluate(), (str(path), "corrupt or truncated EXR")


def truncated_png_target(c: Case) -> Broken:
    path = c.cap / BROKEN / "GBufferB.png"
    _cut(path)
    return c.evaluate(), (str(path), "corrupt or truncated image")


def zero_byte_target(c: Case) -> Broken:
    path = c.cap / BROKEN / "CustomStencil.png"
    path.write_bytes(b"")
    return c.evaluate(), (str(path), "file is empty (0 bytes)")


def zero_byte_target_in_decode(c: Case) -> Broken:
    # decode reads every target, GBufferC included (evaluate with these rules never opens it).
    path = c.cap / BROKEN / "GBufferC.png"
    path.write_bytes(b"")
    return (["decode", str(c.cap), "-p", "unreal-gbuffer", "--fail-fast", "-o", str(c.tmp / "out")],
            (str(path), "file is empty"))


def missing_target_in_one_frame(c: Case) -> Broken:
    (c.cap / BROKEN / "GBufferB.png").unlink()
    return c.evaluate(), (f"frame {BROKEN}", str(c.cap / BROKEN), "missing target(s) GBufferB",
                          "{frame}_GBufferB, {frame}/GBufferB")


def targets_of_different_sizes(c: Case) -> Broken:
    _crop_png(c.cap / BROKEN / "GBufferB.png", 90, 160)
    return c.evaluate(), (f"frame {BROKEN}", "differ in size", "GBufferB.png 90x160",
                          "SceneDepth.exr 180x320")


def nan_roughness_on_a_valid_pixel(c: Case) -> Broken:
    _nan_roughness(c.viz, _first_pixel(c.viz, geometry=True))
    return (c.evaluate(capture=c.viz, profile="unreal-bufferviz"),
            (f"frame {VIZ_FRAME}", "channel roughness", "1 valid pixel(s) hold NaN",
             str(c.viz / f"{VIZ_FRAME}_Roughness.exr")))


def negative_device_depth(c: Case) -> Broken:
    path = c.cap / BROKEN / "SceneDepth.exr"
    z = read_raw(path)[0]["R"].copy()
    z[90, 160] = -0.01
    write_exr(path, {"R": z})
    return c.evaluate(), (f"frame {BROKEN}", "channel depth", str(path),
                          "device depth must be finite and >= 0", "-0.00999")


def missing_camera_parameter(c: Case) -> Broken:
    for path in c.cap.glob("*/camera.json"):
        path.unlink()
    return c.evaluate(), ("frame frame0000", "camera parameter(s) near not given",
                          str(c.cap / "camera.json"), "--camera near=VALUE")


CAPTURE_CASES: list[Callable[[Case], Broken]] = [
    corrupt_target, truncated_exr_target, truncated_png_target, zero_byte_target,
    zero_byte_target_in_decode, missing_target_in_one_frame, targets_of_different_sizes,
    nan_roughness_on_a_valid_pixel, negative_device_depth, missing_camera_parameter,
]


@pytest.mark.parametrize("breaker", CAPTURE_CASES, ids=lambda f: f.__name__)
def test_bad_capture_exits_3_naming_where_and_what(case: Case, breaker: Callable[[Case], Broken]) -> None:
    args, phrases = breaker(case)
    assert_bad_input(args, *phrases)


def test_nan_on_an_invalid_pixel_is_not_an_error(case: Case) -> None:
    # The NaN check guards valid pixels only: sky pixels (no geometry) carry no material data,
    # so the case above must fail for the pixel's validity, not for any NaN anywhere.
    _nan_roughness(case.viz, _first_pixel(case.viz, geometry=False))
    code, out, err = run(case.evaluate(capture=case.viz, profile="unreal-bufferviz"))
    assert code == ExitCode.OK, err
    assert "TOTAL" in out


# ----------------------------------------------------------------- profiles


def test_unknown_profile_name(case: Case) -> None:
    assert_bad_input(case.evaluate(profile="unreal-gbufer"), "no profile named 'unreal-gbufer'",
                     "did you mean 'unreal-gbuffer'", "known: ", "unreal-bufferviz")


PROFILE_CASES = {
    "unknown key": ('depth_units = "cm"\n', 'depth_units = "cm"\ndepht = 1\n',
                    ("depht: unknown key", "known keys here:", "depth_units")),
    "unknown op": ('from = "GBufferB.R"\ndecode = [{ op = "quantize", bits = 8 }]',
                   'from = "GBufferB.R"\ndecode = [{ op = "quantise", bits = 8 }]',
                   ("channels.metallic.decode[0].op", "unknown op 'quantise'", "did you mean 'quantize'")),
    "wrong component count": ('from = "GBufferB.R"\n', 'from = "GBufferB.RG"\n',
                              ("channels.metallic.decode", "chain ends with 2 component(s)",
                               "channel 'metallic' has 1")),
    # per_object has one component; normalize takes three.
    "op given the wrong component count": ('[{ op = "unorm_to_uint", bits = 2 }]', '[{ op = "normalize" }]',
                                           ("channels.per_object.decode[0] (normalize)",
                                            "takes 3 component(s)", "carries 1")),
}


@pytest.mark.parametrize("name", list(PROFILE_CASES))
def test_bad_profile_file_exits_3_with_its_key_path(case: Case, name: str) -> None:
    old, new, phrases = PROFILE_CASES[name]
    profile = case.text_copy(PROFILE, "broken-profile.toml", old, new)
    assert_bad_input(case.evaluate(profile=str(profile)), str(profile), *phrases)


# -------------------------------------------------------------------- rules


RULES_CASES = {
    "unknown channel": ("{ metallic = [0.50, 1.0] }", "{ metalic = [0.50, 1.0] }",
                        ("classes[1].boxes[0].metalic", "unknown canonical channel 'metalic'",
                         "did you mean 'metallic'")),
    "inverted interval": ("{ metallic = [0.50, 1.0] }", "{ metallic = [1.0, 0.5] }",
                          ("classes[1].boxes[0].metallic", "inverted interval [1.0, 0.5]",
                           "lo must be <= hi")),
    "empty interval": ("{ metallic = [0.50, 1.0] }", "{ metallic = [] }",
                       ("classes[1].boxes[0].metallic", "exactly two bounds [lo, hi], found 0",
                        "empty interval")),
    "empty box": ("{ metallic = [0.50, 1.0] }", "{}",
                  ("classes[1].boxes[0]", "empty box")),
    "duplicate id": ('name = "crate"\nid = 3', 'name = "crate"\nid = 2',
                     ("classes[2].id", "duplicate class id 2", "already used by 'metal'")),
}


@pytest.mark.parametrize("name", list(RULES_CASES))
def test_bad_rules_exit_3_with_the_key_path(case: Case, name: str) -> None:
    old, new, phrases = RULES_CASES[name]
    rules = case.text_copy(RULES, "broken.toml", old, new)
    assert_bad_input(case.evaluate(rules=rules), str(rules), *phrases)


def test_rules_file_that_is_not_toml(case: Case) -> None:
    rules = case.tmp / "rules.toml"
    # YAML where TOML belongs, a likely slip; the error names the line and column.
    rules.write_text('format: gbuftools-rules\nclasses:\n  - name: foliage\n    id: 1\n')
    assert_bad_input(case.evaluate(rules=rules), str(rules), "rules file is not valid TOML",
                     "line 1, column 7")


def test_rules_file_that_is_not_utf8(case: Case) -> None:
    rules = case.tmp / "rules.toml"
    text = RULES.read_text(encoding="utf-8").replace("crate in the", "cr\u00e9ate in the", 1)
    rules.write_bytes(text.encode("latin-1"))  # é as the single byte 0xE9
    assert_bad_input(case.evaluate(rules=rules), str(rules), "not UTF-8 text", r"b'\xe9'")


def test_missing_rules_file(case: Case) -> None:
    rules = case.tmp / "nope.toml"
    assert_bad_input(case.evaluate(rules=rules), str(rules), "cannot read rules file")


# ------------------------------------------------------------ label images


def _label_dir(case: Case, broken: np.ndarray) -> Path:
    gt = case.tmp / "gt"
    gt.mkdir()
    for frame in ("frame0000", "frame0012", "frame0024"):
        write_image(gt / f"{frame}.png", broken if frame == BROKEN else np.zeros((180, 320), np.uint8))
    return gt


def test_label_image_of_the_wrong_size(case: Case) -> None:
    gt = _label_dir(case, np.zeros((90, 320), np.uint8))
    assert_bad_input(case.evaluate("--gt-dir", str(gt)), str(gt / f"{BROKEN}.png"),
                     "label image is 90x320", f"frame {BROKEN} is 180x320")


def test_label_value_that_is_not_a_class_id(case: Case) -> None:
    labels = np.zeros((180, 320), np.uint8)
    labels[10:20, 10:20] = 7
    gt = _label_dir(case, labels)
    assert_bad_input(case.evaluate("--gt-dir", str(gt)), str(gt / f"{BROKEN}.png"),
                     "label value(s) [7] are not class ids", "ids: [1, 2, 3]", "ignore_id")


def test_a_good_label_folder_is_accepted(case: Case) -> None:
    # Control for the two cases above: all-zero labels of the right size score fine.
    gt = _label_dir(case, np.zeros((180, 320), np.uint8))
    code, _, err = run(case.evaluate("--gt-dir", str(gt), "--json"))
    assert code == ExitCode.OK, err


# ------------------------------------------------------------ usage errors


@pytest.mark.parametrize(("args", "phrases"), [
    (["evaluate", str(GBUFFER), "--profile", "unreal-gbuffer"], ("Missing option", "--rules")),
    (["evaluate", str(GBUFFER), "--profile", "unreal-gbuffer", "--rules", str(RULES), "--camera", "near=abc"],
     ("--camera", "near: expected a number, found 'abc'")),
    (["evaluate", str(GBUFFER), "--profile", "unreal-gbuffer", "--rules", str(RULES), "--camera", "near"],
     ("--camera", "expected KEY=VALUE, found 'near'")),
    (["evaluate", str(GBUFFER), "--profile", "unreal-gbuffer", "--rules", str(RULES), "--camera", "near=inf"],
     ("--camera", "expected a finite number")),
])
def test_usage_errors_exit_2(args: list[str], phrases: tuple[str, ...]) -> None:
    code, out, err = run(args)
    assert code == ExitCode.USAGE, (code, err)
    for phrase in phrases:
        assert phrase in err, (phrase, err)
    assert "Traceback" not in out + err


# ------------------------------------------------------------------ outputs


def test_existing_outputs_are_refused_without_overwrite(case: Case) -> None:
    out = case.tmp / "decoded"
    out.mkdir()
    (out / f"{BROKEN}.exr").write_bytes(b"an earlier result")
    args = ["decode", str(case.cap), "--profile", "unreal-gbuffer", "--output", str(out)]
    assert_bad_input(args, str(out), "exist already", f"{BROKEN}.exr", "--overwrite")
    # The refusal comes before any writing: nothing new, nothing replaced.
    assert sorted(p.name for p in out.iterdir()) == [f"{BROKEN}.exr"]
    assert (out / f"{BROKEN}.exr").read_bytes() == b"an earlier result"

    code, _, err = run([*args, "--overwrite"])
    assert code == ExitCode.OK, err
    assert sorted(p.name for p in out.iterdir()) == ["frame0000.exr", "frame0012.exr", "frame0024.exr",
                                                    "gbuf-manifest.json"]
    assert "roughness" in read_raw(out / f"{BROKEN}.exr")[0]


def test_segment_refuses_to_replace_its_own_earlier_outputs(case: Case) -> None:
    out = case.tmp / "masks"
    args = ["segment", str(case.cap), "--profile", "unreal-gbuffer", "--rules", str(RULES),
            "--output", str(out)]
    code, _, err = run(args)
    assert code == ExitCode.OK, err
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert_bad_input(args, str(out), "7 output file(s) exist already", "--overwrite")
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    code, _, err = run([*args, "--overwrite"])
    assert code == ExitCode.OK, err


# --------------------------------------------------------------- subprocess


@pytest.mark.slow
def test_real_process_exits_3_without_traceback(case: Case) -> None:
    # CliRunner sees Python-level output only; a real process also shows what the C++
    # readers print and how the interpreter exits.
    _cut(case.cap / BROKEN / "SceneDepth.exr")
    proc = subprocess.run([sys.executable, "-m", "gbuftools", *case.evaluate()],
                          capture_output=True, text=True, check=False, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert f"gbuf: error: {case.cap / BROKEN / 'SceneDepth.exr'}: corrupt or truncated EXR" in proc.stderr
    assert proc.stdout == ""
