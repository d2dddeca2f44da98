"""All file reading and writing of airwayimg.

Writers are atomic: they write to a temporary file in the destination folder and
rename it into place, so a failed run never leaves a half-written output.

Modules: :mod:`~airwayimg.io.write` (the atomic writers), :mod:`~airwayimg.io.stacks`
(reading one stack), :mod:`~airwayimg.io.series` (reading a time series),
:mod:`~airwayimg.io.results` (reading result folders), :mod:`~airwayimg.io.files`
(file kinds, sort order). Everything public is importable from here.
"""

from .._publish import OutputBatch
from .files import natural_sort_key, regular_file_kind
from .results import (
    FRAMES_DIR,
    SERIES_FILE,
    SURFACES_FILE,
    find_surfaces_mesh,
    folder_file,
    frame_dir,
    read_csv_table,
    read_json,
    read_process_dir,
    read_series_dir,
)
from .series import FrameSequence, LazyFrame, check_frame_interval
from .stacks import (
    IMAGE_SUFFIXES,
    STACK_READERS,
    STACK_SUFFIXES,
    Stack,
    StackReader,
    content_sha256,
    is_stack_folder,
    open_stack,
    read_stack,
    slice_files,
)
from .write import (
    MESH_FORMATS,
    atomic_path,
    json_value,
    write_bytes,
    write_csv,
    write_hyperstack_tiff,
    write_json,
    write_mesh,
    write_png,
    write_rgba_png,
    write_slice_folder,
    write_stack_tiff,
)

__all__ = [
    "atomic_path",
    "write_csv",
    "write_json",
    "json_value",
    "write_bytes",
    "write_png",
    "write_rgba_png",
    "OutputBatch",
    "write_mesh",
    "MESH_FORMATS",
    "SURFACES_FILE",
    "Stack",
    "StackReader",
    "STACK_READERS",
    "read_stack",
    "open_stack",
    "find_surfaces_mesh",
    "FrameSequence",
    "LazyFrame",
    "check_frame_interval",
    "write_stack_tiff",
    "write_hyperstack_tiff",
    "write_slice_folder",
    "natural_sort_key",
    "IMAGE_SUFFIXES",
    "STACK_SUFFIXES",
    "is_stack_folder",
    "slice_files",
    "content_sha256",
    "read_json",
    "read_process_dir",
    "read_csv_table",
    "folder_file",
    "regular_file_kind",
    "SERIES_FILE",
    "FRAMES_DIR",
    "frame_dir",
    "read_series_dir",
]
