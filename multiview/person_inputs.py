"""The inputs of ``calib.person`` from a capture: intrinsics and per-camera monocular keypoints.

Shared by ``mvfuse calibrate person`` (a capture on disk) and the teleop runtime's live
calibration (``mvfuse teleop --rig auto``, a capture built in memory from the first seconds).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from calib import Camera, Rig
    from calib.person import PersonDetections
    from fusion_model.body import BodyArrays
    from fusion_model.surface_fit import SurfaceFit
    from multiview.capture import Capture
    from multiview.sync import FrameMatch

ImageSize = tuple[int, int]
"""``(width, height)`` in pixels."""


def parse_frame_range(text: str | None, n: int) -> slice:
    """``--frames START:END`` (timeline frames, END exclusive, either may be empty) as a slice of ``n``."""
    if not text:
        return slice(0, n)
    a, sep, b = text.partition(":")
    if not sep:
        raise ValueError(f"--frames expects START:END (timeline frames, END exclusive; either may be empty), got '{text}'")
    return slice(int(a) if a else 0, int(b) if b else n)


def image_size_of(cap: Capture, name: str, given: Mapping[str, str | ImageSize],
                  all_size: str | None) -> tuple[ImageSize, str]:
    """``(width, height)`` of camera ``name`` and where it came from: ``given[name]`` (``"WxH"`` text
    from ``--image-size`` or a ``(w, h)`` tuple), else ``all_size``, else the capture's media, else
    its rig file's image size (poses ignored)."""
    import cv2

    text = given.get(name, all_size)
    if isinstance(text, tuple):
        return (int(text[0]), int(text[1])), "the runtime (live frames, or a replay capture's rig)"
    if text:
        w, sep, h = text.lower().partition("x")
        if not sep:
            raise ValueError(f"--image-size expects [CAM=]WIDTHxHEIGHT, got '{text}'")
        return (int(w), int(h)), "--image-size"
    for kind in ("images", "video"):
        path = cap.media_path(name, kind)
        if path is None or not path.exists():
            continue
        if kind == "images":
            files = sorted(p for p in path.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
            img = cv2.imread(str(files[0])) if files else None
            if img is not None:
                return (img.shape[1], img.shape[0]), f"image {files[0].name}"
        else:
            vc = cv2.VideoCapture(str(path))
            w, h = int(vc.get(cv2.CAP_PROP_FRAME_WIDTH)), int(vc.get(cv2.CAP_PROP_FRAME_HEIGHT))
            vc.release()
            if w > 0 and h > 0:
                return (w, h), f"video {path.name}"
    if cap.meta.rig is not None and cap.root is not None:
        from multiview.capture.capture import load_capture_rig

        try:
            rig = load_capture_rig(cap.root, cap.meta)
        except Exception:  # an unreadable rig file only loses this fallback
            rig = None
        if rig is not None and name in rig.names:
            return (rig[name].width, rig[name].height), f"image size of the capture's rig file {cap.meta.rig} (its poses ignored)"
    raise ValueError(f"camera '{name}': no image size known (no media in the capture); pass --image-size "
                     f"{name}=WIDTHxHEIGHT or --intrinsics RIG")


@functools.lru_cache(maxsize=1)
def _standin_arrays() -> BodyArrays:
    from fusion_model.body import load_body_arrays

    return load_body_arrays("standin")


@functools.lru_cache(maxsize=1)
def _standin_fit() -> SurfaceFit:
    """The stand-in's closed-form surface fit, built once per process: :func:`standing_heights` runs
    once per camera and the build takes seconds (5.6 s on a loaded 2-core machine); the fit is stateless."""
    import torch

    from fusion_model.surface_fit import SurfaceFit

    arrays = _standin_arrays()
    return SurfaceFit(arrays, np.arange(arrays.v_template.shape[0]), dtype=torch.float64)


def standing_heights(vertices: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
    """Each prediction's own standing height (sole to top of head at rest, metres) from its surface.

    The stand-in body fitted to the posed surface in closed form (``fusion_model.surface_fit``,
    exact on an error-free surface) gives the prediction's shape; its rest surface's extent along
    the body's up axis is the height. ``calib.person`` divides it by the prediction's own bone
    lengths (posture-invariant) to turn the triangulated bones into a standing height.

    Args:
        vertices: ``(T, P, V, 3)`` posed surfaces, metres, any frame; valid: ``(T, P)`` bool.

    Returns:
        ``(T, P)`` metres, NaN where not valid; ``None`` when the surfaces are not the stand-in's
        topology (V differs).
    """
    import torch

    arrays = _standin_arrays()
    V = arrays.v_template.shape[0]
    if vertices.shape[2] != V:
        return None
    out = np.full(valid.shape, np.nan)
    ti, pi = np.nonzero(valid)
    if ti.size:
        fit = _standin_fit()
        with torch.no_grad():
            betas = np.concatenate([fit(torch.as_tensor(np.asarray(vertices[ti[a:a + 256], pi[a:a + 256]], np.float64)))
                                    .betas.numpy() for a in range(0, ti.size, 256)])
        up = np.asarray(arrays.v_template)[..., 1]  # SMPL's rest frame: y up
        rest_y = up[None] + np.einsum("vs,bs->bv", np.asarray(arrays.shapedirs)[:, 1], betas)
        out[ti, pi] = np.ptp(rest_y, axis=1)
    return out


def person_inputs(cap: Capture, *, intrinsics: Rig | None = None, frames: str | None = None,
                  image_sizes: Mapping[str, str | ImageSize] | None = None, image_size: str | None = None,
                  ) -> tuple[list[Camera], dict[str, PersonDetections], list[str], FrameMatch]:
    """Cameras (intrinsics), per-camera ``calib.person.PersonDetections`` on one timeline, and notes.

    Intrinsics: from the ``intrinsics`` rig when given, else the predictions' median
    ``focal_length`` and the image centre ``((w - 1) / 2, (h - 1) / 2)``, OpenCV's pixel centres.
    Frames are laid on one timeline by their timestamps (``multiview.sync.match_frames``, no clock
    offsets). Body-topology captures use their 24 SMPL joints as keypoints; MHR-topology ones the
    24 joints regressed through the shipped MHR -> stand-in bridge, projected for 2D.
    Image sizes (for the image centre): see :func:`image_size_of`.
    """
    from calib import Camera
    from calib.person import PersonDetections
    from multiview.sync import match_frames

    bridge = joint_regressor = None
    if cap.meta.topology == "mhr":
        # MHR predictions: the 24 body joints through the topology bridge (MHR -> stand-in, shipped)
        # and the body model's joint regressor; their 2D keypoints by projecting those joints with the
        # prediction's own focal length and the image centre. SAM 3D Body's own 2D keypoints are
        # exact projections of its 3D keypoints (docs/real_sam3d_body.md), so this loses nothing.
        from fusion_model.body import load_body_model
        from multiview.bridge import mhr_bridge_for

        body = load_body_model("standin")
        bridge = mhr_bridge_for(body)
        joint_regressor = np.asarray(body.J_regressor.double().numpy() if hasattr(body.J_regressor, "double")
                                     else body.J_regressor, np.float64)
    elif cap.meta.topology != "body" or (cap.meta.num_keypoints not in (None, 24)):
        raise ValueError(f"{cap.root}: 'calibrate person' reads body-topology captures with SMPL's 24 joints as "
                         f"keypoints, or MHR-topology ones (topology '{cap.meta.topology}', "
                         f"{cap.meta.num_keypoints} keypoints here)")
    names = cap.camera_names
    match = match_frames({n: cap.tracks[n].timestamps for n in names})
    span = parse_frame_range(frames, match.num_frames)
    index = match.index[span]
    cams, dets, notes = [], {}, []
    surf_idx = None
    for c, n in enumerate(names):
        tr = cap.tracks[n]
        idx = index[:, c]
        ok = idx >= 0
        ii = np.where(ok, idx, 0)
        val = np.asarray(tr.valid)[ii] & ok[:, None]
        cam_t = np.asarray(tr.cam_t, np.float64)[ii]
        if bridge is not None:
            size, _ = image_size_of(cap, n, image_sizes or {}, image_size) if intrinsics is None else (
                (intrinsics[n].width, intrinsics[n].height), "")
            verts = bridge(np.asarray(tr.vertices, np.float64)[ii] + cam_t[:, :, None])  # (T, P, V, 3) camera frame
            pts = np.einsum("jv,tpvc->tpjc", joint_regressor, verts)
            f = np.asarray(tr.focal_length, np.float64)[ii]
            if not np.isfinite(f[val]).all():
                if intrinsics is None:
                    raise ValueError(f"camera '{n}': MHR predictions without focal_length need --intrinsics RIG")
                f = np.where(np.isfinite(f), f, intrinsics[n].K[0, 0])
            pp = (np.array(size, np.float64) - 1) / 2 if intrinsics is None else intrinsics[n].K[:2, 2]
            z = np.where(np.abs(pts[..., 2:]) > 1e-6, pts[..., 2:], 1e-6)
            kp = pts[..., :2] / z * f[:, :, None, None] + pp
            vsrc = verts
        else:
            pts = np.asarray(tr.keypoints_3d, np.float64)[ii] + cam_t[:, :, None]
            kp = np.asarray(tr.keypoints_2d, np.float64)[ii]
            vsrc = np.asarray(tr.vertices[ii], np.float64) + cam_t[:, :, None]
        if surf_idx is None and val.any():
            # Surface points near the feet and head (floor and top of head), chosen once on the first
            # detection: the same vertex indices in every prediction of one topology.
            t0, p0 = map(int, np.argwhere(val)[0])
            v0 = vsrc[t0, p0]
            k0 = pts[t0, p0, [7, 8, 10, 11, 15]]
            surf_idx = np.flatnonzero(np.linalg.norm(v0[:, None] - k0[None], axis=-1).min(1) < 0.2)
        surf = vsrc[:, :, surf_idx] if surf_idx is not None else None
        dets[n] = PersonDetections(pts, kp, val, surf, standing_height_m=standing_heights(vsrc, val))
        if intrinsics is not None:
            if n not in intrinsics.names:
                raise ValueError(f"camera '{n}' is not in the --intrinsics rig (it has {intrinsics.names})")
            cams.append(intrinsics[n])
            notes.append(f"{n}: intrinsics from --intrinsics")
            continue
        f = np.asarray(tr.focal_length, np.float64)[np.asarray(tr.valid)]
        f = f[np.isfinite(f)]
        if not f.size:
            raise ValueError(f"camera '{n}': the predictions hold no focal_length; pass --intrinsics RIG")
        (w, h), src = image_size_of(cap, n, image_sizes or {}, image_size)
        fx = float(np.median(f))
        cams.append(Camera(n, w, h, np.array([[fx, 0, (w - 1) / 2], [0, fx, (h - 1) / 2], [0, 0, 1.0]])))
        notes.append(f"{n}: intrinsics from the predictions' focal_length ({fx:.1f} px, median of {f.size}) and the "
                     f"image centre; image size {w}x{h} from {src}")
    return cams, dets, notes, match


