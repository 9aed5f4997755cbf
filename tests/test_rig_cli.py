"""``mvfuse rig convert`` / ``show`` / ``formats`` on the real Pose2Sim calibration."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calib import load_rig
from calib.io import list_formats
from multiview.cli import main
from test_rig_io import assert_rigs_close

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
QUALISYS = SHARED / "calib" / "pose2sim_demo" / "calibration" / "Calib_qualisys.toml"
pytestmark = pytest.mark.skipif(not QUALISYS.is_file(), reason=f"Pose2Sim demo calibration absent ({QUALISYS})")

OUT = {"mvfuse": "rig.toml", "pose2sim": "Calib.toml", "anipose": "calibration.toml", "caliscope": "camera_array.toml",
       "easymocap": "easymocap", "colmap": "colmap", "colmap-text": "colmap_txt"}


@pytest.mark.parametrize("fmt", sorted(OUT))
def test_convert_to_every_format_and_back(tmp_path: Path, fmt: str, capsys: pytest.CaptureFixture[str]) -> None:
    mid, back = tmp_path / OUT[fmt], tmp_path / "back.toml"
    assert main(["rig", "convert", str(QUALISYS), str(mid), "--to", fmt]) == 0
    assert f"({fmt}): 4 cameras" in capsys.readouterr().out
    assert main(["rig", "convert", str(mid), str(back)]) == 0      # detected input, .toml -> mvfuse
    ref, got = load_rig(QUALISYS), load_rig(back)
    # an mvfuse file keeps the metadata of the rig it was made from
    assert got.metadata["source_format"] == (fmt if fmt != "mvfuse" else "pose2sim")
    assert_rigs_close(ref, got, 1e-9, names=fmt != "caliscope")
    assert main(["rig", "convert", str(back), str(tmp_path / "back2.toml"), "--to", "pose2sim"]) == 0


def test_convert_names_output_format_from_file_name(tmp_path: Path) -> None:
    assert main(["rig", "convert", str(QUALISYS), str(tmp_path / "calibration.toml")]) == 0
    assert load_rig(tmp_path / "calibration.toml").metadata["source_format"] == "anipose"


def test_convert_refuses_lossy_or_existing_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["rig", "convert", str(QUALISYS), str(tmp_path / "fs"), "--to", "fastsam3d"]) == 1
    assert "needs a gravity vector per camera" in capsys.readouterr().err
    (tmp_path / "rig.toml").write_text("x = 1\n")
    assert main(["rig", "convert", str(QUALISYS), str(tmp_path / "rig.toml")]) == 1
    assert "already exists (pass --force" in capsys.readouterr().err
    assert main(["rig", "convert", str(QUALISYS), str(tmp_path / "rig.toml"), "--force"]) == 0
    assert main(["rig", "convert", str(tmp_path / "missing.toml"), str(tmp_path / "o.toml")]) == 1
    assert "rig file not found" in capsys.readouterr().err


def test_show_table_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["rig", "show", str(QUALISYS)]) == 0
    out = capsys.readouterr().out
    header = out.splitlines()[1]
    for col in ("camera", "size", "fx", "fy", "cx", "cy", "centre (m)", "viewing direction"):
        assert col in header
    assert "cam_03  1088x1920  1681.60  1681.51  513.21  955.01" in out
    assert main(["rig", "show", str(QUALISYS), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    rig = load_rig(QUALISYS)
    assert [c["name"] for c in doc["cameras"]] == rig.names
    np.testing.assert_allclose([c["centre_m"] for c in doc["cameras"]], rig.centers, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm([c["viewing_direction"] for c in doc["cameras"]], axis=1), 1, atol=1e-5)


def test_formats_lists_every_format(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["rig", "formats", "--json"]) == 0
    assert [f["name"] for f in json.loads(capsys.readouterr().out)] == [f.name for f in list_formats()]


def test_help_ends_with_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["rig", "convert", "--help"])
    assert capsys.readouterr().out.rstrip().endswith("mvfuse rig convert Calib_qualisys.toml colmap_model/ --to colmap")
