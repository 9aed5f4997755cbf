"""SMPL's 24-joint skeleton: names, order and kinematic tree (see docs/conventions.md)."""

from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)
"""The 24 SMPL joints in SMPL's own order; index = joint id."""

PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)
"""Parent joint id of each joint (-1 for the pelvis, the root). SMPL's ``kintree_table[0]``."""

NUM_JOINTS = 24
NUM_BODY_JOINTS = 21
"""Joints 1..21 are posed by the body decoder; 22 and 23 (hands) keep identity rotation."""

MIRROR: tuple[int, ...] = (
    0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22,
)
"""Joint id of each joint's left/right mirror image (itself on the midline)."""

BONES: tuple[tuple[int, int], ...] = tuple((p, c) for c, p in enumerate(PARENTS) if p >= 0)
"""(parent, child) pairs: the 23 bones, for drawing skeletons."""
