"""Profiles and rules are data: nothing in them is evaluated, imported, expanded or executed.

Each payload would leave a sentinel file behind if anything ran it: a shell
command substitution, a Python expression, or the import of a probe module put
on ``sys.path`` for the test. Payloads in free-text fields must come out verbatim
(inert data); payloads where a name is looked up (ops, ``extends``, channels,
templates) must be refused with exit 3. The sentinel never appears.
"""

from __future__ import annotations

import ast
import importlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.hardening.helpers import (
    ROOT,
    RULES,
    assert_refused,
    copy_capture,
    edited_profile,
    run,
)

PROBE = "gbuf_escape_probe"
DESCRIPTION = 'description = "Raw GBufferA/B/C, SceneDepth and CustomStencil of the desktop deferred renderer"'
ROUGHNESS_OP = 'decode = [{ op = "quantize", bits = 8 }]\n\n[channels.shading_model]'
GBUFFER_A_FILES = 'files = ["{frame}_GBufferA", "{frame}/GBufferA"]'


@pytest.fixture
def sentinel(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A path that anything executing a payload would create, and a probe module that
    creates it when imported; the test fails if it exists afterwards."""
    path = tmp_path / "PWNED"
    site = tmp_path / "site"
    site.mkdir()
    (site / f"{PROBE}.py").write_text(f"from pathlib import Path\nPath({str(path)!r}).write_text('imported')\n"
                                      "def run(*a, **k):\n    return a\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.chdir(tmp_path)
    yield path
    assert not path.exists(), "a payload in a profile or rules file was executed"
    # Control: the probe really fires when imported, so its silence above means something.
    importlib.import_module(PROBE)
    assert path.read_text() == "imported"
    sys.modules.pop(PROBE, None)
    path.unlink()


def payloads(sentinel: Path) -> list[str]:
    s = str(sentinel)
    return [f"__import__('os').system('touch {s}')", f"$(touch {s})", f"`touch {s}`", "${HOME}", "$HOME",
            "%(HOME)s", "{frame.__class__}", "{0.__globals__}", "{{7*7}}", "<script>alert(1)</script>",
            f"!!python/object/apply:os.system ['touch {s}']", "line\nbreak \"quoted\" \\ back"]


def toml_str(text: str) -> str:
    # A JSON string is a TOML basic string: same quotes and escapes.
    return json.dumps(text)


def test_payloads_in_free_text_are_kept_verbatim_and_never_run(tmp_path: Path, sentinel: Path) -> None:
    cap = copy_capture(tmp_path / "cap", ("frame0000",))
    texts = payloads(sentinel)
    joined = " | ".join(texts)
    profile = edited_profile(tmp_path / "payload.toml", {
        DESCRIPTION: f"description = {toml_str(joined)}",
        'engine_version = "4.26-5.x': f'engine_version = {toml_str(texts[1])[:-1]} 4.26-5.x',
        'format = "PF_B8G8R8A8 (UNORM)"': f"format = {toml_str(texts[0])}",
    }, profile_id="payload-profile")
    classes = "".join(
        f'[[classes]]\nname = {toml_str(t)}\nid = {i}\ndescription = {toml_str(t)}\n'
        f'boxes = [{{ metallic = [{(i - 1) / len(texts)}, {i / len(texts) - 1e-6}] }}]\n\n'
        for i, t in enumerate(texts, start=1))
    rules = tmp_path / "payload-rules.toml"
    rules.write_text(f'format = "gbuftools-rules"\nid = {toml_str(texts[0])}\n'
                     f'description = {toml_str(joined)}\n\n{classes}'
                     '[ground_truth]\nchannel = "stencil"\n[ground_truth.classes]\n'
                     f'{toml_str(texts[0])} = [1, 2]\n', encoding="utf-8")

    code, shown, err = run("profiles", "show", profile)
    assert code == 0, err
    assert joined in shown and texts[0] in shown  # verbatim: not expanded, not formatted

    report = tmp_path / "report.json"
    html = tmp_path / "report.html"
    code, _, err = run("evaluate", cap, "--profile", profile, "--rules", rules, "--output", report, "--html", html)
    assert code == 0, err
    doc = json.loads(report.read_text())
    assert doc["rules"]["id"] == texts[0]
    assert doc["confusion"]["labels"][1:] == texts and list(doc["summary"]["classes"]) == texts
    page = html.read_text(encoding="utf-8")
    assert "<script" not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page

    out = tmp_path / "export"
    code, _, err = run("export", cap, "--profile", profile, "--rules", rules, "--format", "yolo-seg,coco",
                       "--output", out)
    assert code == 0, err
    assert [c["name"] for c in json.loads((out / "classes.json").read_text())["classes"]][1:] == texts
    yaml = pytest.importorskip("yaml")
    names = yaml.safe_load((out / "data.yaml").read_text(encoding="utf-8"))["names"]
    assert [names[i] for i in range(len(texts))] == texts


@pytest.mark.parametrize("op", ["eval", "exec", "os.system", "__import__", "builtins.eval", f"{PROBE}.run",
                                PROBE, "numpy.frompyfunc", "quantize; import os", "Quantize"])
def test_an_op_name_outside_the_closed_vocabulary_is_refused(tmp_path: Path, sentinel: Path, op: str) -> None:
    profile = edited_profile(tmp_path / "op.toml", {
        ROUGHNESS_OP: ROUGHNESS_OP.replace('op = "quantize"', f"op = {toml_str(op)}")})
    code, out, err = run("profiles", "show", profile)
    assert_refused(code, out, err, str(profile), "channels.roughness.decode[0]", repr(op))


@pytest.mark.parametrize("base", [PROBE, "os", "os.path", "subprocess", "gbuftools.cli", "__main__",
                                  "../../etc/passwd", "/etc/passwd", "file:///etc/passwd", "$(touch PWNED)"])
def test_extends_names_a_profile_id_never_a_module_or_a_path(tmp_path: Path, sentinel: Path, base: str) -> None:
    profile = tmp_path / "child.toml"
    profile.write_text(f'format = "gbuftools-profile"\nformat_version = 1\nid = "child"\nextends = {toml_str(base)}\n',
                       encoding="utf-8")
    code, out, err = run("profiles", "show", profile)
    assert_refused(code, out, err, "extends", f"no profile named {base!r}")


@pytest.mark.parametrize("name", [PROBE, f"{PROBE}:run", "os", "__import__('os')"])
def test_a_profile_name_on_the_command_line_is_an_id_or_a_file(tmp_path: Path, sentinel: Path, name: str) -> None:
    code, out, err = run("profiles", "show", name)
    assert_refused(code, out, err, f"no profile named {name!r}", "known: ")


@pytest.mark.parametrize("template", ["{frame!r}", "{frame!s}_GBufferA", "{0.__globals__}{frame}",
                                      "{frame.__class__}", "{frame:>99}", "{frame}_{__import__}", "{}{frame}",
                                      "{frame[0]}"])
def test_format_string_tricks_in_templates_are_refused(tmp_path: Path, sentinel: Path, template: str) -> None:
    profile = edited_profile(tmp_path / "fmt.toml", {GBUFFER_A_FILES: f"files = [{toml_str(template)}]"})
    code, out, err = run("profiles", "show", profile)
    assert_refused(code, out, err, str(profile), "targets.GBufferA.files", "placeholder", repr(template))


@pytest.mark.parametrize(("body", "key"), [
    ('boxes = [{ "__import__(\'os\').system(\'touch PWNED\')" = [0.0, 1.0] }]', "boxes[0]"),
    ('boxes = [{ roughness = ["__import__(\'os\')", 1.0] }]', "boxes[0].roughness"),
    ('boxes = [{ roughness = "[0.0, 1.0]" }]', "boxes[0].roughness"),
    ('boxes = [{ eval = [0.0, 1.0] }]', "boxes[0].eval"),
], ids=["expression-as-channel", "expression-as-bound", "interval-as-string", "eval-as-channel"])
def test_code_in_a_rules_box_is_refused(tmp_path: Path, sentinel: Path, body: str, key: str) -> None:
    rules = tmp_path / "bad-rules.toml"
    rules.write_text(f'format = "gbuftools-rules"\n[[classes]]\nname = "x"\nid = 1\n{body}\n', encoding="utf-8")
    cap = copy_capture(tmp_path / "cap", ("frame0000",))
    code, out, err = run("evaluate", cap, "--profile", "unreal-gbuffer", "--rules", rules)
    assert_refused(code, out, err, str(rules), key)


@pytest.mark.parametrize("channel", ["eval", "__import__('os').system('touch PWNED')", f"{PROBE}.run"])
def test_a_ground_truth_channel_is_a_canonical_name(tmp_path: Path, sentinel: Path, channel: str) -> None:
    text = RULES.read_text(encoding="utf-8")
    assert 'channel = "stencil"' in text
    rules = tmp_path / "gt.toml"
    rules.write_text(text.replace('channel = "stencil"', f"channel = {toml_str(channel)}"), encoding="utf-8")
    cap = copy_capture(tmp_path / "cap", ("frame0000",))
    code, out, err = run("evaluate", cap, "--profile", "unreal-gbuffer", "--rules", rules)
    assert_refused(code, out, err, str(rules), "ground_truth.channel")


# The modules that turn profile and rules text into behaviour. None of them may reach for
# anything that runs text as code or looks up a module or attribute by a name from a file.
# profiles/registry.py is left out: it imports installed packs through their entry points
# (code the user installed, named by package metadata, never by a profile file), which
# test_extends_names_a_profile_id_never_a_module_or_a_path checks from the outside.
DATA_MODULES = ["gbuftools/_toml.py", "gbuftools/rules.py", "gbuftools/channels.py", "gbuftools/decode.py",
                "gbuftools/io/capture.py", *sorted(str(p.relative_to(ROOT)) for p in
                                                   (ROOT / "gbuftools" / "profiles").glob("*.py")
                                                   if p.name != "registry.py")]
# Builtins called by bare name, and functions or methods called as attributes.
FORBIDDEN_BUILTINS = {"eval", "exec", "compile", "__import__", "getattr", "setattr", "globals", "vars"}
FORBIDDEN_ATTRIBUTES = {"import_module", "system", "popen", "Popen", "check_output", "load_module",
                        "expandvars", "expanduser", "format_map", "Template", "literal_eval", "entry_points"}


@pytest.mark.parametrize("module", DATA_MODULES)
def test_the_loaders_hold_no_dynamic_evaluation(module: str) -> None:
    tree = ast.parse((ROOT / module).read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            if isinstance(func, ast.Name) and func.id in FORBIDDEN_BUILTINS:
                found.append(f"line {node.lineno}: {func.id}()")
            elif isinstance(func, ast.Attribute) and func.attr in FORBIDDEN_ATTRIBUTES:
                found.append(f"line {node.lineno}: .{func.attr}()")
            elif isinstance(func, ast.Attribute) and func.attr == "format" and not isinstance(func.value, ast.Constant):
                # str.format on a literal template is fine; on anything else the template could be data.
                found.append(f"line {node.lineno}: .format on a non-literal")
        elif isinstance(node, ast.Import | ast.ImportFrom):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            found += [f"line {node.lineno}: import {m}" for m in mods
                      if m.split(".")[0] in {"pickle", "marshal", "subprocess", "shlex", "yaml", "string"}]
    assert not found, f"{module}: {found}"
