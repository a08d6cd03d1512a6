"""Analysis of recorded grasps: quality of the grasp wrench space
(:mod:`.quality`)."""

from .quality import Contact, GraspQuality, contact_wrenches, grasp_quality, max_radius, wrench_space_points

__all__ = ["Contact", "GraspQuality", "contact_wrenches", "grasp_quality", "max_radius", "wrench_space_points"]
