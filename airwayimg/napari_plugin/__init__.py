"""The airwayimg napari plugin (npe2): readers, a process widget and a spindle widget.

Install with ``pip install "airwayimg[napari]"`` (napari needs Python >= 3.11). napari
finds the manifest ``napari.yaml`` beside this file through the ``napari.manifest`` entry
point. Importing this package does not import napari; only :mod:`._widget` does, and only
napari imports it. The rest of airwayimg never imports napari.
"""
