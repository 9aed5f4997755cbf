"""Multi-camera captures of SAM 3D Body predictions: layout, reader, writer, packed form, checks.

See docs/capture_format.md for the on-disk format.
"""

from multiview.capture.capture import Capture as Capture
from multiview.capture.capture import cameras_not_in_rig as cameras_not_in_rig
from multiview.capture.capture import read_capture as read_capture
from multiview.capture.capture import write_capture as write_capture
from multiview.capture.convert import pack_capture as pack_capture
from multiview.capture.convert import unpack_capture as unpack_capture
from multiview.capture.layout import CameraEntry as CameraEntry
from multiview.capture.layout import CaptureError as CaptureError
from multiview.capture.layout import CaptureMeta as CaptureMeta
from multiview.capture.packed import read_packed as read_packed
from multiview.capture.packed import write_packed as write_packed
from multiview.capture.track import BadEntry as BadEntry
from multiview.capture.track import CameraTrack as CameraTrack
from multiview.capture.validate import CheckReport as CheckReport
from multiview.capture.validate import check_capture as check_capture
