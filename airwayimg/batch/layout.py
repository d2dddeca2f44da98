"""The files of a batch folder, and the angle columns its tables carry."""

__all__ = ["BATCH_FILES", "RECORD_NAME", "SUMMARISED_ANGLES"]

#: Files of a batch output folder.
BATCH_FILES = ("batch_summary.csv", "batch_angles.csv", "batch_failures.csv",
               "batch_tests.json", "batch_run.json")
#: A stack folder's resume record (see :mod:`airwayimg.batch`, "Resume rule").
RECORD_NAME = "batch_record.json"
#: The spindle angles (columns of angles.csv) summarised per stack and compared per group.
SUMMARISED_ANGLES = ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")
