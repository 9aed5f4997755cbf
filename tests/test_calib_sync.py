"""Matching detections across cameras by timestamp (calib.sync)."""

import numpy as np
import pytest

from calib.detect import Detection
from calib.sync import SyncError, match_by_timestamp, read_timestamps_csv


def _dets(cam, frames, times=None):
    return [Detection(f"{cam}/{f}", (640, 480), np.arange(4), np.zeros((4, 2)), np.zeros((4, 3)), f,
                      None if times is None else times[i]) for i, f in enumerate(frames)]


def test_csv_matching_joins_frames_taken_together(tmp_path):
    csv = tmp_path / "t.csv"
    # cam b started 3 frames later and runs 2 ms behind a's clock; frame 10 of b has no partner.
    rows = ["camera,frame,time_s"] + [f"a,{f},{f / 30:.6f}" for f in range(6)] + \
           [f"b,{f},{(f - 3) / 30 + 0.002:.6f}" for f in range(3, 9)] + ["b,10,5.0"]
    csv.write_text("\n".join(rows) + "\n")
    stamps = read_timestamps_csv(csv)
    assert stamps["b"][3] == pytest.approx(0.002)
    matched, key = match_by_timestamp({"a": _dets("a", range(6)), "b": _dets("b", [3, 4, 5, 6, 7, 8, 10])}, stamps)
    for f in range(6):
        assert key[("a", f)] == key[("b", f + 3)]
    assert key[("b", 10)] not in {key[("a", f)] for f in range(6)}
    assert [d.frame_index for d in matched["a"]] == [key[("a", f)] for f in range(6)]


def test_video_timestamps_and_one_detection_per_camera_per_instant():
    a = _dets("a", [0, 1, 2], [0.0, 0.1, 0.2])
    b = _dets("b", [0, 1, 2], [0.01, 0.02, 0.2])  # b's 0 and 1 fall in one window: they must split
    matched, key = match_by_timestamp({"a": a, "b": b}, tolerance_s=0.05)
    assert key[("a", 0)] == key[("b", 0)] and key[("b", 1)] != key[("b", 0)]
    assert key[("a", 2)] == key[("b", 2)]


def test_errors_name_what_is_missing(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("cam,frame,t\n")
    with pytest.raises(SyncError, match="header"):
        read_timestamps_csv(bad)
    bad.write_text("camera,frame,time_s\na,x,0.1\n")
    with pytest.raises(SyncError, match="bad.csv:2"):
        read_timestamps_csv(bad)
    with pytest.raises(SyncError, match="camera 'a' frame 7"):
        match_by_timestamp({"a": _dets("a", [7])}, {"a": {0: 0.0}})
    with pytest.raises(SyncError, match="no timestamp"):
        match_by_timestamp({"a": _dets("a", [7])})
    with pytest.raises(FileNotFoundError):
        read_timestamps_csv(tmp_path / "none.csv")
