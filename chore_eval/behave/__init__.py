"""The BEHAVE-format dataset layer: layout, reading, writing and validation.

``BehaveRoot(path)`` lists sequences (``SequenceInfo``) and frames (``FrameRef``) without decoding
images; the ``read_*`` functions read one file each and raise :class:`BehaveFormatError` naming the
file and the problem; :mod:`chore_eval.behave.writer` writes the same format.
"""

from chore_eval.behave.calibration import ViewCalibration, load_calibration
from chore_eval.behave.errors import BehaveFormatError, NotBehaveRootError
from chore_eval.behave.layout import BehaveRoot, FrameRef, SequenceInfo, gender_from_subject, parse_frame_time
from chore_eval.behave.readers import (
    read_color,
    read_depth,
    read_mask,
    read_mesh,
    read_mocap,
    read_object_fit,
    read_openpose,
    read_person_fit,
)
from chore_eval.behave.templates import (
    BEHAVE_OBJECTS,
    ObjectTemplate,
    load_template,
    pose_object,
    simplified_template_file,
    template_paths,
)
from chore_eval.behave.validation import FrameCheck, validate_frame

__all__ = [
    "BehaveRoot", "SequenceInfo", "FrameRef", "ViewCalibration", "ObjectTemplate", "FrameCheck",
    "BehaveFormatError", "NotBehaveRootError",
    "read_color", "read_mask", "read_depth", "read_openpose", "read_mocap", "read_person_fit",
    "read_object_fit", "read_mesh", "load_calibration", "load_template",
    "pose_object", "simplified_template_file", "template_paths", "validate_frame", "BEHAVE_OBJECTS",
    "gender_from_subject", "parse_frame_time",
]
