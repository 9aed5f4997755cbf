"""Turn the files a user points ``mvfuse view`` at into :class:`SceneContent`."""

from __future__ import annotations

from pathlib import Path

from calib import Rig, load_rig
from multiview.result import Result, load_result
from multiview.viewer.content import SceneContent, body_fn_from_model


def load_body_for(result: Result | None, body: str | None):
    """The body model a result was made with: ``body`` if given, the stand-in if the result says so.

    Returns ``None`` (skeletons only) when the result used a licensed model the user did not name.
    """
    from fusion_model import load_body_model

    if body is not None:
        return load_body_model(body)
    if result is not None and result.body_model == "mvfuse-standin":
        return load_body_model("standin")
    return None


def content_from_paths(target: str | Path | None, *, rig: str | Path | None = None,
                       body: str | None = None) -> SceneContent:
    """Build the scene content from a result ``.npz`` (or ``None`` for a rig-only view) and a rig file."""
    result = load_result(target) if target is not None else None
    rig_obj: Rig | None = load_rig(rig) if rig is not None else None
    model = load_body_for(result, body)
    if model is not None and result is not None and model.fingerprint != result.body_fingerprint \
            and result.body_fingerprint:
        raise ValueError(
            f"{target}: made with body model {result.body_model} ({result.body_fingerprint}), "
            f"but the body model given has fingerprint {model.fingerprint}; pass --body with the model it was made with"
        )
    return SceneContent(
        result, rig_obj,
        body_fn=body_fn_from_model(model) if model is not None else None,
        faces=model.faces if model is not None else None,
    )
