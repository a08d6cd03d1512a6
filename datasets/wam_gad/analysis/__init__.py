"""Analysis of recorded grasps: quality of the grasp wrench space
(:mod:`.quality`) and an episode's grasp from its contacts (:mod:`.grasp`)."""

from .grasp import EDGES, NORM, GraspSummary, contact_quality, summarise_grasp
from .quality import Contact, GraspQuality, contact_wrenches, grasp_quality, max_radius, wrench_space_points

__all__ = ["Contact", "GraspQuality", "GraspSummary", "EDGES", "NORM", "contact_quality", "contact_wrenches",
           "grasp_quality", "max_radius", "summarise_grasp", "wrench_space_points"]
