"""Every evaluation metric as a pure function over numpy arrays (metres, camera frames).

Procrustes (:func:`similarity_transform`) is the shared one from :mod:`chore_eval.geometry.procrustes`;
surface samples come from :func:`chore_eval.geometry.sampling.sample_surface`.
"""

from chore_eval.geometry.procrustes import SimilarityTransform, similarity_transform
from chore_eval.geometry.sampling import sample_surface
from chore_eval.metrics.contacts import (
    CONTACT_THRESHOLD,
    contact_mask,
    contact_scores,
    corresponding_samples,
    reconstruction_contacts,
)
from chore_eval.metrics.joints import (
    MAJOR_JOINTS,
    auc,
    mpjpe,
    mpjpe_per_frame,
    pa_mpjpe,
    pa_mpjpe_per_frame,
    pck,
    root_relative_errors,
)
from chore_eval.metrics.object_pose import (
    average_recall,
    mspd,
    mspd_points,
    mssd,
    mssd_points,
    object_diameter,
    object_pose_recalls,
    rotation_error_deg,
)
from chore_eval.metrics.protocols import PROTOCOLS, UNIT_SCALES, Protocol, get_protocol
from chore_eval.metrics.reconstruction import (
    FRAME_METRICS,
    Reconstruction,
    protocol_alignment,
    score_point_clouds,
    score_reconstruction,
)
from chore_eval.metrics.surfaces import chamfer_distance, fscore, fscore_details, nearest_distances, v2v_error

__all__ = [
    "CONTACT_THRESHOLD", "FRAME_METRICS", "MAJOR_JOINTS", "PROTOCOLS", "Protocol", "Reconstruction",
    "SimilarityTransform", "UNIT_SCALES", "auc", "average_recall", "chamfer_distance", "contact_mask",
    "contact_scores", "corresponding_samples", "fscore", "fscore_details", "get_protocol", "mpjpe",
    "mpjpe_per_frame", "mspd", "mspd_points", "mssd", "mssd_points", "nearest_distances", "object_diameter",
    "object_pose_recalls", "pa_mpjpe", "pa_mpjpe_per_frame", "pck", "protocol_alignment",
    "reconstruction_contacts", "root_relative_errors", "rotation_error_deg", "sample_surface",
    "score_point_clouds", "score_reconstruction",
    "similarity_transform", "v2v_error",
]
