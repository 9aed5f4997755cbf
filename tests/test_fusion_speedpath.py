"""The closed-form fit's fast path (normal equations from point sums, transforms updated through the
pseudo-inverse) against a plain per-point implementation kept here, and the fused joints with it.

The reference builds every per-point quantity the fit's module doc names (blended rotations, pose
correctives, joint motion, the shape solve's design rows with the translation columns) at float64
and solves the ridge least squares directly, each round re-targeting the whole surface; rotations
come from ``roma.special_procrustes``. Swapped in for ``FusionModel.surface_fit``, the fused body
must not move: fused joints within 1e-5 m on 256 procedural frames, 2 and 3 views, masked views.
"""

from __future__ import annotations

import numpy as np
import pytest
import roma
import torch
from torch import nn

from fusion_model import load_fusion_model
from fusion_model.evaluate import benchmark_batch
from fusion_model.skeleton import NUM_BODY_JOINTS, NUM_JOINTS, PARENTS
from fusion_model.surface_fit import POSED_PARTS, SurfaceFitResult

SMOOTHNESS = 1e-5     # SurfaceFit's default, which FusionModel uses


class ReferenceFit(nn.Module):
    """SurfaceFit's maths, one per-point array at a time (float64)."""

    def __init__(self, arrays, indices: np.ndarray, shape_sel: np.ndarray, shape_prior: float, rounds: int,
                 rotation_cov: torch.Tensor) -> None:
        super().__init__()
        f64 = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))  # noqa: E731
        idx = np.asarray(indices)
        self.W, self.vt = f64(arrays.weights[idx]), f64(arrays.v_template[idx])               # [N, 24], [N, 3]
        self.sd = f64(arrays.shapedirs[idx])                                                  # [N, 3, S]
        self.pd = f64(arrays.posedirs[idx][:, :, :9 * NUM_BODY_JOINTS])                       # [N, 3, 189]
        Jr = f64(arrays.J_regressor)
        self.J = torch.cat([(Jr @ f64(arrays.v_template))[None],
                            torch.einsum("jv,vcs->sjc", Jr, f64(arrays.shapedirs))])          # [S+1, 24, 3]
        N = len(idx)
        vh = torch.cat([self.vt, torch.ones(N, 1, dtype=torch.float64)], 1)
        D = (self.W[:, :, None] * vh[:, None]).reshape(N, -1)                                # [N, 96]
        L = torch.zeros(NUM_JOINTS - 1, NUM_JOINTS, dtype=torch.float64)
        for j in range(1, NUM_JOINTS):
            L[j - 1, j], L[j - 1, PARENTS[j]] = 1.0, -1.0
        H = D.T @ D + SMOOTHNESS * torch.kron(L.T @ L, torch.eye(4, dtype=torch.float64))
        self.pinv = torch.linalg.solve(H, D.T)                                                # [96, N]
        self.sel, self.prior, self.rounds = torch.as_tensor(shape_sel), float(shape_prior), int(rounds)
        self.rotation_cov = rotation_cov

    def forward(self, points: torch.Tensor) -> SurfaceFitResult:
        lead = points.shape[:-2]
        X = points.reshape(-1, *points.shape[-2:]).double()                                 # [B, N, 3]
        B, N, _ = X.shape
        S = self.sd.shape[-1]
        eye = torch.eye(3, dtype=torch.float64)
        target = X
        for r in range(self.rounds):
            # Affine transforms x_i = sum_j w_ij A_j [v_i; 1]; rotations from their linear parts.
            A = torch.einsum("mn,bnr->bmr", self.pinv, target).view(B, NUM_JOINTS, 4, 3).transpose(-1, -2)
            G = roma.special_procrustes(A[:, :POSED_PARTS, :, :3])                           # [B, 22, 3, 3]
            G24 = torch.cat([G, G[:, 20:22]], 1)
            local = torch.cat([G[:, :1], G[:, list(PARENTS[1:POSED_PARTS])].transpose(-1, -2) @ G[:, 1:]], 1)
            # Posed joints down the chain, for the template and each shape direction (linear in beta;
            # the root's is its rest position, unrotated).
            p = [self.J[:, 0].expand(B, S + 1, 3)]
            for j in range(1, NUM_JOINTS):
                bone = self.J[:, j] - self.J[:, PARENTS[j]]                                 # [S+1, 3]
                p.append(p[PARENTS[j]] + torch.einsum("brc,sc->bsr", G24[:, PARENTS[j]], bone))
            p = torch.stack(p, 2)                                                            # [B, S+1, 24, 3]
            o = p - torch.einsum("bjrc,sjc->bsjr", G24, self.J)                              # A_j's translation
            M = torch.einsum("ij,bjrc->birc", self.W, G24)                                   # [B, N, 3, 3]
            corr = torch.einsum("ick,bk->bic", self.pd, (local[:, 1:] - eye).flatten(1))     # [B, N, 3]
            moved = torch.einsum("ij,bsjr->bsir", self.W, o)                                 # [B, S+1, N, 3]
            s = self.sel
            y = X[:, s] - torch.einsum("birc,bic->bir", M[:, s], self.vt[s] + corr[:, s]) - moved[:, 0, s]
            cols = torch.einsum("birc,ics->bsir", M[:, s], self.sd[s]) + moved[:, 1:, s]     # [B, S, n, 3]
            n = len(s)
            design = torch.cat([cols.flatten(2).transpose(1, 2),
                                eye.repeat(n, 1).expand(B, 3 * n, 3)], 2)                    # [B, 3n, S + 3]
            ridge = torch.diag(torch.cat([torch.full((S,), self.prior * n / N, dtype=torch.float64),
                                          torch.zeros(3, dtype=torch.float64)]))
            sol = torch.linalg.solve(design.transpose(1, 2) @ design + ridge,
                                     design.transpose(1, 2) @ y.flatten(1)[..., None])[..., 0]
            betas, transl = sol[:, :S], sol[:, S:]
            rest = torch.einsum("ics,bs->bic", self.sd, betas) + corr
            target = X - torch.einsum("birc,bic->bir", M, rest)
        f = lambda a, *shape: a.float().reshape(*lead, *shape)  # noqa: E731
        return SurfaceFitResult(f(G, POSED_PARTS, 3, 3), f(local[:, 1:], NUM_BODY_JOINTS, 3, 3), f(betas, S), f(transl, 3))


@pytest.fixture(scope="module")
def model():
    return load_fusion_model()


@pytest.fixture(scope="module")
def reference(model):
    sf = model.surface_fit
    sel = np.arange(0, sf.num_points, sf.shape_stride)
    return ReferenceFit(model.body_arrays, model.indices.numpy(), sel, sf.shape_prior, sf.rounds,
                        sf.rotation_cov)


@pytest.mark.parametrize("views", [2, 3])
def test_fast_fit_matches_the_per_point_reference(model, reference, views):
    b = benchmark_batch(model, views=views, frames=256, seed=60 + views)
    mask = torch.ones(256, views, dtype=torch.bool)
    mask[::5, 0] = False                       # one view missing in every fifth frame
    if views == 3:
        mask[1::7, 2] = False
    pts = model.subsample(b.points)
    with torch.inference_mode():
        fast, ref = model.surface_fit(pts), reference(pts)
        fused = model.fuse_world(b.points, b.R, b.t, mask)
        # Swapped by hand, not with monkeypatch: pytest 9.2's undo deletes an attribute it did not
        # find in the instance's __dict__, which is where nn.Module keeps no submodule.
        fast_fit, model.surface_fit = model.surface_fit, reference
        try:
            fused_ref = model.fuse_world(b.points, b.R, b.t, mask)
        finally:
            model.surface_fit = fast_fit
    assert float((fast.part_rotations - ref.part_rotations).abs().max()) < 2e-4
    assert float((fast.betas - ref.betas).abs().max()) < 1e-3
    assert float((fast.transl - ref.transl).abs().max()) < 1e-5
    assert float((fused.joints - fused_ref.joints).norm(dim=-1).max()) < 1e-5


def test_a_large_batch_fused_in_passes_is_the_batch_fused_at_once(model, monkeypatch):
    import fusion_model.fusion as fusion

    frames = fusion.FUSE_CHUNK + 37                # one full pass and a partial one
    b = benchmark_batch(model, views=2, frames=frames, seed=70)
    mask = torch.ones(frames, 2, dtype=torch.bool)
    mask[::3, 1] = False
    with torch.inference_mode():
        passes = model.fuse_world(b.points, b.R, b.t, mask, return_vertices=True)
        monkeypatch.setattr(fusion, "FUSE_CHUNK", frames)
        whole = model.fuse_world(b.points, b.R, b.t, mask, return_vertices=True)
    for name in ("joints", "vertices", "betas", "transl", "view_weights", "global_orient", "body_pose"):
        assert getattr(passes, name).shape == getattr(whole, name).shape, name
        assert float((getattr(passes, name) - getattr(whole, name)).abs().max()) < 1e-6, name
