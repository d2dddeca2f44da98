"""Collection rules for ``pytest --doctest-modules airwayimg`` (and the test suite).

The napari widgets subclass magicgui containers, so importing that module needs the optional
``[napari]`` extra; without it the module is not collected (its tests skip with the reason).
"""

import importlib.util

collect_ignore_glob = []
if importlib.util.find_spec("napari") is None or importlib.util.find_spec("magicgui") is None:
    collect_ignore_glob.append("airwayimg/napari_plugin/_widget.py")
