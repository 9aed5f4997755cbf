"""Every ``example:`` in ``mvfuse --help`` and every ``mvfuse`` command in the README runs as written (issue 19).

Those that need no hardware, licensed or user files run here, in order, in an empty folder
(``mvfuse demo --no-view --out demo`` first writes the synthetic capture the others use).
The rest are classified with the reason; each must parse, and those that need files must
fail with an error that names what is missing. A new example must be classified here.
"""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from multiview.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]

# Run as written, in this order (an example's inputs come from the ones before it).
ORDER = ("demo", "synth", "reconstruct", "export", "capture check", "capture pack", "capture unpack",
         "body standin", "body info", "rig formats", "model export", "view", "help")
# Serve until stopped: run with these arguments added, which write the same content and exit.
SERVES = {"view": ["--html", "demo/view.html"], "demo": ["--no-view"]}
# Need something this test cannot provide: (reason, text the error must contain, or None to only parse).
NEEDS = {
    "calibrate": ("board images or videos of your cameras", "{missing}"),
    "rig convert": ("a rig file from another tool (Pose2Sim, anipose, ...)", "{missing}"),
    "rig show": ("a rig file from another tool", "{missing}"),
    "convert": ("SAM 3D Body prediction files and the public MHR mapping (../shared/mhr/)", "{missing}"),
    "bench bridge": ("the public MHR mapping files", "{missing}"),
    "listen": ("a running 'mvfuse teleop' stream", None),
    "view live": ("a running 'mvfuse teleop' stream", None),
    "teleop realsense": ("two RealSense cameras and SAM 3D Body's checkpoint", None),
    "teleop synthetic": ("streams for its --source seconds on a TCP port (tests/test_teleop_cli.py runs it)", None),
    "motion": ("a motion file (AMP, BVH, AMASS) of yours", "{missing}"),
    "synth motion": ("a motion file imported with 'mvfuse motion import'", "{missing}"),
    "train": ("minutes of training (tests/test_fusion_train.py trains a small model)", None),
    "eval": ("a minute of evaluation (tests/test_fusion_eval.py runs a small one)", None),
    "bench": ("minutes of benchmarking (tests/test_body_bench.py and others run small ones)", None),
    "model compile": ("minutes of C++ compilation (tests/test_aoti_graph.py compiles one package)", None),
}


def _commands_in(text: str) -> list[str]:
    out = []
    for line in text.splitlines():
        line = line.strip()
        if not line.startswith("mvfuse "):
            continue
        line = re.split(r"\s+#|\s+\(then:", line)[0]
        line = re.sub(r"\s+\([^)]*\)", "", line)  # "(shipped stand-in weights)": a note, not arguments
        out.extend(part.strip() for part in re.split(r"&&|;\s+(?=mvfuse )", line) if part.strip())
    return out


def _help_examples() -> list[str]:
    found: list[str] = []

    def walk(parser: argparse.ArgumentParser) -> None:
        found.extend(_commands_in(parser.epilog or ""))
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    walk(sub)

    walk(build_parser())
    return found


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    # A bare `mvfuse train` in a sentence names the command; it is no example to run.
    return [c.strip() for c in re.findall(r"`(mvfuse [^`]+)`", text) if len(c.split()) > 2 or "--" in c]


def _examples() -> list[str]:
    seen: dict[str, None] = {}
    for c in _help_examples() + _readme_commands():
        seen.setdefault(c, None)
    return list(seen)


def _key(argv: list[str]) -> str:
    words = [a for a in argv if not a.startswith("-")]
    if not words:
        return "help"
    two = " ".join(words[:2])
    if argv[0] == "view" and "--live" in argv:
        return "view live"
    if argv[0] == "synth" and "--motion" in argv:
        return "synth motion"
    if argv[0] == "teleop":
        return "teleop " + ("synthetic" if any(a.startswith("synthetic") for a in argv) else "realsense")
    for key in (two, words[0]):
        if key in NEEDS or key in ORDER:
            return key
    return words[0]


def _classify(argv: list[str]) -> str:
    key = _key(argv)
    if key in NEEDS:
        return "needs"
    if key in ORDER or argv[0] in ORDER:
        return "run"
    return "unclassified"


def test_every_example_is_classified() -> None:
    examples = _examples()
    assert len(examples) > 25
    unclassified = [c for c in examples if _classify(shlex.split(c)[1:]) == "unclassified"]
    assert not unclassified, f"classify these in tests/test_cli_examples.py: {unclassified}"
    assert not [c for c in examples if "mvfuse_demo" in c or "SMPL_RUN" in c or "weights/default" in c]


def test_examples_that_need_nothing_run_as_written(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    runnable = [shlex.split(c)[1:] for c in _examples() if _classify(shlex.split(c)[1:]) == "run"]
    rank = {k: i for i, k in enumerate(ORDER)}
    runnable.sort(key=lambda a: (rank.get(_key(a), rank.get(a[0], 99)), "--out" not in a))
    assert runnable[0][:1] == ["demo"] and len(runnable) >= 12
    for argv in runnable:
        if argv == ["--help"]:
            with pytest.raises(SystemExit) as info:
                main(argv)
            assert info.value.code == 0 and "examples:" in capsys.readouterr().out
            continue
        extra = SERVES.get(argv[0], []) if not set(SERVES.get(argv[0], [])) <= set(argv) else []
        if argv[0] == "demo" and "--no-view" in argv:
            extra = []
        code = main(argv + extra)
        err = capsys.readouterr().err
        assert code == 0, f"mvfuse {' '.join(argv + extra)} -> {code}: {err[-2000:]}"
    assert (tmp_path / "demo/view.html").stat().st_size > 1000
    assert (tmp_path / "demo/motion.bvh").is_file() and (tmp_path / "standin.png").is_file()


def test_examples_that_need_files_or_hardware_parse_and_say_what_they_need(tmp_path: Path, monkeypatch,
                                                                          capsys) -> None:
    monkeypatch.chdir(tmp_path)
    for command in _examples():
        argv = shlex.split(command)[1:]
        if _classify(argv) != "needs":
            continue
        build_parser(argv[0]).parse_args(argv)  # every option exists and every value parses
        reason, must_say = NEEDS[_key(argv)]
        if must_say is None:
            continue
        code = main(argv)
        err = capsys.readouterr().err
        inputs = [a.split("=", 1)[-1] for a in argv[1:] if not a.startswith("-")]
        assert code == 1, f"{command}: expected a clear error ({reason}), got exit status {code}"
        assert any(Path(i).name in err or i in err for i in inputs), f"{command}: error does not name its input: {err}"
        assert "Traceback" not in err


def test_train_refuses_to_overwrite_existing_or_shipped_weights(tmp_path: Path) -> None:
    from fusion_model.checkpoint import WEIGHTS_DIR
    from multiview.cli.train import check_export

    with pytest.raises(ValueError, match=r"is the package's shipped weights .* pass --force"):
        check_export(str(WEIGHTS_DIR / "default"), force=False)
    check_export(str(WEIGHTS_DIR / "default"), force=True)
    (tmp_path / "w.json").write_text("{}")
    with pytest.raises(ValueError, match=r"w\.json exists; pass --force"):
        check_export(str(tmp_path / "w"), force=False)
    check_export(str(tmp_path / "new"), force=False)
    assert main(["train", "-o", str(tmp_path / "run"), "--export", str(WEIGHTS_DIR / "default"), "--steps", "1"]) == 1
    assert not (tmp_path / "run").exists()  # refused before training started


def _flags_by_command() -> dict[tuple[str, ...], set[str]]:
    out: dict[tuple[str, ...], set[str]] = {}

    def walk(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
        out[path] = {s for a in parser._actions for s in a.option_strings}
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, path + (name,))

    walk(build_parser(), ())
    return out


def test_docs_and_docstrings_name_only_flags_that_exist() -> None:
    """``mvfuse view --screenshot`` in a docstring, for a flag that never existed, fails here."""
    flags = _flags_by_command()
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    for pkg in ("multiview", "calib", "fusion_model", "demos", "benchmarks"):
        files += sorted((ROOT / pkg).rglob("*.py"))
    wrong = []
    for path in files:
        for m in re.finditer(r"mvfuse((?: [a-z][a-z-]*)+)((?: [^\s`'\"()|]+)*)", path.read_text()):
            words = m.group(1).split()
            command: tuple[str, ...] = ()
            for w in words:
                if command + (w,) in flags:
                    command += (w,)
                else:
                    break
            if not command:
                continue
            rest = " ".join(words[len(command):]) + m.group(2)
            for flag in re.findall(r"(?<!\S)(--[a-z][a-z0-9-]*)", rest):
                if flag not in flags[command] and flag != "--help":
                    wrong.append(f"{path.relative_to(ROOT)}: mvfuse {' '.join(command)} {flag}")
    assert not wrong, "flags that do not exist:\n" + "\n".join(sorted(set(wrong)))
