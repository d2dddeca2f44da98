"""The named choices of the reconstruction stages, in a module that imports nothing.

The stage modules re-export them (``threshold.THRESHOLD_SCOPES``, ``sticks.METHODS``,
``axis.AXIS_METHODS``); the command line reads them from here, so building its parser
does not import the stages themselves (numba, OpenCV, scikit-image), which matters for
a time series' parent process that never reconstructs anything.
"""

__all__ = ["AXIS_METHODS", "STICK_METHODS", "THRESHOLD_SCOPES"]

#: Where the threshold is computed: per slice, or once for the stack.
THRESHOLD_SCOPES = ("slice", "stack")

#: Valid values of ``StickParams.method``.
STICK_METHODS = ("grid", "montecarlo")

#: Valid values of ``AxisParams.method`` (the CLI offers these).
AXIS_METHODS = ("refined", "minwidth")
