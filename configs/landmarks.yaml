# Landmark palette: colour classes, landmark layout and physical size (see configs/README.md).
#
# Classes are defined in HSV: hue in degrees (0-360, a range may wrap through 0), saturation
# and value minima on OpenCV's 0-255 scale. HSV because a lighting change scales all three
# BGR channels alike, which moves V but leaves hue (and, below clipping, saturation) where it
# was; the six colours sit 60 degrees apart in hue, with gaps between the ranges so that the
# blended pixels on a boundary between two primitives fall into no class or a thin sliver.
# `bgr` is the colour the emulator paints a primitive with (a printed, not a pure, colour).
name: three-primitive
colour_space: hsv
classes:
  R: {name: red,     bgr: [40, 40, 210],  hue_deg: [340, 20],  sat_min: 90, val_min: 50}
  Y: {name: yellow,  bgr: [40, 200, 220], hue_deg: [40, 75],   sat_min: 90, val_min: 50}
  G: {name: green,   bgr: [60, 170, 40],  hue_deg: [95, 150],  sat_min: 90, val_min: 50}
  C: {name: cyan,    bgr: [210, 200, 30], hue_deg: [165, 205], sat_min: 90, val_min: 50}
  B: {name: blue,    bgr: [200, 60, 40],  hue_deg: [215, 255], sat_min: 90, val_min: 50}
  M: {name: magenta, bgr: [180, 50, 200], hue_deg: [285, 330], sat_min: 90, val_min: 50}
layout:
  primitives: 3             # K primitives per landmark, each a different colour
  arrangement: side_by_side # or stacked (id read top to bottom)
  width_m: 0.10             # one primitive
  height_m: 0.10
  gap_m: 0.0                # between neighbouring primitives
# ids: [RGB, GBY]           # optional: only these codes are landmarks (default: any K distinct colours)
robots:
  # Per-robot calibration overrides: class thresholds and the landmarks' mounting height
  # (centre above the floor; enables the ground-plane range, see agent/method/vision.py).
  aibo:
    layout: {mount_height_m: 0.10}
  sdr4x:
    layout: {mount_height_m: 0.30}
