"""Analysis of recorded grasps: quality of the grasp wrench space
(:mod:`.quality`) and an episode's grasp from its contacts (:mod:`.grasp`)."""

from .grasp import (EDGES, NORM, GraspSummary, ObjectInTool, contact_quality, grip_time, object_in_tool, slip,
                    summarise_grasp)
from .quality import Contact, GraspQuality, contact_wrenches, grasp_quality, max_radius, wrench_space_points

__all__ = ["Contact", "GraspQuality", "GraspSummary", "EDGES", "NORM", "ObjectInTool", "contact_quality",
           "contact_wrenches", "grasp_quality", "grip_time", "max_radius", "object_in_tool", "slip",
           "summarise_grasp", "wrench_space_points"]
