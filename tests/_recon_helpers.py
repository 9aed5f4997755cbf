"""Small synthetic rigs and scenes for the reconstruction-area tests (sync, association, ...)."""

from __future__ import annotations

import numpy as np

from calib import Camera, Rig


def look_at_camera(name: str, center: np.ndarray, target: np.ndarray, f: float = 900.0,
                   size: tuple[int, int] = (1280, 720)) -> Camera:
    """A pinhole camera at ``center`` (world, metres) looking at ``target``, world z up."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in the world -> cam_from_world rotation
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1.0]])
    return Camera(name, size[0], size[1], K, np.zeros(0), R, -R @ center)


def ring_rig(n: int, radius: float = 3.5, height: float = 1.6) -> Rig:
    """``n`` cameras on a circle around the origin, looking at (0, 0, 1) m."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = np.array([radius * np.cos(a), radius * np.sin(a), height])
        cams.append(look_at_camera(f"cam{i}", c, np.array([0.0, 0.0, 1.0])))
    return Rig(tuple(cams), "floor")


def body_points(center: np.ndarray, k: int = 12, seed: int = 0) -> np.ndarray:
    """``[k, 3]`` world points spread like a standing body around ``center`` (metres)."""
    rng = np.random.default_rng(seed)
    offs = rng.uniform([-0.2, -0.15, -0.9], [0.2, 0.15, 0.8], size=(k, 3))
    return center + offs


def untrained_checkpoint(folder, body, num_points: int = 500):
    """An untrained fusion checkpoint for ``body`` in ``folder`` (``model.*``): real network, real files.

    Its rotations are the identity until trained, so tests using it check plumbing, geometry
    (roots come from the calibrated rays, not the network), identities and files; accuracy of
    the pose needs the shipped weights (:func:`shipped_weights`).
    """
    import torch

    from fusion_model.checkpoint import save_checkpoint
    from fusion_model.fusion import FusionModel
    from fusion_model.network import FusionNet, NetworkConfig

    torch.manual_seed(0)
    idx = np.linspace(0, body.num_vertices - 1, num_points).astype(np.int64)
    save_checkpoint(folder / "model", FusionModel(FusionNet(NetworkConfig(num_points=num_points)), body, idx))
    return folder


def shipped_weights() -> str | None:
    """``"default"`` when the package ships fusion weights for the stand-in, else ``None``."""
    from fusion_model.checkpoint import DEFAULT, WEIGHTS_DIR

    return DEFAULT if (WEIGHTS_DIR / f"{DEFAULT}.safetensors").exists() else None


def weights_for_tests(tmp_path_factory) -> str:  # noqa: ANN001 - pytest's TempPathFactory
    """The shipped weights when present, else an untrained stand-in checkpoint in a fresh folder."""
    from fusion_model.body import load_body_model

    return shipped_weights() or str(untrained_checkpoint(tmp_path_factory.mktemp("weights"), load_body_model("standin")))
