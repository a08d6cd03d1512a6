"""Analysis of recorded grasps: quality of the grasp wrench space
(:mod:`.quality`), an episode's grasp from its contacts (:mod:`.grasp`), and
the contacts estimated where nothing measures them (:mod:`.contact_estimate`),
and how well the arm followed its reference (:mod:`.tracking`)."""

from .contact_estimate import ContactEstimator, EstimateConfig, StrainModel, TrackedPose, tracked_pose
from .grasp import (EDGES, NORM, GraspSummary, ObjectInTool, contact_quality, grip_time, object_in_tool, slip,
                    summarise_grasp)
from .quality import Contact, GraspQuality, contact_wrenches, grasp_quality, max_radius, wrench_space_points
from .tracking import BANDS, TrackingError, band_rms, tracking_error

__all__ = ["BANDS", "band_rms", "Contact", "ContactEstimator", "EstimateConfig", "GraspQuality", "GraspSummary", "EDGES", "NORM", "ObjectInTool", "contact_quality",
           "contact_wrenches", "grasp_quality", "grip_time", "max_radius", "object_in_tool", "slip",
           "StrainModel", "summarise_grasp", "TrackedPose", "tracked_pose", "TrackingError", "tracking_error",
           "wrench_space_points"]
