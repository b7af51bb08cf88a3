# DJI Mavic 2 Enterprise Advanced: thermal 640x512 beside a visible 8000x6000 camera.
# Starting values only (from the IRMapper project's OpenCV calibrations); rgbt calibrate replaces them.
name: dji-m2ea
thermal:
  image_size: [640, 512]
  suffix: _T
  approx_focal_px: 750.7
visible:
  image_size: [8000, 6000]
  suffix: [_W, _V, _Z]
  approx_focal_px: 5905.9
approx_baseline_m: 0.025
working_distance_m: 30
