name: airwayimg
display_name: airwayimg
visibility: public
categories: ["IO", "Measurement", "Segmentation"]
contributions:
  commands:
    - id: airwayimg.get_reader
      python_name: airwayimg.napari_plugin._reader:get_reader
      title: Open a stack or an airwayimg process folder
    - id: airwayimg.make_process_widget
      python_name: airwayimg.napari_plugin._widget:ProcessWidget
      title: Reconstruct the airway tube (process)
    - id: airwayimg.make_spindle_widget
      python_name: airwayimg.napari_plugin._widget:SpindleWidget
      title: Spindle angles
    - id: airwayimg.write_poles
      python_name: airwayimg.napari_plugin._writer:write_poles
      title: Save spindle poles (um) for airwayimg angles
    - id: airwayimg.make_sample
      python_name: airwayimg.napari_plugin._sample_data:make_sample_data
      title: Synthetic airway tube
  readers:
    - command: airwayimg.get_reader
      accepts_directories: true
      filename_patterns:
        - "*.tif"
        - "*.tiff"
        - "*.czi"
        - "*.nd2"
        - "*.lif"
        - "*.ims"
        - "*.zarr"
  writers:
    - command: airwayimg.write_poles
      layer_types: ["points"]
      filename_extensions: [".csv"]
      display_name: airwayimg spindle poles
  widgets:
    - command: airwayimg.make_process_widget
      display_name: Process (reconstruct the tube)
    - command: airwayimg.make_spindle_widget
      display_name: Spindle angles
  sample_data:
    - command: airwayimg.make_sample
      key: synthetic_tube
      display_name: Synthetic airway tube (straight, with voxel size)
