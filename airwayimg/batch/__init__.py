"""``airwayimg batch``: :func:`~airwayimg.process.process_stack` (and the spindle angles)
over many stacks on Dask, resumable, with one summary table for the study.

The science stays in the single-stack functions; this module finds the stacks, names
their output folders, maps one plain function (:func:`run_stack_job`) over them with
:mod:`airwayimg._dask` and assembles the tables.

Layout of ``DIR`` (``--out``)::

    DIR/<id>/process/       contours.csv, axis.csv, geometry.json, surfaces.vtu
                            (as 'airwayimg process' writes them)
    DIR/<id>/angles/        angles.csv, angles_summary.json         (when a spindle file is given)
    DIR/<id>/batch_record.json                                      (the resume record)
    DIR/batch_summary.csv   one row per finished stack
    DIR/batch_angles.csv    every spindle of every stack
    DIR/batch_failures.csv  one row per failed stack, with its error
    DIR/batch_tests.json    --group tests (``{"group_column": null}`` without --group)
    DIR/batch_run.json      what the run was: inputs, parameters, counts, version

Resume rule
-----------
A stack is skipped (its earlier result reused) when ``DIR/<id>/batch_record.json``
exists and records (1) the SHA-256 of the same input bytes (the file, or every slice
file's name, size and bytes of a slice folder: :func:`airwayimg.io.content_sha256`),
(2) the SHA-256 of the same spindle file (or none), (3) the same parameters (every
reconstruction parameter, seed, voxel size override, channel, spindle format and units)
(4) the same airwayimg version (a summary table never mixes results of two versions)
and (5) the SHA-256 of every output file it lists, each still matching the file on disk.
The record is written last, after the outputs are published, and removed before a stack
is redone, so a batch killed at any point leaves either a complete matching record or
none.  ``--force`` redoes every stack.

The four tables are written together at the end (:class:`airwayimg.io.OutputBatch`) from
this run's stacks only, so they never mix two runs; a run that is interrupted writes none
of them (the finished stacks' folders and records stay, and a rerun reuses them).

Modules: :mod:`~airwayimg.batch.inputs` (finding the stacks), :mod:`~airwayimg.batch.job`
(one stack on a worker), :mod:`~airwayimg.batch.compare` (``--group`` tests),
:mod:`~airwayimg.batch.run` (the batch and its tables), :mod:`~airwayimg.batch.layout`
(file names).
"""

from .compare import GROUP_TESTS, group_tests, group_tests_frame
from .inputs import MANIFEST_COLUMNS, collect_stacks, read_manifest
from .job import StackJob, run_stack_job, stack_row
from .layout import BATCH_FILES
from .run import BatchResult, run_batch

__all__ = [
    "BATCH_FILES",
    "GROUP_TESTS",
    "MANIFEST_COLUMNS",
    "BatchResult",
    "StackJob",
    "collect_stacks",
    "group_tests",
    "read_manifest",
    "run_batch",
    "run_stack_job",
    "stack_row",
    "group_tests_frame",
]
