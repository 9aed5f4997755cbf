"""The command line's help: every command and benchmark ends with an example, and the
top-level help stays light (no torch, OpenCV or body model imported just to list commands)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from multiview.cli import _COMMANDS, main


def test_top_level_help_imports_no_heavy_module() -> None:
    code = ("import sys\nfrom multiview.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('torch', 'cv2', 'fusion_model.body') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]", out


@pytest.mark.parametrize("command", [c for c in _COMMANDS if c != "bench"] + ["bench fusion", "bench body"])
def test_every_help_ends_with_an_example(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(command.split() + ["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "example:" in text and f"mvfuse {command.split()[0]}" in text.split("example:")[-1], text


def test_boolean_train_flags_read_true_and_false(capsys: pytest.CaptureFixture[str]) -> None:
    from multiview.cli import build_parser

    parser = build_parser("train")
    for text, want in (("true", True), ("False", False), ("1", True), ("off", False)):
        assert parser.parse_args(["train", "-o", "x", "--ray-view", text]).ray_view is want
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "-o", "x", "--ray-view", "maybe"])
    assert "expected true or false, got 'maybe'" in capsys.readouterr().err
