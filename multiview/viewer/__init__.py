"""Viser 3D inspection of rigs, captures and reconstruction results (``mvfuse view``)."""

from multiview.viewer.app import InspectionApp as InspectionApp
from multiview.viewer.app import serve as serve
from multiview.viewer.content import SceneContent as SceneContent
from multiview.viewer.scene import InspectionScene as InspectionScene
