"""Exports load back and reproduce the result's joints (independent parsers for BVH and GLB)."""

from __future__ import annotations

import csv
import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fusion_model.body import BodyModel
from fusion_model.body.synthetic import random_body_arrays
from fusion_model.frames import WORLD_FROM_SMPL_NP
from fusion_model.synth.amass import read_amass
from multiview.export import export_result
from multiview.result import Result

Y_FROM_WORLD = WORLD_FROM_SMPL_NP.T


@pytest.fixture(scope="module")
def body() -> BodyModel:
    return BodyModel(random_body_arrays(num_vertices=400, num_faces=600, seed=3), dtype=torch.float64)


def _result(body: BodyModel, P: int = 2, T: int = 15, gap: bool = True) -> Result:
    rng = np.random.default_rng(0)
    go = rng.normal(0, 0.8, (P, T, 3))
    bp = rng.normal(0, 0.3, (P, T, 21, 3))
    betas = np.repeat(rng.normal(0, 1, (P, 1, body.num_betas)), T, axis=1)
    transl = rng.normal(0, 1, (P, T, 3))
    j = body.joints(torch.tensor(go), torch.tensor(bp), torch.tensor(betas), torch.tensor(transl),
                    rotation="axis_angle").numpy()
    valid = np.ones((P, T), bool)
    if gap:
        valid[1, 5:8] = False  # person 1 has two runs
    z = ~valid
    for a in (go, transl):
        a[z] = 0
    bp[z], betas[z], j[z] = 0, 0, 0
    return Result(np.arange(T) / 30.0, ("cam0", "cam1"), np.array([3, 7][:P]), valid, np.zeros((P, T), bool),
                  go.astype(np.float32), bp.astype(np.float32), betas.astype(np.float32), transl.astype(np.float32),
                  j.astype(np.float32), np.full((P, T, 2), 0.5, np.float32), body.kind, body.fingerprint, 30.0)


@pytest.mark.parametrize("frame", ["z-up", "y-up"])
def test_amass_reproduces_joints(tmp_path: Path, body: BodyModel, frame: str) -> None:
    res = _result(body)
    paths = export_result(res, "amass", tmp_path / "walk.npz", body, frame=frame)
    assert [p.name for p in paths] == ["walk_person3.npz", "walk_person7_part0.npz", "walk_person7_part1.npz"]
    M = np.eye(3) if frame == "z-up" else Y_FROM_WORLD
    for path, (p, a, b) in zip(paths, [(0, 0, 15), (1, 0, 5), (1, 8, 15)]):
        m = read_amass(path)  # the loader the synthetic training data uses for AMASS
        assert m.fps == 30.0
        with np.load(path) as z:
            assert z["poses"].shape == (b - a, 156) and not np.any(z["poses"][:, 66:])
            assert str(z["mvfuse_frame"]) == frame and str(z["gender"]) == "neutral"
        t = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731  (the reader gives float32)
        j = body.joints(t(m.global_orient), t(m.body_pose), t(m.betas), t(m.transl), rotation="axis_angle").numpy()
        np.testing.assert_allclose(j, res.joints[p, a:b] @ M.T, atol=2e-5)


def _parse_bvh(text: str):
    """A small independent BVH reader: joints (name, parent, offset, channels) and motion rows."""
    tok = text.split()
    joints, stack, i = [], [], 0
    while tok[i] != "MOTION":
        t = tok[i]
        if t in ("ROOT", "JOINT"):
            joints.append({"name": tok[i + 1], "parent": stack[-1] if stack else -1})
            i += 2
        elif t == "End":
            joints.append({"name": "end", "parent": stack[-1], "end": True})
            i += 2
        elif t == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            joints[stack[-1]]["offset"] = np.array([float(x) for x in tok[i + 1:i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            joints[stack[-1]]["channels"] = tok[i + 2:i + 2 + n]
            i += 2 + n
        else:
            i += 1
    n_frames = int(tok[i + 2])
    vals = np.array([float(x) for x in tok[i + 6:]]).reshape(n_frames, -1)
    return joints, vals


def _bvh_positions(joints, vals):
    out = np.zeros((vals.shape[0], sum(1 for j in joints if not j.get("end")), 3))
    for f in range(vals.shape[0]):
        k, G, P, col = 0, {}, {}, 0
        for idx, j in enumerate(joints):
            if j.get("end"):
                continue
            R = np.eye(3)
            pos = np.zeros(3)
            for ch in j["channels"]:
                v = vals[f, col]
                col += 1
                if ch.endswith("position"):
                    pos["XYZ".index(ch[0])] = v
                else:
                    R = R @ Rotation.from_euler(ch[0].lower(), v, degrees=True).as_matrix()
            if j["parent"] < 0:
                G[idx], P[idx] = R, pos + j["offset"]
            else:
                par = j["parent"]
                G[idx], P[idx] = G[par] @ R, P[par] + G[par] @ j["offset"]
            out[f, k] = P[idx]
            k += 1
    return out


@pytest.mark.parametrize("frame", ["y-up", "z-up"])
def test_bvh_reproduces_joints(tmp_path: Path, body: BodyModel, frame: str) -> None:
    res = _result(body, P=1, gap=False)
    (path,) = export_result(res, "bvh", tmp_path / "a.bvh", body, frame=frame)
    joints, vals = _parse_bvh(path.read_text())
    names = [j["name"] for j in joints if not j.get("end")]
    from fusion_model.skeleton import JOINT_NAMES
    assert sorted(names) == sorted(JOINT_NAMES)
    pos = _bvh_positions(joints, vals)
    order = [JOINT_NAMES.index(n) for n in names]
    M = np.eye(3) if frame == "z-up" else Y_FROM_WORLD
    np.testing.assert_allclose(pos, res.joints[0][:, order] @ M.T, atol=1e-4)


def _read_glb(path: Path):
    """A small independent GLB reader: the JSON chunk and a function reading accessors."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    jlen, jtype = struct.unpack_from("<I4s", data, 12)
    assert jtype == b"JSON"
    doc = json.loads(data[20:20 + jlen])
    blen, btype = struct.unpack_from("<I4s", data, 20 + jlen)
    assert btype == b"BIN\x00"
    blob = data[28 + jlen:28 + jlen + blen]
    sizes = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}
    dtypes = {5126: np.float32, 5121: np.uint8, 5125: np.uint32}

    def accessor(i: int) -> np.ndarray:
        a = doc["accessors"][i]
        v = doc["bufferViews"][a["bufferView"]]
        arr = np.frombuffer(blob, dtypes[a["componentType"]], a["count"] * sizes[a["type"]], v.get("byteOffset", 0))
        return arr.reshape(a["count"], -1)

    return doc, accessor


def test_glb_reproduces_joints_and_loads_in_trimesh(tmp_path: Path, body: BodyModel) -> None:
    import trimesh

    res = _result(body)
    (path,) = export_result(res, "glb", tmp_path / "motion.glb", body)
    doc, acc = _read_glb(path)
    nodes = doc["nodes"]
    anim = doc["animations"][0]
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    T = res.num_frames
    values = {}
    for ch in anim["channels"]:
        values[(ch["target"]["node"], ch["target"]["path"])] = acc(anim["samplers"][ch["sampler"]]["output"])
    for p, skin in enumerate(doc["skins"]):
        jn = skin["joints"]
        for t in range(T):
            G, X = {}, {}
            for k, n in enumerate(jn):
                q = values[(n, "rotation")][t]
                R = Rotation.from_quat(q).as_matrix()  # glTF quaternions are xyzw like scipy
                tr = values.get((n, "translation"), np.array([nodes[n]["translation"]] * T))[t]
                s = values.get((n, "scale"), np.ones((T, 3)))[t][0]
                if n in parent and parent[n] in jn:
                    G[n], X[n] = G[parent[n]] @ R, X[parent[n]] + G[parent[n]] @ tr
                else:
                    G[n], X[n] = s * R, tr
            if res.valid[p, t]:
                got = np.stack([X[n] for n in jn])
                np.testing.assert_allclose(got, res.joints[p, t] @ Y_FROM_WORLD.T, atol=1e-4)
            else:
                assert values[(jn[0], "scale")][t][0] == 0.0  # hidden while not estimated
    scene = trimesh.load(path)
    meshes = list(scene.geometry.values())
    assert len(meshes) == 2 and all(len(m.vertices) == body.num_vertices for m in meshes)


def test_csv_and_json_hold_valid_frames_only(tmp_path: Path, body: BodyModel) -> None:
    res = _result(body)
    (c,) = export_result(res, "csv", tmp_path / "j.csv")
    rows = list(csv.DictReader(c.open()))
    assert len(rows) == int(res.valid.sum())
    r = next(r for r in rows if r["person_id"] == "7" and r["frame"] == "9")
    np.testing.assert_allclose([float(r["left_wrist_x"]), float(r["left_wrist_z"])],
                               res.joints[1, 9, 20, [0, 2]], atol=1e-5)
    (j,) = export_result(res, "json", tmp_path / "j.json")
    doc = json.loads(j.read_text())
    assert doc["people"][1]["frames"] == [0, 1, 2, 3, 4, 8, 9, 10, 11, 12, 13, 14]
    np.testing.assert_allclose(doc["people"][1]["joints"][5], res.joints[1, 8], atol=1e-5)


def test_export_refuses_a_different_body_model(tmp_path: Path, body: BodyModel) -> None:
    res = _result(body)
    other = BodyModel(random_body_arrays(num_vertices=400, num_faces=600, seed=4))
    with pytest.raises(ValueError, match="differs"):
        export_result(res, "bvh", tmp_path / "x.bvh", other)
    with pytest.raises(ValueError, match="needs the body model"):
        export_result(res, "glb", tmp_path / "x.glb")
